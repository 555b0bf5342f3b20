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


def test_the_diagnosis_runs_with_one_blas_thread():
    """
    Run the diagnosis with OpenBLAS at one thread; give the pool back afterwards.

    Threaded BLAS sums in another order and the diagnosis branches on its fits' last digits, so
    it runs with OpenBLAS at one thread whatever the host's pool is (the tests' and benches'
    configuration), and gives the pool back afterwards.
    """
    import numpy as np
    from tissue_force_ros.diagnose.engine import diagnose_trials
    from tissue_force_ros.identify import blas
    from tissue_force_ros.model import ThreePhaseModel
    from tissue_force_ros.model.presets import sheep_cof_2019
    from tissue_force_ros.recording import synthesize

    libs = blas._libraries()
    saved = [int(get()) for get, _ in libs]
    for _, put in libs:
        put(2)
    try:
        if not libs or blas.threads() != [2] * len(libs):
            pytest.skip('OpenBLAS here cannot run two threads (one core or a capped pool)')
        motion = {'rate_hz': 100, 'approach': 0.003, 'insertions': [
            {'speed': f'{v} mm/min', 'depth': '15 mm', 'hold': 0.5} for v in (150, 300)]}
        rec = synthesize(ThreePhaseModel(sheep_cof_2019()), motion, noise_n=0.5, seed=2)
        seen = []
        doc = diagnose_trials(rec.trials(), progress=lambda _: seen.append(blas.threads()),
                              calibration_sets=0, max_effects=1)
        assert seen and all(t == [1] * len(libs) for t in seen), seen
        assert blas.threads() == [2] * len(libs)
        assert np.isfinite(doc['baseline']['nrmsd'])
    finally:
        for (_, put), n in zip(libs, saved):
            put(n)
