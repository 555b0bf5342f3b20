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

"""Located regions (diagnose/regions.py): what counts as structure, and periodicity."""

from types import SimpleNamespace

import numpy as np

from tissue_force_ros.diagnose.regions import _insertion_cycle, _periodicity, locate
from tissue_force_ros.model import phases as ph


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


def _punctures(lag, rng, n_trials=6, n=800, rate_hz=100.0, sigma=0.05):
    """
    Return trials that puncture three times (2 N drops) and their model.

    ``lag(k, j)``: how many samples later the recorded drop j of trial k comes than the model's.
    """
    trials, sims = [], []
    for k in range(n_trials):
        t = 10.0 * k + np.arange(n) / rate_hz
        x = 1e-3 * (t - t[0])
        drops = [200, 420, 640]
        model = 3.0 * (t - t[0]) / (t[-1] - t[0]) * 4.0
        recorded = model.copy()
        for j, d in enumerate(drops):
            model[d:] -= 2.0
            recorded[d + lag(k, j):] -= 2.0
        trials.append(SimpleNamespace(t=t, x=x, v=np.full(n, 1e-3),
                                      f=recorded + rng.normal(0.0, sigma, n)))
        sims.append(SimpleNamespace(force=model, phase=np.full(n, ph.PUNCTURING),
                                    event_indices=lambda ev: np.array([], dtype=int)))
    labels = [np.full(n, 'puncture', dtype=object) for _ in trials]
    (stat,) = locate(trials, sims, labels, sigma)
    return stat


def test_a_drop_one_sample_off_in_two_insertions_is_not_a_structure():
    """
    A clean layered recording (probe seed 1313) was called unexplained.

    Two punctures a sample off left five residuals of the drop's size, which a regression on the
    force rate read as a lag (z = -9). The structure regression leaves out each insertion's two
    largest residuals.
    """
    off = {(1, 0): 1, (3, 2): 1}
    stat = _punctures(lambda k, j: off.get((k, j), 0), np.random.default_rng(3))
    assert not stat.significant, stat.describe()


def test_a_lag_at_every_drop_is_located():
    stat = _punctures(lambda k, j: 2, np.random.default_rng(4))
    assert stat.significant, stat.describe()
