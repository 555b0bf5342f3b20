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

"""Effect parameters inside a fit: periodic phases, their bounds and wrapping."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from tissue_force_ros.identify.per_recording import (fit_bounds, per_bag_of, wrap_columns,
                                                     x_scale_of)

PHI = ('tissue_motion', 'phi')
F = ('tissue_motion', 'f')


def test_only_the_phase_is_periodic_and_it_gets_a_period_more_each_side():
    assert fit_bounds(PHI) == pytest.approx((-3 * math.pi, 3 * math.pi))
    assert fit_bounds(F) == (0.01, 50.0)
    assert x_scale_of(PHI, 0.0) == pytest.approx(1.0)     # a phase near 0 is not small
    assert x_scale_of(F, 0.3) == 0.3


def test_wrapping_brings_phases_into_the_bounds_and_leaves_the_rest():
    theta = np.array([7.0, -4.0, 3.5, math.pi, 0.3])
    cols = [(0, PHI), (1, PHI), (2, PHI), (3, PHI), (4, F)]
    out = wrap_columns(theta, cols)
    assert np.all((-math.pi <= out[:4]) & (out[:4] < math.pi))
    assert np.allclose(np.sin(out[:4]), np.sin(theta[:4])) and np.allclose(
        np.cos(out[:4]), np.cos(theta[:4]))
    assert out[3] == pytest.approx(-math.pi) and out[4] == 0.3


def test_a_subset_keeps_the_values_of_its_own_recordings():
    """A fold without recording 'a' (its only insertion left out) keeps b's and c's phases."""
    per_bag = {'tissue_motion.phi': [0.1, 0.2, 0.3]}
    trials = [SimpleNamespace(bag=b) for b in ('c', 'b', 'c')]
    assert per_bag_of(per_bag, ['a', 'b', 'c'], trials) == {'tissue_motion.phi': [0.2, 0.3]}
    assert per_bag_of(per_bag, ['a', 'b', 'c'], [SimpleNamespace(bag='x')]) == {}
    assert per_bag_of({}, ['a'], trials) == {}
