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
The cohesive stiffness ``K`` of the layered fit, estimated where the recordings inform it.

``K`` sets only how steeply the cohesive traction rises over ``delta0 = sigma_mn / K`` before
each puncture peak (``K A_c`` of 20-35 N/mm against a bulk slope below 1 N/mm). Paper 001 fixed
it; held at a preset's value that is off by 10 %, the rise is too steep or too shallow on the
few hundred samples before each peak, and a too-steep rise is what a compliant tool in series
makes of the true one, so a diagnosis would read a held ``K`` as a ``tool_compliance``.

The test is the one the fascia thickness gets (:class:`.layered_fit.FasciaEvidence`), a
likelihood ratio priced by BIC: the joint refinement is run once more with every ``K`` free
(from the fit with ``K`` held), and ``K_j`` is estimated where freeing it lowers the chi^2
by more than ``ln n`` noise variances, ``n`` the samples of the inserting strokes its
interface's window touches (the interface to the softening length below it). The chi^2 one
parameter takes off at the solution is its Wald statistic ``((K_j - K_prior) / SE_j)^2``,
with the standard error of the free fit; where it is below the price ``K_j`` is held at the
prior and the report gives both figures.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Sequence, TYPE_CHECKING

import numpy as np

from .layered_drops import inserting_stroke
from .layered_joint import _depth_sample, _refine_physical
from .layered_staged import _fascia_window, _params
from .per_recording import scales_start
from ..model.effects import Effects
from ..model.layered import LayeredModel

if TYPE_CHECKING:
    from .layered_joint import Refinement
    from ..bag.trials import Trial

#: profile-and-refine passes of the fit with every K free (the second moves K by 1-2 % more
#: on a package recording 10 % off the preset; a third by 0.1 %)
PASSES = 2


@dataclass
class KEvidence:
    """
    What the recordings say about one interface's cohesive stiffness ``K`` (Pa/m).

    Attributes
    ----------
    prior : float
        The held value (the prior's), Pa/m.
    free : float
        ``K`` of the refinement with every ``K`` free, Pa/m (nan when it was not run).
    stderr : float
        Its standard error, Pa/m (nan when the Jacobian gave none).
    touched : int
        Samples of the inserting strokes within the softening length below the interface.

    """

    prior: float
    free: float = float('nan')
    stderr: float = float('nan')
    touched: int = 0

    @property
    def dchi2(self) -> float:
        """The chi^2 freeing ``K`` takes off, noise variances: ``((free - prior) / SE)^2``."""
        if not (math.isfinite(self.free) and math.isfinite(self.stderr) and self.stderr > 0):
            return 0.0
        return ((self.free - self.prior) / self.stderr) ** 2

    @property
    def informed(self) -> bool:
        """Whether freeing ``K`` beats the BIC price of a parameter, ``ln(touched)``."""
        return self.touched > 1 and self.dchi2 > math.log(self.touched)

    def why_held(self) -> str:
        """
        Return why ``K`` is held at the prior, in words (with the test's figures).

        Returns
        -------
        str
            The reason: held on request, no window, or the chi^2 gain against the price.

        """
        if not math.isfinite(self.free):
            return 'held on request (fit_k=False)'
        if self.touched < 2:
            return 'no inserting stroke passes the softening length below the interface'
        se = (f'{self.stderr / 1e9:.3g}' if math.isfinite(self.stderr) else 'none')
        return (f'estimated, it would be {self.free / 1e9:.4g} MPa/mm (SE {se}), which '
                f'lowers the chi^2 by only {self.dchi2:.3g} noise variances against the held '
                f'{self.prior / 1e9:.4g}: not more than the BIC price of a parameter over the '
                f'{self.touched} samples the interface touches, ln {self.touched} = '
                f'{math.log(self.touched):.3g}')


def _touched_samples(trials, depths, soft):
    """
    Return per interface the samples of the inserting strokes its window touches.

    Parameters
    ----------
    trials : sequence of Trial
        The trials (``t, x, v, f`` arrays, SI).
    depths : sequence of float
        The interface depths, m.
    soft : float
        The softening length (the tool's major diameter), m.

    Returns
    -------
    list of int
        Per interface, the samples from its depth to ``soft`` below it.

    """
    strokes = [inserting_stroke(tr) for tr in trials]
    return [int(sum(w.size for _, w, _ in _fascia_window(trials, strokes, z, soft)))
            for z in depths]


def free_k_where_informed(trials: Sequence[Trial], held_ref: Refinement, effects: Effects,
                          fascia_free: Sequence[bool], sigma: float, x_end: float,
                          max_nfev: int, threads: int, notes: list,
                          soft: float) -> tuple[Refinement, list, list]:
    """
    Return ``(refinement, k_free, evidence)``: ``K`` freed where the recordings inform it.

    ``held_ref`` is the joint refinement with every ``K`` held (:func:`._refine_physical`).
    It is refined again with every ``K`` free, from the best of a profile of each ``K``
    (:func:`_k_profile`, ``PASSES`` times, each from the last); ``K_j`` is estimated
    where :class:`KEvidence` says the data inform it. With every ``K`` informed the free
    refinement is returned, with none ``held_ref``; otherwise the refinement is run once more
    with only the informed ones free, the others at the prior.

    Parameters
    ----------
    trials : sequence of Trial
        The trials fitted.
    held_ref : Refinement
        The refinement with ``K`` held (its ``params`` hold the prior's ``K``).
    effects : Effects
        Effects held in the model.
    fascia_free : sequence of bool
        Per interface, whether the fascia thickness is estimated.
    sigma : float
        Force noise, N.
    x_end : float
        The depth the last layer reaches, m.
    max_nfev : int
        Evaluation budget of each refinement.
    threads : int
        Trials simulated in parallel.
    notes : list of str
        Notes of the fit: those of the refinement kept are added.
    soft : float
        The softening length, m.

    Returns
    -------
    refinement : Refinement
        The refinement kept.
    k_free : list of bool
        Per interface, whether ``K`` is estimated.
    evidence : list of KEvidence
        Per interface, the test's figures.

    """
    p = held_ref.params
    n_j = p.n_interfaces
    prior = list(p.interface_K)
    touched = _touched_samples(trials, p.interface_depths, soft)
    run = []
    free_ref = held_ref
    for _ in range(PASSES):
        start = _k_profile(trials, free_ref, soft, x_end, fascia_free)
        free_ref = _refine_physical(trials, start, effects, True, fascia_free, sigma, x_end,
                                    max_nfev, threads, run,
                                    start=scales_start(free_ref.s, free_ref.r,
                                                       free_ref.per_bag))
    evidence = [KEvidence(prior[j], float(free_ref.params.interface_K[j]),
                          float(free_ref.stderr.get(f'interface_K[{j}]', float('nan'))),
                          touched[j]) for j in range(n_j)]
    k_free = [ev.informed for ev in evidence]
    if not any(k_free):
        return held_ref, k_free, evidence
    if all(k_free):
        notes.extend(run)
        return free_ref, k_free, evidence
    q = free_ref.params
    kk = [q.interface_K[j] if k_free[j] else prior[j] for j in range(n_j)]
    mixed = _params(q, q.interface_depths, q.interface_thickness, q.layer_mu, kk,
                    q.interface_sigma_mn, q.interface_G_c, q.cutting_G_c,
                    q.friction_coefficient, x_end, q.layer_names)
    ref = _refine_physical(trials, mixed, effects, k_free, fascia_free, sigma, x_end,
                           max_nfev, threads, notes,
                           start=scales_start(free_ref.s, free_ref.r, free_ref.per_bag))
    for j in range(n_j):
        if k_free[j]:
            evidence[j].free = float(ref.params.interface_K[j])
            evidence[j].stderr = float(ref.stderr.get(f'interface_K[{j}]', float('nan')))
    return ref, k_free, evidence


def _k_profile(trials, ref, soft, x_end, fascia_free):
    """Return :func:`_k_start` of the refinement ``ref`` (every ``K`` profiled)."""
    p = ref.params
    return _k_start(trials, p, ref.s, ref.r, ref.trial_effects, fascia_free,
                    [True] * p.n_interfaces, soft, x_end)


def _k_start(trials, params, stiffness, fracture, effects_of, fascia_free, k_free,
             soft=None, x_end=None):
    """
    Return ``params`` with each free ``K`` at the best of a profile over its own window.

    The start of a refinement with ``K`` free. The drop is the sharpest feature of an
    interface: a fit has put the peak, ``delta0 = sigma_mn / K`` below the onset ``z_j``,
    where the data have it, and moved ``z_j`` to do so. A ``K`` moved alone moves the peak
    off by ``sigma_mn / K`` changes of tens of micrometres, which no forward difference of a
    few per mille finds the way back from (nor a depth step of 4 samples the sub-sample moves
    of the onset and the peak that come with it). So for each interface with ``k_free[j]``
    alone, the slope ``K A_c`` runs over a grid (factors 0.6-1.7 in steps of 5 %, then 1 %
    around the best) with the peak kept: the peak force ``A_c sigma_mn``, the drop work
    ``A_c G_c``, the peak depth ``z_j + delta0`` and, with ``fascia_free[j]``, the fascia
    bottom ``z_j + h_f`` (``h_f`` moved with ``z_j``, ``A_c`` with it); at each factor the
    peak is also moved by -1 to +1 depth samples in half samples. The point of least squared
    residual over the inserting strokes from the interface to ``soft`` below it is kept.

    Parameters
    ----------
    trials : sequence of Trial
        The trials (``t, x, v, f`` arrays, SI).
    params : LayeredParams
        The model, SI, at specimen scale 1.
    stiffness, fracture : sequence of float
        Each trial's specimen scales.
    effects_of : callable
        ``k ->`` the effects of trial ``k``.
    fascia_free, k_free : sequence of bool
        Per interface, whether the fascia thickness and ``K`` are estimated.
    soft : float, optional
        The softening length, m (default: the tool's major diameter).
    x_end : float, optional
        The depth the last layer reaches, m (default: that of ``params``).

    Returns
    -------
    LayeredParams
        ``params`` with the free ``K`` (and the onsets, fascias and laws that keep their
        peaks) moved.

    """
    p = params
    soft = p.tool_major_diameter if soft is None else soft
    x_end = float(p.layer_tops[-1] + p.layer_thicknesses[-1]) if x_end is None else x_end
    strokes = [inserting_stroke(tr) for tr in trials]
    shifts = 0.5 * _depth_sample(trials) * np.arange(-2, 3)
    for j in range(p.n_interfaces):
        heads = [(k, part) for k, tr in enumerate(trials)
                 for part in _fascia_window([tr], [strokes[k]], p.interface_depths[j], soft)]
        if not k_free[j] or not heads:
            continue

        def sse(factor, shift, j=j, heads=heads, p=p):
            q = _peak_kept(p, j, factor, fascia_free[j], x_end, shift)
            total = 0.0
            for k, (head, w, f) in heads:
                sim = LayeredModel(q.scaled(stiffness[k], fracture[k]), effects_of(k),
                                   check=False).simulate(head.t, head.x, head.v)
                r = sim.force[w] - f
                total += float(r @ r)
            return total

        coarse = np.exp(np.arange(math.log(0.6), math.log(1.7) + 1e-9, math.log(1.05)))
        best = _grid_best(sse, coarse, shifts)
        fine = best[0] * np.exp(np.arange(-5, 6) * math.log(1.01))
        best = _grid_best(sse, fine, shifts)
        p = _peak_kept(p, j, best[0], fascia_free[j], x_end, best[1])
    return p


def _grid_best(sse, factors, shifts):
    """Return ``(factor, shift)`` of least ``sse(factor, shift)`` over the grid."""
    vals = [(sse(g, d), g, d) for g in factors for d in shifts]
    _, g, d = min(vals)
    return float(g), float(d)


def _peak_kept(p, j, factor, move_fascia, x_end, shift=0.0):
    """
    Return ``p`` with interface ``j``'s slope ``K A_c`` times ``factor``, the peak kept.

    The onset moves by ``delta0 (1 - 1 / factor)`` so that the peak depth stays (and by
    ``shift``, m, the peak with it); with
    ``move_fascia`` the fascia thickness moves the other way (its bottom stays) and
    ``sigma_mn``, ``G_c`` and ``K`` scale with ``1 / h_f`` (the peak force and the drop work
    stay). The move is left out where it would leave less than 0.1 mm of fascia.
    """
    z, h = list(p.interface_depths), list(p.interface_thickness)
    kk, sig, gc = list(p.interface_K), list(p.interface_sigma_mn), list(p.interface_G_c)
    dz = sig[j] / kk[j] * (1.0 - 1.0 / factor) + shift
    scale = 1.0
    if move_fascia and h[j] - dz >= 0.1e-3:
        scale = h[j] / (h[j] - dz)
        h[j] -= dz
    z[j] += dz
    kk[j] *= factor * scale
    sig[j] *= scale
    gc[j] *= scale
    return _params(p, z, h, p.layer_mu, kk, sig, gc, p.cutting_G_c, p.friction_coefficient,
                   x_end, p.layer_names)


__all__ = ['free_k_where_informed', 'KEvidence']
