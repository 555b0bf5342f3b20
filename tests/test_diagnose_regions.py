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

"""Periodicity in the located regions' descriptions (diagnose/regions.py)."""

import numpy as np

from tissue_force_ros.diagnose.regions import _insertion_cycle, _periodicity


def test_a_ripple_periodic_in_depth_is_described_with_its_period():
    rng = np.random.default_rng(0)
    parts = [np.linspace(0.012, 0.020, 800) for _ in range(4)]
    x = np.concatenate(parts)
    y = 15.0 * np.sin(2 * np.pi * (x - 0.012) / 1.5e-3) + rng.normal(0.0, 1.0, x.size)
    assert 1.4e-3 < _periodicity(y, x, parts) < 1.7e-3


def test_a_hold_shows_no_period_in_depth():
    """The depth of a hold moves by the pose noise only: no period it could resolve."""
    rng = np.random.default_rng(1)
    parts = [0.02 + rng.normal(0.0, 1e-9, 500) for _ in range(4)]
    y = rng.normal(0.0, 1.0, 2000) + np.repeat([3.0, -3.0, 2.0, -2.0], 500)
    assert _periodicity(y, np.concatenate(parts), parts) is None


def test_a_misfit_repeated_every_insertion_is_not_periodic_in_time_but_breathing_is():
    rng = np.random.default_rng(2)
    parts = [np.linspace(20.0 * k, 20.0 * k + 15.0, 1500) for k in range(6)]
    t = np.concatenate(parts)
    cycle = _insertion_cycle(parts)
    assert cycle == 20.0
    repeated = np.concatenate([5.0 * np.sin(np.linspace(0.0, np.pi, 1500)) for _ in parts])
    assert _periodicity(repeated + rng.normal(0.0, 1.0, t.size), t, parts, cycle) is None
    breathing = np.sin(2 * np.pi * 0.3 * t) + rng.normal(0.0, 0.3, t.size)
    assert abs(_periodicity(breathing, t, parts, cycle) - 1 / 0.3) < 0.1
