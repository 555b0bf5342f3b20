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
An estimated entry point refined from the whole loading curve (three-phase model).

Without a setup record the loader puts the tissue surface where the force onset's first
loading extrapolates to zero (:func:`..bag.trials.surface_before_onset`). That estimate sees
only the first samples, where the force is still within the noise: on stiff tissue it is tens
of micrometres off, and ``F_S`` is steep enough for that to matter (34 um under a loading of
150 kN/m at depth is 5 N). The deformation law has no constant term, so a surface misplaced by
``d`` leaves ``s F_S(d)`` and a distorted shape over the whole loading, which the specimen's
scale and the viscous branch absorb only in part: the specimen's cubic, ``K1`` and ``tau_s``
bend to it (an outside-style case: K1 1.04e5 for 7.4e4, a structured residual of 13.6k
noise^2 over the loadings; with the true surfaces 1.2k and K1 within 1 %).

Here each recording whose entry point was estimated gets its surface moved along the axis to
where the deformation stage's model (the specimen's cubic times each insertion's scale, one
viscous branch) fits its loadings best, the shape re-fitted with the moved surfaces, twice.
One shift per recording, as the loader makes one estimate per recording: a shift per insertion
would take up the viscous step ``K1 tau_s v`` too, which only the speeds differing between the
insertions of a recording (or a recording with a setup record) tell apart from it.
"""

from __future__ import annotations

import copy
from dataclasses import replace
from typing import Iterable, TYPE_CHECKING

import numpy as np
from scipy.optimize import minimize_scalar

from .fracture import find_fracture
from ..model.three_phase import ThreePhaseParams

if TYPE_CHECKING:
    from ..bag.trials import Trial

#: m, the farthest an estimated surface is moved (the onset estimate's error is the depth over
#: which the first loading stays within the noise: tens of micrometres on stiff tissue)
MAX_SHIFT = 5.0e-4
#: refinement rounds: shifts, then the specimen's shape with them
ROUNDS = 2


def estimated_entry(trial: Trial) -> bool:
    """
    Return True when ``trial``'s entry point was estimated (no setup record, no option).

    Parameters
    ----------
    trial : Trial
        One insertion; its ``setup`` mapping (if any) lists what was ``estimated``.

    Returns
    -------
    bool
        Whether ``'entry_point'`` is among the setup's estimated values.

    """
    return 'entry_point' in ((getattr(trial, 'setup', None) or {}).get('estimated') or ())


def refine_estimated_entries(trials: Iterable[Trial], max_shift: float = MAX_SHIFT,
                             rounds: int = ROUNDS) -> tuple[list[Trial], dict[str, float]]:
    """
    Return ``(trials, shifts)``: the trials with each estimated surface moved, and ``{bag: m}``.

    A trial's depth becomes ``x + shift`` (its setup's ``entry_point`` moves by ``-shift`` along
    the axis and a warning says by how much). Trials with a known entry point, and every trial
    when no recording has an estimated one, come back as they were (the same objects). A
    recording whose best shift lies on the search bound keeps its estimate, and so does every
    recording when the shifts cannot be told from the viscous step (:func:`movable_bags`).

    Parameters
    ----------
    trials : iterable of Trial
        The insertions (``t, x, v, f`` arrays, SI; ``bag``; ``setup``).
    max_shift : float, default :data:`MAX_SHIFT`
        The farthest a surface is moved, m.
    rounds : int, default :data:`ROUNDS`
        Refinement rounds (shifts, then the specimen's shape with them).

    Returns
    -------
    trials : list of Trial
        The trials, each of a moved recording a copy with ``x + shift`` and a noted setup.
    shifts : dict of str to float
        ``{bag: shift}``, m, of the recordings moved (none moved: empty).

    """
    from .three_phase_fit import deformation_stage
    trials = list(trials)
    bags = movable_bags(trials)
    if not bags:
        return trials, {}
    fracs = [find_fracture(tr) for tr in trials]
    prior = ThreePhaseParams([0, 0, 0], 0.0, 0.02, [0.01, 0, 0], [1.0, 0, 0], [0] * 5, 0.0,
                             1e-3)
    shifts = dict.fromkeys(bags, 0.0)
    for _ in range(rounds):
        moved = [_moved(tr, shifts.get(tr.bag, 0.0)) for tr in trials]
        moved_fracs = [fp if fp is None else replace(fp, x=fp.x + shifts.get(tr.bag, 0.0))
                       for tr, fp in zip(trials, fracs)]
        try:
            p, _ = deformation_stage(moved, moved_fracs, prior)
        except (ValueError, np.linalg.LinAlgError):
            return trials, {}
        for b in bags:
            own = [(tr, fp) for tr, fp in zip(trials, fracs) if tr.bag == b]
            shifts[b] = _best_shift(own, p, max_shift)
    shifts = {b: d for b, d in shifts.items() if d != 0.0}
    return [_moved(tr, shifts.get(tr.bag, 0.0), note=True) for tr in trials], shifts


def movable_bags(trials: Iterable[Trial]) -> list[str]:
    """
    Return the recordings whose estimated surface the loadings can place, sorted.

    A shift ``d`` adds ``s F_S(d)``, about the same force at every speed; the viscous step
    ``K1 tau_s v`` grows with the speed. A recording whose insertions run at two speeds or more
    tells the two apart on its own; a recording at one speed only when the viscous step is
    known from elsewhere (a recording with a known entry point, or one at several speeds).
    When nothing pins the viscous step, every estimate is left as it is.

    Parameters
    ----------
    trials : iterable of Trial
        The insertions (``t, x, v, f`` arrays, SI; ``bag``; ``setup``).

    Returns
    -------
    list of str
        The bags whose estimated entry point may be moved, sorted.

    """
    from ..bag.trials import insertion_speed
    speeds = {}
    for tr in trials:
        if np.any(tr.x > 0):
            speeds.setdefault((tr.bag, estimated_entry(tr)), []).append(insertion_speed(tr))

    def several(vs):
        vs = [v for v in vs if v > 0]
        return len(vs) > 1 and max(vs) > 1.2 * min(vs)
    pinned = any(not est or several(vs) for (_, est), vs in speeds.items())
    return sorted(b for (b, est), vs in speeds.items() if est and (several(vs) or pinned))


def _best_shift(own, p, max_shift):
    """Return the shift of one recording's surface that fits its loadings best (0 on the bound)."""
    rows = []
    for tr, fp in own:
        stop = fp.index if fp else tr.x.size
        m = np.zeros(tr.x.size, dtype=bool)
        m[:stop] = tr.x[:stop] > -max_shift
        if fp:   # clear of the fracture sample, as the deformation stage keeps
            m &= tr.x < 0.97 * fp.x
        if m.sum() > 10:
            rows.append((tr, m))
    if not rows:
        return 0.0
    from .three_phase_fit import unit_viscous_force
    cubic = np.asarray(p.fs_coeffs, float)

    def sse(d):
        total = 0.0
        for tr, m in rows:
            x = tr.x + d
            inside = x > 0
            fd = np.where(inside, unit_viscous_force(tr.t, x, tr.v, p.tau_s), 0.0)[m]
            g = np.where(inside, x * (cubic[0] + x * (cubic[1] + x * cubic[2])), 0.0)[m]
            e = tr.f[m] - p.K1 * fd
            s = float(g @ e / (g @ g)) if g @ g > 0 else 0.0
            r = tr.f[m] - np.maximum(s * g + p.K1 * fd, 0.0)
            total += float(r @ r)
        return total

    grid = np.linspace(-max_shift, max_shift, 21)
    vals = [sse(d) for d in grid]
    if not np.all(np.isfinite(vals)):
        return 0.0
    i = int(np.argmin(vals))
    if i in (0, grid.size - 1):
        return 0.0
    res = minimize_scalar(sse, bounds=(grid[i - 1], grid[i + 1]), method='bounded',
                          options={'xatol': 1e-7})
    return float(res.x) if res.fun <= vals[i] else float(grid[i])


def _moved(tr, d, note=False, why=None):
    """
    Return ``tr`` (a copy) with its depth moved by ``d`` (m) and its setup's entry point too.

    ``why`` (words after "moved ... mm along the axis") replaces the three-phase reason.
    """
    if d == 0.0:
        return tr
    setup = dict(tr.setup)
    if 'entry_point' in setup and 'axis' in setup:
        axis = np.asarray(setup['axis'], float)
        setup['entry_point'] = [float(c) for c in np.asarray(setup['entry_point'], float) -
                                d * axis]
    if note:
        setup['entry_refined_m'] = float(d)
        setup['warnings'] = list(setup.get('warnings', [])) + [
            f'estimated entry point moved {d * 1e3:+.3g} mm along the axis ' + (
                why or 'to where the deformation law fits the whole loading (the force onset '
                'alone places it within the noise)')]
    out = copy.copy(tr)      # a Trial or a namespace of arrays alike
    out.x, out.setup = tr.x + d, setup
    return out


__all__ = ['MAX_SHIFT', 'estimated_entry', 'movable_bags', 'refine_estimated_entries']
