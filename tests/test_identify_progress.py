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
The progress line of long fits (``identify/progress.py``) and the fits' ``tick=`` counts.

The line is drawn only on a terminal and never with ``quiet``; it shows the stage names the
fit reports and the trials / evaluations done; ticking does not change the fit.
"""

import io
from types import SimpleNamespace

import numpy as np
from tissue_force_ros.identify.progress import Progress
from tissue_force_ros.identify.three_phase_fit import fit_three_phase
from tissue_force_ros.model import ThreePhaseModel
from tissue_force_ros.model.presets import sheep_cof_2019
from tissue_force_ros.recording import synthesize


class Tty(io.StringIO):
    """A StringIO that says it is a terminal."""

    def isatty(self):
        return True


def test_quiet_when_not_a_tty_or_asked():
    for stream, quiet in ((io.StringIO(), False), (Tty(), True)):
        bar = Progress(stream=stream, quiet=quiet)
        bar.stage('fracture points')
        bar.tick('joint refinement', 3, 30)
        bar.close()
        assert stream.getvalue() == ''


def test_one_rewritten_line_on_a_tty():
    stream = Tty()
    with Progress('identify', stream=stream, interval=0.0) as bar:
        bar.stage('fracture points')
        bar.tick('fracture points', 2, 8)
        bar.tick('joint refinement', 30, 30)
    text = stream.getvalue()
    assert '\n' not in text
    parts = text.split('\r')
    assert parts[1].startswith('identify: fracture points ')
    assert 'fracture points 2/8 [#####...............]' in parts[2]
    assert 'joint refinement 30/30 [####################]' in parts[3]
    assert parts[-1] == '\x1b[K'           # the line is erased at the end


def test_fit_ticks_trials_and_evaluations_and_is_unchanged():
    motion = {'rate_hz': 200, 'accel': 0.05, 'approach': 0.001,
              'insertions': [{'speed': f'{v} mm/min', 'depth': '16 mm', 'hold': 0.3,
                              'pause': 0.2} for v in (100, 250, 500)]}
    rec = synthesize(ThreePhaseModel(sheep_cof_2019()), motion, noise_n=0.5, seed=4)
    trials = []
    for k in range(3):
        m = rec.insertion == k
        trials.append(SimpleNamespace(bag='sim', index=k, t=rec.t[m], x=rec.depth[m],
                                      v=rec.speed[m], f=rec.axial_force[m]))
    stages, ticks = [], []
    fit = fit_three_phase(trials, progress=stages.append,
                          tick=lambda s, d, n: ticks.append((s, d, n)), max_nfev=6)
    plain = fit_three_phase(trials, max_nfev=6)
    assert stages[:3] == ['fracture points', 'deformation stage', 'cutting stage']
    assert 'joint refinement' in stages and 'uncertainty' in stages
    frac = [(d, n) for s, d, n in ticks if s == 'fracture points']
    assert sorted(frac) == [(1, 3), (2, 3), (3, 3)]
    evals = [d for s, d, n in ticks if s == 'joint refinement']
    assert evals == list(range(1, len(evals) + 1)) and 0 < len(evals) <= 6
    np.testing.assert_array_equal(fit.params.fs_coeffs, plain.params.fs_coeffs)
    assert fit.cost == plain.cost and fit.nfev == plain.nfev
