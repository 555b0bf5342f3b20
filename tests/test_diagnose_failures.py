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
Failures contained (issue 22 item 3).

A candidate whose fit fails numerically is recorded in the diagnosis (step, effect, reason) and the
diagnosis goes on; only a failed baseline ends it, with a message that says what to check.
"""

import pytest

from tissue_force_ros.diagnose import engine
from tissue_force_ros.diagnose.engine import diagnose_trials
from tissue_force_ros.diagnose.summary import summary_text
from tissue_force_ros.model import Effects, ThreePhaseModel
from tissue_force_ros.model.presets import sheep_cof_2019
from tissue_force_ros.recording import synthesize

MOTION = {'rate_hz': 60, 'accel': 0.05, 'approach': 0.002, 'insertions': [
    {'speed': f'{v} mm/min', 'depth': '18 mm', 'hold': 1.0, 'pause': 0.5}
    for v in (100, 250, 500)]}


@pytest.fixture(scope='module')
def drifting():
    """
    Return a short recording whose sensor drifts.

    b0 3 N, b1 0.2 N/s: far above 0.5 N of noise.
    """
    model = ThreePhaseModel(sheep_cof_2019(), Effects({'sensor_bias_drift': {'b0': 3.0,
                                                                             'b1': 0.2}}))
    return synthesize(model, MOTION, noise_n=0.5, seed=4).trials()


def test_a_failing_candidate_is_recorded_and_the_rest_go_on(drifting, monkeypatch):
    real = engine.joint_best

    def joint_best(be, trials, ps, chosen, name, *args, **kw):
        if name == 'tool_inertia':
            raise FloatingPointError('overflow in the kernel (test)')
        return real(be, trials, ps, chosen, name, *args, **kw)
    monkeypatch.setattr(engine, 'joint_best', joint_best)
    doc = diagnose_trials(drifting, candidates=['sensor_bias_drift', 'tool_inertia'],
                          max_effects=1, loo=False, calibration_sets=0)
    assert [f['effect'] for f in doc['findings']] == ['sensor_bias_drift']
    assert {'step': 'joint fit', 'effect': 'tool_inertia',
            'reason': 'FloatingPointError: overflow in the kernel (test)'} in doc['failures']
    assert 'failed and left out: joint fit of tool_inertia' in summary_text(doc)


def test_a_failed_baseline_says_what_to_check(drifting, monkeypatch):
    from tissue_force_ros.diagnose.three_phase import ThreePhaseBackend

    class Failing(ThreePhaseBackend):

        def baseline(self, trials):
            raise ValueError('no fracture found in any trial')
    monkeypatch.setattr(engine, 'backend', lambda model: Failing())
    with pytest.raises(ValueError, match='baseline fit failed.*tissue-force info'):
        diagnose_trials(drifting, loo=False, calibration_sets=0)


def test_a_failing_last_resort_scan_is_recorded_and_the_diagnosis_goes_on(drifting, monkeypatch):
    from tissue_force_ros.diagnose.three_phase import ThreePhaseBackend

    class FailingScan(ThreePhaseBackend):

        def scan(self, trials, fit, chosen, name, sigma, max_nfev, progress=None):
            raise ValueError('Initial guess is outside of provided bounds (test)')
    monkeypatch.setattr(engine, 'backend', lambda model: FailingScan())
    monkeypatch.setattr(engine, 'SCAN_EXCESS', 0.0)     # every round without a finding scans
    doc = diagnose_trials(drifting, candidates=['tissue_motion'], max_effects=1, loo=False,
                          calibration_sets=0)
    assert {'step': 'last-resort scan', 'effect': 'tissue_motion',
            'reason': 'ValueError: Initial guess is outside of provided bounds (test)'} \
        in doc['failures']
    assert doc['verdict'] in ('unexplained_mismatch', 'no_significant_mismatch')


def test_unknown_candidates_are_refused_with_the_library():
    with pytest.raises(ValueError, match='unknown effect.*bogus.*shaft_friction'):
        diagnose_trials([], candidates=['bogus'])
