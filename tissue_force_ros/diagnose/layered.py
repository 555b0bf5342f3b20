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
The layered model's side of the diagnosis (paper 001; :class:`LayeredBackend`).

The engine's steps are the same for both models; what differs is how the model is fitted
(``docs/diagnose.md``, "The layered model"):

- baseline: :func:`..identify.layered_fit.fit_layered` (drops, geometry, moduli, laws, joint);
- candidates: :func:`..identify.layered_fit.refine_layered`, the same joint refinement with the
  effect's parameters next to the model's;
- step-like depths (an interface's steep cohesive rise, the next layer's restart one fascia
  below, a secondary peak's end) act on a sample or two, so they are placed by a search
  between gradient runs (:func:`place_interfaces`, :func:`settle`), as the three-phase
  fracture sample is;
- each candidate's fit is also restaged from the recordings with its effects undone
  (:func:`.backend.without_effects`, :func:`converge`);
- a depth remap (contact offset, tool compliance) moves the interfaces to where the tissue
  sees them (:meth:`..model.layered.LayeredParams.shifted`); a drop may be a structure inside
  a layer instead of a fascia (:func:`starts`);
- held-out: fit on the other insertions, then the left-out insertion's own specimen scales
  with every model and effect coefficient fixed.
"""

from __future__ import annotations

from dataclasses import replace
from functools import partial
import math
from types import SimpleNamespace
from typing import Any, Callable, Optional, Sequence, TYPE_CHECKING

import numpy as np

from . import candidates as cand
from .backend import alternate, Backend, own_effects, step_budget, without_effects
from .layered_costs import interface_forces, robust_cost
from .scoring import criterion
from ..identify.layered_entry import refine_layered_entries
from ..identify.layered_fit import fit_layered, inserting_stroke, refine_layered
from ..identify.layered_report import fit_extra
from ..identify.per_recording import bounds_of
from ..model.layered import LayeredModel, LayeredParams

if TYPE_CHECKING:   # names for the annotations only
    from ..bag.trials import Trial
    from ..identify.per_recording import FitResult as Fit
    from ..model.effects import Effects


def warm_start(trials, fit, effects, sigma, extra_per_bag=None, params=None):
    """Return the start of a candidate's refinement: ``fit``'s scales and per-bag values."""
    per_bag = dict(fit.per_bag or {})
    per_bag.update(extra_per_bag or {})
    return SimpleNamespace(trials=fit.trials, per_bag=per_bag,
                           prior_name=getattr(fit, 'prior_name', ''),
                           drops=getattr(fit, 'drops', []), k_rise=getattr(fit, 'k_rise', []),
                           notes=getattr(fit, 'notes', []),
                           k_evidence=getattr(fit, 'k_evidence', []))


def _held_without(held, j):
    """Return ``held`` renumbered for a model without interface ``j``."""
    out = {}
    for key, why in held.items():
        base, _, idx = key.partition('[')
        if base.startswith('interface_') and idx[:-1].isdigit():
            i = int(idx[:-1])
            if i == j:
                continue
            key = f'{base}[{i - 1 if i > j else i}]'
        out[key] = why
    return out


def remap(trials, fit, name, start):
    """
    Return ``(params, held)`` of ``fit`` re-expressed for a candidate's start.

    A contact offset ``x0``: the tissue sees ``x - x0``, so every interface the baseline placed
    at measured depth ``z`` lies at ``z - x0`` in the tissue. A tool compliance ``k_t``: the tip
    is ``F/k_t`` behind the measured pose, most at the force the interface is reached with.
    A start with ``_remove_interface = j`` (:func:`starts`) takes interface ``j`` out; one
    with ``_free_model`` changes nothing but has the model refitted with the effect.
    """
    if '_remove_interface' in start:
        j = int(start['_remove_interface'])
        try:   # the staged fit again, without that drop as an interface
            staged = fit_layered(trials, exclude=[fit.params.interface_depths[j]])
            return staged.params, staged.held
        except ValueError:
            return fit.params.without_interface(j), _held_without(fit.held, j)
    return cand.candidate(name).layered_remap(trials, fit, start), fit.held


def starts(name, trials, fit):
    """Return the layered starts of candidate ``name`` beyond the generic ones."""
    return cand.candidate(name).layered_starts(trials, fit)


def _moved(p, j, key, delta):
    """
    Return ``p`` with interface ``j`` moved ``delta`` deeper (m), or its fascia thickened.

    ``interface_depths``: the interface moves, the layer below keeps its top (the fascia
    thins); ``interface_thickness``: the layer below starts ``delta`` deeper.
    """
    d = p.to_dict()
    h, thick, tops = list(p.interface_thickness), list(p.layer_thicknesses), list(p.layer_tops)
    if key == 'interface_depths':
        depths = list(p.interface_depths)
        depths[j] += delta
        h[j] -= delta
        thick[j] += delta
        d['interface_depths'] = depths
    else:
        h[j] += delta
        tops[j + 1] += delta
        thick[j + 1] -= delta
    d.update(interface_thickness=h, layer_thicknesses=thick, layer_tops=tops)
    return LayeredParams(**d)


def place_interfaces(trials, fit, sigma, free=None, reach=4, scales=(16, 4, 1)):
    """
    Return ``(params, effects)`` of ``fit`` with the step-like depths placed by a search.

    The cohesive rise of an interface spans ``delta0 = sigma_mn / K`` (a few micrometres) and
    the next layer's indentation restarts as a step one fascia below; a secondary peak is gone
    once the front passes its depth ``x2``; the indentation force starts as a step at the
    tissue surface, which a contact offset ``x0`` places. Each acts on one or two samples, so
    a finite-difference step cannot move it far (the three-phase fracture sample has the same
    trouble). Each interface depth, fascia thickness, ``x2`` and ``x0`` is moved, one after
    the other, to the place of least robust cost among ``reach`` steps either way of
    ``scales`` times half the finest sample spacing of depth (the slowest insertion's),
    coarse to fine; ``x0`` with the interfaces kept where they are in measured depth. A tool
    compliance ``k_t`` puts each interface ``F_j / k_t`` deeper in measured depth (``F_j``
    the force it is reached with), so it is searched the same way (in steps of ``ln k_t``)
    with the interfaces kept where they are reached. Only the effects in ``free`` (default:
    all of ``fit``'s) have their parameters searched; the others are held.
    """
    steps = [np.median(np.diff(tr.x[inserting_stroke(tr)])) for tr in trials]
    dx = 0.5 * min([float(d) for d in steps if np.isfinite(d) and d > 0] or [1e-6])
    p = fit.params
    # effect parameters placed like depths: {effect: values}, passed as overrides
    free = list(fit.effects) if free is None else free
    over = {n: dict(fit.effects[n]) for n, _ in SURFACE_STEPS + PEAK_STEPS
            if n in fit.effects and n in free}
    best = robust_cost(fit, p, trials, sigma, over)
    free_h = [f'interface_thickness[{j}]' not in fit.held for j in range(p.n_interfaces)]
    forces = (interface_forces(trials, fit)
              if any(cand.candidate(n).needs_interface_forces for n in over) else [])
    moves = [(n, k) for n, k in SURFACE_STEPS if n in over]
    moves += [(j, key) for j in range(p.n_interfaces)
              for key in ('interface_depths', 'interface_thickness')
              if key == 'interface_depths' or free_h[j]]
    moves += [(n, k) for n, k in PEAK_STEPS if n in over]
    for j, key in moves:
        for scale in scales:
            base_p, base_over = p, over
            for k in range(-reach, reach + 1):
                delta = k * scale * dx
                if k == 0:
                    continue
                if isinstance(j, str):       # an effect parameter (its own step and shift)
                    lo, hi = bounds_of((j, key))
                    old_v = base_over[j][key]
                    val = cand.candidate(j).placed_value(old_v, k, scale, delta)
                    if not lo <= val <= hi:
                        continue
                    trial = {**base_over, j: dict(base_over[j], **{key: val})}
                    q = cand.candidate(j).shifted(base_p, old_v, val, delta, forces)
                else:
                    trial, q = base_over, _moved(base_p, j, key, delta)
                if q.validate():
                    continue
                c = robust_cost(fit, q, trials, sigma, trial)
                if c < best:
                    best, p, over = c, q, trial
    effects = fit.effects.copy()
    for n, vals in over.items():
        effects.add(n, **vals)
    return p, effects


def _placed(stage):
    """Return the ``(effect, param)`` placed at ``stage`` (``Candidate.placed``)."""
    found = [(c.placed[1], c.name, c.placed[2]) for c in cand.builtin_candidates()
             if c.placed is not None and c.placed[0] == stage]
    return tuple((name, key) for _, name, key in sorted(found))


#: effect parameters that place a step in depth (searched by :func:`place_interfaces`): those
#: that move every interface, searched before them (a tool compliance, a contact offset), and
#: a secondary peak, after them
SURFACE_STEPS = _placed('surface')
PEAK_STEPS = _placed('peak')


def settle(trials, fit, fit_effects, per_bag, sigma, max_nfev, rounds=3):
    """
    Alternate the placement of the interfaces and gradient steps until neither gains.

    The interfaces are placed by a search (:func:`place_interfaces`), the rest follows by
    the joint refinement (as the three-phase fracture samples and their refinement).
    """
    def step(f):
        params, effects = place_interfaces(trials, f, sigma, free=fit_effects)
        return refine_layered(trials, params, f.held, effects, fit_effects=fit_effects,
                              per_bag=per_bag, start=warm_start(trials, f, f.effects, sigma),
                              max_nfev=step_budget(max_nfev), sigma=sigma)
    return alternate(fit, step, rounds)


def converge(trials: Sequence[Trial], fit: Fit, chosen: Sequence[str], per_bag: Sequence[tuple],
             sigma: float, max_nfev: int) -> Fit:
    """
    Return ``fit`` converged: settled, and restaged on the recordings without its effects.

    The staged estimates of the baseline (drops, geometry, moduli, cohesive laws) were made on
    recordings that carry the missing effects; a relaxing branch or a bias shapes the drops
    the cohesive laws come from, and the joint refinement does not leave that valley (nor
    the model a candidate's start changed: an interface taken out). So the staged fit is
    redone on the recordings with the fitted effects taken out
    (:func:`.backend.without_effects`), and the joint fit with the effects is run from there;
    the better of the two (by the
    criterion) is kept.

    Parameters
    ----------
    trials : sequence of Trial
        The insertions (``t`` s, ``x`` m, ``v`` m/s, ``f`` N).
    fit : Fit
        The candidate's joint fit.
    chosen : sequence of str
        The names of the effects whose parameters are fitted.
    per_bag : sequence of tuple
        The ``(effect, parameter)`` pairs with one value per recording.
    sigma : float
        The force noise, N.
    max_nfev : int
        Model evaluations per parameter of a gradient run.

    Returns
    -------
    Fit
        The better of the settled fit and the one from the restaged estimates (the settled
        fit when the staged fit raises ValueError).

    """
    fit = settle(trials, fit, chosen, per_bag, sigma, max_nfev)
    try:
        staged = fit_layered(without_effects(trials, fit))
    except ValueError:
        return fit
    start = warm_start(trials, fit, fit.effects, sigma)
    again = refine_layered(trials, staged.params, staged.held, fit.effects, fit_effects=chosen,
                           per_bag=per_bag, start=start, max_nfev=max_nfev, sigma=sigma)
    again = settle(trials, again, chosen, per_bag, sigma, max_nfev)
    return again if criterion(again) < criterion(fit) else fit


#: effect parameters the reported fit profiles (:func:`profile`,
#: :attr:`.candidates.Candidate.profiled`): a tool compliance moves every interface in
#: measured depth and the moduli with it; the joint fit stalls in that valley
PROFILED = tuple((c.name, c.profiled) for c in cand.builtin_candidates() if c.profiled)


def _held_at(trials, fit, chosen, per_bag, sigma, max_nfev, name, key, value, forces):
    """Return ``fit`` refitted and settled with ``name.key`` held at ``value``."""
    old = fit.effects[name][key]
    effects = fit.effects.copy().add(name, **{**fit.effects[name], key: value})
    params = fit.params
    # each interface kept where it is measured (as in place_interfaces)
    params = cand.candidate(name).shifted(params, old, value, value - old, forces)
    rest = [c for c in chosen if c != name]
    per_bag = [k for k in per_bag if k[0] != name]
    held = refine_layered(trials, params, fit.held, effects, fit_effects=rest, per_bag=per_bag,
                          start=warm_start(trials, fit, effects, sigma), max_nfev=max_nfev,
                          sigma=sigma)
    return settle(trials, held, rest, per_bag, sigma, max_nfev)


def _k_retested(trials, fit, chosen, per_bag, sigma, max_nfev, then):
    """
    Return ``then(fit)`` or ``then`` of ``fit`` with its free ``K`` held, the better one.

    The baseline frees ``K_j`` where freeing it beats the BIC price of a parameter
    (:class:`..identify.layered_k.KEvidence`), tested without the effects. An effect in series
    with the cohesive rise (a tool compliance above all) softens the rise as a lower ``K``
    does, so the baseline's ``K`` may stand in for part of it. With ``chosen`` in the model
    the test is made again, as a likelihood ratio between two fits finished alike by
    ``then`` (the profiles of :func:`final`): ``fit`` refitted with every free ``K`` at its
    prior value against ``fit``; the ``K`` stay free only where they lower the chi^2 by more
    than the price of the parameters, the sum of ``ln n_j`` (the samples each interface's
    window touches). ``then(fit)`` alone where no ``K`` is free or nothing is chosen.
    """
    evidence = list(getattr(fit, 'k_evidence', []) or [])
    p = fit.params
    free = [j for j in range(p.n_interfaces) if f'interface_K[{j}]' not in fit.held]
    if not chosen or not free or len(evidence) != p.n_interfaces:
        return then(fit)
    kk = list(p.interface_K)
    for j in free:
        kk[j] = evidence[j].prior
    d = p.to_dict()
    d.update(interface_K=kk,
             interface_delta0=[s / k for s, k in zip(d['interface_sigma_mn'], kk)])
    why = ('held at the prior: with the effects in the model, freeing it does not lower the '
           'chi^2 by the BIC price')
    held = refine_layered(trials, LayeredParams(**d),
                          {**fit.held, **{f'interface_K[{j}]': why for j in free}},
                          fit.effects, fit_effects=chosen, per_bag=per_bag,
                          start=warm_start(trials, fit, fit.effects, sigma),
                          max_nfev=max_nfev, sigma=sigma)
    held = then(settle(trials, held, chosen, per_bag, sigma, max_nfev))
    fit = then(fit)
    price = sum(math.log(max(evidence[j].touched, 2)) for j in free)
    gain = 2.0 * (held.cost - fit.cost)     # the soft-L1 cost is chi^2 / 2 near the noise
    return fit if gain > price else held


def profile(trials, fit, chosen, per_bag, sigma, max_nfev, name, key, step=0.2, walk=4):
    """
    Return the fit of least cost along ``name.key``, everything else refitted.

    At each value (in steps of its logarithm) the parameter is held and the model, the
    specimen scales and the other effects are refitted and the interfaces placed again
    (:func:`settle`); the profile walks downhill from ``fit``'s value by ``step`` (at most
    ``walk`` steps), is sampled at half and a quarter step around its least point and, with a
    parabola ``a (u - u*)^2 + c`` through the points within a step (``u = ln value``),
    once more at the vertex. The fit of least cost is returned with the parameter held and,
    in its ``stderr``, the parameter's: the half-width where the parabola rises by 0.5 (twice
    the cost is -2 log-likelihood, in noise units) plus the points' scatter about it (the
    optimiser's own spread, which no finer sampling removes), ``value sqrt((0.5 + s) / a)``.
    """
    forces = interface_forces(trials, fit)
    lo, hi = (math.log(b) for b in bounds_of((name, key)))
    tried = {}

    def at(u):
        u = min(max(u, lo), hi)
        if all(abs(u - v) > 1e-3 for v in tried):
            tried[u] = _held_at(trials, fit, chosen, per_bag, sigma, max_nfev, name, key,
                                math.exp(u), forces)
        return u

    def least():
        return min(tried, key=lambda v: tried[v].cost)

    u0 = math.log(fit.effects[name][key])
    for u in (u0 - step, u0, u0 + step):
        at(u)
    for _ in range(walk):
        best = least()
        if min(tried) < best < max(tried):
            break   # bracketed
        n = len(tried)
        at(best + (step if best == max(tried) else -step))
        if len(tried) == n:
            break   # at a bound
    best = least()
    for d in (-0.5 * step, 0.5 * step, -0.25 * step, 0.25 * step):
        at(best + d)
    us = np.array(sorted(v for v in tried if abs(v - best) <= step + 1e-9))
    costs = np.array([tried[v].cost for v in us])
    coef = np.polyfit(us - best, costs, 2)
    a, b = coef[0], coef[1]
    if a > 0:
        scatter = float(np.sqrt(np.sum((costs - np.polyval(coef, us - best)) ** 2)
                                / max(us.size - 3, 1)))
        half = math.sqrt((0.5 + scatter) / a)
        at(best + float(np.clip(-b / (2 * a), us[0] - best, us[-1] - best)))
    else:   # no curvature over the sampled range: known no better than that range
        half = 0.5 * float(us[-1] - us[0])
    best = least()
    out = tried[best]
    return replace(out, stderr={**out.stderr, f'{name}.{key}': math.exp(best) * half})


def final(trials, fit, chosen, per_bag, sigma, max_nfev):
    """Return the reported fit: :func:`converge`, then the :data:`PROFILED` parameters."""
    fit = converge(trials, fit, chosen, per_bag, sigma, max_nfev)

    def profiled(fit):
        for name, key in PROFILED:
            if name in chosen and name in fit.effects:
                fit = profile(trials, fit, chosen, per_bag, sigma, max_nfev // 3, name, key)
        return fit

    return _k_retested(trials, fit, chosen, per_bag, sigma, max_nfev, profiled)


def heldout(trials, fit, chosen, sigma, max_nfev=5, mapper=map):
    """
    Leave-one-insertion-out predictions: fit on the others, predict the one left out.

    The folds are mapped with ``mapper`` (:mod:`.mapping`: one task per fold with a cluster).
    """
    n = len(trials)
    if n < 2:   # one insertion: nothing to leave out, the figures are in-sample
        return [sim.force for sim in fit.predict(trials)]
    per_bag = cand.per_recording_of(chosen)
    return list(mapper(partial(_fold, trials, fit, chosen, sigma, max_nfev, per_bag),
                       range(n)))


def _fold(trials, fit, chosen, sigma, max_nfev, per_bag, k):
    """Return the force predicted for insertion ``k`` by a fit on the others (one fold)."""
    keep = [j for j in range(len(trials)) if j != k]
    others = [trials[j] for j in keep]
    start = warm_start(others, fit, fit.effects, sigma)
    start.trials = [fit.trials[j] for j in keep]
    fold = refine_layered(others, fit.params, fit.held, fit.effects, fit_effects=chosen,
                          per_bag=per_bag, start=start, max_nfev=max_nfev, sigma=sigma)
    # the left-out insertion keeps its own specimen scales, estimated on it with every
    # model and effect coefficient fixed (its recording's own values, e.g. the breathing
    # phase, from the full fit)
    own = refine_layered([trials[k]], fold.params, fold.held,
                         own_effects(fit, fold, trials[k], per_bag), fit_model=False,
                         max_nfev=8, sigma=sigma, anchor_scales=False, threads=1,
                         start=SimpleNamespace(trials=[fit.trials[k]], per_bag={}))
    return own.predict([trials[k]])[0].force


class LayeredBackend(Backend):
    """
    The layered model of paper 001 in the diagnosis (see the module's docstring).

    Every step is a function of this module or of :mod:`..identify.layered_fit`; the methods
    hold what the engine calls. Beyond the defaults of :class:`.backend.Backend`: a depth
    remap moves the interfaces (:func:`remap`), its own starts of shaft friction, tissue
    motion and a secondary fracture (:func:`starts`), a candidate converged by settling and
    restaging (:func:`converge`), the reported fit profiled along a tool compliance
    (:func:`final`). No restaging of the round's strongest candidate (:func:`converge`
    restages every candidate already), no last-resort scan, estimated entry points placed at
    the layered model's contact step (:func:`refine_entries`).
    """

    name = 'layered'
    model = LayeredModel

    def baseline(self, trials: Sequence[Trial]) -> Fit:
        """
        Return :func:`..identify.layered_fit.fit_layered` of ``trials``.

        Parameters
        ----------
        trials : sequence of Trial
            The insertions (``t`` s, ``x`` m, ``v`` m/s, ``f`` N).

        Returns
        -------
        Fit
            The fit of the model without effects.

        """
        return fit_layered(trials)

    def refine_entries(self, trials: Sequence[Trial]) -> tuple:
        """
        Return :func:`..identify.layered_entry.refine_layered_entries` of ``trials``.

        Parameters
        ----------
        trials : sequence of Trial
            The insertions (``t`` s, ``x`` m, ``v`` m/s, ``f`` N).

        Returns
        -------
        tuple
            ``(trials, shifts)``; ``shifts`` is ``{bag: m}``.

        """
        return refine_layered_entries(trials)

    def refine(self, trials: Sequence[Trial], params: Any, held: Optional[dict] = None,
               effects: Optional[Effects] = None, **options: Any) -> Fit:
        """
        Return :func:`..identify.layered_fit.refine_layered` (the same arguments).

        Parameters
        ----------
        trials : sequence of Trial
            The insertions (``t`` s, ``x`` m, ``v`` m/s, ``f`` N).
        params : model parameters
            The starting model coefficients (SI).
        held : dict, optional
            ``{flat name: reason}`` of the model coefficients kept fixed.
        effects : Effects, optional
            The effects in the model.
        **options
            As :meth:`.backend.Backend.refine`.

        Returns
        -------
        Fit
            The refined fit.

        """
        return refine_layered(trials, params, held, effects, **options)

    def warm_start(self, trials: Sequence[Trial], fit: Fit, effects: Effects, sigma: float,
                   extra_per_bag: Optional[dict] = None, params: Any = None) -> Any:
        """
        Return :func:`warm_start` (``fit``'s scales and per-recording values).

        Parameters
        ----------
        trials : sequence of Trial
            The insertions (``t`` s, ``x`` m, ``v`` m/s, ``f`` N).
        fit : Fit
            The fit the candidate starts from.
        effects : Effects
            The effects of the candidate's fit.
        sigma : float
            The force noise, N.
        extra_per_bag : dict, optional
            ``{'effect.param': [one value per recording]}`` of the candidate's start.
        params : model parameters, optional
            The model coefficients the candidate starts from (default: ``fit.params``).

        Returns
        -------
        object
            The ``start`` option of :meth:`refine`.

        """
        return warm_start(trials, fit, effects, sigma, extra_per_bag, params)

    def remap(self, trials: Sequence[Trial], fit: Fit, name: str, start: dict) -> tuple:
        """
        Return :func:`remap` (the interfaces where the tissue sees them).

        Parameters
        ----------
        trials : sequence of Trial
            The insertions (``t`` s, ``x`` m, ``v`` m/s, ``f`` N).
        fit : Fit
            The fit the candidate starts from.
        name : str
            The candidate effect.
        start : dict
            The start: effect values (SI), keys starting with ``_`` for the backend.

        Returns
        -------
        tuple
            ``(params, held)``: model parameters and ``{flat name: reason}`` of those held.

        """
        return remap(trials, fit, name, start)

    def starts(self, name: str, trials: Sequence[Trial], fit: Fit) -> list:
        """
        Return :func:`starts` (the layered starts beyond the generic ones).

        Parameters
        ----------
        name : str
            The candidate effect.
        trials : sequence of Trial
            The insertions (``t`` s, ``x`` m, ``v`` m/s, ``f`` N).
        fit : Fit
            The fit the candidate starts from.

        Returns
        -------
        list of dict
            The starts: effect values (SI), keys starting with ``_`` for the backend.

        """
        return starts(name, trials, fit)

    def settle(self, trials: Sequence[Trial], fit: Fit, fit_effects: Sequence[str],
               per_bag: Sequence[tuple], sigma: float, max_nfev: int, rounds: int = 3) -> Fit:
        """
        Return :func:`settle` (interface placement and gradient steps alternated).

        Parameters
        ----------
        trials : sequence of Trial
            The insertions (``t`` s, ``x`` m, ``v`` m/s, ``f`` N).
        fit : Fit
            The fit to settle.
        fit_effects : sequence of str
            The names of the effects whose parameters are fitted.
        per_bag : sequence of tuple
            The ``(effect, parameter)`` pairs with one value per recording.
        sigma : float
            The force noise, N.
        max_nfev : int
            Model evaluations per parameter of a gradient run.
        rounds : int, default 3
            Most rounds of placement search and gradient run.

        Returns
        -------
        Fit
            The settled fit.

        """
        return settle(trials, fit, fit_effects, per_bag, sigma, max_nfev, rounds)

    def converge(self, trials: Sequence[Trial], fit: Fit, chosen: Sequence[str],
                 per_bag: Sequence[tuple], sigma: float, max_nfev: int) -> Fit:
        """
        Return :func:`converge` (settled, and restaged without the effects).

        Parameters
        ----------
        trials : sequence of Trial
            The insertions (``t`` s, ``x`` m, ``v`` m/s, ``f`` N).
        fit : Fit
            The candidate's joint fit.
        chosen : sequence of str
            The names of the effects whose parameters are fitted.
        per_bag : sequence of tuple
            The ``(effect, parameter)`` pairs with one value per recording.
        sigma : float
            The force noise, N.
        max_nfev : int
            Model evaluations per parameter of a gradient run.

        Returns
        -------
        Fit
            The converged fit.

        """
        return converge(trials, fit, chosen, per_bag, sigma, max_nfev)

    def final(self, trials: Sequence[Trial], fit: Fit, chosen: Sequence[str],
              per_bag: Sequence[tuple], sigma: float, max_nfev: int) -> Fit:
        """
        Return :func:`final` (converged, then the :data:`PROFILED` parameters).

        Parameters
        ----------
        trials : sequence of Trial
            The insertions (``t`` s, ``x`` m, ``v`` m/s, ``f`` N).
        fit : Fit
            The fit of the selected model.
        chosen : sequence of str
            The names of the effects whose parameters are fitted.
        per_bag : sequence of tuple
            The ``(effect, parameter)`` pairs with one value per recording.
        sigma : float
            The force noise, N.
        max_nfev : int
            Model evaluations per parameter of a gradient run.

        Returns
        -------
        Fit
            The reported fit.

        """
        return final(trials, fit, chosen, per_bag, sigma, max_nfev)

    def heldout(self, trials: Sequence[Trial], fit: Fit, chosen: Sequence[str], sigma: float,
                max_nfev: int = 5, mapper: Callable = map) -> list:
        """
        Return :func:`heldout` (the left-out insertion's own specimen scales fitted).

        Parameters
        ----------
        trials : sequence of Trial
            The insertions (``t`` s, ``x`` m, ``v`` m/s, ``f`` N).
        fit : Fit
            The fit whose model the folds refit on the others' insertions.
        chosen : sequence of str
            The names of the effects whose parameters are fitted.
        sigma : float
            The force noise, N.
        max_nfev : int, default 5
            Model evaluations per parameter of a gradient run.
        mapper : callable, default map
            ``mapper(fn, folds)``, runs the folds (:mod:`.mapping`).

        Returns
        -------
        list
            Per insertion, the force predicted for it by a fit on the others, N, or None for a
            fold not scored.

        """
        return heldout(trials, fit, chosen, sigma, max_nfev, mapper)

    def fit_extra(self, fit: Fit, trials: Sequence[Trial]) -> dict:
        """
        Return :func:`..identify.layered_report.fit_extra` (``trials`` is not used).

        Parameters
        ----------
        fit : Fit
            The fit written.
        trials : sequence of Trial
            The insertions it was fitted to.

        Returns
        -------
        dict
            The keys and their values.

        """
        return fit_extra(fit)


#: the backend instance (the registry's: :mod:`.registry`)
LAYERED = LayeredBackend()
