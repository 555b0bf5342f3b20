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

A split is a rupture only when the physics of one shows: the force jumps at it (down, or up
when ``G`` lies above the loading curve) or falls away from the loading curve after it (a kink
down: the front force grows more slowly than the tissue was stiffening) by many noise levels
within a millimetre. A deformation curve stopped before the
rupture (a stress-relaxation test) stiffens smoothly and is split nowhere.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from ..bag.trials import Trial


@dataclass
class FracturePoint:
    """
    Fracture of one trial: index into the trial arrays, depth (m), speed (m/s), force (N).

    Attributes
    ----------
    index : int
        The fracture sample, an index into the trial's arrays.
    x : float
        Depth at fracture, m.
    v : float
        Speed at fracture, m/s.
    force : float
        The cutting line at ``x``, N: an estimate of ``G(v)`` (times the trial's scale).
    slope : float
        The cutting slope ``a(v)``, N/m (times the trial's scale).
    n_cut : int
        Samples in the cutting fit.

    """

    index: int
    x: float
    v: float
    force: float       # cutting line at x_f: estimate of G(v) (times the trial's scale)
    slope: float       # N/m, cutting slope a(v) (times the trial's scale)
    n_cut: int         # samples in the cutting fit


def inserting_samples(trial: Trial) -> np.ndarray:
    """
    Return the indices of the inserting samples.

    In contact (x > 0), moving inwards, at a new depth (past every earlier sample), over the whole
    trial.

    A hold before the rupture, a partial retraction and the re-advance to where the tip had
    been, a re-insertion into the cut site: the samples at a new depth are the loading curve
    and, after the rupture, the cut.

    Parameters
    ----------
    trial : Trial
        One insertion (``x`` depth, m; ``v`` speed, m/s).

    Returns
    -------
    numpy.ndarray
        The indices (int), increasing; empty when the trial never enters the tissue.

    """
    x, v = np.asarray(trial.x), np.asarray(trial.v)
    inside = x > 0
    if not inside.any():
        return np.flatnonzero(inside)
    vmax = float(np.max(v[inside]))
    deepest = np.maximum.accumulate(np.concatenate([[-np.inf], x[:-1]]))
    return np.flatnonzero(inside & (v > 0.05 * vmax) & (x > deepest))


def before_floor(f: np.ndarray, width: int = 7) -> np.ndarray:
    """
    Mask the samples before a falling front force reaches its floor.

    After the floor the force can rise again (friction along the shaft grows with depth) or
    stay flat (a cutting floor), which no straight cutting line follows; the floor starts where
    the smoothed force first comes within three of its noise levels of its lowest value after
    the peak.

    Parameters
    ----------
    f : numpy.ndarray
        Force, N, over the cutting samples.
    width : int, default 7
        Samples of the moving average that smooths ``f``.

    Returns
    -------
    numpy.ndarray
        Boolean mask of ``f``'s shape, True before the floor (all True when ``f`` has no more
        than ``2 width + 1`` samples or never falls to a floor).

    """
    if f.size <= 2 * width + 1:
        return np.ones(f.size, dtype=bool)
    smooth = np.convolve(f, np.ones(width) / width, mode='same')[width:-width]
    m = np.ones(f.size, dtype=bool)
    i_max = int(np.argmax(smooth))
    i_min = i_max + int(np.argmin(smooth[i_max:]))
    falls = smooth[i_min] < smooth[i_max] - 0.05 * abs(smooth[i_max])
    if falls and i_min < smooth.size - 2:    # a minimum after the peak, before the end
        sigma = second_difference_noise(f) / np.sqrt(width)   # of the smoothed force
        level = smooth[i_min] + 3.0 * sigma
        i_floor = i_max + int(np.argmax(smooth[i_max:i_min + 1] <= level))
        m[i_floor + width:] = False
    return m


def second_difference_noise(f: ArrayLike) -> float:
    """
    Return the white noise of ``f`` (N) from its second differences.

    Their robust spread over ``sqrt(6)`` (a smooth curve's second differences are near 0).

    Parameters
    ----------
    f : array_like
        Force samples, N.

    Returns
    -------
    float
        The noise's standard deviation, N (1.4826 times the median absolute deviation).

    """
    d2 = np.diff(np.asarray(f, dtype=float), 2)
    return 1.4826 * float(np.median(np.abs(d2 - np.median(d2)))) / math.sqrt(6.0)


def _cutting_samples(f, v, f0, v0):
    """Select the cutting samples of one speed: above the floor, at >= 95 % of v at fracture."""
    return (f > 0.05 * max(f0, 1e-12)) & (v >= 0.95 * v0) & before_floor(f)


def _cubic(x, f):
    a = np.column_stack([x, x * x, x ** 3])
    coef, *_ = np.linalg.lstsq(a, f, rcond=None)
    r = f - a @ coef
    return coef, float(r @ r)


def _cubic_sse(x, f):
    return _cubic(x, f)[1]


def _line(x, f):
    a = np.column_stack([np.ones_like(x), x])
    coef, *_ = np.linalg.lstsq(a, f, rcond=None)
    r = f - a @ coef
    return coef, float(r @ r)


#: a rupture departs from the loading curve by this many noise levels within REACH_M
DEPART_SIGMAS = 8.0
#: m, how far past the split the departure is measured
REACH_M = 1e-3


def departure(x: np.ndarray, f: np.ndarray, v: np.ndarray, j: int) -> float:
    """
    Return how far (N) the force after split ``j`` departs from the loading curve.

    Both sides are fitted locally, over ``REACH_M`` of depth: a parabola before the split (the
    loading curve, its value and slope at the split) and a straight line after it (the
    cutting samples). The departure is the larger of the jump at the split (either way) and
    the fall below the curve's tangent at the end of that reach (the drop plus the slope
    lost, times the reach). Near 0 or negative where the force keeps stiffening smoothly;
    0 within half a reach of the first contact, where no loading curve is yet established
    to depart from (the viscous branch rises there within ``v tau_s``: a kink, no rupture).

    Parameters
    ----------
    x : numpy.ndarray
        Depth of the inserting samples, m.
    f : numpy.ndarray
        Force, N.
    v : numpy.ndarray
        Speed, m/s.
    j : int
        The split, an index into ``x``.

    Returns
    -------
    float
        The departure, N.

    """
    xj = float(x[j])
    if xj - float(x[0]) < 0.5 * REACH_M:
        return 0.0
    left = np.flatnonzero(x[:j] > xj - REACH_M)
    if left.size < 5:
        left = np.arange(max(0, j - 5), j)
    right = j + np.flatnonzero(x[j:] < xj + REACH_M)
    if right.size < 3:
        right = np.arange(j, min(x.size, j + 3))
    keep = _cutting_samples(f[right], v[right], f[j], v[j])
    if keep.sum() >= 3:
        right = right[keep]
    dl = x[left] - xj
    a = np.column_stack([np.ones_like(dl), dl, dl * dl])
    (load, load_slope, _), *_ = np.linalg.lstsq(a, f[left], rcond=None)
    (c0, c1), _ = _line(x[right] - xj, f[right])
    reach = float(np.max(x[right]) - xj)
    drop = load - c0
    return float(max(abs(drop), drop + (load_slope - c1) * max(reach, 0.0)))


def sensor_noise(trial: Trial) -> float:
    """
    Return the force noise of ``trial``, N, from its free-space samples (``x < -0.1 mm``).

    The robust spread of consecutive differences over the square root of 2 (a slow bias or drift
    cancels). NaN when fewer than 10 such samples.

    Parameters
    ----------
    trial : Trial
        One insertion (``x`` depth, m; ``f`` force, N).

    Returns
    -------
    float
        The noise's standard deviation, N, or NaN.

    """
    free = np.asarray(trial.x) < -1e-4
    if free.sum() <= 10:
        return float('nan')
    d = np.diff(np.asarray(trial.f)[free]) / math.sqrt(2.0)
    return float(1.4826 * np.median(np.abs(d - np.median(d))))


def find_fracture(trial: Trial, min_samples: int = 8) -> FracturePoint | None:
    """
    Return the :class:`FracturePoint` of ``trial`` or None when no fracture is seen.

    A fracture is reported only when the two-piece fit explains the inserting force clearly
    better than one smooth cubic (a 20 % lower error) and the force departs from the loading
    curve at the split (:func:`departure`, more than :data:`DEPART_SIGMAS` times the sensor
    noise, :func:`sensor_noise`), so a trial that never fractures (too shallow, or stopped
    before the rupture) gives None. When the best split shows no departure (a speed that
    swings bends the cutting line), the split of the largest departure is taken if it passes
    both tests.

    Parameters
    ----------
    trial : Trial
        One insertion (``x, v, f`` arrays, SI).
    min_samples : int, default 8
        Fewest inserting samples on each side of the split (a trial needs three times as many).

    Returns
    -------
    FracturePoint or None
        The fracture, or None when none is seen.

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
            sse = _two_piece_sse(x, f, v, j, min_samples)
            if sse < best[0]:
                best = (sse, j)
        j0 = best[1]
        step = max(1, int(np.ceil((n - 2 * min_samples) / 120)))
        cand = np.arange(max(min_samples, j0 - step), min(n - min_samples, j0 + step + 1))
    smooth = 0.8 * _cubic_sse(x, f)
    if best[0] > smooth:
        return None
    noise = sensor_noise(trial)
    if not noise > 0:   # no free space recorded: the force's own sample-to-sample noise
        noise = second_difference_noise(f)
    if not noise > 0:
        noise = math.sqrt(best[0] / max(n - 6, 1))
    j = best[1]
    if departure(x, f, v, j) < DEPART_SIGMAS * noise:
        j = _largest_departure(x, f, v, min_samples)
        if (departure(x, f, v, j) < DEPART_SIGMAS * noise
                or _two_piece_sse(x, f, v, j, min_samples) > smooth):
            return None
    return fracture_at(trial, int(idx[j]))


def _largest_departure(x, f, v, min_samples, grid=200):
    """Return the split of the largest :func:`departure`: on a grid, then around its best."""
    n = x.size
    js = np.unique(np.linspace(min_samples, n - min_samples - 1, grid).astype(int))
    best = int(js[np.argmax([departure(x, f, v, i) for i in js])])
    step = max(1, int(np.ceil((n - 2 * min_samples) / grid)))
    near = np.arange(max(min_samples, best - step), min(n - min_samples, best + step + 1))
    return int(near[np.argmax([departure(x, f, v, i) for i in near])])


def _two_piece_sse(x, f, v, j, min_samples):
    """Return the squared error of the cubic before ``j`` plus the cutting line after it."""
    right = slice(j, x.size)
    keep = _cutting_samples(f[right], v[right], f[j], v[j])
    if keep.sum() < min_samples // 2:
        keep = np.ones(x.size - j, dtype=bool)
    return _cubic_sse(x[:j], f[:j]) + _line(x[right][keep], f[right][keep])[1]


def fracture_at(trial: Trial, i: int) -> FracturePoint | None:
    """
    Return the :class:`FracturePoint` of ``trial`` with the fracture on sample ``i``.

    Its depth and speed are the trial's at ``i``; the force at fracture and the cutting slope
    come from the straight line through the cutting samples that follow (as in
    :func:`find_fracture`). None when ``i`` is not an inserting sample.

    Parameters
    ----------
    trial : Trial
        One insertion (``x, v, f`` arrays, SI).
    i : int
        The fracture sample, an index into the trial's arrays.

    Returns
    -------
    FracturePoint or None
        The fracture on sample ``i``, or None.

    """
    idx = inserting_samples(trial)
    j = int(np.searchsorted(idx, i))
    if idx.size == 0 or j >= idx.size or idx[j] != i:
        return None
    x, f, v = trial.x[idx[j:]], trial.f[idx[j:]], trial.v[idx[j:]]
    keep = _cutting_samples(f, v, f[0], v[0])
    (c0, c1), _ = _line(x[keep], f[keep])
    return FracturePoint(int(i), float(trial.x[i]), float(trial.v[i]),
                         float(c0 + c1 * trial.x[i]), float(c1), int(keep.sum()))
