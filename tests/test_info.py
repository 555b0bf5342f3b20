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
``tissue-force info``.

The real rosbag2 test bags (counts as rosbags reports them), synthetic insertion bags, damaged and
empty bags; every ``--json`` output validated against the schema.
"""

import json
import os
from pathlib import Path

import jsonschema
import pytest
from rosbags.rosbag2 import Reader
from tissue_force_ros.bag import BagWriter
from tissue_force_ros.cases.bags import insertion_profile, write_insertion_bag
from tissue_force_ros.cli.main import main

REPO = Path(__file__).resolve().parents[1]
SHARED = next((p for p in (Path('/work/shared'), REPO.parent / 'shared')
               if (p / 'schemas' / 'info-1.schema.json').is_file()), None)
TESTBAGS = SHARED / 'realdata' / 'rosbag2-mcap-testbags' if SHARED else None


@pytest.fixture(scope='module')
def schema():
    if SHARED is None:
        pytest.skip('../shared/schemas/info-1.schema.json not found')
    return json.loads((SHARED / 'schemas' / 'info-1.schema.json').read_text())


def _info(capsys, *args):
    rc = main(['info', *map(str, args), '--json'])
    out = capsys.readouterr().out
    assert rc == 0, out
    return json.loads(out)


def _real_bags():
    """Folders with a metadata.yaml are one bag (split parts included); other .mcap files too."""
    if TESTBAGS is None or not TESTBAGS.is_dir():
        return []
    bags = []
    for folder, _, files in os.walk(TESTBAGS):
        if 'metadata.yaml' in files:
            bags.append(Path(folder))
        else:
            bags += [Path(folder) / f for f in sorted(files) if f.endswith('.mcap')]
    return sorted(bags)


def _rosbags_counts(bag):
    """Return {topic: (type, count)} as rosbags reads it (the files one by one if needed)."""
    try:
        sources = [bag]
        with Reader(bag) as r:
            pass
    except Exception:  # noqa: B902 - rosbags refuses some folders (e.g. a wrong rmw format)
        sources = sorted(bag.glob('*.mcap'))
    counts = {}
    for src in sources:
        with Reader(src) as r:
            for c in r.connections:
                old = counts.get(c.topic, (c.msgtype, 0))
                counts[c.topic] = (c.msgtype, old[1] + c.msgcount)
    return counts


REAL_BAGS = _real_bags()


@pytest.mark.skipif(not REAL_BAGS, reason='real rosbag2 test bags not found in '
                                          '../shared/realdata/rosbag2-mcap-testbags')
def test_real_rosbag2_bags(schema, capsys):
    assert len(REAL_BAGS) >= 15
    seen_zstd = seen_split = seen_old_names = False
    for bag in REAL_BAGS:
        infos = _info(capsys, bag)
        jsonschema.validate(infos, schema)
        (info,) = infos
        theirs = _rosbags_counts(bag)
        ours = {t: v['count'] for t, v in info['topics'].items()}
        assert ours == {t: n for t, (_, n) in theirs.items()}, bag
        for topic, (msgtype, _) in theirs.items():
            # rosbags keeps "pkg/Type" schema names as written; info reports "pkg/msg/Type"
            if msgtype.count('/') == 1:
                seen_old_names = True
                assert info['topics'][topic]['type'] == msgtype.replace('/', '/msg/')
            else:
                assert info['topics'][topic]['type'] == msgtype
        seen_split |= len(info['files']) > 1
        seen_zstd |= 'mcap go' in (info['library'] or '')
        geometry = {'geometry_msgs/msg/PoseStamped', 'geometry_msgs/msg/WrenchStamped'}
        if not geometry <= {v['type'] for v in info['topics'].values()}:
            assert info['insertions'] == [] and info['setup']['source'] == 'none'
        assert main(['info', str(bag)]) == 0
        text = capsys.readouterr().out
        assert 'Topic information:' in text and 'Insertions:' in text
    assert seen_zstd and seen_split and seen_old_names
    wbag = [b for b in REAL_BAGS if b.name == 'wbag']
    if wbag:
        (info,) = _info(capsys, wbag[0])
        assert info['message_count'] == 6074 and len(info['files']) == 5


def test_synthetic_insertions(tmp_path, schema, capsys):
    prof = insertion_profile(n_insertions=3, axis=(0.0, 0.6, 0.8), seed=11)
    bag = write_insertion_bag(tmp_path / 'three.mcap', prof)
    infos = _info(capsys, bag, bag)
    jsonschema.validate(infos, schema)
    info = infos[0]
    assert info['setup']['source'] == 'estimated'
    assert info['topics'] == {
        '/tool/pose': {'type': 'geometry_msgs/msg/PoseStamped', 'count': len(prof['t']),
                       'serialization_format': 'cdr'},
        '/tool/wrench': {'type': 'geometry_msgs/msg/WrenchStamped', 'count': len(prof['t']),
                         'serialization_format': 'cdr'}}
    assert info['duration_s'] == pytest.approx(prof['t'][-1], abs=1e-9)
    assert len(info['insertions']) == 3
    for k, ins in enumerate(info['insertions']):
        assert abs(ins['max_depth_m'] - 0.02) < 5e-4
        assert abs(ins['peak_force_n'] - prof['peak_force']) < 0.03
        # contact starts on the way in, ends on the way out
        start = prof['t'][prof['starts'][k]]
        assert start + 1.9 < ins['t_start'] < start + 2.2
        assert ins['t_end'] - ins['t_start'] == pytest.approx(10 + 2 + 10, abs=0.3)
    opt = _info(capsys, bag, '--entry', ' '.join(map(str, prof['entry'])), '--axis',
                '0 0.6 0.8')
    jsonschema.validate(opt, schema)
    assert opt[0]['setup']['source'] == 'options'
    assert opt[0]['setup']['entry_point'] == pytest.approx(list(prof['entry']))


def test_empty_damaged_and_force_only(tmp_path, schema, capsys):
    empty = tmp_path / 'empty.mcap'
    BagWriter(empty).close()
    (info,) = _info(capsys, empty)
    jsonschema.validate([info], schema)
    assert info['topics'] == {} and info['insertions'] == [] and info['duration_s'] == 0
    prof = insertion_profile(seed=12)
    good = write_insertion_bag(tmp_path / 'good.mcap', prof, setup=True)
    raw = good.read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(raw[:len(raw) // 2])
    assert main(['info', str(cut)]) == 1
    assert 'truncated' in capsys.readouterr().err
    (info,) = _info(capsys, cut, '--recover')
    jsonschema.validate([info], schema)
    assert info['damage'] and info['topics']['/tool/wrench']['count'] > 0
    assert len(info['insertions']) <= 1
    only = tmp_path / 'only.mcap'
    with BagWriter(only) as bag:
        bag.write_wrench('/tool/wrench', prof['t_ns'], prof['wrench'])
    (info,) = _info(capsys, only)
    jsonschema.validate([info], schema)
    assert info['setup'] == {'source': 'none', 'note': 'no pose topic: no insertion analysis'}


def test_analysis_problem_is_reported(tmp_path, schema, capsys):
    prof = insertion_profile(seed=13)
    path = tmp_path / 'mm.mcap'
    with BagWriter(path) as bag:
        bag.write_pose('/tool/pose', prof['t_ns'], prof['position'] * 1e3)
        bag.write_wrench('/tool/wrench', prof['t_ns'], prof['wrench'])
    (info,) = _info(capsys, path)
    jsonschema.validate([info], schema)
    assert info['setup']['source'] == 'none' and 'millimetres' in info['setup']['error']
    (info,) = _info(capsys, path, '--position-unit', 'mm')
    assert len(info['insertions']) == 1
