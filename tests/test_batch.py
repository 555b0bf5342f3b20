# Copyright 2026 tissue_force_ros maintainers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.


"""
``tissue-force batch`` on a real Dask ``LocalCluster`` of 2 worker processes (issue 27).

The per-group results equal the single-process commands' files, a failing group is reported while
the others go on, a worker process killed mid-task does not lose the batch, ``--resume`` skips
complete steps; the specimen record; bad input gives one line and exit 1 or 2.
"""

import hashlib
import json
import os
import signal
import threading
import time

import pytest

from tissue_force_ros.bag.specimen import read_specimen
from tissue_force_ros.batch.archive import group_bags
from tissue_force_ros.cli.main import main as cli

import yaml

#: a short candidate list keeps the diagnoses to seconds; the batch passes the same to each group
CANDIDATES = 'shaft_friction,sensor_bias_drift'


def _bags(folder, speeds, seed0, effect=None, specimen=None, rate_hz=100):
    """Simulate one short insertion per speed (mm/min) into ``folder``; return the bag paths."""
    folder.mkdir(parents=True, exist_ok=True)
    bags = []
    for k, v in enumerate(speeds):
        motion = folder.parent / f'motion_{folder.name}_{v}.yaml'
        motion.write_text(yaml.safe_dump({
            'rate_hz': rate_hz, 'accel': 0.05, 'approach': 0.001,
            'insertions': [{'speed': f'{v} mm/min', 'depth': '18 mm', 'hold': 0.2,
                            'pause': 0.1}]}))
        bag = folder / f'run_{v}.mcap'
        argv = ['simulate', '--params', 'sheep_cof_2019', '--motion', str(motion),
                '--out', str(bag), '--noise', '0.5', '--seed', str(seed0 + k)]
        argv += ['--effect', effect] if effect else []
        argv += ['--specimen', specimen] if specimen else []
        assert cli(argv) == 0
        bags.append(bag)
    return bags


def _digest(folder):
    """Return {path: sha256} of every file under ``folder``."""
    out = {}
    for root, _, files in os.walk(folder):
        for name in files:
            path = os.path.join(root, name)
            with open(path, 'rb') as fh:
                out[path] = hashlib.sha256(fh.read()).hexdigest()
    return out


@pytest.fixture(scope='module')
def archive(tmp_path_factory):
    """Return an archive of three folders: clean (2 bags), drift (2 bags), broken (a cut bag)."""
    root = tmp_path_factory.mktemp('batch') / 'archive'
    clean = _bags(root / 'clean', (50, 200), 1)
    _bags(root / 'drift', (50, 200), 7, effect='sensor_bias_drift=b0=-2,b1=0.04')
    (root / 'broken').mkdir()
    (root / 'broken' / 'cut.mcap').write_bytes(clean[1].read_bytes()[:3000])
    return root


@pytest.fixture(scope='module')
def cluster():
    """Yield a LocalCluster of 2 worker processes, one thread each."""
    from distributed import LocalCluster
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=':0') as lc:
        yield lc


def _without_provenance(path):
    data = yaml.safe_load(open(path, encoding='utf-8'))
    data['force_node']['ros__parameters']['fit'].pop('provenance')
    return data


def test_batch_equals_single_process_and_resumes(archive, cluster, tmp_path, capsys):
    """Per-group files equal identify/diagnose run alone; the broken group fails alone."""
    before = _digest(archive)
    out = tmp_path / 'out'
    argv = ['batch', str(archive), '--group-by', 'folder', '--do', 'identify,diagnose',
            '--candidates', CANDIDATES, '--out', str(out)]
    rc = cli(argv + ['--workers', '2'])
    err = capsys.readouterr().err
    assert rc == 1                         # a group failed, the batch finished
    assert 'Traceback' not in err
    doc = json.loads((out / 'summary.json').read_text())
    status = {g['group']: g['status'] for g in doc['groups']}
    assert status == {'broken': 'failed', 'clean': 'ok', 'drift': 'ok'}
    assert doc['workers'] == 2
    failed = {(f['group'], f['step']): f['reason'] for f in doc['failed']}
    assert set(failed) == {('broken', 'identify'), ('broken', 'diagnose')}
    assert all('damaged' in r for r in failed.values())
    verdicts = {g['group']: g['verdict'] for g in doc['groups']}
    assert verdicts['clean'] == 'no_significant_mismatch'
    assert verdicts['drift'] == 'missing_physics'
    assert list(doc['effects']) == ['sensor_bias_drift']
    assert doc['effects']['sensor_bias_drift']['groups'] == ['drift']
    found = next(g for g in doc['groups'] if g['group'] == 'drift')['findings'][0]
    assert found['parameters']['b0'] == pytest.approx(-2.0, rel=0.05)
    assert found['parameters']['b1'] == pytest.approx(0.04, rel=0.05)
    for name in ('summary.csv', 'summary.md', 'params.png'):
        assert (out / name).stat().st_size > 0
    assert 'sensor_bias_drift' in (out / 'summary.md').read_text()

    # the same commands in this process give the same files
    ref = tmp_path / 'ref'
    ref.mkdir()
    for group in ('clean', 'drift'):
        bags = sorted(str(p) for p in (archive / group).glob('*.mcap'))
        gdir = out / 'groups' / group
        assert cli(['identify', *bags, '--out', str(ref / f'{group}.yaml'), '--quiet']) == 0
        assert cli(['diagnose', *bags, '--json', str(ref / f'{group}.json'), '--quiet',
                    '--candidates', CANDIDATES]) == 0
        assert _without_provenance(gdir / 'params.yaml') == \
            _without_provenance(ref / f'{group}.yaml')
        assert (gdir / 'diagnosis.json').read_bytes() == (ref / f'{group}.json').read_bytes()
    capsys.readouterr()

    # --resume on a running scheduler: only the failed group and a removed result run again
    stamp = (out / 'groups' / 'drift' / 'params.yaml').stat().st_mtime_ns
    (out / 'groups' / 'clean' / 'identify.result.json').unlink()
    rc = cli(argv + ['--scheduler', cluster.scheduler_address, '--resume'])
    err = capsys.readouterr().err
    assert rc == 1
    doc = json.loads((out / 'summary.json').read_text())
    assert doc['resumed_steps'] == 3
    ran = {line.split()[1] + ' ' + line.split()[2] for line in err.splitlines()
           if line.startswith('[')}
    assert ran == {'clean identify', 'broken identify', 'broken diagnose'}
    assert (out / 'groups' / 'drift' / 'params.yaml').stat().st_mtime_ns == stamp
    assert _digest(archive) == before      # inputs never written


def _executing(dask_worker):
    """Return the keys of the tasks a worker is executing (``Client.run``)."""
    return [ts.key for ts in dask_worker.state.executing]


def test_killed_worker_does_not_lose_the_batch(archive, cluster, tmp_path):
    """SIGKILL one worker process mid-task: the task runs again elsewhere, every group passes."""
    from distributed import Client
    out = tmp_path / 'out'
    argv = ['batch', str(archive / 'clean'), str(archive / 'drift'), '--group-by', 'bag',
            '--do', 'identify,diagnose', '--candidates', CANDIDATES, '--out', str(out),
            '--scheduler', cluster.scheduler_address, '--quiet']
    box = {}
    runner = threading.Thread(target=lambda: box.setdefault('rc', cli(argv)))
    with Client(cluster.scheduler_address) as client:
        runner.start()
        victim = None
        deadline = time.time() + 60
        while victim is None and time.time() < deadline:
            for addr, keys in client.run(_executing).items():
                if keys and keys[0].startswith('diagnose-'):    # the longer tasks
                    victim = (addr, keys[0], client.run(os.getpid, workers=[addr])[addr])
                    break
            time.sleep(0.05)
        assert victim is not None, 'no task started within 60 s'
        os.kill(victim[2], signal.SIGKILL)
        runner.join(180)
    assert not runner.is_alive()
    assert box['rc'] == 0
    doc = json.loads((out / 'summary.json').read_text())
    assert doc['n_groups'] == 4 and doc['n_failed_groups'] == 0
    pids = {(g['group'], step): json.loads((out / 'groups' / g['group'] /
                                            f'{step}.result.json').read_text())['pid']
            for g in doc['groups'] for step in ('identify', 'diagnose')}
    assert victim[2] not in pids.values()  # the killed task's result came from another process
    assert all(g['verdict'] for g in doc['groups'])
    for g in doc['groups']:
        gdir = out / 'groups' / g['group']
        assert yaml.safe_load((gdir / 'params.yaml').read_text())
        assert not [p for p in os.listdir(gdir) if p.startswith('.')]   # no temp file left


def test_specimen_record_groups_bags(tmp_path, capsys):
    """simulate/import-csv --specimen write the record; --group-by specimen-metadata uses it."""
    a1 = _bags(tmp_path / 'day1', (200,), 1, specimen='sheep-07')
    a2 = _bags(tmp_path / 'day2', (200,), 2, specimen='sheep-07')
    b = _bags(tmp_path / 'day2b', (200,), 3, specimen='sheep 08')
    none = _bags(tmp_path / 'day3', (200,), 4)
    csv = tmp_path / 'rig.csv'
    csv.write_text('time,fx,fy,fz,px,py,pz\n' + ''.join(
        f'{0.01 * k},0,0,{-0.1 * k},0,0,{-1e-4 * k}\n' for k in range(50)))
    (tmp_path / 'day4').mkdir()
    assert cli(['import-csv', str(csv), '--out', str(tmp_path / 'day4' / 'rig.mcap'),
                '--specimen', 'sheep-07']) == 0
    assert read_specimen(a1[0]) == 'sheep-07' and read_specimen(none[0]) is None
    assert read_specimen(tmp_path / 'day4' / 'rig.mcap') == 'sheep-07'
    bags = [str(p) for p in (*a1, *a2, *b, *none, tmp_path / 'day4' / 'rig.mcap')]
    groups = {g.name: g for g in group_bags(bags, 'specimen-metadata')}
    assert sorted(groups) == ['_no_specimen', 'sheep-07', 'sheep_08']
    assert len(groups['sheep-07'].bags) == 3 and groups['sheep-07'].problem is None
    assert groups['_no_specimen'].bags == [str(none[0])] and groups['_no_specimen'].problem
    capsys.readouterr()
    assert cli(['batch', str(tmp_path), '--group-by', 'specimen-metadata', '--dry-run',
                '--out', str(tmp_path.parent / 'unused')]) == 0
    listed = capsys.readouterr().out
    assert 'sheep-07:' in listed and '_no_specimen:' in listed
    assert not (tmp_path.parent / 'unused').exists()
    for bad in ('', 'a\tb', 'x' * 129):
        assert cli(['simulate', '--params', 'sheep_cof_2019', '--motion', str(
            tmp_path / 'motion_day1_200.yaml'), '--out', str(tmp_path / 'bad.mcap'),
            '--specimen', bad]) == 2
    assert not (tmp_path / 'bad.mcap').exists()


@pytest.mark.parametrize('args, code, text', [
    (['/nonexistent/archive'], 1, 'no such file or folder'),
    (['{empty}'], 1, 'no bag found'),
    (['{archive}', '--do', 'fit'], 2, "unknown step 'fit'"),
    (['{archive}', '--workers', '0'], 2, '--workers 0'),
    (['{archive}', '--out', '{archive}/clean/out'], 2, 'inside the input folder'),
    (['{archive}', '--candidates', 'drag'], 2, 'unknown effect'),
    (['{archive}', '--prior', 'no_such_preset'], 1, 'no such file and no preset'),
    (['{archive}', '--scheduler', 'tcp://127.0.0.1:'], 1, 'cannot reach the Dask scheduler'),
], ids=['missing', 'empty', 'step', 'workers', 'out-in-input', 'candidate', 'prior',
        'scheduler'])
def test_bad_input_one_line(archive, tmp_path, capsys, args, code, text):
    """Bad input: one error line, exit 1 or 2, no traceback, nothing written."""
    (tmp_path / 'empty').mkdir()
    before = _digest(archive)
    args = [a.format(archive=archive, empty=tmp_path / 'empty') for a in args]
    if '--out' not in args:
        args += ['--out', str(tmp_path / 'out')]
    assert cli(['batch', *args]) == code
    err = capsys.readouterr().err
    assert 'Traceback' not in err
    lines = [ln for ln in err.splitlines() if 'error:' in ln]
    assert len(lines) == 1 and text in lines[0], err
    assert not (tmp_path / 'out').exists()
    assert _digest(archive) == before
