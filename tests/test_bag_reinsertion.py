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
A retraction and re-insertion into the cut site (issue 22 item 2).

The site stays fractured (SPEC section 2), so the re-insertion is analysed with the insertion that
cut it; a fresh site under the same tool pose (the specimen moved) stays a trial of its own.
"""

import numpy as np
import pytest

from tissue_force_ros.bag import load_trials
from tissue_force_ros.cases.bags import write_insertion_bag
from tissue_force_ros.identify.three_phase_fit import fit_three_phase
from tissue_force_ros.model import ThreePhaseModel
from tissue_force_ros.model.presets import sheep_cof_2019

RATE = 200.0
SPEED = 100e-3 / 60.0     # 100 mm/min


def _stroke(x_from, x_to, speed):
    n = max(2, int(round(abs(x_to - x_from) / speed * RATE)))
    return np.linspace(x_from, x_to, n)[1:]


def _insertion(depth):
    """Approach from -4 mm, insert to ``depth``, hold 1 s, retract to -4 mm, wait 1 s (m)."""
    return np.concatenate([_stroke(-4e-3, depth, SPEED), np.full(int(RATE), depth),
                           _stroke(depth, -4e-3, 2e-3), np.full(int(RATE), -4e-3)])


def _profile(cut_site, seed=3):
    model = ThreePhaseModel(sheep_cof_2019())
    first, second = _insertion(20e-3), _insertion(24e-3)
    x = np.concatenate([[-4e-3], first, second])
    t = np.arange(x.size) / RATE
    v = np.gradient(x, t)
    if cut_site:    # one tissue state through both insertions
        f = model.simulate(t, x, v).force
    else:           # the specimen moved under the tool between them: a fresh site
        k = 1 + first.size
        f = np.concatenate([model.simulate(t[:k], x[:k], v[:k]).force,
                            ThreePhaseModel(sheep_cof_2019()).simulate(
                                t[k:] - t[k], x[k:], v[k:]).force])
    rng = np.random.default_rng(seed)
    axis = np.array([0.0, 0.0, -1.0])
    entry = np.array([0.01, -0.02, 0.003])
    position = entry + x[:, None] * axis + rng.normal(0.0, 1e-6, (x.size, 3))
    wrench = -(f + rng.normal(0.0, 0.5, x.size))[:, None] * axis
    return {'t_ns': 1_700_000_000_000_000_000 + np.round(t * 1e9).astype(np.int64), 'x': x,
            'v': v, 'F': f, 'position': position, 'wrench': wrench, 'axis': axis,
            'entry': entry}


@pytest.mark.parametrize('cut_site', [True, False], ids=['cut_site', 'fresh_site'])
def test_a_reinsertion_into_the_cut_site_is_one_trial(tmp_path, cut_site):
    path = write_insertion_bag(tmp_path / 'two.mcap', _profile(cut_site), setup=True,
                               twist=True)
    trials = load_trials(path)
    assert len(trials) == (1 if cut_site else 2)
    notes = trials[0].setup['warnings']
    assert any('re-enter the cut site' in w for w in notes) == cut_site


def test_the_model_fits_a_reinsertion_to_the_noise(tmp_path):
    """
    With the cut site kept, the model predicts the re-insertion.

    The re-insertion's friction-free approach and the resumed cut are what the model predicts:
    the fit reaches the 0.5 N noise.
    """
    path = write_insertion_bag(tmp_path / 'two.mcap', _profile(True), setup=True, twist=True)
    fit = fit_three_phase(load_trials(path))
    span = float(np.ptp(load_trials(path)[0].f))
    assert fit.nrmsd < 2.0 * 0.5 / span
