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
How a candidate effect is scored against the fit without it: the gates of a finding.

A candidate is a finding only when the BIC (:func:`criterion`) drops by more than 10, its size
excludes "no effect" (a size parameter's interval, :func:`_strength`, or the force it makes,
:func:`_size_z`), a quarter or more of the excess residual where it acts goes
(:func:`region_gain`) and it explains a located region (:func:`explained_regions`);
:func:`passes_gates` says all of it at once.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
import math
from typing import Optional, Sequence, TYPE_CHECKING

import numpy as np

from . import candidates as cand
from .regions import label_samples
from ..identify.per_recording import bounds_of
from ..identify.three_phase_fit import nrmsd
from ..model.effects import SPECS, TIED_LOWER

if TYPE_CHECKING:   # names for the annotations only
    from ..bag.trials import Trial
    from ..identify.per_recording import FitResult as Fit
    from ..model.base import Simulation


@dataclass
class Candidate:
    """
    One candidate effect fitted jointly with the base model.

    Attributes
    ----------
    name : str
        The effect.
    fit : object
        Its joint fit with the base model.
    delta_bic : float
        Its :func:`criterion` less that of the fit without it (``ref``).
    where : list of numpy.ndarray
        Boolean mask per trial: the samples where it acts.
    region_gain : float
        Share of the excess residual removed where it acts (:func:`region_gain`).
    interval_ok : bool
        Its size excludes "no effect".
    z_strength : float
        The z-score of its size against "no effect".
    params : dict
        Its fitted parameters.
    explained : dict
        Located region -> fraction of its excess removed.
    collinear : tuple
        ``(effect param, model param, correlation)`` of the strongest such pair, or empty.
    ref : object
        The fit without it, scored against.
    heldout_before, heldout_after : float
        The held-out NRMSD over its region without and with it (NaN until held out).
    confidence : float
        Its confidence, 0 to 1.
    unphysical : str
        Why it breaks its SPEC condition (:func:`unphysical`), or ''.
    free_worse : float
        Free-region SSE added / its excess (:func:`free_worsening`).
    blind : bool
        No located region was significant.
    heldout_z : float
        Held-out SSE gain / its noise SD (:func:`heldout_z`; NaN until held out).
    faint : bool
        Its region lies in no scored fold.

    """

    name: str
    fit: object
    delta_bic: float
    where: list          # boolean mask per trial
    region_gain: float   # share of the excess residual removed where it acts (region_gain)
    interval_ok: bool
    z_strength: float
    params: dict = field(default_factory=dict)
    explained: dict = field(default_factory=dict)   # located region -> fraction of excess removed
    collinear: tuple = ()                            # (effect param, model param, correlation)
    ref: object = None                               # the fit without it, scored against
    heldout_before: float = float('nan')
    heldout_after: float = float('nan')
    confidence: float = 0.0
    unphysical: str = ''                             # why it breaks its SPEC condition
    free_worse: float = 0.0                          # free-region SSE added / its excess
    blind: bool = False                              # no located region was significant
    heldout_z: float = float('nan')                  # held-out SSE gain / its noise SD
    faint: bool = False                              # its region lies in no scored fold


def effect_mask(fit, name, trials, sigma):
    """Return the samples where the fitted effect changes the predicted force by over the noise."""
    with_e = fit.predict(trials)
    without_sims = fit.without(name).predict(trials)
    masks = []
    for a, b in zip(with_e, without_sims):
        d = np.abs(a.force - b.force)
        masks.append(d > max(0.5 * sigma, 0.05 * float(d.max()) if d.size else 0.0))
    return masks


def _strength(fit, name):
    """Return the z-score of the effect size against "no effect" (largest over its params)."""
    spec = SPECS[name]
    best = 0.0
    for key in cand.strength_params(name):
        val = fit.effects[name][key]
        se = fit.stderr.get(f'{name}.{key}', float('nan'))
        if not math.isfinite(se) or se <= 0:
            continue
        neutral = spec.neutral.get(key)
        if neutral is None:        # tool compliance: no effect is k_t -> infinity
            z = abs(val) / se
        else:
            z = abs(val - neutral) / se
        best = max(best, z)
    return best


def _size_z(trials, fit, name):
    """
    Return the z-score of the size of effect ``name``'s force against "no effect".

    The size is the RMS over all samples of what the effect adds to the prediction; its
    standard error comes by the delta method from the joint covariance of the effect's global
    parameters (standard errors and correlations of the fit). When two parameters trade off,
    each alone can be loose while the force they make together is not: shaft friction fitted
    with ``v_s`` above every speed leaves only ``c_f / v_s`` identified.
    """
    keys = [q.name for q in SPECS[name].params
            if math.isfinite(fit.stderr.get(f'{name}.{q.name}', float('nan')))
            and fit.stderr[f'{name}.{q.name}'] > 0]
    if not keys:
        return 0.0
    off = [sim.force for sim in fit.without(name).predict(trials)]

    def size(f):
        d = np.concatenate([sim.force - o for sim, o in zip(f.predict(trials), off)])
        return float(np.sqrt(np.mean(d * d))) if d.size else 0.0

    g0 = size(fit)
    if not g0 > 0:
        return 0.0
    grad, se = [], []
    for key in keys:
        lo, hi = bounds_of((name, key))
        val = fit.effects[name][key]
        h = 1e-2 * max(abs(val), 1e-3 * (hi - lo))
        if val + h > hi:
            h = -h
        moved = replace(fit, effects=fit.effects.copy().add(name, **{key: val + h}))
        grad.append((size(moved) - g0) / h)
        se.append(fit.stderr[f'{name}.{key}'])
    grad, se = np.array(grad), np.array(se)
    corr = np.eye(len(keys))
    for a in range(len(keys)):
        for b in range(a + 1, len(keys)):
            ka, kb = f'{name}.{keys[a]}', f'{name}.{keys[b]}'
            c = fit.correl.get((ka, kb), fit.correl.get((kb, ka), 0.0))
            corr[a, b] = corr[b, a] = c
    var = float((grad * se) @ corr @ (grad * se))
    return g0 / math.sqrt(var) if var > 0 else 0.0


def _n_free(fit):
    """Return the number of estimated coefficients of ``fit`` (model and effect ones)."""
    return len(fit.free) + sum(1 for k in fit.stderr if k.split('.')[0] in SPECS)


def criterion(fit: Fit) -> float:
    """
    Return the BIC of ``fit`` under the likelihood the fit maximises.

    The joint fit minimises a soft-L1 loss of the residuals in units of the estimated noise
    (robust to a fracture sample placed one sample off); with the noise fixed, twice that
    cost is the -2 log-likelihood, so ``2 cost + k ln n`` is the matching BIC. Comparing a
    robust fit by the Gaussian SSE instead ranks fits by a criterion they did not minimise.

    Parameters
    ----------
    fit : Fit
        The fit (its ``cost``, ``ndata`` and free parameters).

    Returns
    -------
    float
        ``2 cost + k ln n``.

    """
    return 2.0 * float(fit.cost) + _n_free(fit) * math.log(max(int(fit.ndata), 2))


def _collinear(fit, name):
    """Return (effect parameter, model parameter, correlation) of the strongest such pair."""
    best = ()
    for (a, b), c in fit.correl.items():
        for mine, other in ((a, b), (b, a)):
            if mine.startswith(name + '.') and other.split('.')[0] not in SPECS \
                    and not other.startswith(('stiffness_scale', 'fracture_scale')):
                if not best or abs(c) > abs(best[2]):
                    best = (mine, other, float(c))
    return best


def sse(trials, sims, masks):
    return sum(float(np.sum((tr.f[m] - s.force[m]) ** 2)) for tr, s, m in
               zip(trials, sims, masks))


def region_gain(trials: Sequence[Trial], before: Sequence[Simulation],
                after: Sequence[Simulation], masks: Sequence[np.ndarray], sigma: float) -> float:
    """
    Return the share of the excess residual that ``after`` removes from ``before`` in ``masks``.

    The excess is the residual sum of squares above the noise floor ``n sigma^2``, floored at
    three standard deviations of that floor (``3 sqrt(2 n) sigma^2``) so that a clean region
    gives no share to claim. Measured against the whole SSE instead, an effect at the size
    of the noise could never pass a gate: a 1 N bias drift under 1 N noise removes 68 % of
    its excess but only 16 % of the SSE. Never above 1.

    Parameters
    ----------
    trials : sequence of Trial
        The insertions (``f`` N).
    before, after : sequence of Simulation
        The predictions per trial (``force``, N) without and with the change.
    masks : sequence of numpy.ndarray
        Boolean mask per trial: the samples summed.
    sigma : float
        The force noise, N.

    Returns
    -------
    float
        The share; 0 when the masks are empty.

    """
    b, a = sse(trials, before, masks), sse(trials, after, masks)
    n = sum(int(np.count_nonzero(m)) for m in masks)
    if n == 0:
        return 0.0
    excess = max(b - n * sigma ** 2, 3.0 * math.sqrt(2.0 * n) * sigma ** 2)
    return min((b - a) / excess, 1.0)


#: the held-out z a candidate found with no region significant must pass (:func:`proven`)
HELDOUT_Z = 3.0


def heldout_z(trials: Sequence[Trial], before: Sequence[Optional[np.ndarray]],
              after: Sequence[Optional[np.ndarray]], masks: Sequence[np.ndarray],
              sigma: float) -> float:
    """
    Return the held-out prediction error's gain of ``after`` over ``before`` in noise SDs.

    ``before`` and ``after`` are held-out predictions (an array or None per trial): each
    trial's predicted by fits it took no part in, so the noise ``e`` (SD ``sigma``) of its
    samples is independent of the change ``d = after - before``. The gain
    ``G = sum((f - before)^2 - (f - after)^2) = sum(2 r d - d^2)`` over ``masks``, with
    ``r = f - before``, then has noise SD ``2 sigma ||d||`` and, when the change only fits
    noise elsewhere, a mean of ``-||d||^2`` (a paired test of prediction errors). Return
    ``G / (2 sigma ||d||)``; 0 when nothing changes. Samples where a prediction is NaN (a
    fold held out of contact only) are left out.

    Parameters
    ----------
    trials : sequence of Trial
        The insertions (``f`` N).
    before, after : sequence of numpy.ndarray or None
        The held-out predicted force per trial, N, without and with the change.
    masks : sequence of numpy.ndarray
        Boolean mask per trial: the samples summed.
    sigma : float
        The force noise, N.

    Returns
    -------
    float
        ``G / (2 sigma ||d||)``, dimensionless.

    """
    gain = spread = 0.0
    for tr, pb, pa, m in zip(trials, before, after, masks):
        if pb is None or pa is None:
            continue
        m = m & np.isfinite(pb) & np.isfinite(pa)
        if not m.any():
            continue
        gain += float(np.sum((tr.f[m] - pb[m]) ** 2) - np.sum((tr.f[m] - pa[m]) ** 2))
        spread += float(np.sum((pa[m] - pb[m]) ** 2))
    return gain / (2.0 * sigma * math.sqrt(spread)) if spread > 0 else 0.0


def proven(c: Candidate) -> bool:
    """
    Return True when candidate ``c``'s held-out proof holds.

    Its held-out NRMSD over its region lower by more than 2 %; for a candidate found with no region
    significant (``c.blind``, an effect whose change of each sample is well under the noise, so an
    NRMSD moves by less than 1 %), a held-out gain of :data:`HELDOUT_Z` noise SDs or more
    (:func:`heldout_z`); the same for one whose region lies only in folds the NRMSD does not
    score (``c.faint``, :func:`faint_masks`).

    Parameters
    ----------
    c : Candidate
        The candidate, held out.

    Returns
    -------
    bool
        Whether the proof holds.

    """
    if c.blind or c.faint:
        return c.heldout_z >= HELDOUT_Z
    return c.heldout_after < 0.98 * c.heldout_before


def faint_masks(trials: Sequence[Trial], fit: Fit, ref: Fit) -> list:
    """
    Return, per trial, where ``fit`` changes ``ref``'s prediction by 5 % of its largest or more.

    A blind candidate's region (:func:`score_candidate`), and the region a candidate is held
    out on when the samples it changes by half the noise lie only in folds the NRMSD does not
    score (a slow branch over the noise at the fastest insertion alone, under it at the others).

    Parameters
    ----------
    trials : sequence of Trial
        The insertions predicted.
    fit : Fit
        The fit with the candidate.
    ref : Fit
        The fit it is compared with.

    Returns
    -------
    list of numpy.ndarray
        Boolean mask per trial.

    """
    return _changed(fit.predict(trials), ref.predict(trials))


def _changed(fit_sims, ref_sims, floor=0.0):
    """Return, per trial, where the two predictions differ by ``floor`` and 5 % of the most."""
    out = []
    for a, b in zip(fit_sims, ref_sims):
        d = np.abs(a.force - b.force)
        out.append(d > max(floor, 0.05 * float(d.max()) if d.size else 0.0))
    return out


def nrmsd_masked(trials: Sequence[Trial], preds: Sequence[Optional[np.ndarray]],
                 masks: Sequence[np.ndarray]) -> float:
    """
    Return the NRMSD of predictions ``preds`` over the samples of ``masks``.

    Parameters
    ----------
    trials : sequence of Trial
        The insertions (``f`` N).
    preds : sequence of numpy.ndarray or None
        The predicted force per trial, N; a trial whose prediction is None is left out.
    masks : sequence of numpy.ndarray
        Boolean mask per trial: the samples compared.

    Returns
    -------
    float
        The NRMSD (:func:`..identify.three_phase_fit.nrmsd`) of the samples pooled; NaN when
        every prediction is None.

    """
    use = [k for k, pr in enumerate(preds) if pr is not None]
    if not use:
        return float('nan')
    f = np.concatenate([trials[k].f[masks[k]] for k in use])
    p = np.concatenate([preds[k][masks[k]] for k in use])
    return nrmsd(f, p)


def explained_regions(trials, before, after, masks, labels, located, sigma, touch=3):
    """
    Return {region: fraction of its excess residual removed} for each significant region.

    Only the located significant regions that the effect touches (on ``touch`` samples or
    more) are scored; a sparse effect (a tool mass at each start and stop) acts on a few per
    cent of a region and can still be all of its structure. The excess is the residual sum of
    squares above the noise floor ``n sigma^2``, or what the region's strongest one-signal
    regression explains when that is more; an effect that explains a region removes most of
    it, a term that only fits one wiggle of a larger pattern removes little.
    """
    out = {}
    for reg in located:
        if not reg.significant:
            continue
        n = hit = 0
        sse_b = sse_a = 0.0
        for tr, sb, sa, lab, m in zip(trials, before, after, labels, masks):
            inside = lab == reg.region
            n += int(inside.sum())
            hit += int((inside & m).sum())
            sse_b += float(np.sum((tr.f[inside] - sb.force[inside]) ** 2))
            sse_a += float(np.sum((tr.f[inside] - sa.force[inside]) ** 2))
        # a structured region's excess is at least what its best one-signal regression
        # explains (sparse pulses, a tool mass at every start and stop, leave the RMS near
        # the noise): z^2 sigma^2
        z = max((abs(v) for v in reg.descriptors.get('structure_z', {}).values()), default=0.0)
        excess = max(sse_b - n * sigma ** 2, z * z * sigma ** 2 if z > 8.0 else 0.0)
        if n == 0 or hit < touch or excess <= 0:
            continue
        out[reg.region] = (sse_b - sse_a) / excess
    return out


def score_candidate(trials, fit, ref, name, sigma, labels, located):
    """Return the :class:`Candidate` of effect ``name`` (fit) against the fit without it."""
    ref_sims, fit_sims = ref.predict(trials), fit.predict(trials)
    # where it shows: where the effect itself changes the prediction, and where the fit
    # with it differs from the fit without it (an offset or a compliance re-expands F_S, so
    # switching the effect off alone is no measure of where it acts)
    # (a weak effect, found with no region significant, changes each sample by far less than
    # the noise: its region is where its change is 5 % of its largest or more)
    blind = not any(r.significant for r in located)
    masks = [m | c for m, c in zip(effect_mask(fit, name, trials, sigma),
                                   _changed(fit_sims, ref_sims, 0.0 if blind else 0.5 * sigma))]
    z = _strength(fit, name)
    if z <= 2.0 and len(SPECS[name].params) > 1:
        z = max(z, _size_z(trials, fit, name))
    c = Candidate(name, fit, criterion(fit) - criterion(ref), masks,
                  region_gain(trials, ref_sims, fit_sims, masks, sigma), z > 2.0, z,
                  dict(fit.effects[name]),
                  explained_regions(trials, ref_sims, fit_sims, masks, labels, located, sigma))
    c.collinear = _collinear(fit, name)
    c.ref = ref
    c.blind = blind
    c.unphysical = unphysical(name, fit)
    if SPECS[name].measurement:
        c.free_worse = free_worsening(trials, ref_sims, fit_sims, labels, sigma)
    return c


def free_worsening(trials: Sequence[Trial], before: Sequence[Simulation],
                   after: Sequence[Simulation], labels: Sequence[np.ndarray], sigma: float,
                   floor: float = 0.1) -> float:
    """
    Return how much a fit adds to the free region's residual, in units of that region's excess.

    The excess is its SSE above ``n sigma^2``, at least ``floor n sigma^2``: 0 when it adds
    nothing.

    Parameters
    ----------
    trials : sequence of Trial
        The insertions (``f`` N).
    before, after : sequence of Simulation
        The predictions per trial (``force``, N) without and with the fit's change.
    labels : sequence of numpy.ndarray
        The region label of each sample per trial (:func:`.regions.label_samples`); the free
        region is ``'free'``.
    sigma : float
        The force noise, N.
    floor : float, default 0.1
        The least excess, in units of ``n sigma^2``.

    Returns
    -------
    float
        The SSE added over the free region (negative when removed) / its excess; 0 when no
        sample is free.

    """
    n = 0
    sse_b = sse_a = 0.0
    for tr, sb, sa, lab in zip(trials, before, after, labels):
        m = lab == 'free'
        n += int(m.sum())
        sse_b += float(np.sum((tr.f[m] - sb.force[m]) ** 2))
        sse_a += float(np.sum((tr.f[m] - sa.force[m]) ** 2))
    if n == 0:
        return 0.0
    return (sse_a - sse_b) / max(sse_b - n * sigma ** 2, floor * n * sigma ** 2)


#: How many standard errors below its SPEC bound an effect parameter must lie to break it
#: (:func:`unphysical`): a bound is a condition on the physics, the estimate carries its
#: uncertainty, and an estimate within it of the bound is consistent with the condition.
TIED_Z = 2.0


def unphysical(name: str, fit: Fit) -> str:
    """
    Return why the fitted effect breaks a condition SPEC section 4 sets on it, or ''.

    The conditions are :data:`..model.effects.TIED_LOWER`: ``slow_relaxation`` is a second
    Maxwell branch with ``tau2 >= 10 tau_s``; one as fast as the first is the tissue's own
    branch refitted beside a first one pushed to a time no sample resolves (a drag growing with
    the speed squared took that pair: K2 8.4e4 N/m, tau2 16 ms), not a slow relaxation. (Held
    as a bound inside the joint fit instead, the same drag ends on it, tau2 at 10 tau_s, and so
    does a true relaxation fitted beside a friction left out: no sign tells them apart.)

    The condition is broken when the estimate lies below the bound (at the base parameter's
    estimate) by more than :data:`TIED_Z` of its own standard errors: a true branch just above
    the bound, fitted with noise, lands below it half the time (tau2 0.27 +- 0.03 s for a
    bound of 0.30 s beside a friction: 0.31 s in truth). The base parameter's uncertainty does
    not widen it: the drag's pair pushes the tissue's own branch to a time no sample resolves
    (tau_s 4.7 +- 2.1 ms beside tau2 16.4 +- 1.7 ms), which would excuse any branch.

    Parameters
    ----------
    name : str
        The effect.
    fit : Fit
        The fit holding it (its ``effects``, ``params`` and ``stderr``).

    Returns
    -------
    str
        The broken condition in words, or '' when none is.

    """
    stderr = getattr(fit, 'stderr', {}) or {}
    for (effect, key), (base, factor) in TIED_LOWER.items():
        value = fit.effects[name].get(key) if effect == name else None
        ref = getattr(fit.params, base, None)
        if value is None or ref is None or value >= factor * ref:
            continue
        se = _finite(stderr.get(f'{name}.{key}'))
        if value < factor * ref - TIED_Z * se:
            return (f'{key} {value:.3g} is under {factor:g} {base} ({ref:.3g}; SPEC section 4)'
                    + (f' by {(factor * ref - value) / se:.1f} SE' if se > 0 else '')
                    + ": a branch as fast as the tissue's own")
    return ''


def _finite(x):
    """Return ``x`` as a float, 0 when it is missing or not finite."""
    try:
        x = float(x)
    except (TypeError, ValueError):
        return 0.0
    return x if math.isfinite(x) else 0.0


#: A sensor-side effect may add to the out-of-contact residual at most this share of that
#: region's excess (:func:`free_worsening`, the excess floored at 0.1 n sigma^2, so a clean free
#: region is judged too): out of contact the model force is zero and the reading is the sensor's
#: alone, where such an effect shows plainest, so one that fits a region in contact by making
#: the free region worse (a bias drift that took a drag's pull in retraction and made the free
#: residual 29 times its excess worse) is contradicted there. (Tissue-side effects reshape the
#: fit around a fracture, a region of a few samples whose excess is one sample's timing.)
WORSE_LIMIT = 1.0


def passes_gates(c: Candidate) -> bool:
    """
    Return True when candidate ``c`` passes the in-sample gates of a finding.

    Within its SPEC condition (:func:`unphysical`), BIC lower by more than 10, the size
    parameter's interval excludes "no effect", a quarter
    of the excess residual where the effect acts goes, and it explains a located region (half
    of that region's excess residual or more): a bump fitted to one wiggle of a ripple does
    not; and a sensor-side effect adds no more than its excess to the free region's residual
    (:data:`WORSE_LIMIT`). A candidate screened with no region significant (``c.blind``: the
    effect is weaker than the variance test sees, which its own likelihood can still show)
    has no region to explain: the BIC, interval, SPEC and free-region gates hold, and its
    held-out proof is the paired test of :func:`proven`.

    Parameters
    ----------
    c : Candidate
        The scored candidate.

    Returns
    -------
    bool
        Whether it passes them all.

    """
    if c.blind:
        return (not c.unphysical and c.delta_bic < -10 and c.interval_ok
                and any(m.any() for m in c.where) and c.free_worse <= WORSE_LIMIT)
    return (not c.unphysical and c.delta_bic < -10 and c.interval_ok and c.region_gain > 0.25
            and any(m.any() for m in c.where)
            and max(c.explained.values(), default=0.0) >= 0.5
            and c.free_worse <= WORSE_LIMIT)


#: Two candidates that pass every gate explain a residual alike when their region gains are
#: within this ratio of each other and their corrections of the force this similar (cosine).
ALIKE = 0.9


def correction_similarity(trials, a, b, masks):
    """
    Return the cosine similarity of candidates ``a``'s and ``b``'s corrections of the force.

    The corrections are each one's fit minus the fit it was scored against, over ``masks`` (a
    boolean mask per trial): 1 when two effects make the same correction, uncentred (a constant
    offset and a ramp from zero are 0.87 alike over one span, not 0).
    """
    da, db = [], []
    for sa, ra, sb, rb, m in zip(a.fit.predict(trials), a.ref.predict(trials),
                                 b.fit.predict(trials), b.ref.predict(trials), masks):
        da.append(sa.force[m] - ra.force[m])
        db.append(sb.force[m] - rb.force[m])
    da, db = np.concatenate(da), np.concatenate(db)
    den = float(np.linalg.norm(da) * np.linalg.norm(db))
    return float(da @ db) / den if den > 0 else 0.0


def alike(trials, c, other):
    """
    Return the similarity of ``c``'s and ``other``'s corrections when they are alike, else None.

    Alike: the two candidates of different effects explain the residual alike (:data:`ALIKE`:
    region gains within 10 %, corrections 0.9 alike or more over where either acts); which one
    the data would name then depends on the fit's path. Gains are capped at 1: two capped ones are
    within 10 % and the corrections decide.
    """
    if other.name == c.name or \
            min(c.region_gain, other.region_gain) < ALIKE * max(c.region_gain, other.region_gain):
        return None
    masks = [m | n for m, n in zip(c.where, other.where)]
    r = correction_similarity(trials, c, other, masks)
    return r if r >= ALIKE else None


def where_of(trials, sims, masks):
    phases = set()
    xs = []
    for tr, sim, m in zip(trials, sims, masks):
        if not m.any():
            continue
        lab = label_samples(tr, sim)
        phases.update(str(v) for v in np.unique(lab[m]))
        xs.append(tr.x[m])
    order = ['free', 'contact', 'deformation', 'fracture', 'cutting', 'hold', 'retract']
    where = {'phases': [p for p in order if p in phases]}
    if xs:
        x = np.concatenate(xs)
        where['depth_m'] = [float(x.min()), float(x.max())]
    return where
