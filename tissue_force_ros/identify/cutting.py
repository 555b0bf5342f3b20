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
Starting values of the cutting floor ``F_floor`` and the unloading distance ``delta_back``.

Both are SPEC section 2 parameters beyond the paper. Each is read from the part of a trial
that shows it, or reported as not informed:

- the floor, where the front force stops falling while the front still advances at the cutting
  speed (the cut ends on flat samples above the falling cutting line by many noise levels);
- the unloading distance, from the retraction after a cut: behind the front the force falls
  linearly, ``F = F_c (1 - (x_c - x) / delta_back)``, and reaches 0 at ``delta_back``.
"""

from __future__ import annotations

import math
from typing import Sequence, TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .fracture import FracturePoint
    from ..bag.trials import Trial

#: a tail this many noise levels above the cutting line, and flat, is a floor
FLOOR_SIGMAS = 5.0
#: the fewest samples of such a tail (three at 5 noise levels: not noise)
FLOOR_RUN = 3
#: samples at this fraction of the speed at fracture or more are at the cutting speed
CRUISE = 0.9


def front_advances(trial: Trial, fp: FracturePoint) -> np.ndarray:
    """
    Return every sample (indices) after the fracture where the front advances, pauses too.

    Parameters
    ----------
    trial : Trial
        One insertion (``x`` depth, m; ``v`` speed, m/s).
    fp : FracturePoint
        Its fracture.

    Returns
    -------
    numpy.ndarray
        Indices into the trial's arrays, from ``fp.index`` on: moving inwards (``v > 0``) at
        the deepest depth reached so far.

    """
    x, v = trial.x[fp.index:], trial.v[fp.index:]
    front = np.maximum.accumulate(x)
    return fp.index + np.flatnonzero((v > 0) & (x >= front - 1e-12))


def advancing_cut(trial: Trial, fp: FracturePoint) -> np.ndarray:
    """
    Return the samples (indices) of the cut from the fracture while the front advances.

    Parameters
    ----------
    trial : Trial
        One insertion (``x`` depth, m; ``v`` speed, m/s).
    fp : FracturePoint
        Its fracture.

    Returns
    -------
    numpy.ndarray
        The consecutive run of :func:`front_advances` that starts at ``fp.index`` (the first
        stop ends it).

    """
    idx = front_advances(trial, fp)
    gaps = np.flatnonzero(idx != fp.index + np.arange(idx.size))   # the first stop ends it
    return idx[:gaps[0]] if gaps.size else idx


def floor_level(trials: Sequence[Trial], fracs: Sequence[FracturePoint | None],
                scales: Sequence[float], sigma: float) -> float | None:
    """
    Return the cutting floor seen in ``trials`` (N, at specimen scale 1), or None.

    At a constant speed the front force is a straight line over the front's depth (SPEC eq.
    29) until it meets the floor, and then stays there while the front advances. A trial shows
    the floor when its cutting slope ``a`` at the fracture is negative and its front ends
    above that line by more than :data:`FLOOR_SIGMAS` noise levels on flat samples: the last
    quarter of a long first cut (:func:`_tail_level`), or, when no trial shows that, at the
    cutting speed the run past the depth where the line meets the level over all the front's
    advances (:func:`_run_level`: a fast cut at a low rate reaches the floor a few samples
    before it stops; a cut paused or retracted in part reaches it after the pause). The level
    is the median of the trials', each over its trial's stiffness scale.

    Parameters
    ----------
    trials : sequence of Trial
        The insertions (``t, x, v, f`` arrays, SI).
    fracs : sequence of FracturePoint or None
        Each trial's fracture (None: not fractured).
    scales : sequence of float
        Each trial's stiffness scale, dimensionless.
    sigma : float
        The force noise, N.

    Returns
    -------
    float or None
        The floor, N at specimen scale 1; None when no trial shows one.

    """
    falling = [(tr, fp, s_k) for tr, fp, s_k in zip(trials, fracs, scales)
               if fp is not None and fp.slope < 0]
    for rule in (_tail_level, _run_level):
        levels = [level / s_k for tr, fp, s_k in falling
                  if (level := rule(tr, fp, sigma)) is not None]
        if levels:
            return float(np.median(levels))
    return None


def _tail_level(tr, fp, sigma):
    """Return the level of the first cut's last quarter when it is flat and above the line."""
    idx = advancing_cut(tr, fp)
    if idx.size < 40:
        return None
    tail = idx[-max(10, idx.size // 4):]
    x, f = tr.x[tail], tr.f[tail]
    if np.ptp(x) <= 0:
        return None
    slope = float(np.polyfit(x, f, 1)[0])
    line = fp.force + fp.slope * (float(np.mean(x)) - fp.x)
    level = float(np.median(f))
    if abs(slope) < 0.2 * abs(fp.slope) and level > line + FLOOR_SIGMAS * sigma:
        return level
    return None


def _run_level(tr, fp, sigma):
    """
    Return the level of the front's last samples at the cutting speed when they hold a floor.

    The level is the median of the last :data:`FLOOR_RUN` samples at the cutting speed; it
    must lie :data:`FLOOR_SIGMAS` noise levels above the line at the end, and every sample past
    the depth where the line meets it (at least :data:`FLOOR_RUN`) holds it: flat where the run
    is long enough to tell a slope (under a fifth of the cut's, measured to a tenth). Samples
    of a stop are not used: while the tool brakes ``a(v)`` changes and the front force leaves
    the line without a floor.
    """
    idx = front_advances(tr, fp)
    cruise = idx[tr.v[idx] >= CRUISE * fp.v]
    if cruise.size < FLOOR_RUN:
        return None
    x, f = tr.x[cruise], tr.f[cruise]
    level = float(np.median(f[-FLOOR_RUN:]))
    if level <= fp.force + fp.slope * (float(x[-1]) - fp.x) + FLOOR_SIGMAS * sigma:
        return None
    run = x > fp.x + (level - fp.force) / fp.slope     # where the line is below the level
    if np.count_nonzero(run) < FLOOR_RUN:
        return None
    xr, fr = x[run], f[run]
    spread = float(np.std(xr))
    if spread > 0 and sigma / (spread * math.sqrt(xr.size)) < 0.1 * abs(fp.slope):
        if abs(float(np.polyfit(xr, fr, 1)[0])) >= 0.2 * abs(fp.slope):
            return None
    return float(np.median(fr))


def cut_slopes(trials: Sequence[Trial], fracs: Sequence[FracturePoint | None],
               scales: Sequence[float], floor: float | None, sigma: float) -> np.ndarray:
    """
    Return each fractured trial's cutting slope (N/m at specimen scale 1; NaN when not seen).

    The straight line of the force over the front's depth while the front advances from the
    fracture, up to the first sample within three noise levels of the floor (``floor`` N at
    scale 1, or None): the slope the speed law ``a(v)`` is chosen from.

    Parameters
    ----------
    trials : sequence of Trial
        The insertions (``t, x, v, f`` arrays, SI).
    fracs : sequence of FracturePoint or None
        Each trial's fracture (None: not fractured).
    scales : sequence of float
        Each trial's stiffness scale, dimensionless.
    floor : float or None
        The cutting floor, N at specimen scale 1 (None: no floor).
    sigma : float
        The force noise, N.

    Returns
    -------
    numpy.ndarray
        One slope per fractured trial, N/m at specimen scale 1 (NaN when fewer than 5 samples
        or no advance).

    """
    out = []
    for tr, fp, s_k in zip(trials, fracs, scales):
        if fp is None:
            continue
        idx = advancing_cut(tr, fp)
        f = tr.f[idx]
        if floor is not None:
            near = np.flatnonzero(f <= s_k * floor + 3.0 * sigma)
            if near.size:
                idx, f = idx[:near[0]], f[:near[0]]
        x = np.maximum.accumulate(tr.x[idx]) if idx.size else idx
        if idx.size < 5 or np.ptp(x) <= 0:
            out.append(float('nan'))
            continue
        out.append(float(np.polyfit(x, f, 1)[0]) / s_k)
    return np.asarray(out)


def unloading_distance(trials: Sequence[Trial], fracs: Sequence[FracturePoint | None],
                       sigma: float) -> float | None:
    """
    Return ``delta_back`` (m) read from the retractions after a cut, or None.

    For each fractured trial the retraction that first follows the deepest point: the force
    at the front ``F_c`` (median over the samples just before it), then a straight line
    through the samples between 15 % and 85 % of ``F_c`` over the distance behind the front;
    ``delta_back`` is where that line reaches 0. The median over trials.

    Parameters
    ----------
    trials : sequence of Trial
        The insertions (``t, x, v, f`` arrays, SI).
    fracs : sequence of FracturePoint or None
        Each trial's fracture (None: not fractured).
    sigma : float
        The force noise, N (a retraction from under 10 noise levels is not used).

    Returns
    -------
    float or None
        ``delta_back``, m; None when no retraction shows it.

    """
    found = []
    for tr, fp in zip(trials, fracs):
        if fp is None:
            continue
        deep = fp.index + int(np.argmax(tr.x[fp.index:]))
        back = np.flatnonzero(tr.v[deep:] < 0)
        if back.size == 0:
            continue
        i0 = deep + int(back[0])
        f_c = float(np.median(tr.f[max(i0 - 5, 0):i0 + 1]))
        if f_c < 10.0 * sigma:
            continue
        x_c = float(np.max(tr.x[:i0 + 1]))
        d = x_c - tr.x[i0:]
        f = tr.f[i0:]
        out = np.flatnonzero(f < 0.05 * f_c)
        n = int(out[0]) + 1 if out.size else f.size
        d, f = d[:n], f[:n]
        m = (f > 0.15 * f_c) & (f < 0.85 * f_c) & (d > 0)
        if m.sum() < 3 or np.ptp(d[m]) <= 0:
            continue
        c1, c0 = np.polyfit(d[m], f[m], 1)
        if c1 < 0 and c0 > 0:
            found.append(float(-c0 / c1))
    return float(np.median(found)) if found else None
