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
Locate the fracture point of one insertion from its force over depth (paper 000, sec. 4.2).

The inserting part of a trial is split at the sample that best separates a rising
deformation curve (cubic in depth, through the origin) from a straight cutting line: the
split minimises the total squared error of the two fits. This finds the fracture whether the
force drops at fracture (G below the deformation force), jumps up (G above it) or only kinks.
"""

from dataclasses import dataclass

import numpy as np


@dataclass
class FracturePoint:
    """Fracture of one trial: index into the trial arrays, depth (m), speed (m/s), force (N)."""

    index: int
    x: float
    v: float
    force: float       # cutting line at x_f: estimate of G(v) (times the trial's scale)
    slope: float       # N/m, cutting slope a(v) (times the trial's scale)
    n_cut: int         # samples in the cutting fit


def inserting_samples(trial):
    """Return the indices of the first insertion stroke in contact: x > 0, v > 0, until a hold."""
    x, v = trial.x, trial.v
    idx = np.flatnonzero(x > 0)
    if idx.size == 0:
        return idx
    start = idx[0]
    stop = start
    n = x.size
    vmax = np.max(v[idx]) if idx.size else 0.0
    while stop < n and v[stop] > 0.05 * vmax and x[stop] > 0:
        stop += 1
    return np.arange(start, stop)


def before_floor(f, width=7):
    """
    Mask the samples before a falling front force reaches its floor.

    After the floor the force can rise again (friction along the shaft grows with depth), which
    no straight cutting line follows; the floor is where the smoothed force is lowest.
    """
    if f.size <= 2 * width + 1:
        return np.ones(f.size, dtype=bool)
    smooth = np.convolve(f, np.ones(width) / width, mode='same')[width:-width]
    m = np.ones(f.size, dtype=bool)
    i_max = int(np.argmax(smooth))
    i_min = i_max + int(np.argmin(smooth[i_max:]))
    falls = smooth[i_min] < smooth[i_max] - 0.05 * abs(smooth[i_max])
    if falls and i_min < smooth.size - 2:    # a minimum after the peak, before the end
        m[i_min + width + 1:] = False
    return m


def _cutting_samples(f, v, f0, v0):
    """Select the cutting samples of one speed: above the floor, at >= 95 % of v at fracture."""
    return (f > 0.05 * max(f0, 1e-12)) & (v >= 0.95 * v0) & before_floor(f)


def _cubic_sse(x, f):
    a = np.column_stack([x, x * x, x ** 3])
    coef, *_ = np.linalg.lstsq(a, f, rcond=None)
    r = f - a @ coef
    return float(r @ r)


def _line(x, f):
    a = np.column_stack([np.ones_like(x), x])
    coef, *_ = np.linalg.lstsq(a, f, rcond=None)
    r = f - a @ coef
    return coef, float(r @ r)


def find_fracture(trial, min_samples=8):
    """
    Return the :class:`FracturePoint` of ``trial`` or None when no fracture is seen.

    A fracture is reported only when the two-piece fit explains the inserting force clearly
    better than one smooth cubic (a 20 % lower error), so a trial that never fractures
    (too shallow) gives None.
    """
    idx = inserting_samples(trial)
    if idx.size < 3 * min_samples:
        return None
    x = trial.x[idx]
    f = trial.f[idx]
    v = trial.v[idx]
    n = idx.size
    best = (np.inf, None)
    cand = np.unique(np.linspace(min_samples, n - min_samples, min(n - 2 * min_samples, 120))
                     .astype(int))
    for rounds in range(2):
        for j in cand:
            right = slice(j, n)
            keep = _cutting_samples(f[right], v[right], f[j], v[j])
            if keep.sum() < min_samples // 2:
                keep = np.ones(n - j, dtype=bool)
            _, sse_r = _line(x[right][keep], f[right][keep])
            sse = _cubic_sse(x[:j], f[:j]) + sse_r
            if sse < best[0]:
                best = (sse, j)
        j0 = best[1]
        step = max(1, int(np.ceil((n - 2 * min_samples) / 120)))
        cand = np.arange(max(min_samples, j0 - step), min(n - min_samples, j0 + step + 1))
    if best[0] > 0.8 * _cubic_sse(x, f):
        return None
    return fracture_at(trial, int(idx[best[1]]))


def fracture_at(trial, i):
    """
    Return the :class:`FracturePoint` of ``trial`` with the fracture on sample ``i``.

    Its depth and speed are the trial's at ``i``; the force at fracture and the cutting slope
    come from the straight line through the cutting samples that follow (as in
    :func:`find_fracture`). None when ``i`` is not in the first inserting stroke.
    """
    idx = inserting_samples(trial)
    if idx.size == 0 or not idx[0] <= i <= idx[-1]:
        return None
    j = int(i - idx[0])
    x, f, v = trial.x[idx[j:]], trial.f[idx[j:]], trial.v[idx[j:]]
    keep = _cutting_samples(f, v, f[0], v[0])
    (c0, c1), _ = _line(x[keep], f[keep])
    return FracturePoint(int(i), float(trial.x[i]), float(trial.v[i]),
                         float(c0 + c1 * trial.x[i]), float(c1), int(keep.sum()))
