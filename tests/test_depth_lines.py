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
A structure fixed in the tissue: a line of the residual over depth (diagnose/depth_lines.py).

The residual is the recording against the model that made it, so what is left is the noise and
what the test adds: a ripple fixed in depth a quarter of the noise high is found with its period
and amplitude; white noise, a ripple periodic in time (a breathing motion: another depth period
at each speed) and a ripple in one insertion only are left alone.
"""

import copy
import math

import numpy as np
import pytest

from tissue_force_ros.diagnose.depth_lines import depth_line
from tissue_force_ros.diagnose.regions import label_samples
from tissue_force_ros.model import ThreePhaseModel
from tissue_force_ros.model.presets import sheep_cof_2019
from tissue_force_ros.recording import synthesize

SIGMA = 0.6
MOTION = {'rate_hz': 250, 'accel': 0.05, 'approach': 0.002, 'insertions': [
    {'speed': f'{v} mm/min', 'depth': '24 mm', 'hold': 0.5, 'pause': 0.5}
    for v in (60, 120, 250, 400)]}


@pytest.fixture(scope='module')
def clean():
    """Return ``(trials, sims, labels)``: four speeds, white noise of ``SIGMA``, the true model."""
    model = ThreePhaseModel(sheep_cof_2019())
    trials = synthesize(model, MOTION, noise_n=SIGMA, seed=11).trials()
    sims = [model.simulate(tr.t, tr.x, tr.v) for tr in trials]
    return trials, sims, [label_samples(tr, s) for tr, s in zip(trials, sims)]


def _with(trials, labels, ripple, only=None):
    """Return copies of ``trials`` whose loading and cutting force has ``ripple(tr)`` added."""
    out = []
    for k, (tr, lab) in enumerate(zip(trials, labels)):
        m = np.isin(lab, ('deformation', 'cutting')) & (only is None or k == only)
        other = copy.copy(tr)
        other.f = tr.f + np.where(m, ripple(tr), 0.0)
        out.append(other)
    return out


def test_white_noise_has_no_line(clean):
    trials, sims, labels = clean
    assert depth_line(trials, sims, labels, SIGMA) is None


def test_a_ripple_fixed_in_depth_is_found_with_its_period_and_amplitude(clean):
    trials, sims, labels = clean
    amp, lam = 0.25 * SIGMA, 1.3e-3
    line = depth_line(_with(trials, labels, lambda tr: amp * np.sin(2 * math.pi * tr.x / lam)),
                      sims, labels, SIGMA)
    assert line is not None
    # the periodogram's resolution: one ordinate is lam^2 / span of period
    span = line.depth_m[1] - line.depth_m[0]
    assert abs(line.period_m - lam) <= 1.5 * lam ** 2 / span
    assert abs(line.amplitude_n - amp) <= 0.3 * amp     # leakage between ordinates
    assert line.speeds >= 3 and line.power > line.threshold
    assert 'periodic in depth' in line.describe(SIGMA)


def test_a_ripple_periodic_in_time_is_not_a_depth_line(clean):
    trials, sims, labels = clean
    line = depth_line(_with(trials, labels, lambda tr: 0.5 * SIGMA * np.sin(2 * math.pi * tr.t)),
                      sims, labels, SIGMA)
    assert line is None


def test_a_ripple_in_one_insertion_is_not_a_depth_line(clean):
    trials, sims, labels = clean
    one = _with(trials, labels, lambda tr: 2.0 * SIGMA * np.sin(2 * math.pi * tr.x / 1.3e-3),
                only=2)
    assert depth_line(one, sims, labels, SIGMA) is None
