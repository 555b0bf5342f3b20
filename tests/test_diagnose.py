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

"""Diagnosis output contract: the CLI writes JSON that validates against the shared schema."""

import json
from pathlib import Path

import jsonschema
import pytest

from tissue_force_ros.cli.main import main

SHARED = Path(__file__).resolve().parents[2] / 'shared'
SCHEMA = SHARED / 'schemas' / 'diagnosis-1.schema.json'


def _validate(doc):
    if not SCHEMA.exists():
        pytest.skip(f'{SCHEMA} is absent (the shared contract folder is not checked out)')
    jsonschema.validate(doc, json.loads(SCHEMA.read_text()))


def test_cli_writes_schema_valid_json(tmp_path):
    motion = tmp_path / 'm.yaml'
    motion.write_text('rate_hz: 200\ninsertions:\n'
                      "  - {speed: '150 mm/min', depth: '18 mm', hold: 1.0}\n"
                      "  - {speed: '500 mm/min', depth: '18 mm', hold: 1.0}\n")
    bag = tmp_path / 'b.mcap'
    assert main(['simulate', '--params', 'sheep_cof_2019', '--motion', str(motion),
                 '--out', str(bag), '--noise', '1.0', '--seed', '2']) == 0
    out = tmp_path / 'd.json'
    assert main(['diagnose', str(bag), '--model', 'three_phase', '--json', str(out),
                 '--no-heldout', '--calibration-sets', '0', '--candidates',
                 'sensor_bias_drift,tool_inertia', '--quiet']) == 0
    doc = json.loads(out.read_text())
    _validate(doc)
    assert doc['schema'] == 'tissue_force.diagnosis/1' and doc['model'] == 'three_phase'
    # the simulated recording is the model itself: the base fit must come close to it
    assert doc['baseline']['nrmsd'] < 0.05
    assert doc['verdict'] in ('no_significant_mismatch', 'unexplained_mismatch')
    assert all(f['effect'] in ('sensor_bias_drift', 'tool_inertia') for f in doc['findings'])


def _diagnose_example(name, tmp_path):
    bag = Path(__file__).resolve().parents[1] / 'bags' / f'{name}.mcap'
    out = tmp_path / f'{name}.json'
    assert main(['diagnose', str(bag), '--model', 'three_phase', '--json', str(out),
                 '--calibration-sets', '2', '--quiet']) == 0
    doc = json.loads(out.read_text())
    _validate(doc)
    return doc


def test_clean_example_bag_is_left_alone(tmp_path):
    """The committed clean five-speed bag (noise, 3 % specimen spread): nothing is missing."""
    doc = _diagnose_example('sheep_clean_5speeds', tmp_path)
    assert doc['verdict'] == 'no_significant_mismatch'
    assert not doc['findings'] and not doc['unexplained']
    assert doc['baseline']['nrmsd'] < 0.005


def test_friction_example_bag_names_shaft_friction(tmp_path):
    """bags/sheep_friction.mcap hides shaft friction (c_f = 2000 N/m): found, fitted, proved."""
    doc = _diagnose_example('sheep_friction', tmp_path)
    assert doc['verdict'] == 'missing_physics'
    first = doc['findings'][0]
    assert first['effect'] == 'shaft_friction' and first['confidence'] > 0.5
    assert first['parameters']['c_f'] == pytest.approx(2000.0, rel=0.10)
    assert first['heldout_nrmsd_after'] * 3 < first['heldout_nrmsd_before']
    assert first['delta_bic'] < 0
    assert 'retract' in first['where']['phases']
    assert all(f['confidence'] <= 0.5 for f in doc['findings'][1:])
