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
An estimated entry point placed at the layered model's own contact step.

Without a setup record the loader puts the tissue surface near the first sample where the force
rises above ``max(6 noise SDs, 1 % of the peak)`` (:func:`..bag.trials.force_onset`), moved
back to where the first loading extrapolates to zero within 2 mm. That suits a force that
starts from zero at the surface (the three-phase ``F_S(0) = 0``). The layered probe cuts from
the entry on: at contact the force steps from 0 to the cutting force ``f_cut = G_c,cut
d_minor`` and then grows slowly with the indentation of the first layer, ``8 mu_1 I(d)``, and
the cavity terms. Where ``f_cut`` is below the threshold the onset lies where the indentation
has made up the difference, 1-8 mm past the surface at muscle moduli, and every interface of
that recording is read that much too deep.

Here the surface of each recording whose entry point was estimated is moved along the axis to
where the first layer's force model fits the first inward pass best: ahead of the surface the
force is a constant (the sensor's bias), behind it the model's contact step plus the layer's
elastic and friction terms, each a simulation of the layered model with unit parameters
(:mod:`.layered_staged`'s design columns), linear in the cutting force, the modulus and
``mu_f`` times it (non-negative least squares, one set per insertion). The step is the
feature that places the surface: moving it by ``d`` changes the force by ``f_cut`` on ``d /
dx`` samples, so it is placed to a sample or better where ``f_cut`` stands above the noise
``sigma`` over a few samples, and to about ``dx (sigma / f_cut)^2`` where it does not. The move
is kept when it lowers the squared residual by more than the BIC price of one parameter,
``ln(n)`` noise variances over the ``n`` samples compared, and lies inside the searched range.
"""

from __future__ import annotations

import math
from typing import Iterable, TYPE_CHECKING

import numpy as np
from scipy.optimize import lsq_linear

from .entry import _moved, estimated_entry
from .layered_drops import find_drops, inserting_stroke
from ..model.effects import Effects
from ..model.layered import layered_preset, LayeredModel, LayeredParams

if TYPE_CHECKING:
    from ..bag.trials import Trial

#: m, the farthest an estimated surface is moved out (towards the tool's start): the first
#: layer of paper 001 is 16 mm thick, and the onset lies at most that far past the surface
MAX_BACK = 20.0e-3
#: m, the farthest it is moved in (the loader's hinge may put it a little too far out)
MAX_IN = 1.0e-3
#: m, the pass compared ends this far before the first puncture drop's onset
BEFORE_DROP = 0.3e-3
#: m, coarse grid of the search (then every half sample around the best)
COARSE = 50e-6
WHY = ("to where the layered model's contact step (the cutting force) and the first layer's "
       'loading fit the first inward pass (the force onset lies past the surface where the '
       'cutting force is below the onset threshold)')


def refine_layered_entries(trials: Iterable[Trial], noise_n: float | None = None,
                           max_back: float = MAX_BACK,
                           max_in: float = MAX_IN) -> tuple[list[Trial], dict[str, float]]:
    """
    Return ``(trials, shifts)``: each estimated surface moved to the layered contact step.

    A trial's depth becomes ``x + shift`` (its setup's ``entry_point`` moves by ``-shift``
    along the axis and a warning says by how much); ``shifts`` is ``{bag: m}`` of the
    recordings moved. Trials with a known entry point come back as they were (the same
    objects), and so does every trial of a recording whose best shift lies on the search's
    bound, does not pay the BIC price (see the module docstring) or has no puncture drop to
    end its first layer.

    Parameters
    ----------
    trials : iterable of Trial
        The insertions (``t, x, v, f`` arrays, SI; ``bag``; ``setup``).
    noise_n : float, optional
        The force noise, N (default: from free space, :func:`.three_phase_fit.noise_level`).
    max_back : float, default :data:`MAX_BACK`
        The farthest a surface is moved out, m.
    max_in : float, default :data:`MAX_IN`
        The farthest a surface is moved in, m.

    Returns
    -------
    trials : list of Trial
        The trials, each of a moved recording a copy with ``x + shift`` and a noted setup.
    shifts : dict of str to float
        ``{bag: shift}``, m (positive: the surface was estimated too deep).

    """
    trials = list(trials)
    bags = sorted({tr.bag for tr in trials if estimated_entry(tr)})
    if not bags:
        return trials, {}
    if noise_n is None:
        from .three_phase_fit import noise_level
        noise_n = noise_level(trials)
    sigma = noise_n if math.isfinite(noise_n) and noise_n > 0 else 0.0
    shifts = {}
    for b in bags:
        passes = [p for p in (first_pass(tr, sigma) for tr in trials if tr.bag == b) if p]
        d = _best_shift(passes, sigma, max_back, max_in) if passes else 0.0
        if d != 0.0:
            shifts[b] = d
    return [_moved(tr, shifts.get(tr.bag, 0.0), note=True, why=WHY) for tr in trials], shifts


def first_pass(trial: Trial, sigma: float) -> tuple | None:
    """
    Return ``(head, mask)`` of ``trial``'s first inward pass up to its first puncture drop.

    ``head`` holds the trial's ``t, x, v, f`` up to :data:`BEFORE_DROP` before the first drop's
    onset (:func:`.layered_drops.find_drops`); ``mask`` the samples moving inwards at a new
    depth. None when the trial has no drop or fewer than 20 such samples.

    Parameters
    ----------
    trial : Trial
        One insertion (``t, x, v, f`` arrays, SI).
    sigma : float
        The force noise, N.

    Returns
    -------
    tuple or None
        ``(head, mask)``: a namespace of arrays and a boolean array over them.

    """
    from types import SimpleNamespace
    drops = find_drops(trial, sigma)
    if not drops:
        return None
    x = np.asarray(trial.x, dtype=float)
    stroke = inserting_stroke(trial)
    before = stroke[x[stroke] < drops[0].x_onset - BEFORE_DROP]
    if before.size < 20:
        return None
    end = int(before[-1]) + 1
    head = SimpleNamespace(**{k: np.asarray(getattr(trial, k), dtype=float)[:end]
                              for k in ('t', 'x', 'v', 'f')})
    mask = (head.x >= np.maximum.accumulate(head.x) - 1e-12) & (head.v > 0)
    return (head, mask) if mask.sum() >= 20 else None


def _unit_model():
    """Return one layer (no interfaces) of the tool of paper 001, unit-free as the design."""
    d = layered_preset('L1-L2-L').to_dict()
    for key in list(d):
        if key.startswith('interface_'):
            d[key] = []
    d.update(layer_names=['first layer'], layer_tops=[0.0], layer_thicknesses=[1.0],
             layer_mu=[0.0], cutting_G_c=0.0, friction_coefficient=0.0)
    return d


def _pass_sse(head, mask, d, base):
    """Return the least squared residual (N^2) of one pass with its depth moved by ``d``."""
    unit_mu = 1.0e4

    def run(mu, cut, mu_f):
        p = LayeredParams(**dict(base, layer_mu=[mu], cutting_G_c=cut,
                                 friction_coefficient=mu_f))
        return LayeredModel(p, Effects(), check=False).simulate(
            head.t, head.x + d, head.v).tissue_force[mask]

    cut = run(0.0, 1.0 / base['tool_minor_diameter'], 0.0)
    el = run(unit_mu, 0.0, 0.0)
    fr = run(unit_mu, 0.0, 1.0) - el
    a = np.column_stack([np.ones(cut.size), cut, el / unit_mu, fr / unit_mu])
    col = np.linalg.norm(a, axis=0)
    col[col == 0] = 1.0
    y = head.f[mask]
    res = lsq_linear(a / col, y, bounds=([-np.inf, 0, 0, 0], np.inf), method='bvls')
    r = y - (a / col) @ res.x
    return float(r @ r)


def _best_shift(passes, sigma, max_back, max_in):
    """Return the shift of one recording's surface (0: kept, see the module docstring)."""
    base = _unit_model()
    # the surface lies within the span of the passes: ahead of one's end, behind one's start
    lo = max(-max_in, -float(max(h.x[m][-1] for h, m in passes)) + COARSE)
    hi = min(max_back, -float(min(h.x[m][0] for h, m in passes)) - COARSE)
    if not hi > lo:
        return 0.0

    def sse(d):
        return sum(_pass_sse(h, m, d, base) for h, m in passes)

    grid = np.unique(np.concatenate([np.arange(lo, hi, COARSE), [0.0]]))
    vals = np.array([sse(d) for d in grid])
    if not np.all(np.isfinite(vals)):
        return 0.0
    i = int(np.argmin(vals))
    if i in (0, grid.size - 1):
        return 0.0
    dx = min(float(np.median(np.diff(h.x[m]))) for h, m in passes)
    fine = np.arange(grid[i - 1], grid[i + 1], max(0.5 * dx, 1e-7))
    fvals = [sse(d) for d in fine]
    k = int(np.argmin(fvals))
    best, least = (float(fine[k]), fvals[k]) if fvals[k] < vals[i] else (grid[i], vals[i])
    n = int(sum(m.sum() for _, m in passes))
    zero = float(vals[int(np.flatnonzero(grid == 0.0)[0])])
    gain = (zero - least) / sigma ** 2 if sigma > 0 else math.inf
    return float(best) if gain > math.log(max(n, 2)) else 0.0


__all__ = ['first_pass', 'MAX_BACK', 'MAX_IN', 'refine_layered_entries']
