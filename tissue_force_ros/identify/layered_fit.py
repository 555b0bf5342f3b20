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
Fit the layered cohesive-derived model (paper 001) to recorded insertions: staged, then jointly.

Stages (``docs/identify_layered.md`` gives the reasoning and the measured accuracy):

1. puncture drops on the inserting stroke of every trial (:func:`find_drops`): a peak followed
   by a fall of at least ``DROP_SD`` noise SDs (noise from free space,
   :func:`.three_phase_fit.noise_level`) within the cohesive softening length (at most the major
   diameter, the paper's geometric bound on ``delta'``); the onset of the steep cohesive rise
   before the peak (a hinge fit) is the interface depth ``z_j``;
2. geometry: the interface depths are the bottoms of the layers above them, the next layer
   starts one fascia thickness ``h_f`` lower (held at the prior, 1 mm);
3. with the geometry fixed and the cohesive windows masked, the force is linear in the cutting
   force ``G_c,cut d_minor``, the moduli ``mu_i`` and ``mu_f mu_i``: non-negative linear least
   squares for each friction coefficient ``mu_f``, ``mu_f`` by a 1-D search (variable projection)
   on the rising parts, the post-puncture slopes and the (negative) retraction force;
4. the cohesive force is what the non-cohesive model leaves over each drop: its peak is
   ``A_c sigma_mn``, its integral over the drop ``A_c G_c``; ``K`` is held at the prior;
5. a joint ``scipy.optimize.least_squares`` refinement (bounds, soft-L1 loss, dimensionless
   parameters, per-trial stiffness and fracture scales with geometric means fixed to 1, an
   explicit forward-difference Jacobian that re-simulates only the trials a parameter touches)
   from the staged values, with standard errors from the Jacobian at the solution.

``fit_layered(trials)`` returns a :class:`LayeredFit`; :mod:`.layered_report` formats it and
writes the parameter file. The stages live in :mod:`.layered_drops` (1),
:mod:`.layered_staged` (2-4) and :mod:`.layered_joint` (5); their public names are importable
from here as before.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
import os
from typing import Any, Callable, Iterable, Mapping, Optional, Sequence, TYPE_CHECKING

import numpy as np

from .layered_drops import (Drop, DROP_FRACTION, DROP_SD, find_drops, inserting_stroke,
                            match_drops, MATCH_TOL)
# _physical_limits is not used here: it is importable from here, as before the split
from .layered_joint import _physical_limits, _refine_physical  # noqa: F401
from .layered_k import free_k_where_informed, KEvidence
from .layered_staged import (_held_reasons, _moduli_and_laws, _params, _profile_fascia,
                             nearest_preset, resolve_prior)
from .per_recording import FitResult
from .three_phase_fit import noise_level, nrmsd, TrialFit
from ..model.effects import Effects
from ..model.layered import layered_preset, LAYERED_PRESETS, LayeredModel, LayeredParams

if TYPE_CHECKING:
    from ..bag.trials import Trial


@dataclass(kw_only=True)
class LayeredFit(FitResult):
    """
    Result of :func:`fit_layered` and :func:`refine_layered`.

    The fields of :class:`FitResult` and the layered fit's own. ``params`` is a LayeredParams
    (SI): ``interface_delta0 = sigma_mn / K`` and ``interface_delta_f = 2 G_c / sigma_mn``, so
    the law is consistent by construction; ``trials`` hold :class:`.three_phase_fit.TrialFit` s
    whose ``nrmsd`` keys are ``overall``, ``retraction`` and one per layer name (over the
    inserting stroke in that layer).

    Attributes
    ----------
    staged : LayeredParams
        The staged estimates (the starting point of the refinement).
    prior_name : str
        The preset (or file) that gave the held values and the layer names.
    drops : list
        Per trial, the :class:`Drop` list of stage 1.
    k_from_rise : list
        Per interface, ``K`` implied by the rise slopes, Pa/m (reported, not used).
    k_evidence : list
        Per interface, the :class:`.layered_k.KEvidence` that freed or held its ``K``.
    notes : list of str
        Further facts in words (unconfirmed drops, missing retraction, ...).

    """

    staged: Optional[LayeredParams] = None
    prior_name: str = ''
    drops: list = field(default_factory=list)
    k_from_rise: list = field(default_factory=list)
    k_evidence: list = field(default_factory=list)
    notes: list = field(default_factory=list)

    model_class = LayeredModel


# --- the fit ------------------------------------------------------------------------------
def fit_layered(trials: Iterable[Trial],
                prior: str | os.PathLike | LayeredParams | None = None,
                effects: Effects | None = None, fit_k: bool | str = 'auto',
                fit_fascia: bool | str = 'auto',
                progress: Callable[[str], None] | None = None, max_nfev: int = 40,
                threads: int = 2, exclude: Iterable[float] = ()) -> LayeredFit:
    """
    Fit the layered model to ``trials`` (staged, then jointly; see the module docstring).

    Parameters
    ----------
    trials : iterable of Trial
        Objects with ``t, x, v, f`` arrays (SI: s, m, m/s, N) and ``bag``, ``index``.
    prior : str, os.PathLike or LayeredParams, optional
        ``None``/``'auto'`` (the published case nearest to the staged estimates), a preset name
        of paper 001, a parameter file or a LayeredParams: gives ``K``, the fascia thickness,
        the tool, ``v_eps``, ``delta_back`` and the layer names.
    effects : Effects, optional
        Effects held in the model during the refinement (not fitted).
    fit_k : bool or 'auto', default 'auto'
        Estimate the cohesive stiffness ``K`` of every interface (``True``, starting from the
        rise of the drops), hold it at the prior (``False``; paper 001 fixed it), or
        ``'auto'``: estimate ``K_j`` where the recordings inform it, i.e. where freeing it in
        the joint refinement lowers the chi^2 by more than the BIC price of a parameter over
        the samples its interface touches (:class:`.layered_k.KEvidence`).
    fit_fascia : bool or 'auto', default 'auto'
        Estimate the fascia thickness ``h_f`` of an interface (``True``), hold it at the prior
        (``False``), or ``'auto'``: estimate it where the recordings inform it, i.e. where
        moving the step at which the next layer's indentation restarts (``h_f`` below the
        interface, inside the cohesive softening) to its best place lowers the squared
        residual of the samples the interface touches by more than the BIC price of a
        parameter (:class:`FasciaEvidence`). ``h_f`` sets the crack area
        ``A_c = pi d_minor h_f``, so ``sigma_mn`` and ``G_c`` move with it.
    progress : callable, optional
        ``progress(stage: str)`` for progress reporting.
    max_nfev : int, default 40
        Evaluation budget of the joint refinement.
    threads : int, default 2
        Trials simulated in parallel (the numba kernels release the GIL).
    exclude : iterable of float, default ()
        Depths (m) of drops not to take for interfaces (the diagnosis asks whether a drop is a
        structure inside a layer instead).

    Returns
    -------
    LayeredFit
        The fit: parameters (SI), specimen scales, standard errors, statistics, drops, notes.

    Raises
    ------
    ValueError
        With the reason when the data cannot be fitted (no trials, no contact, no puncture
        drop found, drops out of order).

    """
    say = progress or (lambda msg: None)
    trials = list(trials)
    if not trials:
        raise ValueError('no trials to fit: no insertion found in the bags')
    effects = effects.copy() if effects is not None else Effects()
    for tr in trials:
        if not np.any(np.asarray(tr.x) > 0):
            raise ValueError(f'{tr.bag} insertion {tr.index}: no contact found (depth never > 0)')
    prior_name, prior_p = resolve_prior(prior)
    template = prior_p if prior_p is not None else layered_preset(LAYERED_PRESETS[0])
    notes = []
    sigma_n = noise_level(trials)
    soft = template.tool_major_diameter
    say('puncture drops')
    per_trial, groups = _interfaces(trials, sigma_n, soft, exclude, notes)
    say('geometry')
    depths, thickness, x_end, names, k_prior = _layer_geometry(trials, groups, template, notes)
    say('moduli, cutting and friction (linear least squares); cohesive laws from the drops')
    thickness, laws, fascia_free, evidence = _moduli_and_fascia(
        trials, groups, template, depths, thickness, x_end, names, k_prior, sigma_n, fit_fascia,
        say)
    f_cut, mu, mu_f, sigma0, gc0, k_rise = laws
    n_j = len(groups)
    if prior_name == 'auto':
        prior_name = nearest_preset(mu, sigma0, gc0)
        template = layered_preset(prior_name)
        k_prior = [template.interface_K[min(j, template.n_interfaces - 1)] for j in range(n_j)]
        thickness = [thickness[j] if fascia_free[j]
                     else template.interface_thickness[min(j, template.n_interfaces - 1)]
                     for j in range(n_j)]
    k0 = [kr if fit_k is True and math.isfinite(kr) and kr > 0 else kp
          for kr, kp in zip(k_rise, k_prior)]
    staged = _params(template, depths, thickness, mu, k0, sigma0, gc0,
                     f_cut / template.tool_minor_diameter, mu_f, x_end, names)
    # --- 5. joint refinement
    ref, k_free, k_evidence = _joint(trials, staged, effects, fit_k, fascia_free, sigma_n,
                                     x_end, max_nfev, threads, notes, say)
    held = _held_reasons(prior_name, k_free, fascia_free, evidence, k_rise, k0, thickness,
                         k_evidence)
    out = _result(trials, ref, staged, prior_name, held, per_trial, k_rise, notes)
    out.k_evidence = k_evidence
    return out


def _joint(trials, staged, effects, fit_k, fascia_free, sigma_n, x_end, max_nfev, threads,
           notes, say):
    """
    Return stage 5, ``(refinement, k_free, k_evidence)``: the joint refinement from ``staged``.

    ``K`` held or free as ``fit_k`` of :func:`fit_layered` says; with ``'auto'``, freed where
    the recordings inform it (:func:`.layered_k.free_k_where_informed`).
    """
    say('joint refinement')
    k_all = fit_k is True
    ref = _refine_physical(trials, staged, effects, k_all, fascia_free, sigma_n, x_end,
                           max_nfev, threads, notes)
    k_free = [k_all] * staged.n_interfaces
    k_evidence = [KEvidence(kk) for kk in staged.interface_K]
    if fit_k == 'auto':
        say('cohesive stiffness K (freed where it beats the BIC price)')
        ref, k_free, k_evidence = free_k_where_informed(
            trials, ref, effects, fascia_free, sigma_n, x_end, max_nfev, threads, notes,
            staged.tool_major_diameter)
    return ref, k_free, k_evidence


def _noise_or_zero(sigma_n):
    """Return the noise SD ``sigma_n``, N, or 0 where it is not a positive number."""
    return sigma_n if math.isfinite(sigma_n) and sigma_n > 0 else 0.0


def _interfaces(trials, sigma_n, soft, exclude, notes):
    """
    Return stage 1: the drops of each trial and the groups of drops that are interfaces.

    Drops at the depths ``exclude`` (m) are not taken; ``notes`` are told the unconfirmed
    drops and the trials an interface has no drop in.

    :raises ValueError: when no trial has a puncture drop
    """
    per_trial = [find_drops(tr, sigma_n, softening_length=soft) for tr in trials]
    groups, other = match_drops(per_trial, len(trials))
    for z in exclude:
        gone = [g for g in groups
                if abs(float(np.median([d.x_onset for d in g.values()])) - z) < MATCH_TOL]
        groups = [g for g in groups if g not in gone]
        if gone:
            notes.append(f'drop at {z * 1e3:.2f} mm not taken for an interface (on request)')
    if not groups:
        thr = DROP_SD * sigma_n if math.isfinite(sigma_n) else float('nan')
        raise ValueError(
            'no puncture found: no force drop on the inserting stroke of any trial (a fall of '
            f'at least {DROP_SD:g} noise SDs = {thr:.3g} N and {DROP_FRACTION:.0%} of the force '
            f'range within {soft * 1e3:g} mm of a peak). The layered fit needs at least one '
            'layer transition: insert deeper, or use --model three_phase')
    for g in other:
        xs = ', '.join(f'{d.x_onset * 1e3:.2f} mm ({trials[k].bag} #{trials[k].index})'
                       for k, d in g.items())
        notes.append(f'unconfirmed drop (found in fewer than half of the trials), not used: {xs}')
    for j, g in enumerate(groups):
        missing = [k for k in range(len(trials)) if k not in g]
        if missing:
            notes.append(f'interface {j}: no drop found in trial(s) '
                         f'{", ".join(str(k) for k in missing)}')
    return per_trial, groups


def _layer_geometry(trials, groups, template, notes):
    """
    Return stage 2: ``(depths, thickness, x_end, names, k_prior)`` of the interfaces.

    The interface depths are the median drop onsets, m; the fascia thickness, the layer names
    and ``K`` come from ``template``; ``x_end`` is the deepest depth, m.

    :raises ValueError: when the interfaces are out of order or closer than a fascia
    """
    n_j = len(groups)
    n_l = n_j + 1
    depths = [float(np.median([d.x_onset for d in g.values()])) for g in groups]
    for j in range(1, n_j):
        if depths[j] <= depths[j - 1]:
            raise ValueError('puncture drops out of order: cannot build the layers')
    hf0 = template.interface_thickness[0] if template.n_interfaces else 1e-3
    thickness = [template.interface_thickness[j] if j < template.n_interfaces else hf0
                 for j in range(n_j)]
    for j in range(1, n_j):
        if depths[j] <= depths[j - 1] + thickness[j - 1]:
            raise ValueError(f'interfaces {j - 1} and {j} at {depths[j - 1] * 1e3:.2f} and '
                             f'{depths[j] * 1e3:.2f} mm are closer than the fascia thickness')
    x_end = max(float(np.max(tr.x)) for tr in trials)
    if template.n_layers >= n_l:
        x_end = max(x_end, template.layer_bottoms[n_l - 1])
    names = (list(template.layer_names[:n_l]) if template.n_layers >= n_l
             else [f'layer {i}' for i in range(n_l)])
    k_prior = [template.interface_K[j] if j < template.n_interfaces
               else template.interface_K[-1] for j in range(n_j)]
    has_retraction = any(np.any((np.asarray(tr.v) < 0) & (np.asarray(tr.x) > 1e-3))
                         for tr in trials)
    if not has_retraction:
        notes.append('no retraction in the data: the friction coefficient rests on the '
                     'post-puncture slopes alone (wedge and friction of the cavity pressure '
                     'are told apart only by their depth profiles)')
    return depths, thickness, x_end, names, k_prior


def _moduli_and_fascia(trials, groups, template, depths, thickness, x_end, names, k_prior,
                       sigma_n, fit_fascia, say):
    """
    Return stages 3 and 4 with the fascia: ``(thickness, laws, fascia_free, evidence)``.

    ``laws`` is what :func:`.layered_staged._moduli_and_laws` returns; where a fascia is
    estimated (``fit_fascia``, see :func:`fit_layered`) its thickness is profiled and the
    laws are estimated again with it. ``evidence[j]`` is :class:`FasciaEvidence` of interface
    ``j``: the step where the next layer restarts, and what the profile gains.
    """
    n_j = len(groups)
    n_l = n_j + 1
    soft = template.tool_major_diameter
    geo = _params(template, depths, thickness, [0.0] * n_l, k_prior, [1.0] * n_j,
                  [1.0] * n_j, 0.0, 0.0, x_end, names)
    laws = _moduli_and_laws(trials, groups, geo, soft)
    f_cut, mu, mu_f, sigma0, gc0, k_rise = laws
    first = _params(geo, depths, thickness, mu, k_prior, sigma0, gc0,
                    f_cut / geo.tool_minor_diameter, mu_f, x_end, names)
    steps = [first.stiffness_force(j, first.layer_thicknesses[j]) for j in range(n_j)]
    noise = _noise_or_zero(sigma_n)
    evidence = [FasciaEvidence(st, thickness[j]) for j, st in enumerate(steps)]
    if fit_fascia is False or not any(st > 0 for st in steps):
        return thickness, laws, [False] * n_j, evidence
    say('fascia thickness (profile over the step where the next layer restarts)')
    best, gain, touched = _profile_fascia(trials, first, x_end, soft,
                                          [st > 0 for st in steps])
    for j, ev in enumerate(evidence):
        ev.best, ev.touched = best[j], touched[j]
        ev.dchi2, ev.dchi2_res = (g / noise ** 2 if noise > 0 else math.inf for g in gain[j])
    if fit_fascia == 'auto':
        fascia_free = [ev.informed for ev in evidence]
    else:
        fascia_free = [True] * n_j
    if not any(fascia_free):
        return thickness, laws, fascia_free, evidence
    thickness = [best[j] if fascia_free[j] else thickness[j] for j in range(n_j)]
    geo = _params(template, depths, thickness, [0.0] * n_l, k_prior, [1.0] * n_j,
                  [1.0] * n_j, 0.0, 0.0, x_end, names)
    return thickness, _moduli_and_laws(trials, groups, geo, soft), fascia_free, evidence


@dataclass
class FasciaEvidence:
    """
    What the recordings say about one fascia thickness ``h_f`` (stage 4 of the fit).

    The model shows ``h_f`` as one feature: the step ``step`` (N, the held indentation of
    the layer above, ``8 mu_i I(h_i)``) at which the next layer's indentation restarts, ``h_f``
    below the interface. Moving a step of height ``S`` by ``d`` changes the force by ``S`` on
    the ``d / dx`` samples in between, so the data place it to about ``dx (sigma / S)^2``
    however small ``S`` is against the noise ``sigma``, if enough samples see it. The test is
    therefore a likelihood ratio over the ``touched`` samples of the interface's window, not
    a step height: the thickness is estimated when the profile's best place ``best`` beats
    the BIC price of one more parameter, ``ln(touched)`` noise variances of chi^2, either
    against the held value (``dchi2``: the data reject the prior) or against the best moved
    by the profile's 0.1 mm grid step either way (``dchi2_res``: the data place the fascia
    bottom to better than 0.1 mm, a tenth of paper 001's 1 mm, even where the prior is right).

    Attributes
    ----------
    step : float
        The step where the next layer restarts, N.
    start : float
        The thickness the profile started from (the prior's), m.
    best : float
        The profile's best thickness, m (``start`` when not profiled).
    dchi2 : float
        Squared residual at ``start`` less that at ``best``, in noise variances.
    dchi2_res : float
        Squared residual 0.1 mm either way of ``best`` (the less) less that at ``best``,
        in noise variances.
    touched : int
        Samples of the inserting strokes within the softening length below the interface.

    """

    step: float
    start: float
    best: float = float('nan')
    dchi2: float = 0.0
    dchi2_res: float = 0.0
    touched: int = 0

    @property
    def informed(self) -> bool:
        """Whether a profile gain beats the BIC price of a parameter, ``ln(touched)``."""
        return self.touched > 1 and max(self.dchi2, self.dchi2_res) > math.log(self.touched)


def _trial_fit(tr, fk, params, effects, s_k, r_k):
    f = np.asarray(tr.f)
    sim, terms = LayeredModel(params, effects, check=False).simulate_terms(tr.t, tr.x, tr.v)
    stroke = np.zeros(f.size, dtype=bool)
    stroke[inserting_stroke(tr)] = True
    out = {'overall': nrmsd(f, fk)}
    for i, name in enumerate(params.layer_names):
        m = stroke & (terms['layer'] == i)
        out[name] = nrmsd(f[m], fk[m]) if m.sum() > 2 else float('nan')
    m = (np.asarray(tr.v) < 0) & (np.asarray(tr.x) > 0)
    out['retraction'] = nrmsd(f[m], fk[m]) if m.sum() > 2 else float('nan')
    return TrialFit(tr.bag, tr.index, float(np.median(np.asarray(tr.v)[stroke]))
                    if stroke.any() else float(np.max(tr.v)), None, float(s_k), float(r_k),
                    out, f.size, fracture_force_scale=None, cutting_scale=None)


def _x_end(params):
    """Return the depth the last layer of ``params`` reaches, m."""
    return float(params.layer_tops[-1] + params.layer_thicknesses[-1])


def _result(trials, ref, staged, prior_name, held, drops, k_rise, notes):
    """Return the :class:`LayeredFit` of the refinement ``ref`` (see :func:`_refine`)."""
    all_f = np.concatenate([np.asarray(tr.f) for tr in trials])
    model_f = ref.resid + all_f
    tfits = []
    off = 0
    for k, tr in enumerate(trials):
        n = np.asarray(tr.t).size
        fk = model_f[off:off + n]
        off += n
        tfits.append(_trial_fit(tr, fk, ref.params.scaled(ref.s[k], ref.r[k]),
                                ref.trial_effects(k), ref.s[k], ref.r[k]))
    res = ref.res
    return LayeredFit(params=ref.params, effects=ref.effects, staged=staged,
                      prior_name=prior_name, free=ref.free, held=held, stderr=ref.stderr,
                      correl=ref.correl, trials=tfits, drops=drops, k_from_rise=k_rise,
                      nrmsd=nrmsd(all_f, model_f), noise_n=ref.sigma,
                      success=bool(res.success), message=str(res.message), nfev=int(res.nfev),
                      cost=float(res.cost), ndata=all_f.size, bic=ref.bic, notes=notes,
                      per_bag=ref.per_bag, bags=ref.bags)


def refine_layered(trials: Sequence[Trial], params: LayeredParams,
                   held: Mapping[str, str] | None = None, effects: Effects | None = None,
                   fit_effects: Sequence[str] = (), per_bag: Sequence[tuple[str, str]] = (),
                   start: LayeredFit | None = None, max_nfev: int = 20,
                   sigma: float | None = None, fit_model: bool = True,
                   anchor_scales: bool = True, threads: int = 2,
                   **_ignored: Any) -> LayeredFit:
    """
    Jointly refine a layered model, per-trial specimen scales and effect parameters.

    The same refinement as stage 5 of :func:`fit_layered`, from ``params`` instead of the
    staged values, with the parameters of the effects ``fit_effects`` estimated next to the
    model's (the diagnosis fits each candidate effect this way). Arguments as
    :func:`.three_phase_fit.refine`; ``held`` (a fit's ``held``) says whether ``K`` and each
    fascia thickness are estimated. Options of the three-phase refinement that have no layered
    counterpart (``tether``, ``tick``, ...) are accepted and ignored.

    Parameters
    ----------
    trials : sequence of Trial
        The trials (``t, x, v, f`` arrays, SI; ``bag``, ``index``).
    params : LayeredParams
        The starting model, SI.
    held : dict of str to str, optional
        A fit's ``held`` (``{flat name: reason}``): whether ``K`` and each fascia thickness
        are estimated.
    effects : Effects, optional
        Effects in the model (values used as starting values).
    fit_effects : sequence of str, default ()
        Names of effects whose parameters are estimated.
    per_bag : sequence of tuple, default ()
        ``(effect, parameter)`` pairs with one value per recording (bag).
    start : LayeredFit, optional
        A previous fit to warm-start the scales (and per-bag values, notes, drops).
    max_nfev : int, default 20
        Evaluation budget of the refinement.
    sigma : float, optional
        Force noise the residual is divided by, N (default: from free space,
        :func:`.three_phase_fit.noise_level`).
    fit_model : bool, default True
        False keeps the model coefficients at ``params`` (fit only the rest).
    anchor_scales : bool, default True
        Pin the geometric means of the specimen scales to 1.
    threads : int, default 2
        Trials simulated in parallel (the numba kernels release the GIL).
    **_ignored : Any
        Options of the three-phase refinement without a layered counterpart.

    Returns
    -------
    LayeredFit
        The refined fit.

    """
    held = dict(held or {})
    effects = effects.copy() if effects is not None else Effects()
    fit_k = [f'interface_K[{j}]' not in held for j in range(params.n_interfaces)]
    fascia_free = [f'interface_thickness[{j}]' not in held
                   for j in range(params.n_interfaces)]
    if sigma is None:
        sigma = noise_level(trials)
    notes = list(getattr(start, 'notes', []))
    ref = _refine_physical(trials, params, effects, fit_k, fascia_free, sigma, _x_end(params),
                           max_nfev, threads, notes, fit_model=fit_model,
                           fit_effects=tuple(fit_effects), per_bag=tuple(per_bag), start=start,
                           anchor_scales=anchor_scales)
    out = _result(trials, ref, params, getattr(start, 'prior_name', ''), held,
                  getattr(start, 'drops', []), getattr(start, 'k_from_rise', []), notes)
    out.k_evidence = list(getattr(start, 'k_evidence', []) or [])
    return out


__all__ = ['Drop', 'find_drops', 'fit_layered', 'inserting_stroke', 'LayeredFit',
           'match_drops', 'nearest_preset', 'refine_layered', 'resolve_prior']
