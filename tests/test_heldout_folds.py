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
Which leave-one-insertion-out folds the three-phase diagnosis scores (three_phase.heldout).

A fold whose left-out insertion speed lies outside the others' would test the speed laws'
extrapolation, not an effect, and is not scored. The speed is the insertion's (its median speed
inwards in contact), not the fastest sample: an approach in free space faster than the insertion
does not move the fold out.
"""

import numpy as np

from tissue_force_ros.diagnose.registry import backend
from tissue_force_ros.diagnose.three_phase import heldout, scored_folds
from tissue_force_ros.model import ThreePhaseModel
from tissue_force_ros.model.presets import sheep_cof_2019
from tissue_force_ros.recording import synthesize

MOTION = {'rate_hz': 100, 'accel': 0.05, 'approach': 0.003, 'insertions': [
    {'speed': f'{v} mm/min', 'depth': '20 mm', 'hold': 0.5, 'pause': 0.2}
    for v in (100, 150, 250)]}


def test_a_fast_approach_does_not_take_an_insertion_out_of_the_scored_folds():
    rec = synthesize(ThreePhaseModel(sheep_cof_2019()), MOTION, noise_n=0.5, seed=4)
    trials = rec.trials()
    # the 150 mm/min insertion approaches at 1000 mm/min in free space (no force there)
    free = (trials[1].x < 0) & (trials[1].v > 0)
    assert free.sum() > 10
    trials[1].v = np.where(free, 1000 / 60e3, trials[1].v)
    fit = backend('three_phase').baseline(trials)
    preds = heldout(trials, fit, [], sigma=0.5)
    # the slowest and the fastest insertions would extrapolate the speed laws; the middle
    # one is inside the others' range and is scored, its prediction near the recording
    assert [p is None for p in preds] == [True, False, True]
    rms = float(np.sqrt(np.mean((preds[1] - trials[1].f) ** 2)))
    assert rms < 2.0, rms


def test_folds_outside_the_other_speeds_are_not_scored():
    mm_min = 1.0 / 60e3
    assert scored_folds([100 * mm_min, 150 * mm_min, 250 * mm_min]) == [False, True, False]
    # an insertion that never moves inwards in contact has no speed law to test: scored, and
    # it does not widen the others' range down to 0
    assert scored_folds([0.0, 100 * mm_min, 150 * mm_min, 250 * mm_min]) == \
        [True, False, True, False]
    # repeats of a speed are inside the others' range (to 2 %); with two insertions every
    # fold is scored
    assert scored_folds([1e-3, 1.01e-3, 2e-3, 2e-3]) == [True, True, True, True]
    assert scored_folds([1e-3, 1.05e-3, 2e-3, 2e-3]) == [False, True, True, True]
    assert scored_folds([1e-3, 2e-3]) == [True, True]


def test_the_unscored_folds_are_held_out_out_of_contact_for_a_sensor_term():
    """
    The folds the NRMSD leaves unscored predict a sensor bias out of contact.

    free_space_folds: the slowest and the fastest insertion's folds, unscored by the NRMSD,
    predict a sensor bias out of contact from the other insertions (NaN in contact), and the
    paired held-out gain of the bias then counts those samples too.
    """
    from tissue_force_ros.diagnose.scoring import heldout_z
    from tissue_force_ros.diagnose.three_phase import free_space_folds, FREE_DEPTH
    from tissue_force_ros.model import Effects

    b0, noise = 0.3, 0.5
    drift = Effects({'sensor_bias_drift': {'b0': b0, 'b1': 0.0}})
    model = ThreePhaseModel(sheep_cof_2019(), drift)
    trials = synthesize(model, MOTION, noise_n=noise, seed=7).trials()
    be = backend('three_phase')
    base = be.baseline(trials)
    start = Effects({'sensor_bias_drift': {'b0': 0.0, 'b1': 0.0}})
    fit = be.refine(trials, base.params, base.held, start, fit_effects=['sensor_bias_drift'],
                    start=base, max_nfev=20, sigma=noise)
    chosen = ['sensor_bias_drift']
    free = free_space_folds(trials, fit, chosen, noise)
    assert [p is None for p in free] == [False, True, False]
    for k in (0, 2):
        out = trials[k].x < FREE_DEPTH
        assert np.isnan(free[k][~out]).all() and np.isfinite(free[k][out]).all()
        # the bias of a fit on the other two insertions: their free samples' mean, to 4 SEs
        n_others = sum(int(np.sum(trials[j].x < FREE_DEPTH)) for j in range(3) if j != k)
        assert abs(float(np.mean(free[k][out])) - b0) < 4 * noise / np.sqrt(n_others)
    # the baseline predicts no force out of contact: the gain over those samples alone is
    # the bias's, about ||b0|| / (2 sigma) noise SDs over them (here far above 3)
    before = [np.where(trials[k].x < FREE_DEPTH, 0.0, np.nan) if k != 1 else None
              for k in range(3)]
    masks = [np.ones(tr.t.size, dtype=bool) for tr in trials]
    n_free = sum(int(np.sum(trials[k].x < FREE_DEPTH)) for k in (0, 2))
    expected = b0 * np.sqrt(n_free) / (2 * noise)
    z = heldout_z(trials, before, free, masks, noise)
    assert abs(z - expected) < 2.0, (z, expected)
