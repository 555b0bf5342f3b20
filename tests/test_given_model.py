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
``diagnose --params MODEL.yaml``: a given model held to recordings; ``--params-out``.

The given file is the ``sheep_cof_2019`` preset written as ``identify`` writes a parameter
file. Recordings (sheep model, 70/150/250/500 mm/min to 18 mm, 1 s holds, 100 Hz, 1 N noise,
3 % stiffness and 1 % fracture-depth spread between insertions): the file's own parameters
(clean), the intact-tissue force and the rupture force 20 % above the file's (``F_S`` and
``G`` times 1.2), shaft friction hidden (``c_f`` 3000 N/m), and both. Each is diagnosed once
through the CLI (friction and bias as candidates, no held-out proof, no calibration sets:
2-3 s a case here). A moved coefficient must hold the truth within ``Z_MOVED`` of its
reported standard deviation, a moved set of coefficients (a specimen-scale factor) within its
95 % interval; nothing the recordings did not change may be named.
"""

from dataclasses import replace
import json
import math
from pathlib import Path

import jsonschema
import numpy as np
import pytest

from tissue_force_ros.cli.main import main
from tissue_force_ros.diagnose.given_model import given_predictions, load_given, Z_MOVED

SCHEMA = Path(__file__).resolve().parents[2] / 'shared' / 'schemas' / 'diagnosis-1.schema.json'
MOTION = {'rate_hz': 100, 'accel': 0.05, 'approach': 0.003, 'insertions': [
    {'speed': f'{v} mm/min', 'depth': '18 mm', 'hold': 1.0, 'pause': 0.3}
    for v in (70, 150, 250, 500)]}
FACTOR = 1.2            # the recordings' F_S and G against the file's
SHIFTED = ('fs_coeffs', 'ff_coeffs')
FRICTION = {'shaft_friction': {'c_f': 3000.0}}
CASES = {'clean': (False, {}), 'off': (True, {}), 'physics': (False, FRICTION),
         'both': (True, FRICTION)}


def _truth_params(shifted):
    from tissue_force_ros.model.presets import sheep_cof_2019
    p = sheep_cof_2019()
    if shifted:
        p = replace(p, **{k: [c * FACTOR for c in getattr(p, k)] for k in SHIFTED})
    return p


def _write_bag(path, params, effects, seed):
    """Write a recording of the sheep model with ``params`` and hidden ``effects``."""
    from tissue_force_ros.bag.writer import BagWriter
    from tissue_force_ros.model import Effects, ThreePhaseModel
    from tissue_force_ros.recording import synthesize
    rec = synthesize(ThreePhaseModel(params, Effects(effects)), MOTION, noise_n=1.0,
                     stiffness_cv=0.03, fracture_cv=0.01, seed=seed)
    t_ns = np.int64(1_700_000_000_000_000_000) + np.round(rec.t * 1e9).astype(np.int64)
    with BagWriter(str(path)) as bag:
        bag.write_setup(rec.frame, rec.entry_point, rec.axis)
        bag.write_pose('/tool/pose', t_ns, rec.position, rec.orientation, rec.frame)
        bag.write_twist('/tool/twist', t_ns, rec.linear, None, rec.frame)
        bag.write_wrench('/tool/wrench', t_ns, rec.force, rec.torque, rec.frame)


@pytest.fixture(scope='module')
def runs(tmp_path_factory):
    """Diagnose every case against the file; return {case: (doc, bag, params-out path)}."""
    from tissue_force_ros.model.paramfile import write_params
    folder = tmp_path_factory.mktemp('given_model')
    given = folder / 'given.yaml'
    write_params(str(given), 'three_phase', _truth_params(False))
    out = {'given': given}
    for k, (case, (shifted, effects)) in enumerate(CASES.items()):
        bag = folder / f'{case}.mcap'
        _write_bag(bag, _truth_params(shifted), effects, 5 + k)
        js, fixed = folder / f'{case}.json', folder / f'{case}_fixed.yaml'
        assert main(['diagnose', str(bag), '--params', str(given), '--json', str(js),
                     '--params-out', str(fixed), '--candidates',
                     'shaft_friction,sensor_bias_drift', '--no-heldout',
                     '--calibration-sets', '0', '--quiet']) == 0
        doc = json.loads(js.read_text())
        doc['_seed'] = 5 + k
        out[case] = (doc, bag, fixed)
    return out


def _moved(doc):
    return doc['given_model']['moved']


def _check_named(doc):
    """Both shifted sets are named (as a specimen-scale factor on the file's coefficients)."""
    moved = _moved(doc)
    for key in SHIFTED:
        assert any(f'three_phase.{key}' in m.get('applies_to', ()) for m in moved), key


def _specimens(seed):
    """
    Return the geometric means of the specimen scales the recording of ``seed`` drew.

    Force, fracture depth; as :func:`tissue_force_ros.recording.synthesize` draws them: the refit
    estimates these specimens, the file's population differs from them by their spread.
    """
    rng = np.random.default_rng(seed)
    n = len(MOTION['insertions'])
    return math.exp(rng.normal(0.0, 0.03, n).mean()), math.exp(rng.normal(0.0, 0.01, n).mean())


def _check_moved_hold_the_truth(doc, coefficients=True):
    """
    Every moved entry is a shifted one and holds the truth within its uncertainty.

    A moved coefficient's only with ``coefficients``: beside a found effect the joint fit's local
    standard errors are not the accuracy (docs/diagnose.md, Known limits).
    """
    s_mean, x_mean = _specimens(doc['_seed'])
    truth = _truth_params(True).scaled(s_mean, x_mean)
    for m in _moved(doc):
        if 'applies_to' in m:      # a set of coefficients: its factor on the file's
            keys = {a.split('.', 1)[1] for a in m['applies_to']}
            assert keys & set(SHIFTED), m
            lo, hi = m['interval']
            true = x_mean if keys == {'xf_coeffs'} else FACTOR * s_mean
            assert lo <= true <= hi, m
            continue
        name, _, index = m['parameter'].split('.', 1)[1].partition('[')
        assert name in SHIFTED, m
        if not coefficients:
            continue
        true = getattr(truth, name)[int(index.rstrip(']'))]
        assert abs(m['fitted'] - true) <= Z_MOVED * m['sigma'], m
        assert (m['fitted'] - m['given']) * (true - m['given']) > 0, m


def test_json_validates_with_the_given_model_object(runs):
    """The schema allows extra top-level keys: given_model rides in the diagnosis JSON."""
    schema = json.loads(SCHEMA.read_text()) if SCHEMA.exists() else None
    for case in CASES:
        doc = runs[case][0]
        if schema is not None:
            jsonschema.validate({k: v for k, v in doc.items() if k != '_seed'}, schema)
        g = doc['given_model']
        assert g['source'] == str(runs['given']) and g['model'] == 'three_phase'
        assert g['nrmsd']['corrected'] == doc['final']['nrmsd']
        assert {r['region'] for r in g['located']} >= {'deformation', 'cutting'}


def test_parameters_off(runs):
    doc = runs['off'][0]
    g = doc['given_model']
    assert g['cause'] == 'parameters_off', g['sentence']
    assert doc['verdict'] == 'no_significant_mismatch'      # SPEC: about the refit model
    _check_named(doc)
    _check_moved_hold_the_truth(doc)
    assert not g['missing_effects'] and not g['unsupported_effects']
    # the given model departs well beyond the corrected one
    assert g['nrmsd']['given'] > 10 * g['nrmsd']['corrected']


def test_physics_missing(runs):
    doc = runs['physics'][0]
    g = doc['given_model']
    assert g['cause'] == 'physics_missing', g['sentence']
    assert doc['verdict'] == 'missing_physics'
    assert g['missing_effects'] == ['shaft_friction'] and not g['moved']


def test_both(runs):
    doc = runs['both'][0]
    g = doc['given_model']
    assert g['cause'] == 'both', g['sentence']
    assert g['missing_effects'] == ['shaft_friction']
    _check_named(doc)
    _check_moved_hold_the_truth(doc, coefficients=False)


def test_clean_recording_of_the_file_is_none(runs):
    doc = runs['clean'][0]
    g = doc['given_model']
    assert g['cause'] == 'none', g['sentence']
    assert not g['moved'] and not g['missing_effects'] and not g['unsupported_effects']


def test_params_out_is_loaded_by_the_force_node(runs):
    """
    The corrected file of the friction case.

    The file reader, the node's own model check and a live force node (rcl's --params-file parser,
    its declared parameters) all take it, with the found friction within three of its standard
    errors of the truth; the node's model runs the same force over the recording as the offline
    model of the file.
    """
    import rclpy
    from rclpy.context import Context
    from tissue_force_ros.bag.trials import load_trials
    from tissue_force_ros.model.paramfile import load_params
    from tissue_force_ros.nodes.force_node import build_model, ForceNode

    doc, bag, fixed = runs['physics']
    model_name, params, effects, extra = load_params(str(fixed))
    assert model_name == 'three_phase' and list(effects) == ['shaft_friction']
    c_f, se = effects['shaft_friction']['c_f'], extra['stderr']['shaft_friction.c_f']
    assert abs(c_f - 3000.0) <= 3 * se
    assert extra['fit']['source'] == 'tissue-force diagnose'
    assert params.to_dict() == doc['final']['params']
    model, _, problems = build_model(model_name, params.to_dict(), effects.to_dict(), True)
    assert not problems
    ctx = Context()
    rclpy.init(context=ctx)
    node = None
    try:
        node = ForceNode(context=ctx, cli_args=['--ros-args', '--params-file', str(fixed)])
        assert node._model_name == 'three_phase'
        assert node._effects.to_dict() == effects.to_dict()
        assert node.get_parameter('effects.shaft_friction.c_f').value == pytest.approx(c_f)
        (trial, *_) = load_trials([str(bag)])
        offline = given_predictions(load_given(str(fixed)), [trial])[0].force
        live = node._model.simulate(trial.t, trial.x, trial.v).force
        np.testing.assert_allclose(live, offline, rtol=0, atol=1e-9)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    # the corrected file as the given model: nothing is off or missing any more
    out = Path(str(fixed)).with_name('again.json')
    assert main(['diagnose', str(bag), '--params', str(fixed), '--json', str(out),
                 '--candidates', 'shaft_friction,sensor_bias_drift', '--no-heldout',
                 '--calibration-sets', '0', '--quiet']) == 0
    g = json.loads(out.read_text())['given_model']
    assert g['cause'] == 'none', g['sentence']


@pytest.mark.parametrize('extra, message', [
    (['--params', 'missing.yaml'], 'missing.yaml'),
    (['--params', '{given}', '--model', 'layered'], 'holds a three_phase model'),
    (['--params', '{given}', '--params-out', '{bag}'], '--params-out'),
    (['--params', '{bag}'], '--params'),
], ids=['no-file', 'model-conflict', 'overwrite-input', 'not-yaml'])
def test_bad_input_is_one_line_and_nothing_written(runs, tmp_path, capsys, extra, message):
    bag = runs['clean'][1]
    before = bag.read_bytes()
    args = [a.format(given=runs['given'], bag=bag) for a in extra]
    if args[1] == 'missing.yaml':
        args[1] = str(tmp_path / 'missing.yaml')
    out = tmp_path / 'd.json'
    rc = main(['diagnose', str(bag), '--json', str(out), '--quiet', *args])
    err = capsys.readouterr().err
    assert rc != 0 and message in err and 'Traceback' not in err
    assert not out.exists() and bag.read_bytes() == before
