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
Two effects in one region, found together (diagnose/pairs.py), on recordings made outside.

The recordings come from the outside-style bench's reference simulator (bench/refsim.py: SPEC
sections 2 and 4 in plain numpy, nothing of the package's model): a shaft friction and a slow
relaxation act in every hold and retraction after rupture, where a relaxation fitted alone
takes the friction's share by turning as fast as the tissue's own branch. The drag that grows
with the speed squared (outside the library) is the case the same pull must leave unnamed.
"""

import glob
import os
import sys

import pytest

from tissue_force_ros.bag.trials import load_trials
from tissue_force_ros.diagnose.engine import diagnose_trials

BENCH = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'bench')
sys.path.insert(0, BENCH)

import refsim  # noqa: E402, I100 - after the sys.path line that finds bench/

#: the library terms that explain a hold's residual (c054's strongest three)
CANDIDATES = ['shaft_friction', 'slow_relaxation', 'sensor_bias_drift']


def _diagnosed(root, index, kind, chi2):
    truth = refsim.make_case(index, str(root), quick=True, kind=kind, chi2_level=chi2)
    bags = sorted(glob.glob(os.path.join(str(root), truth['case'], '*.mcap')))
    doc = diagnose_trials(load_trials(bags), candidates=CANDIDATES, calibration_sets=0)
    return truth, doc


def test_friction_and_relaxation_in_one_region_are_named_together(tmp_path):
    # (the relaxation fitted alone: tau2 under 10 tau_s; the friction alone: no held-out gain)
    truth, doc = _diagnosed(tmp_path, 21, 'shaft_friction+slow_relaxation',
                            {'shaft_friction': 2.0e3, 'slow_relaxation': 2.0e4})
    named = {f['effect'] for f in doc['findings']}
    assert doc['verdict'] == 'missing_physics', doc
    assert named == {'shaft_friction', 'slow_relaxation'}, (named, doc['unexplained'])
    relax = next(f for f in doc['findings'] if f['effect'] == 'slow_relaxation')
    tau2, se = relax['parameters']['tau2'], relax['parameter_stderr']['slow_relaxation.tau2']
    assert abs(tau2 - truth['effects']['slow_relaxation']['tau2']) <= 3.0 * se, relax


@pytest.mark.parametrize('kind', ['velocity_squared'])
def test_a_drag_outside_the_library_is_no_pair(tmp_path, kind):
    truth, doc = _diagnosed(tmp_path, 11, kind, 2.0e4)
    assert not doc['findings'], doc['findings']
    assert doc['verdict'] == 'unexplained_mismatch', doc
