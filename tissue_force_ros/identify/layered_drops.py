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
Stage 1 of the layered fit: the puncture drops on the inserting strokes, grouped into interfaces.

A drop is a peak of the lightly smoothed force followed by a fall of at least ``DROP_SD`` noise
SDs (and ``DROP_FRACTION`` of the stroke's force range) within the cohesive softening length;
the onset of the steep cohesive rise before the peak (a hinge fit) places the interface depth
``z_j``. :func:`match_drops` groups the drops of all trials by depth. The staged and joint
stages (:mod:`.layered_staged`, :mod:`.layered_joint`) take the inserting stroke from here;
:mod:`.layered_fit` runs them all.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Sequence, TYPE_CHECKING

import numpy as np
from scipy.signal import find_peaks

if TYPE_CHECKING:
    from ..bag.trials import Trial

#: a puncture drop falls by at least this many noise standard deviations
DROP_SD = 10.0
#: ... and by at least this fraction of the force range of the inserting stroke
DROP_FRACTION = 0.04
#: smoothing length of the force before peak detection, m
SMOOTH_LEN = 20e-6
#: length before a peak searched for the onset of the cohesive rise, m
ONSET_WINDOW = 1.0e-3
#: drops of different trials closer than this belong to the same interface, m
MATCH_TOL = 1.5e-3


@dataclass
class Drop:
    """
    A puncture drop on the inserting stroke of one trial.

    Attributes
    ----------
    x_onset : float
        Onset of the steep cohesive rise (the interface depth ``z_j``), m.
    x_peak, f_peak : float
        The peak: depth, m, and force, N.
    x_trough, f_trough : float
        The lowest force after the peak within the softening length: depth, m, and force, N.
    rise : float
        Force gained from the onset to the peak (about ``A_c sigma_mn``), N.
    rise_slope : float
        Slope of the rise above the baseline (about ``K A_c``), N/m.
    index : int
        Sample of the peak in the trial's arrays.

    """

    x_onset: float
    x_peak: float
    f_peak: float
    x_trough: float
    f_trough: float
    rise: float
    rise_slope: float
    index: int

    @property
    def fall(self) -> float:
        """The size of the drop, peak minus trough, N."""
        return self.f_peak - self.f_trough


# --- stage 1: drops ------------------------------------------------------------------------
def inserting_stroke(trial: Trial) -> np.ndarray:
    """
    Return the sample indices of the steady inserting stroke of ``trial``, at the front.

    Samples in the tissue (``x > 0``), before the deepest point, at the deepest depth reached so
    far, moving inwards at more than half the median insertion speed (the stage's acceleration
    and deceleration, where the friction sign changes, are left out).

    Parameters
    ----------
    trial : Trial
        One insertion (``x`` depth, m; ``v`` speed, m/s).

    Returns
    -------
    numpy.ndarray
        The indices (int), increasing; empty when the trial never moves inwards in the tissue.

    """
    x = np.asarray(trial.x, dtype=float)
    v = np.asarray(trial.v, dtype=float)
    if x.size == 0:
        return np.zeros(0, dtype=int)
    stop = int(np.argmax(x)) + 1
    xs, vs = x[:stop], v[:stop]
    m = (xs > 0) & (vs > 0)
    if not m.any():
        return np.zeros(0, dtype=int)
    m &= vs > 0.5 * float(np.median(vs[m]))
    m &= xs >= np.maximum.accumulate(xs) - 1e-12
    return np.flatnonzero(m)


def _smooth(f, n):
    if n <= 1:
        return f.copy()
    kernel = np.ones(n) / n
    pad = np.concatenate([np.full(n, f[0]), f, np.full(n, f[-1])])
    return np.convolve(pad, kernel, mode='same')[n:-n]


def _hinge(x, f, x_peak):
    """Return ``(onset, slope, rise)`` of ``f = b0 + b1 (x - x_peak) + c (x - z)^+``."""
    best = None
    n = x.size
    cand = np.unique(np.linspace(0, n - 3, min(n - 2, 200)).astype(int))

    def sse(i):
        z = x[i]
        a = np.column_stack([np.ones(n), x - x_peak, np.maximum(0.0, x - z)])
        coef, *_ = np.linalg.lstsq(a, f, rcond=None)
        r = f - a @ coef
        return float(r @ r), coef, z

    for i in cand:
        val = sse(i)
        if best is None or val[0] < best[0][0]:
            best = (val, i)
    step = max(1, int(cand[1] - cand[0]) if cand.size > 1 else 1)
    i0 = best[1]
    for i in range(max(0, i0 - step), min(n - 2, i0 + step + 1)):
        val = sse(i)
        if val[0] < best[0][0]:
            best = (val, i)
    (_, coef, z), _ = best
    return float(z), float(coef[2]), float(coef[2] * (x_peak - z))


def find_drops(trial: Trial, noise_n: float, softening_length: float = 4.0e-3,
               drop_sd: float = DROP_SD) -> list[Drop]:
    """
    Return the puncture drops (:class:`Drop`) on the inserting stroke of ``trial``.

    A drop is a peak of the (lightly smoothed) force that falls by at least
    ``max(drop_sd * noise_n, DROP_FRACTION * range)`` within ``softening_length`` after it,
    and rises by as much before it. ``softening_length`` defaults to the paper's geometric
    bound on the failure opening, ``delta' <= d_major`` (4 mm).

    Parameters
    ----------
    trial : Trial
        One insertion (``x`` m, ``v`` m/s, ``f`` N).
    noise_n : float
        The force noise, N (not finite or not positive: 0).
    softening_length : float, default 4.0e-3
        Depth after a peak within which the drop falls, m.
    drop_sd : float, default :data:`DROP_SD`
        Least fall, in noise SDs.

    Returns
    -------
    list of Drop
        The drops in depth order; empty on a stroke of fewer than 20 samples.

    """
    idx = inserting_stroke(trial)
    if idx.size < 20:
        return []
    x = np.asarray(trial.x, dtype=float)[idx]
    f = np.asarray(trial.f, dtype=float)[idx]
    dx = float(np.median(np.diff(x)))
    if not dx > 0:
        return []
    noise = noise_n if math.isfinite(noise_n) and noise_n > 0 else 0.0
    thr = max(drop_sd * noise, DROP_FRACTION * float(np.ptp(f)), 1e-9)
    fs = _smooth(f, int(round(SMOOTH_LEN / dx)))
    w = max(3, int(round(softening_length / dx)))
    peaks, _ = find_peaks(fs, prominence=thr, wlen=2 * w + 1)
    drops = []
    for p in peaks:
        seg = fs[p:p + w]
        if seg.size < 3 or fs[p] - seg.min() < thr:
            continue
        t = p + int(np.argmin(seg))
        lo = int(np.searchsorted(x, x[p] - ONSET_WINDOW))
        if p - lo < 8:
            continue
        z, slope, rise = _hinge(x[lo:p + 1], f[lo:p + 1], x[p])
        drops.append(Drop(z, float(x[p]), float(fs[p]), float(x[t]), float(fs[t]), rise,
                          slope, int(idx[p])))
    return drops


def match_drops(per_trial: Sequence[Sequence[Drop]],
                n_trials: int) -> tuple[list[dict[int, Drop]], list[dict[int, Drop]]]:
    """
    Group the drops of all trials by depth into interfaces.

    Drops whose onsets lie within :data:`MATCH_TOL` of the previous one join its group; a
    trial with several drops in a group keeps its largest.

    Parameters
    ----------
    per_trial : sequence of sequence of Drop
        Each trial's drops (:func:`find_drops`).
    n_trials : int
        The number of trials (a group needs drops in at least half of them).

    Returns
    -------
    groups : list of dict
        A list (by depth) of ``{trial: Drop}`` found in at least half of the trials.
    unconfirmed : list of dict
        The other groups, alike.

    """
    flat = sorted(((d.x_onset, k, d) for k, ds in enumerate(per_trial) for d in ds),
                  key=lambda item: item[0])
    groups, cur = [], []
    for item in flat:
        if cur and item[0] - cur[-1][0] > MATCH_TOL:
            groups.append(cur)
            cur = []
        cur.append(item)
    if cur:
        groups.append(cur)
    need = max(1, math.ceil(n_trials / 2))
    kept, other = [], []
    for g in groups:
        by_trial = {}
        for _, k, d in g:
            if k not in by_trial or d.fall > by_trial[k].fall:
                by_trial[k] = d
        (kept if len(by_trial) >= need else other).append(by_trial)
    return kept, other
