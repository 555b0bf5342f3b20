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
CSV import: units, signs, ROS 1 headers, separate position logs, and the real recordings.

The real recordings are read by path from ``/work/shared/realdata`` (or ``../shared/realdata``
beside the repository) and never copied; their tests skip, saying so, when the folder is absent.
Expected values come from the datasets' SOURCE.md files:

* needle insertion (WillEStokes, 15 files, 1/2/3 mm/s x 5): one insertion per file, 25 mm
  stage stroke (pz peaks at 25.00, 24.85, 24.28 mm at 1, 2, 3 mm/s), 5 s hold, retraction;
  peak axial force 4.3-5.2 N, minimum (friction pull while retracting) -1.6 to -2.4 N;
* electrode insertion (Riojas, phantom trials 1 and 2): one insertion each, stage 0 -> 27.19
  and 26.15 mm at 1 mm/s then a hold, no retraction; peak |F| 0.29 N and 0.10 N; the cadaver
  trial has force only.
"""

import csv
import glob
import json
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from tissue_force_ros.bag import load_trials, read_bag
from tissue_force_ros.bag.csv_import import parse_times
from tissue_force_ros.cli.main import main

REPO = Path(__file__).resolve().parents[1]
REAL = next((p for p in (Path('/work/shared/realdata'), REPO.parent / 'shared' / 'realdata')
             if p.is_dir()), None)
NEEDLE = REAL / 'needle-insertion-phantom-stokes' if REAL else None
RIOJAS = REAL / 'ci-electrode-insertion-riojas' if REAL else None
needs_real = pytest.mark.skipif(
    REAL is None, reason='real recordings not found at /work/shared/realdata or '
                         '../shared/realdata (they are read by path, never copied)')


def _write_csv(path, header, rows):
    with open(path, 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)
    return path


def test_default_columns_and_exact_values(tmp_path):
    rng = np.random.default_rng(0)
    data = rng.normal(size=(50, 9))
    t = np.arange(50) * 0.01
    rows = [[f'{t[i]:.2f}', *[repr(float(v)) for v in data[i]]] for i in range(50)]
    src = _write_csv(tmp_path / 'rig.csv', 'time,fx,fy,fz,tx,ty,tz,px,py,pz'.split(','), rows)
    assert main(['import-csv', str(src), '--out', str(tmp_path / 'rig.mcap')]) == 0
    bag = read_bag(tmp_path / 'rig.mcap')
    assert bag.setup is None
    w, p = bag['/tool/wrench'], bag['/tool/pose']
    assert np.array_equal(w.stamp_ns, np.arange(50) * 10_000_000)
    assert np.array_equal(w.force, data[:, 0:3]) and np.array_equal(w.torque, data[:, 3:6])
    assert np.array_equal(p.position, data[:, 6:9])
    assert w.frame_id[0] == 'tissue' and p.frame_id[0] == 'tissue'
    with AnyReader([tmp_path / 'rig.mcap']) as reader:
        msgs = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()
                if c.topic == '/tool/wrench']
    assert [m.wrench.force.x for m in msgs] == list(data[:, 0])


def test_units_sign_and_setup(tmp_path):
    rows = [[str(i * 2), '1000', '-500', '250', '3000', '0', '-2000', '10', '20', str(5 * i)]
            for i in range(20)]
    src = _write_csv(tmp_path / 'units.csv', 'time,fx,fy,fz,tx,ty,tz,px,py,pz'.split(','),
                     rows)
    out = tmp_path / 'units.mcap'
    assert main(['import-csv', str(src), '--out', str(out), '--time-unit', 'ms',
                 '--force-unit', 'mN', '--torque-unit', 'N.mm', '--position-unit', 'mm',
                 '--force-sign', 'tool-on-tissue', '--axis', '0 0 2',
                 '--entry', '0.01 0.02 0.0']) == 0
    bag = read_bag(out)
    w, p = bag['/tool/wrench'], bag['/tool/pose']
    assert np.array_equal(w.stamp_ns, np.arange(20) * 2_000_000)
    assert np.allclose(w.force, [[-1.0, 0.5, -0.25]] * 20, rtol=1e-15)   # mN, negated
    assert np.allclose(w.torque, [[-3.0, 0.0, 2.0]] * 20, rtol=1e-15)    # N.mm, negated
    assert np.allclose(p.position[:, 2], 0.005 * np.arange(20))
    assert bag.setup == {'frame': 'tissue', 'entry_point': '0.01 0.02 0.0',
                         'axis': '0.0 0.0 1.0'}


def test_ros1_header_and_separate_position_log(tmp_path):
    """``rostopic echo -p`` files, ns epoch times, stage at 250 Hz merged onto 50 Hz forces."""
    t0 = 1565978342353918089
    tf = t0 + np.arange(100) * 20_000_000 + 7
    ts = t0 - 3_000_000 + np.arange(600) * 4_000_000
    force = [[str(t), '0.001', '0.0', str(-0.01 * k), '0', '0', '0']
             for k, t in enumerate(tf)]
    stage = [[str(t), repr(1e-3 * k), '0.5', '0', '0', '0', '0'] for k, t in enumerate(ts)]
    fcsv = _write_csv(tmp_path / 'trial_force.csv',
                      '%time,field.Fx,field.Fy,field.Fz,field.Tx,field.Ty,field.Tz'.split(','),
                      force)
    scsv = _write_csv(tmp_path / 'trial_stage.csv',
                      '%time,field0,field1,field2,field3,field4,field5'.split(','), stage)
    out = tmp_path / 'trial.mcap'
    assert main(['import-csv', str(fcsv), '--out', str(out), '--time-unit', 'ns',
                 '--force-cols', 'Fx,Fy,Fz', '--torque-cols', 'field.Tx,field.Ty,field.Tz',
                 '--torque-unit', 'N.mm', '--position-csv', str(scsv), '--position-cols',
                 'field0', '--position-unit', 'mm', '--position-time-col', '%time',
                 '--position-axis', '1 0 0']) == 0
    bag = read_bag(out)
    w, p = bag['/tool/wrench'], bag['/tool/pose']
    assert np.array_equal(w.stamp_ns, tf)                  # ns epoch stamps kept exactly
    assert np.array_equal(p.stamp_ns, tf)                  # pose at the force stamps
    expect = 1e-6 * (tf - ts[0]) / 4_000_000               # linear stage: exact interpolation
    assert np.allclose(p.position[:, 0], expect, rtol=0, atol=1e-15)
    assert np.all(p.position[:, 1:] == 0)
    assert np.allclose(w.force[:, 2], -0.01 * np.arange(100))


def test_several_csvs_to_a_folder(tmp_path):
    header = 'time,fx,fy,fz'.split(',')
    srcs = [_write_csv(tmp_path / f'run{k}.csv', header,
                       [[str(i), '0', '0', str(k)] for i in range(5)]) for k in range(3)]
    out = tmp_path / 'bags'
    assert main(['import-csv', *map(str, srcs), '--out', str(out)]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ['run0.mcap', 'run1.mcap', 'run2.mcap']
    for k in range(3):
        bag = read_bag(out / f'run{k}.mcap')
        assert list(bag.topics) == ['/tool/wrench']        # no position columns: no pose
        assert np.all(bag['/tool/wrench'].force[:, 2] == k)


def test_errors_are_reported(tmp_path, capsys):
    src = _write_csv(tmp_path / 'bad.csv', ['t', 'f'], [['0', '1']])
    assert main(['import-csv', str(src), '--out', str(tmp_path / 'x.mcap')]) == 1
    err = capsys.readouterr().err
    assert "no column 'time'" in err and 'bad.csv' in err and 'the header has: t, f' in err
    back = _write_csv(tmp_path / 'back.csv', ['time', 'fx', 'fy', 'fz'],
                      [['0', '0', '0', '0'], ['2', '0', '0', '0'], ['1', '0', '0', '0']])
    assert main(['import-csv', str(back), '--out', str(tmp_path / 'y.mcap')]) == 1
    assert 'time goes backwards at data row 3' in capsys.readouterr().err
    assert main(['import-csv', str(back), str(src), '--out', str(tmp_path / 'z'),
                 '--position-csv', str(src)]) == 1
    assert 'one per CSV' in capsys.readouterr().err


def test_exact_time_parsing():
    assert parse_times(['1565978342.353918089'], 's', 'f', 't').tolist() == \
        [1565978342353918089]
    assert parse_times(['0.5', '-1.25', '1e-3', '7'], 'ms', 'f', 't').tolist() == \
        [500_000, -1_250_000, 1_000, 7_000_000]
    assert parse_times(['9977'], 'us', 'f', 't').tolist() == [9_977_000]


# ---------------------------------------------------------------------------------------------
# real recordings


@pytest.fixture(scope='module')
def needle_bags(tmp_path_factory):
    if REAL is None:
        pytest.skip('real recordings absent')
    csvs = sorted(glob.glob(str(NEEDLE / '*.csv')))
    assert len(csvs) == 15
    out = tmp_path_factory.mktemp('needle')
    assert main(['import-csv', *csvs, '--out', str(out), '--preset', 'stokes-needle']) == 0
    return [(c, out / (Path(c).stem + '.mcap')) for c in csvs]


@needs_real
def test_needle_insertions(needle_bags):
    peak_max = {1: 25.00, 2: 24.85, 3: 24.28}   # mm, stage stroke per speed (SOURCE.md)
    for csv_path, bag in needle_bags:
        speed = int(Path(csv_path).stem.split('_')[1])              # mm/s, from the file name
        trials = load_trials(bag)
        assert len(trials) == 1, bag                                # one insertion per file
        (t,) = trials
        assert t.setup['source'] == 'metadata'                      # preset: pz is the depth
        assert abs(t.x.max() * 1e3 - peak_max[speed]) < 0.05
        assert 4.2 < t.f.max() < 5.3                                # peak axial force, N
        assert -2.5 < t.f.min() < -1.5                              # friction pull, retracting
        labels = [s[0] for s in t.segments]
        assert labels[-3:] == ['insert', 'hold', 'retract']
        assert labels[0] in ('approach', 'insert')
        seg = {lab: (a, b) for lab, a, b in t.segments}
        a, b = seg['insert']
        assert abs(np.median(t.v[a:b]) * 1e3 - speed) < 0.1 * speed   # commanded speed
        assert abs(np.median(t.f[a:b])) < t.f.max()                   # force builds up
        a, b = seg['hold']
        assert 4.5 < t.t[b - 1] - t.t[a] < 6.0                      # the 5 s pause
        assert np.argmax(t.f) < seg['retract'][1]
        assert t.t[0] == 0.0                                        # from the bag's start


@needs_real
def test_needle_setup_estimated_from_data(tmp_path):
    src = sorted(glob.glob(str(NEEDLE / '*_2_0_5_1_*.csv')))[0]
    out = tmp_path / 'est.mcap'
    assert main(['import-csv', src, '--out', str(out), '--preset', 'stokes-needle',
                 '--no-setup']) == 0
    (t,) = load_trials(out)
    s = t.setup
    assert s['source'] == 'estimated'
    assert s['axis'][2] > 0.9999                          # the stage's z, oriented inwards
    assert 0.0 <= s['entry_point'][2] < 4.5e-3            # contact 0-4.2 mm into the stroke
    assert 20e-3 < t.x.max() < 25e-3
    assert 4.2 < t.f.max() < 5.3


@needs_real
def test_electrode_insertions(tmp_path):
    csvs = sorted(glob.glob(str(RIOJAS / '*_force.csv')))
    out = tmp_path / 'ci'
    assert main(['import-csv', *csvs, '--out', str(out), '--preset', 'riojas-electrode']) == 0
    expected = {'phantom_ug_ea_trial1_force': (0.290, 27.186),
                'phantom_ug_ea_trial2_force': (0.096, 26.153)}
    for stem, (peak, stroke_mm) in expected.items():
        bag = out / f'{stem}.mcap'
        pose = read_bag(bag)['/tool/pose']
        assert abs(pose.position[:, 2].max() * 1e3 - stroke_mm) < 0.01
        (t,) = load_trials(bag)
        assert t.setup['source'] == 'estimated' and t.setup['axis'][2] > 0.9999
        assert abs(t.f.max() - peak) < 0.01                   # Fz < 0 on the sensor = resisting
        assert 5e-3 < t.x.max() < stroke_mm * 1e-3           # contact starts after free travel
        assert [s[0] for s in t.segments] == ['approach', 'insert', 'hold']
    cadaver = read_bag(out / 'cadaver_manual_ea3_trial1_force.mcap')
    assert list(cadaver.topics) == ['/tool/wrench']          # force only: no pose
    # the same import spelled out with options instead of the preset
    src = RIOJAS / 'phantom_ug_ea_trial2_force.csv'
    manual = tmp_path / 'manual.mcap'
    assert main(['import-csv', str(src), '--out', str(manual), '--time-unit', 'ns',
                 '--force-cols', 'Fx,Fy,Fz', '--torque-cols', 'Tx,Ty,Tz', '--torque-unit',
                 'N.mm', '--position-csv', str(RIOJAS / 'phantom_ug_ea_trial2_smaract.csv'),
                 '--position-cols', 'field0', '--position-unit', 'mm',
                 '--position-time-col', '%time']) == 0
    a, b = read_bag(manual), read_bag(out / 'phantom_ug_ea_trial2_force.mcap')
    for topic in ('/tool/pose', '/tool/wrench'):
        assert all(np.array_equal(a[topic].fields[k], b[topic].fields[k])
                   for k in a[topic].fields)


@needs_real
def test_needle_info_json(needle_bags, capsys):
    _, bag = needle_bags[0]
    assert main(['info', str(bag), '--json']) == 0
    (info,) = json.loads(capsys.readouterr().out)
    assert info['setup']['source'] == 'metadata'
    (ins,) = info['insertions']
    assert abs(ins['max_depth_m'] - 0.025) < 5e-5 and 4.2 < ins['peak_force_n'] < 5.3
