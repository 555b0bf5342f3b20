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

"""Starting values of the diagnosis' candidates: the tissue-motion periodogram."""

import math

import numpy as np

from tissue_force_ros.diagnose.candidates import _periodogram


def _direct(y, t, g, f):
    """Least squares of ``y ~ -g (c1 sin 2 pi f t + c2 cos 2 pi f t)``: (c1, c2), gain."""
    a = -g[:, None] * np.column_stack([np.sin(2 * math.pi * f * t), np.cos(2 * math.pi * f * t)])
    c = np.linalg.lstsq(a, y, rcond=None)[0]
    return c, float(c @ (a.T @ y))


def test_periodogram_is_the_least_squares_fit_and_finds_a_planted_line():
    rng = np.random.default_rng(7)
    bags, parts = ['a', 'b', 'c'], []
    for k, bag in enumerate(bags):
        # irregular loading samples with gaps (holds and retractions are left out)
        t = np.sort(rng.uniform(30.0 * k, 30.0 * k + 25.0, 3000))
        t = t[(t % 7.0) < 5.0]
        g = rng.uniform(200.0, 3000.0, t.size)                      # stiffness, N/m
        c1, c2 = 1e-4 * math.cos(k), 1e-4 * math.sin(k)            # m: A = 0.1 mm
        y = -g * (c1 * np.sin(2 * math.pi * 0.37 * t) + c2 * np.cos(2 * math.pi * 0.37 * t))
        parts.append((y + rng.normal(0.0, 0.02, t.size), t, g, np.full(t.size, bag, object)))
    y, t, g, b = (np.concatenate([p[i] for p in parts]) for i in range(4))
    grid = np.arange(0.02, 5.0, 0.25 / 90.0)
    gain, coefs = _periodogram(y, t, g, b, bags, grid)
    # every frequency of the grid (blocks of phasors turned from their first) is the direct fit
    for k in (0, 63, 64, 65, 300, grid.size - 1):
        for j, bag in enumerate(bags):
            m = b == bag
            c, _ = _direct(y[m], t[m], g[m], grid[k])
            assert np.allclose(coefs[k, j], c, rtol=1e-9, atol=1e-15)
        assert math.isclose(gain[k], sum(_direct(y[b == bag], t[b == bag], g[b == bag],
                                                 grid[k])[1] for bag in bags), rel_tol=1e-9)
    best = int(np.argmax(gain))
    assert abs(grid[best] - 0.37) <= grid[1] - grid[0]
    amps = np.hypot(coefs[best, :, 0], coefs[best, :, 1])
    assert np.allclose(amps, 1e-4, rtol=0.05), amps
