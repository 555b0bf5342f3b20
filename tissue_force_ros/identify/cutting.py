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

- the floor, where the front force stops falling while the front still advances (the tail of
  the cut is flat and lies above the falling cutting line by many noise levels);
- the unloading distance, from the retraction after a cut: behind the front the force falls
  linearly, ``F = F_c (1 - (x_c - x) / delta_back)``, and reaches 0 at ``delta_back``.
"""

import numpy as np

#: a tail this many noise levels below the cutting line, and flat, is a floor
FLOOR_SIGMAS = 5.0


def advancing_cut(trial, fp):
    """Return the samples (indices) of the cut from the fracture while the front advances."""
    x, v = trial.x[fp.index:], trial.v[fp.index:]
    front = np.maximum.accumulate(x)
    adv = (v > 0) & (x >= front - 1e-12)
    stop = np.flatnonzero(~adv)
    n = int(stop[0]) if stop.size else x.size
    return fp.index + np.arange(n)


def floor_level(trials, fracs, scales, sigma):
    """
    Return the cutting floor seen in ``trials`` (N, at specimen scale 1), or None.

    A trial shows the floor when its front force falls (a negative cutting slope at the
    fracture) and the last quarter of its advancing cut is flat (its fitted slope under a
    fifth of that) and lies more than :data:`FLOOR_SIGMAS` noise levels above the falling
    straight line from the fracture. The level is the median of those tails, each over its
    trial's stiffness scale.
    """
    levels = []
    for tr, fp, s_k in zip(trials, fracs, scales):
        if fp is None or fp.slope >= 0:
            continue
        idx = advancing_cut(tr, fp)
        if idx.size < 40:
            continue
        tail = idx[-max(10, idx.size // 4):]
        x, f = tr.x[tail], tr.f[tail]
        if np.ptp(x) <= 0:
            continue
        slope = float(np.polyfit(x, f, 1)[0])
        line = fp.force + fp.slope * (float(np.mean(x)) - fp.x)
        level = float(np.median(f))
        if abs(slope) < 0.2 * abs(fp.slope) and level > line + FLOOR_SIGMAS * sigma:
            levels.append(level / s_k)
    return float(np.median(levels)) if levels else None


def cut_slopes(trials, fracs, scales, floor, sigma):
    """
    Return each fractured trial's cutting slope (N/m at specimen scale 1; NaN when not seen).

    The straight line of the force over the front's depth while the front advances from the
    fracture, up to the first sample within three noise levels of the floor (``floor`` N at
    scale 1, or None): the slope the speed law ``a(v)`` is chosen from.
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


def unloading_distance(trials, fracs, sigma):
    """
    Return ``delta_back`` (m) read from the retractions after a cut, or None.

    For each fractured trial the retraction that first follows the deepest point: the force
    at the front ``F_c`` (median over the samples just before it), then a straight line
    through the samples between 15 % and 85 % of ``F_c`` over the distance behind the front;
    ``delta_back`` is where that line reaches 0. The median over trials.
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
