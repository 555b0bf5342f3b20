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
Proof on concealed effects (issue 6 item 6): a recording hides physics the model lacks.

Each case is generated with a seed that was never looked at while the diagnosis was tuned
(``concealed.HELD_OUT_SEEDS``) and diagnosed as ``tissue-force diagnose`` would. Asserted: the
hidden effect is named first with confidence > 0.5, its size within the stated tolerance of
the truth and the held-out NRMSD over its region improved by the stated factor; clean cases
give no finding above 0.5; the outsider (a ripple periodic in depth, not a library effect)
gives ``unexplained_mismatch`` and names nothing. The full set (all nine effects, two
combinations, two clean cases, the outsider) runs in ``bench/diagnose_concealed.py``; this
file runs the cases that fit the test-suite budget.
"""

from dataclasses import replace

import pytest

from tissue_force_ros.diagnose import run_diagnosis
from tissue_force_ros.diagnose.concealed import CASES, HELD_OUT_SEEDS, score, write_case

BY_NAME = {c.name: c for c in CASES}
SEED = HELD_OUT_SEEDS[0]
RATE_HZ = 125   # half the bench's sample rate, to fit the suite's time budget

# case -> (parameter, relative tolerance on the truth, held-out improvement factor); the
# shaft-friction proof is tests/test_diagnose.py's example bag
PROVED = {
    'sensor_delay': ('delay', 0.30, 1.5),
}


def _diagnose(name, tmp_path):
    case = BY_NAME[name]
    case = replace(case, motion={**case.motion, 'rate_hz': RATE_HZ})
    truth = write_case(case, str(tmp_path), SEED)
    doc = run_diagnosis([truth['bag']], calibration_sets=1)
    return truth, doc, score(truth, doc)


@pytest.mark.parametrize('name', sorted(PROVED))
def test_concealed_effect_is_found(name, tmp_path):
    truth, doc, sc = _diagnose(name, tmp_path)
    key, tol, factor = PROVED[name]
    assert doc['verdict'] == 'missing_physics', doc['verdict']
    assert sc['named'] and sc['named'][0] == name, sc['named']
    assert not sc['false_claims'], sc['false_claims']
    first = doc['findings'][0]
    assert first['parameters'][key] == pytest.approx(truth['effects'][name][key], rel=tol)
    assert first['heldout_nrmsd_after'] * factor < first['heldout_nrmsd_before']


def test_clean_case_is_left_alone(tmp_path):
    truth, doc, sc = _diagnose('clean', tmp_path)
    assert not sc['named'], sc['named']
    assert doc['verdict'] == 'no_significant_mismatch'


def test_outsider_is_unexplained_not_named(tmp_path):
    truth, doc, sc = _diagnose('outsider_depth_ripple', tmp_path)
    assert doc['verdict'] == 'unexplained_mismatch'
    assert not sc['named'], sc['named']
    assert any('periodic in depth' in u['description'] for u in doc['unexplained'])
