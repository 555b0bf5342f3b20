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
Which leave-one-insertion-out folds the three-phase diagnosis scores (three_phase.heldout): a
fold whose left-out insertion speed lies outside the others' would test the speed laws'
extrapolation, not an effect, and is not scored. The speed is the insertion's (its median
speed inwards in contact), not the fastest sample: an approach in free space faster than the
insertion does not move the fold out.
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
