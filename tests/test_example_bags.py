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
The example bags of ``bags/``: ``bags/regenerate.py`` rebuilds them bit for bit, and
``tissue-force info --json`` on each validates against the schema and finds its insertions.
"""

import importlib.util
import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest

from tissue_force_ros.bag import read_bag
from tissue_force_ros.cli.main import main as cli

REPO = Path(__file__).resolve().parents[1]
BAGS = REPO / 'bags'
_SHARED = (Path('/work/shared'), REPO.parent / 'shared')
SCHEMA = next((p / 'schemas' / 'info-1.schema.json' for p in _SHARED
               if (p / 'schemas' / 'info-1.schema.json').is_file()), None)


def _regenerate():
    spec = importlib.util.spec_from_file_location('bags_regenerate', BAGS / 'regenerate.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


REGEN = _regenerate()
NAMES = sorted(REGEN.BAGS)


def test_committed_bags_match_sha256sums():
    sums = REGEN.read_sums()
    assert sorted(sums) == NAMES
    for name in NAMES:
        assert REGEN.sha256(BAGS / name) == sums[name], name
        assert (BAGS / name).stat().st_size < 2_000_000, name


def test_regenerate_is_bit_for_bit(tmp_path):
    digests = REGEN.generate(str(tmp_path), quiet=True)
    assert digests == REGEN.read_sums()
    for name in NAMES:
        assert (tmp_path / name).read_bytes() == (BAGS / name).read_bytes(), name


def test_check_mode(capsys):
    assert REGEN.main(['--check', '--only', 'layered_L1-L2-L.mcap']) == 0
    assert capsys.readouterr().out.startswith('ok   layered_L1-L2-L.mcap')


@pytest.fixture(scope='module')
def schema():
    if SCHEMA is None:
        pytest.skip('../shared/schemas/info-1.schema.json not found')
    return json.loads(SCHEMA.read_text())


@pytest.mark.parametrize('name', NAMES)
def test_info_json(name, schema, capsys):
    assert cli(['info', str(BAGS / name), '--json']) == 0
    doc = json.loads(capsys.readouterr().out)
    jsonschema.validate(doc, schema)
    (info,) = doc
    options, motion, n_insertions, effects, _ = REGEN.BAGS[name]
    assert len(info['insertions']) == n_insertions
    assert set(info['topics']) == {'/tool/pose', '/tool/twist', '/tool/wrench'}
    counts = {v['count'] for v in info['topics'].values()}
    assert len(counts) == 1
    expected_source = 'estimated' if '--no-setup' in options else 'metadata'
    assert info['setup']['source'] == expected_source
    depth = 0.045 if name.startswith('layered') else 0.020
    for ins in info['insertions']:
        assert ins['max_depth_m'] == pytest.approx(depth, rel=0.03)   # estimated entry: ~2 %
        assert ins['peak_force_n'] > 0


def test_friction_bag_differs_from_clean_by_the_friction_only():
    clean = read_bag(BAGS / 'sheep_clean_5speeds.mcap')
    friction = read_bag(BAGS / 'sheep_friction.mcap')
    np.testing.assert_array_equal(clean['/tool/pose'].position, friction['/tool/pose'].position)
    d = friction['/tool/wrench'].force[:, 2] - clean['/tool/wrench'].force[:, 2]
    assert 10.0 < np.abs(d).max() < 30.0           # c_f 2000 N/m times up to ~9 mm of shaft
    assert 0.1 < np.count_nonzero(d) / d.size < 0.5     # only past the fracture point
