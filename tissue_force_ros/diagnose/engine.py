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
The diagnosis: baseline fit, locate, candidates fitted jointly, held-out proof, verdict.

1. Fit the base model (per-trial specimen scales included, so variability is not an effect).
2. Locate significant, structured residual by region (:mod:`.regions`).
3. Each effect of the library is simulated inside the model and fitted jointly with the base
   parameters from several starts (:mod:`.candidates`, :mod:`.selection`); it is a finding
   only when the BIC drops, its size (a size parameter's interval, or the force it makes)
   excludes "no effect", it explains its own region (a quarter or more of the excess residual
   there goes; :mod:`.scoring`) and the leave-one-insertion-out held-out NRMSD over that region
   improves; and no candidate of another effect explains the residual alike (then the
   recordings cannot tell the two apart and neither is named; :func:`.scoring.alike`).
   Effects are added by forward selection and re-checked by removal.
4. ``confidence`` is calibrated on resampled clean sets (:mod:`.calibration`): recordings
   simulated from the selected model without the effect (same motions, the estimated noise
   and specimen spread) give the null distribution of the region gain; the confidence is the
   normal probability of the observed gain against that null (see docs/diagnose.md).
5. Structured residual left over is reported as unexplained, never forced onto a name.

What differs between the models (baseline fit, joint refinement, held-out folds) is the
backend's (:class:`.backend.Backend`; :mod:`.three_phase`, :mod:`.layered`), found by the
model's name in :mod:`.registry`.
"""

from __future__ import annotations

from functools import partial
import math
import os
from types import SimpleNamespace
from typing import Any, Callable, Iterable, Optional, Sequence, TYPE_CHECKING

import numpy as np

from . import candidates as cand
from . import mapping
from .backend import say
from .calibration import confidence_of, null_gains
from .depth_lines import depth_line, REGIONS as LINE_REGIONS
from .failures import collected, NUMERICAL, record_failure
from .heldout import predictions
from .pairs import pair_of
from .regions import located_of
from .registry import backend
from .scoring import alike, criterion, faint_masks, heldout_z, nrmsd_masked, passes_gates, \
    proven, score_candidate, where_of
from .selection import joint_best, joint_candidate, joint_starts, k_effect, refit_without, \
    screen_candidate, screen_fits
from ..identify import blas
from ..model.effects import BUILTIN_EFFECTS, effect_names, effect_object, SPECS
from ..progress import delta_bic, effect_values, evidence, explained, percent, step

if TYPE_CHECKING:   # names for the annotations only
    from .scoring import Candidate
    from ..bag.trials import Trial
    from ..identify.per_recording import FitResult as Fit

SCHEMA = 'tissue_force.diagnosis/1'
#: the effect that is the depth origin (a contact offset, :attr:`..model.effects.Effect.
#: origin_param`): fitted with the baseline when the entry point was estimated
ORIGIN = next(e for e in BUILTIN_EFFECTS if e.origin_param)


def noise_of(trials: Sequence[Trial], fit: Fit) -> float:
    """
    Return the force noise, N: the fit's free-space estimate, else from the residual itself.

    Without samples out of contact (a recording that starts on the surface) the noise is the
    robust spread of the residual's first differences over 2 (a model misfit changes slowly
    from sample to sample, the noise does not).

    Parameters
    ----------
    trials : sequence of Trial
        The insertions (``x`` m, ``f`` N).
    fit : Fit
        The fit (its ``noise_n``, N, and its predictions).

    Returns
    -------
    float
        The noise SD, N: ``fit.noise_n`` when some insertion has more than 10 samples over
        0.1 mm short of the surface (``x < -1e-4`` m) and it is finite and positive, else the
        residual's estimate (``fit.noise_n`` when that is not finite and positive).

    """
    if any(int(np.sum(tr.x < -1e-4)) > 10 for tr in trials) and math.isfinite(fit.noise_n) \
            and fit.noise_n > 0:
        return float(fit.noise_n)
    d = np.concatenate([np.diff(tr.f - sim.force) / math.sqrt(2.0)
                        for tr, sim in zip(trials, fit.predict(trials)) if tr.t.size > 2])
    sigma = float(1.4826 * np.median(np.abs(d - np.median(d)))) if d.size else float('nan')
    return sigma if math.isfinite(sigma) and sigma > 0 else float(fit.noise_n)


def origin_fit(be, trials, base, sigma, max_nfev):
    """
    Return the baseline with the depth origin fitted (a contact offset ``x0``), or None.

    The joint fit from the baseline, then, if better, the joint fit from a staged fit redone
    in the depth the tissue sees (``x - x0``): with the origin at the force onset (no setup
    record) the baseline mimics the force already there at depth zero with a fast viscous
    branch (K1 25x too stiff, tau_s 25x too short), a valley the joint fit does not leave.
    (Tried for tissue motion too: the in-sample fit gained, A 0.155 mm for 0.2 instead of
    0.086, but the held-out NRMSD doubled.)
    """
    name = ORIGIN.name
    p = screen_candidate(be, trials, base, [], name, sigma)
    if p is None:
        return None
    fit = joint_candidate(be, trials, p, [], name, sigma, max_nfev)
    x0 = fit.effects[name][ORIGIN.origin_param]
    moved = []
    for tr in trials:
        moved.append(SimpleNamespace(**vars(tr)))
        moved[-1].x = tr.x - x0
    try:
        staged = be.baseline(moved)
    except ValueError:
        return fit
    again = be.refine(trials, staged.params, staged.held, fit.effects,
                      fit_effects=[name], start=staged, max_nfev=max_nfev,
                      sigma=sigma)
    again = be.settle(trials, again, [name], [], sigma, max_nfev)
    return again if again.cost < fit.cost else fit


def origin_estimated(trials):
    """Return True when a trial's entry point was estimated (no setup record, no option)."""
    from ..identify.entry import estimated_entry
    return any(estimated_entry(tr) for tr in trials)


def _candidates_round(be, trials, names, current, chosen, sigma, labels, located, max_nfev,
                      progress):
    """
    Return (current, candidates) of one round of forward selection.

    ``current`` refitted with the round's budget and no new effect (candidates are compared
    with it, so none is credited with what more iterations alone give); every effect not yet
    chosen screened, and those the screening favours fitted jointly and scored
    (:class:`.scoring.Candidate`).
    """
    null = be.refine(trials, current.params, current.held, current.effects,
                     fit_effects=chosen, per_bag=cand.per_recording_of(chosen), start=current,
                     max_nfev=max_nfev, sigma=sigma)
    if null.cost < current.cost:
        current = null
    n_bags = len({str(tr.bag) for tr in trials})
    n_data = sum(tr.t.size for tr in trials)
    # the screening's null: the same brief refit of the specimen scales without a new
    # effect (the scales alone gain a little, which no candidate may claim)
    null_p = be.refine(trials, current.params, current.held, current.effects,
                       fit_effects=chosen, per_bag=cand.per_recording_of(chosen), fit_model=False,
                       start=current, max_nfev=6, sigma=sigma)
    floor = min(null_p.cost, current.cost)
    screened = []
    todo = [n for n in names if n not in chosen]
    # one task per effect with a cluster (:mod:`.mapping`), consumed in this order
    mapped = mapping.current()(partial(_screened, be, trials, current, chosen, sigma), todo)
    for name, tries in zip(todo, mapped):
        if isinstance(tries, NUMERICAL):
            record_failure('screening', name, tries, progress)
            continue
        if not tries:
            continue
        p = tries[0]
        score = 2.0 * (p.cost - floor) + k_effect(name, n_bags) * math.log(n_data)
        say(progress, step('screening', names.index(name) + 1, len(names), f'{name}, '
                           f'{delta_bic(score)}; {effect_values(name, p.effects[name])}'))
        screened.append((score, name, joint_starts(tries, name)))
    # the joint fit for every candidate the screening favours (at most five) and for at
    # least three: an effect collinear with base parameters (a contact offset with the
    # stiffness cubic) can gain only once those move with it; so the depth remaps always
    # get one (with the base held, a right compliance screens at dBIC +1e5)
    screened.sort(key=lambda item: item[0])
    joint = [item for item in screened if item[0] < -10][:5]
    if any(r.significant for r in located):
        joint += [item for item in screened if item not in joint][:max(0, 3 - len(joint))]
        joint += [item for item in screened if item not in joint
                  and effect_object(item[1]).static_remap]
    # (with no region significant, only what the screening favours: an effect below the
    # variance test shows in its own likelihood or not at all)
    scored = []
    mapped = mapping.current()(partial(_joint_scored, be, trials, current, chosen, sigma,
                                       labels, located, max_nfev),
                               [(i == 0, name, ps) for i, (_, name, ps) in enumerate(joint)])
    for i, (_, name, _) in enumerate(joint):
        say(progress, step('joint fit', i + 1, len(joint), name))
        c = next(mapped)
        if isinstance(c, NUMERICAL):
            record_failure('joint fit', name, c, progress)
            continue
        scored.append(c)
        say(progress, step(name, detail=f'{delta_bic(c.delta_bic)}, region gain '
                           f'{c.region_gain:.2f}, z {c.z_strength:.1f}, explains '
                           f'{explained(c.explained)}; {c.fit.nfev} evaluations; '
                           f'{effect_values(name, c.params)}', indent=1))
        if c.unphysical:
            say(progress, f'    not {name}: {c.unphysical}')
    return current, scored


def _screened(be, trials, current, chosen, sigma, name):
    """Return the screening fits of effect ``name`` (one task), or the numerical error."""
    try:
        return screen_fits(be, trials, current, chosen, name, sigma)
    except NUMERICAL as exc:
        return exc


def _joint_scored(be, trials, current, chosen, sigma, labels, located, max_nfev, item):
    """
    Return the scored joint fit of ``item``, or the numerical error (one task).

    ``item`` = (strongest, name, screened starts).
    """
    strongest, name, ps = item
    try:
        fit = joint_best(be, trials, ps, chosen, name, sigma, max_nfev)
        if strongest:
            # the strongest candidate's base estimates restaged without it (a second
            # fracture among the first fractures' depths: the cutting law staged on its
            # peak held the joint fit at 7 times the noise's cost); every candidate's
            # would cost more than it finds (bench/diagnose_speed.py 55 -> 64-69 s)
            fit = be.restage(trials, fit, chosen + [name],
                             cand.per_recording_of(chosen + [name]), sigma, max_nfev)
        return scored_fairly(be, trials, fit, current, name, chosen, sigma, labels, located,
                             max_nfev, restage=strongest)
    except NUMERICAL as exc:
        return exc


def scored_fairly(be, trials, fit, current, name, chosen, sigma, labels, located, max_nfev,
                  restage):
    """
    Return candidate ``fit`` (effect ``name``) scored against ``current`` or its fair null.

    Against its fair null when it passes the gates and that is better: the same model without the
    effect, refitted from the candidate's own solution with the same treatment (restaged too when
    the candidate was), so both end in the same basin and the effect is not credited with what more
    iterations alone give (a 7 um contact offset was once "found" beside tissue motion: its
    restaging had reached a better basin).
    """
    c = score_candidate(trials, fit, current, name, sigma, labels, located)
    if not passes_gates(c):
        return c
    rest = cand.per_recording_of(chosen)
    null_c = refit_without(be, trials, fit, name, chosen, sigma, max(4, max_nfev // 2))
    null_c = be.settle(trials, null_c, chosen, rest, sigma, max_nfev)
    if restage:
        null_c = be.restage(trials, null_c, chosen, rest, sigma, max_nfev)
    if criterion(null_c) < criterion(current):
        c = score_candidate(trials, fit, null_c, name, sigma, labels, located)
    return c


def _held_out_of(be, trials, c, current, current_preds, chosen, sigma, loo):
    """
    Set candidate ``c``'s held-out NRMSD over its region; return its held-out predictions.

    The NRMSD before and after (and its held-out gain, :func:`.scoring.heldout_z`).

    ``current_preds`` are the held-out predictions of the ``current`` fit. A candidate found
    with no region significant (``c.blind``) is tested on the folds the NRMSD leaves out
    too, out of contact (:meth:`.backend.Backend.free_space_folds`): a sensor term there is
    held out of every insertion, whatever its speed. One whose region (half the noise) lies
    only in folds the NRMSD does not score (``c.faint``) is held out where it changes the
    prediction faintly (:func:`.scoring.faint_masks`), by the same paired gain as a blind one.
    """
    before = current_preds
    try:
        after = preds = predictions(be, trials, c.fit, chosen + [c.name], sigma, loo)
        if c.blind and loo and len(trials) > 1:
            before = _with_free_space(be, trials, current, chosen, sigma, current_preds)
            after = _with_free_space(be, trials, c.fit, chosen + [c.name], sigma, preds)
    except NUMERICAL as exc:   # not proven: the candidate is not named
        record_failure('held-out proof', c.name, exc)
        c.heldout_before = nrmsd_masked(trials, current_preds, c.where)
        c.heldout_after = float('inf')
        return None
    where = c.where
    c.heldout_before = nrmsd_masked(trials, current_preds, where)
    if not c.blind and not math.isfinite(c.heldout_before):
        # its region lies only in folds the NRMSD does not score: held out where it is faint
        c.faint, where = True, faint_masks(trials, c.fit, current)
        c.heldout_before = nrmsd_masked(trials, current_preds, where)
    c.heldout_after = nrmsd_masked(trials, preds, where)
    c.heldout_z = heldout_z(trials, before, after, where, sigma)
    return preds


def _with_free_space(be, trials, fit, chosen, sigma, preds):
    """Return ``preds`` with the folds it leaves out filled out of contact (NaN in contact)."""
    if all(p is not None for p in preds):
        return preds
    free = be.free_space_folds(trials, fit, chosen, sigma, **mapping.fold_kwargs())
    return [p if p is not None else q for p, q in zip(preds, free)]


def _held_out_proof(be, trials, viable, current, current_preds, chosen, sigma, loo, progress):
    """
    Return (candidate, its held-out predictions) of the first proven candidate, else None.

    The first of the two best ``viable`` candidates whose held-out proof holds
    (:func:`.scoring.proven`).
    """
    for c in viable[:2]:
        say(progress, step(f'{evidence(loo and len(trials) > 1)} proof', detail=c.name))
        preds = _held_out_of(be, trials, c, current, current_preds, chosen, sigma, loo)
        say(progress, step(c.name, detail=f'{evidence(loo and len(trials) > 1)} NRMSD over its '
                           f'region {percent(c.heldout_before)} -> {percent(c.heldout_after)}'
                           + (f', gain {c.heldout_z:.1f} noise SDs' if c.blind or c.faint
                              else ''),
                           indent=1))
        if proven(c):
            return c, preds
    return None


def _rival(be, trials, c, viable, current, current_preds, chosen, sigma, loo, progress):
    """
    Return (rival, similarity) of the first other ``viable`` candidate alike to ``c``, else None.

    The rival explains the residual as ``c`` does (:func:`.scoring.alike`) and passes the
    held-out proof too.

    Then the recordings cannot tell the two apart and neither is named: an unknown mismatch
    (a base misfit the model cannot follow) is explained alike by several library terms,
    while a missing effect is explained by its own term far better than by the others.
    """
    for o in viable:
        r = alike(trials, c, o)
        if r is None:
            continue
        say(progress, step('look-alike', detail=f'{o.name} explains the residual as {c.name} '
                           f'does (region gains {o.region_gain:.2f}, {c.region_gain:.2f}; '
                           f'corrections {r:.2f} alike)'))
        if not math.isfinite(o.heldout_after):
            _held_out_of(be, trials, o, current, current_preds, chosen, sigma, loo)
        if proven(o):
            return o, r
    return None


def _alike_note(trials, c, o, r):
    """Return the identifiability note of candidates ``c`` and ``o`` that explain one residual."""
    where = where_of(trials, c.fit.predict(trials), [m | n for m, n in zip(c.where, o.where)])
    return {
        'effect': c.name, 'parameter': 'force correction', 'correlated_with': o.name,
        'correlation': round(r, 3),
        'note': f'{c.name} and {o.name} explain the residual in {"/".join(where["phases"])} '
                f'alike (region gains {c.region_gain:.2f} and {o.region_gain:.2f}, held-out '
                f'NRMSD over their regions {c.heldout_before:.3%} -> {c.heldout_after:.3%} '
                f'and {o.heldout_before:.3%} -> {o.heldout_after:.3%}; their corrections of '
                f'the force {r:.2f} alike), so neither is named: '
                f'{cand.separate_text(c.name)}; {cand.separate_text(o.name)}.'}


#: A periodic effect is named only when each recording it is fitted on holds this many of its
#: periods in contact: one period near an insertion's length is that insertion's own
#: structure (its loading, rupture and hold), which any smooth periodic term can follow
MIN_PERIODS = 3.0


def periods_note(trials: Sequence[Trial], c: Candidate) -> Optional[dict]:
    """
    Return the identifiability note of a periodic candidate ``c`` with too few periods, or None.

    Too few: fewer than :data:`MIN_PERIODS` periods in contact in some recording; None: named as
    usual.

    Parameters
    ----------
    trials : sequence of Trial
        The insertions (``t`` s, ``x`` m).
    c : Candidate
        The candidate (its effect's frequency parameter, Hz, among its ``params``).

    Returns
    -------
    dict or None
        The note (``effect``, ``parameter``, ``correlated_with``, ``periods``, ``note``), or
        None when the effect has no frequency or enough periods.

    """
    key = effect_object(c.name).frequency_param
    if key is None or key not in c.params:
        return None
    f = abs(float(c.params[key]))
    spans = {}
    for tr in trials:   # each recording's time in contact, over its insertions
        t = np.asarray(tr.t)[np.asarray(tr.x) > 0]
        if t.size > 1:
            spans[str(tr.bag)] = spans.get(str(tr.bag), 0.0) + float(t[-1] - t[0])
    if not spans:
        return None
    bag, span = min(spans.items(), key=lambda kv: kv[1])
    periods = f * span
    if periods >= MIN_PERIODS:
        return None
    return {
        'effect': c.name, 'parameter': f'{c.name}.{key}', 'correlated_with': 'trial structure',
        'periods': round(periods, 3),
        'note': f'{c.name} at {f:.3g} Hz would explain the residual, but a recording it is '
                f'fitted on holds only {periods:.2g} of its periods in contact '
                f'({span:.3g} s in {bag.rsplit("/", 1)[-1]}): one period near an insertion\'s '
                f"length is that insertion's own structure, so it is not named (a periodic "
                f'effect needs {MIN_PERIODS:g} periods in each recording); '
                f'{cand.separate_text(c.name)}.'}


#: An effect at a depth is named only when this many insertions pass that depth (or every
#: insertion, when fewer): a secondary fracture's drop where one insertion turns back is that
#: insertion's own stop (the viscous force vanishing with the speed), and no held-out fold sees it
MIN_CROSSINGS = 2


def crossings_note(trials: Sequence[Trial], c: Candidate) -> Optional[dict]:
    """
    Return the identifiability note of a candidate ``c`` at a depth too few insertions pass.

    Too few: fewer than :data:`MIN_CROSSINGS` (every insertion, when fewer); None otherwise.

    Parameters
    ----------
    trials : sequence of Trial
        The insertions (``x`` m).
    c : Candidate
        The candidate (its effect's depth parameter, m, among its ``params``).

    Returns
    -------
    dict or None
        The note (``effect``, ``parameter``, ``correlated_with``, ``crossings``, ``note``), or
        None.

    """
    key = effect_object(c.name).depth_param
    if key is None or key not in c.params:
        return None
    depth = float(c.params[key])
    deepest = [float(np.max(tr.x)) for tr in trials if np.asarray(tr.x).size]
    passed = sum(d > depth for d in deepest)
    if passed >= min(MIN_CROSSINGS, len(deepest)):
        return None
    return {
        'effect': c.name, 'parameter': f'{c.name}.{key}', 'correlated_with': 'trial structure',
        'crossings': int(passed),
        'note': f'{c.name} at {depth * 1e3:.3g} mm would explain the residual, but '
                f'{passed} of {len(deepest)} insertions pass that depth: a drop where an '
                f"insertion turns back is that insertion's own stop, so it is not named (an "
                f'effect at a depth needs {MIN_CROSSINGS} insertions past it); '
                f'{cand.separate_text(c.name)}.'}


def _periodic_ok(trials, c, notes):
    """
    Return False (and add the note) for a candidate the recordings cannot identify.

    A periodic candidate with too few periods, or one at a depth too few insertions pass.
    """
    note = periods_note(trials, c) or crossings_note(trials, c)
    if note is not None and all(n['note'] != note['note'] for n in notes):
        notes.append(note)
    return note is None


def _accept(be, trials, viable, current, current_preds, chosen, sigma, loo, progress, notes):
    """
    Return (candidate, held-out predictions) of the round's finding, or None.

    The held-out proof of the best ``viable`` candidates, refusing a candidate and its rival when
    another explains the residual alike (``notes`` receives why); the rest are tried after them.
    """
    pool = list(viable)
    while pool:
        accepted = _held_out_proof(be, trials, pool, current, current_preds, chosen, sigma,
                                   loo, progress)
        if accepted is None:
            return None
        rival = _rival(be, trials, accepted[0], pool, current, current_preds, chosen, sigma,
                       loo, progress)
        if rival is None:
            return accepted
        c, (o, r) = accepted[0], rival
        notes.append(_alike_note(trials, c, o, r))
        say(progress, f'  {c.name} and {o.name} cannot be told apart here: neither is named')
        # the rest, but not those whose held-out proof already failed
        pool = [x for x in pool
                if x.name not in (c.name, o.name) and not math.isfinite(x.heldout_after)]
    return None


#: The residual's cost (soft-L1, units of the noise) over n/2 above which a round that
#: accepted nothing tries the backend's scans (:func:`_last_resort`): far above the noise.
SCAN_EXCESS = 5.0


def _last_resort(be, trials, names, current, chosen, sigma, labels, located, current_preds,
                 loo, max_nfev, progress, tried, notes):
    """
    Return (candidate, held-out predictions) of a backend scan that passes every gate, or None.

    Run when no candidate of the round was accepted and the fit stays far above the noise
    (:data:`SCAN_EXCESS`): effects whose cost has many basins (the motion's frequency) that
    no start reached. The scanned fit is scored like any candidate, against its fair null
    (:func:`scored_fairly`: its restaged base without it, refitted and restaged), and must pass
    the held-out proof. A periodic scan with too few periods gets a note in ``notes``.
    """
    n_data = sum(tr.t.size for tr in trials)
    if current.cost <= SCAN_EXCESS * 0.5 * n_data:
        return None
    for name in names:
        if name in chosen:
            continue
        try:
            fit = be.scan(trials, current, chosen, name, sigma, max_nfev, progress)
            if fit is None:
                continue
            c = scored_fairly(be, trials, fit, current, name, chosen, sigma, labels, located,
                              max_nfev, restage=True)
        except NUMERICAL as exc:
            record_failure('last-resort scan', name, exc, progress)
            continue
        tried[name] = c
        say(progress, step(f'{name} (scan)', detail=f'{delta_bic(c.delta_bic)}, region gain '
                           f'{c.region_gain:.2f}; {effect_values(name, c.params)}', indent=1))
        if passes_gates(c) and _periodic_ok(trials, c, notes):
            accepted = _held_out_proof(be, trials, [c], current, current_preds, chosen,
                                       sigma, loo, progress)
            if accepted is not None:
                return accepted
    return None


def _calibrate(be, trials, c, fit_without, chosen, sigma, calibration_sets, seed, max_nfev,
               progress):
    """Return the confidence of finding ``c``: its region gain against resampled clean sets."""
    if not calibration_sets:
        return min(0.99, c.region_gain)
    say(progress, step('confidence', detail=f'{c.name} on {calibration_sets} resampled clean '
                       'set(s)'))
    null = null_gains(be, trials, fit_without, chosen, c.name, sigma, calibration_sets,
                      seed + len(chosen), max_nfev, progress, mapping.current())
    confidence = confidence_of(c.region_gain, null)
    say(progress, step(c.name, detail=f'confidence {confidence:.2f}: region gain '
                       f'{c.region_gain:.2f} against clean sets '
                       + (', '.join(f'{g:.2f}' for g in null) or 'none'), indent=1))
    return confidence


def _recheck(be, trials, findings, chosen, current, current_preds, sigma, loo, max_nfev,
             progress):
    """
    Drop each earlier finding that the newest one makes redundant; return (current, preds).

    An earlier effect is redundant when removing it raises the criterion by less than 10;
    ``findings`` and ``chosen`` are updated in place.
    """
    newest = findings[-1]
    for old in list(findings[:-1]):
        say(progress, step('re-check', detail=f'{old.name} given {newest.name}'))
        rest = [n for n in chosen if n != old.name]
        fit_wo = refit_without(be, trials, current, old.name, rest, sigma, max_nfev)
        d_removal = criterion(fit_wo) - criterion(current)
        if d_removal < 10.0:
            say(progress, step(old.name, detail=f'redundant ({delta_bic(d_removal)} when '
                               'removed): dropped', indent=1))
            findings.remove(old)
            chosen.remove(old.name)
            current = fit_wo
            current_preds = predictions(be, trials, current, chosen, sigma, loo)
    return current, current_preds


def _found_pair(be, trials, pair, findings, chosen, sigma, loo, calibration_sets, seed,
                max_nfev, progress):
    """
    Add the two findings of ``pair`` (:func:`.pairs.pair_of`); return (current, preds).

    Each member's confidence is calibrated against its fit without it (the other member's),
    then the earlier findings are re-checked given the pair. ``findings`` and ``chosen`` are
    updated in place.
    """
    first, second, preds = pair
    for c, other in ((first, second), (second, first)):
        c.confidence = _calibrate(be, trials, c, c.ref, chosen + [other.name], sigma,
                                  calibration_sets, seed, max_nfev, progress)
    findings += [first, second]
    chosen += [first.name, second.name]
    return _recheck(be, trials, findings, chosen, second.fit, preds, sigma, loo, max_nfev,
                    progress)


def _finding_doc(trials, c, final):
    """Return finding ``c`` as SPEC section 6 states it, with the parameters of ``final``."""
    params = {k: float(v) for k, v in final.effects[c.name].items()}
    for key, vals in final.per_bag.items():
        n, k = key.split('.')
        if n == c.name:
            params[k] = float(vals[0])
            params[f'{k}_per_recording'] = vals
    params = {k: v for k, v in params.items() if isinstance(v, float)}
    return {
        'effect': c.name, 'confidence': round(float(c.confidence), 4),
        'where': where_of(trials, c.fit.predict(trials), c.where), 'parameters': params,
        'heldout_nrmsd_before': float(c.heldout_before),
        'heldout_nrmsd_after': float(c.heldout_after),
        'delta_bic': float(c.delta_bic),
        'explanation': SPECS[c.name].sentence.format(**final.effects[c.name]),
        'parameter_stderr': {k: float(v) for k, v in final.reported_stderr().items()
                             if k.startswith(c.name + '.')},
        'region_gain': float(c.region_gain),
    }


def _identifiability(tried, chosen, final, origin_unknown, nuisance):
    """
    Return the identifiability notes.

    The depth origin when it was estimated, and each tried effect that could not be told apart from
    a model parameter (|correlation| >= 0.9) while there was something to separate.
    """
    notes = []
    if origin_unknown:
        name, key = ORIGIN.name, ORIGIN.origin_param
        fitted = (f'the origin is fitted with the baseline ({key} = '
                  f'{final.effects[name][key] * 1e3:+.3f} mm)' if nuisance else
                  'an origin fitted with the baseline did not improve on the estimate')
        notes.append({
            'effect': name, 'parameter': f'{name}.{key}',
            'correlated_with': 'entry_point', 'correlation': 1.0,
            'note': f'the entry point was estimated from the force onset (no setup record), '
                    f'so a contact offset cannot be told apart from the depth origin; '
                    f'{fitted}; '
                    f'{cand.separate_text(name)}.'})
    for name, c in tried.items():
        if name in chosen or not c.collinear or abs(c.collinear[2]) < 0.9:
            continue
        if c.delta_bic >= -10 and max(c.explained.values(), default=0.0) < 0.25:
            continue   # nothing there to separate
        notes.append({
            'effect': name, 'parameter': c.collinear[0], 'correlated_with': c.collinear[1],
            'correlation': round(c.collinear[2], 3),
            'note': f'{name} could not be told apart from {c.collinear[1]} in these '
                    f'recordings (correlation {c.collinear[2]:+.2f}); '
                    f'{cand.separate_text(name)}.'})
    return notes


def _unnamed_pairs(notes, chosen):
    """Return the look-alike ``notes`` of pairs still unnamed at the end, one per pair."""
    out, seen = [], set()
    for n in notes:
        pair = frozenset((n['effect'], n['correlated_with']))
        if pair & set(chosen) or pair in seen:
            continue
        seen.add(pair)
        out.append(n)
    return out


def _unexplained(trials, fit, sigma):
    """
    Return the unexplained entries of ``fit``'s residual (SPEC section 6).

    Each region still significant, described in words, and a line over depth
    (:mod:`.depth_lines`) when one is left.
    """
    sims = fit.predict(trials)
    labels, located = located_of(trials, fit, sigma, sims)
    out = [{'where': {'phases': [r.region], 'depth_m': r.depth_m, 'time_s': r.time_s},
            'description': f'{r.region}: {r.describe()}'} for r in located if r.significant]
    line = depth_line(trials, sims, labels, sigma)
    if line is not None:
        out.append({'where': {'phases': list(LINE_REGIONS), 'depth_m': list(line.depth_m)},
                    'description': f'{" and ".join(LINE_REGIONS)}: {line.describe(sigma)}',
                    'period_depth_m': line.period_m, 'amplitude_n': line.amplitude_n})
    return out


def _verdict(findings, unexplained):
    """Return the verdict: low-confidence findings alone do not make ``missing_physics``."""
    if any(f['confidence'] > 0.5 for f in findings):
        return 'missing_physics'
    if unexplained:
        return 'unexplained_mismatch'
    return 'no_significant_mismatch'


def diagnose_trials(trials: Sequence[Trial], model: str = 'three_phase',
                    progress: Optional[Callable[[str], None]] = None, max_effects: int = 3,
                    loo: bool = True, calibration_sets: int = 3, seed: int = 0,
                    max_nfev: int = 20, candidates: Optional[Iterable[str]] = None,
                    fits: Optional[dict] = None, mapper: Optional[Callable] = None) -> dict:
    """
    Diagnose ``trials`` against ``model``; return the SPEC section 6 document (a dict).

    Runs with numpy's and scipy's OpenBLAS limited to one thread (:func:`..identify.blas.limit`):
    a threaded dot product sums in another order, the fits end at their budgets and the
    diagnosis branches on them, so with the host's default pool the verdict could depend on
    its core count (a short-recording motion probe, f123: A 2.497e-4 m at 0.2504 Hz with one
    thread, 0.8e-4 m at 0.183 Hz with two). One thread is what the tests and the concealed
    benches prove (and on a loaded 2-core machine the second thread mostly waits: identify.blas).

    Parameters
    ----------
    trials : sequence of Trial
        The insertions (``t`` s, ``x`` m, ``v`` m/s, ``f`` N).
    model : str, default ``'three_phase'``
        The model's name (its backend, :func:`.registry.backend`).
    progress : callable, optional
        Told what the diagnosis does, one line at a time.
    max_effects : int, default 3
        The most rounds of candidate selection (effects taken up).
    loo : bool, default True
        Score by leave-one-insertion-out predictions (False: in-sample, ``--no-heldout``).
    calibration_sets : int, default 3
        Resampled clean sets per finding for the confidence.
    seed : int, default 0
        The seed of the resampling of the calibration sets.
    max_nfev : int, default 20
        Model evaluations per parameter of a joint fit.
    candidates : iterable of str, optional
        Effect names to try (default: the whole library).
    fits : dict, optional
        A dict that receives the 'baseline' and 'final' fits (for the report).
    mapper : callable, optional
        How the independent pieces run (:mod:`.mapping`): None, one process;
        ``DaskMapper(client)``, as tasks on a Dask cluster (same conclusions, docs/batch.md).

    Returns
    -------
    dict
        The SPEC section 6 document, with the ``failures`` recorded on the way.

    """
    with blas.limit(1), mapping.using(mapper):
        return _diagnose(trials, model, progress, max_effects, loo, calibration_sets, seed,
                         max_nfev, candidates, fits)


def _diagnose(trials, model, progress, max_effects, loo, calibration_sets, seed, max_nfev,
              candidates, fits):
    """:func:`diagnose_trials` with the BLAS pools as they are."""
    with collected() as failures:
        doc = _diagnose_steps(trials, model, progress, max_effects, loo, calibration_sets,
                              seed, max_nfev, candidates, fits)
    doc['failures'] = failures
    return doc


def _diagnose_steps(trials, model, progress, max_effects, loo, calibration_sets, seed,
                    max_nfev, candidates, fits):
    be = backend(model)
    names = list(candidates or effect_names())
    unknown = [n for n in names if n not in effect_names()]
    if unknown:
        raise ValueError(f'unknown effect(s) {", ".join(unknown)}; the library has '
                         f'{", ".join(effect_names())}')
    trials, entry_shifts, base = _baseline_of(be, trials, progress)
    sigma = noise_of(trials, base)
    base = be.settle(trials, base, [], [], sigma, 3 * max_nfev)
    # without a setup record the depth origin is the force onset, which lags the surface: a
    # contact offset cannot be told from that estimate, so it joins the baseline
    nuisance = []
    origin_unknown = origin_estimated(trials) and ORIGIN.name in names
    if origin_unknown:
        names.remove(ORIGIN.name)
        say(progress, 'entry point estimated from the force onset: the depth origin is '
                      'fitted with the baseline')
        fit = origin_fit(be, trials, base, sigma, max_nfev)
        if fit is not None and criterion(fit) < criterion(base):
            base, nuisance = fit, [ORIGIN.name]
    labels, located = located_of(trials, base, sigma)
    baseline_located = located
    say(progress, step(f'baseline {evidence(loo and len(trials) > 1)} predictions', detail=(
        f'{len(trials)} folds, leave-one-insertion-out' if loo and len(trials) > 1
        else 'one insertion: nothing to leave out' if loo else '--no-heldout')))
    base_preds = predictions(be, trials, base, nuisance, sigma, loo)
    all_masks = [np.ones(tr.t.size, dtype=bool) for tr in trials]
    baseline = {'nrmsd': float(base.nrmsd),
                'heldout_nrmsd': float(nrmsd_masked(trials, base_preds, all_masks))}
    current, chosen, findings = base, list(nuisance), []
    current_preds = base_preds
    tried = {}   # effect -> its last Candidate (for the identifiability notes)
    alike_notes = []   # candidates that explain one residual alike (neither named)
    period_notes = []  # periodic candidates with too few periods in a recording
    # the first round runs with no region significant too: an effect whose change of each
    # sample is well under the noise escapes the variance test but not its own likelihood
    # (scoring.passes_gates, scoring.proven hold such a candidate to its own tests)
    for round_ in range(max_effects):
        if round_:
            labels, located = located_of(trials, current, sigma)
            if not any(r.significant for r in located):
                break   # the selected model explains every region: nothing left to name
        say(progress, step('round', round_ + 1, max_effects, f'null refit, then '
                           f'{len([n for n in names if n not in chosen])} effect(s) to screen'))
        current, scored = _candidates_round(be, trials, names, current, chosen, sigma, labels,
                                            located, max_nfev, progress)
        tried.update((c.name, c) for c in scored)
        # a finding must explain a located region (most of its excess residual), not only
        # the samples it touches: a bump fitted to one wiggle of a ripple explains neither
        viable = sorted((c for c in scored if passes_gates(c)
                         and _periodic_ok(trials, c, period_notes)), key=lambda c: c.delta_bic)
        n_notes = len(alike_notes)
        accepted = _accept(be, trials, viable, current, current_preds, chosen, sigma, loo,
                           progress, alike_notes)
        if accepted is None:
            # the scan never takes up an effect just refused for a look-alike
            refused = {n[k] for n in alike_notes[n_notes:]
                       for k in ('effect', 'correlated_with')}
            accepted = _last_resort(be, trials, [n for n in names if n not in refused], current,
                                    chosen, sigma, labels, located, current_preds, loo,
                                    max_nfev, progress, tried, period_notes)
        if accepted is None:
            pair = pair_of(be, trials, scored, located, current_preds, chosen, sigma, loo,
                           max_nfev, progress)
            if pair is None:
                break
            tried.update((c.name, c) for c in pair[:2])
            current, current_preds = _found_pair(be, trials, pair, findings, chosen, sigma,
                                                 loo, calibration_sets, seed, max_nfev,
                                                 progress)
            continue
        c, preds = accepted
        c.confidence = _calibrate(be, trials, c, current, chosen, sigma, calibration_sets,
                                  seed, max_nfev, progress)
        findings.append(c)
        chosen.append(c.name)
        current, current_preds = c.fit, preds
        current, current_preds = _recheck(be, trials, findings, chosen, current,
                                          current_preds, sigma, loo, max_nfev, progress)
    if chosen:
        # the selected model, converged further: the reported parameters and what is left
        say(progress, step('final fit', detail='base model + ' + ', '.join(chosen)))
        current = be.final(trials, current, chosen, cand.per_recording_of(chosen), sigma,
                           3 * max_nfev)
    if fits is not None:
        fits.update(baseline=base, final=current, trials=trials)
    # final residual: what is left unexplained
    unexplained = _unexplained(trials, current, sigma)
    out_findings = [_finding_doc(trials, c, current)
                    for c in sorted(findings, key=lambda c: c.delta_bic)]
    notes = (_identifiability(tried, chosen, current, origin_unknown, nuisance)
             + _unnamed_pairs(alike_notes, chosen)
             + [n for n in period_notes if n['effect'] not in chosen])
    return _document(model, trials, out_findings, unexplained, notes, baseline,
                     baseline_located, sigma, entry_shifts, loo, current, chosen, nuisance)


def _baseline_of(be, trials, progress):
    """
    Return ``(trials, entry_shifts, baseline fit)``: the backend's entry refinement and baseline.

    ``entry_shifts`` is ``{bag: m}`` (the JSON's ``entry_refined_m``).

    :raises ValueError: when the baseline fit fails numerically (what to check, in words)
    """
    trials, shifts = be.refine_entries(trials)
    entry_shifts = {str(b): float(d) for b, d in shifts.items()}
    if shifts:
        say(progress, step('estimated entry points refined', detail=', '.join(
            f'{os.path.basename(b)} {d * 1e3:+.3f} mm' for b, d in shifts.items())))
    say(progress, step('baseline fit', detail=f'{len(trials)} insertion(s), '
                       f'{sum(tr.t.size for tr in trials)} samples'))
    try:
        base = be.baseline(trials)
    except NUMERICAL as exc:
        raise ValueError(f'the baseline fit failed ({type(exc).__name__}: {exc}); nothing can '
                         'be diagnosed against it: check the recordings with tissue-force info '
                         'and tissue-force identify') from None
    return trials, entry_shifts, base


def _document(model, trials, findings, unexplained, notes, baseline, located, sigma,
              entry_shifts, loo, current, chosen, nuisance):
    """Return the SPEC section 6 document of a diagnosis (``failures`` is added by the caller)."""
    return {
        'schema': SCHEMA, 'model': model, 'verdict': _verdict(findings, unexplained),
        'baseline': baseline, 'findings': findings, 'unexplained': unexplained,
        'identifiability': notes,
        'located': [{'region': r.region, 'significant': r.significant, 'n': r.n,
                     'bias_z': r.bias_z, 'rms_ratio': r.rms_ratio,
                     'description': r.describe()} for r in located],
        'noise_n': float(sigma), 'n_trials': len(trials),
        'entry_refined_m': entry_shifts,
        'heldout': ('leave-one-insertion-out' if loo and len(trials) > 1 else
                    'in-sample (one insertion: nothing to leave out)' if loo else
                    'in-sample (--no-heldout)'),
        'final': {'nrmsd': float(current.nrmsd), 'effects': chosen, 'nuisance': nuisance,
                  'params': current.params.to_dict()},
    }


def run_diagnosis(paths: Iterable[str], model: str = 'three_phase',
                  progress: Optional[Callable[[str], None]] = None, **kw: Any) -> dict:
    """
    Load the bags at ``paths`` and return :func:`diagnose_trials` of their insertions.

    Parameters
    ----------
    paths : iterable of str
        The bags.
    model : str, default ``'three_phase'``
        The model's name.
    progress : callable, optional
        Told what the diagnosis does.
    **kw
        The other options of :func:`diagnose_trials`.

    Returns
    -------
    dict
        The diagnosis document.

    Raises
    ------
    ValueError
        When the bags hold no insertion.

    """
    from ..bag.trials import load_trials
    trials = load_trials(list(paths))
    if not trials:
        raise ValueError('no insertion found in the bags')
    return diagnose_trials(trials, model=model, progress=progress, **kw)
