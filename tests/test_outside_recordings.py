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
Recordings made by someone else.

``../shared/outside`` (an independent implementation of SPEC sections 2 and 4, a lab protocol:
free-space jogs, four speeds to 7 mm past rupture, a stress-relaxation hold before rupture, pose
noise, 2 % specimen spread in stiffness and, independently, in the force at rupture, a cutting
floor). Read by path, never copied; skipped with the reason when absent.

The CLI is run as SPEC section 6 states it. Tolerances: the curves to SPEC's (X_f 0.5 mm, G and
F_S 8 %), a found effect's parameters to 25 % where the fit reports them to better than 10 %,
and at least within four of their reported standard errors or 25 %, whichever is wider.
"""

import json
import os

import numpy as np
from processes import outcome, run_selected
import pytest

from tissue_force_ros.cli.main import main
from tissue_force_ros.model.paramfile import load_params

HERE = os.path.dirname(os.path.abspath(__file__))
OUTSIDE = os.environ.get('TISSUE_FORCE_OUTSIDE',
                         os.path.normpath(os.path.join(HERE, '..', '..', 'shared', 'outside')))
CASES = ('p01_clean', 'p02_friction', 'p03_relaxation', 'p04_bias_drift')


def _case(name):
    folder = os.path.join(OUTSIDE, name)
    truth_file = os.path.join(folder, 'truth.json')
    if not os.path.exists(truth_file):
        pytest.skip(f'outside recordings not found at {folder} (set TISSUE_FORCE_OUTSIDE)')
    with open(truth_file) as fh:
        truth = json.load(fh)
    bags = [os.path.join(folder, t['bag']) for t in truth['trials']]
    missing = [b for b in bags if not os.path.exists(b)]
    if missing:
        pytest.skip(f'outside recording missing: {missing[0]}')
    return truth, bags


def _poly(coeffs, v):
    return sum(c * v ** k for k, c in enumerate(coeffs))


def _f_static(coeffs, x):
    return sum(c * x ** (k + 1) for k, c in enumerate(coeffs))


@pytest.fixture(scope='module')
def clean_fit(tmp_path_factory):
    truth, bags = _case('p01_clean')
    out = str(tmp_path_factory.mktemp('outside') / 'p01.yaml')
    assert main(['identify', *bags, '--model', 'three_phase', '--out', out, '--quiet']) == 0
    return truth, load_params(out)


def test_identify_recovers_the_specimen_of_a_clean_outside_recording(clean_fit):
    """The base fit meets the curve tolerances at every recorded speed and depth."""
    truth, (name, params, effects, _) = clean_fit
    spec = truth['specimen']
    assert name == 'three_phase' and len(effects) == 0
    speeds = np.array([t['value'] for t in truth['trials'] if t['kind'] == 'insert']) / 6e4
    assert np.all(np.abs(params.x_fracture(speeds) - _poly(spec['xf_coeffs'], speeds)) < 0.5e-3)
    np.testing.assert_allclose(params.f_fracture(speeds), _poly(spec['ff_coeffs'], speeds),
                               rtol=0.08)
    x = np.array([2e-3, 5e-3, 10e-3])
    np.testing.assert_allclose(params.f_static(x), _f_static(spec['fs_coeffs'], x), rtol=0.08)
    np.testing.assert_allclose(params.cut_slope(speeds), _poly(spec['cut_slope_coeffs'], speeds),
                               rtol=0.1)
    # the SPEC section 2 parameters beyond the paper are identified, not held at a prior
    assert params.f_floor == pytest.approx(spec['f_floor'], rel=0.1)
    assert params.delta_back == pytest.approx(spec['delta_back'], rel=0.1)
    # the viscous branch from the stress-relaxation trial stopped before rupture
    assert params.K1 * params.tau_s == pytest.approx(spec['K1'] * spec['tau_s'], rel=0.05)


def test_the_identified_a_of_v_stays_between_its_recorded_values(clean_fit):
    """No polynomial swing between or below the four recorded speeds (smooth speed law)."""
    truth, (_, params, _, _) = clean_fit
    speeds = sorted(t['value'] / 6e4 for t in truth['trials'] if t['kind'] == 'insert')
    v = np.linspace(0.0, speeds[-1], 200)
    a = params.cut_slope(v)
    at = params.cut_slope(np.array(speeds))
    assert np.all(a < 0.0)
    assert np.max(np.abs(a)) < 1.5 * np.max(np.abs(at))


def _diagnose(case, folder):
    """Run ``tissue-force diagnose`` on an outside case (in a worker process); return the JSON."""
    truth, bags = _case(case)
    out = os.path.join(folder, f'{case}.json')
    code = main(['diagnose', *bags, '--model', 'three_phase', '--json', out, '--quiet'])
    assert code == 0, code
    with open(out) as fh:
        return json.load(fh)


@pytest.fixture(scope='module')
def diagnoses(request, tmp_path_factory):
    """
    Return the diagnoses of the outside cases this session runs.

    Two at a time (tests/processes).
    """
    _case('p01_clean')
    return run_selected(request, str(tmp_path_factory.mktemp('outside_diagnose')), _diagnose,
                        'test_diagnose_names_what_the_outside_recording_hides', param='case')


@pytest.mark.parametrize('case', CASES)
def test_diagnose_names_what_the_outside_recording_hides(case, diagnoses):
    """The verdict of SPEC section 6 and the hidden effect with its parameters, or nothing."""
    truth, _ = _case(case)
    doc = outcome(diagnoses, case)
    expect = truth['expect']
    assert doc['verdict'] == ('missing_physics' if expect else 'no_significant_mismatch'), doc
    found = {f['effect']: f for f in doc['findings']}
    assert set(found) == set(expect), doc['findings']
    for name in expect:
        for key, value in truth['effects'][name].items():
            fitted = found[name]['parameters'][key]
            se = found[name].get('parameter_stderr', {}).get(f'{name}.{key}', np.inf)
            if se < 0.1 * abs(fitted):
                assert abs(fitted - value) <= max(0.25 * abs(value), 4.0 * se), (name, key)
