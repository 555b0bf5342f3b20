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
The three-phase model's side of the diagnosis (paper 000; :class:`ThreePhaseBackend`).

- baseline: :func:`..identify.three_phase_fit.fit_three_phase`; candidates:
  :func:`..identify.three_phase_fit.refine`, the joint refinement with the effect's
  parameters next to the model's;
- the fracture sample is discrete: it is placed by a search between gradient runs
  (:func:`warm_start`, :func:`settle`), and an effect that moves the depth the tissue sees
  keeps each drop on the data's sample (:func:`align_fractures`);
- a depth remap (contact offset, tool compliance) re-expands the stiffness cubic
  (:func:`remapped_stiffness`);
- held-out: fit on the other insertions, then the left-out insertion's own specimen scales
  with every model and effect coefficient fixed (:func:`heldout`);
- the reported fit is restaged on the recordings with its effects undone (:func:`restaged`).
"""

from __future__ import annotations

from dataclasses import replace
from functools import partial
import math
from types import SimpleNamespace
from typing import Any, Callable, Optional, Sequence, TYPE_CHECKING

import numpy as np

from . import candidates as cand
from .backend import alternate, Backend, own_effects, say, step_budget, without_effects
from .scoring import criterion
from ..identify.entry import refine_estimated_entries
from ..identify.fracture import find_fracture
from ..identify.per_recording import (per_bag_of, recording_spans, scales_start, start_of,
                                      wrapped)
from ..identify.report import fit_extra, insertion_speed_max
from ..identify.three_phase_fit import (fit_three_phase, FRACTURE_REACH, polish_fracture_scales,
                                        refine, soft_l1_cost, STAGED_NFEV)
from ..model import phases as ph
from ..model.effects import effect_object, TIME_SIDE
from ..model.three_phase import ThreePhaseModel
from ..progress import step as progress_step

if TYPE_CHECKING:   # names for the annotations only
    from .backend import Progress
    from ..bag.trials import Trial
    from ..identify.per_recording import FitResult as Fit
    from ..model.effects import Effects


def _effects_of(trials, fit, effects, per_bag):
    """Return k -> the effects of trial k, with the per-recording values of ``per_bag``."""
    bags = list(getattr(fit, 'bags', []) or []) or sorted({str(tr.bag) for tr in trials})

    def effects_of(k):
        eff = effects.copy()
        if per_bag and str(trials[k].bag) in bags:
            b = bags.index(str(trials[k].bag))
            for key, vals in per_bag.items():
                n, q = key.split('.')
                if n in eff:
                    eff.add(n, **{q: vals[b]})
        return eff
    return effects_of


def _subset_fit(fit, keep, trials):
    """
    Return a shallow view of ``fit`` with only the trials in ``keep`` (for warm starts).

    It holds the trials and the per-recording values of their recordings (a fold without a
    recording's only insertion would otherwise start every phase from the effect's default).
    """
    others = [trials[k] for k in keep]
    return SimpleNamespace(trials=[fit.trials[k] for k in keep],
                           per_bag=per_bag_of(fit.per_bag, fit.bags, others))


def _drop_lag(effects, trial):
    """Return the samples by which the measured drop trails the tissue fracture (a delay)."""
    delays = [effect_object(n).time_shift(effects[n]) for n in effects
              if effect_object(n).side == TIME_SIDE]
    if not delays or trial.t.size < 2:
        return 0
    dt = float(np.median(np.diff(trial.t)))
    return int(round(sum(delays) / dt)) if dt > 0 else 0


def _fracture_index(params, effects, trial):
    sim = ThreePhaseModel(params, effects, check=False).simulate(trial.t, trial.x, trial.v)
    idx = sim.event_indices(ph.EV_FRACTURE)
    return int(idx[0]) if idx.size else trial.t.size


def align_fractures(trials, fit, s, r, effects_of, params=None, iterations=40):
    """
    Return fracture scales that keep each measured drop where ``fit`` has it, for new effects.

    An effect that changes the depth the tissue sees (contact offset, tissue motion, tool
    compliance: ``x - x0``, ``x - A sin``, ``x - F/k_t``) moves the model's fracture by many
    samples at a fixed fracture scale; the data's drop has not moved. The scale that puts the
    fracture back on the same sample is found by bisection (the fracture sample grows with
    the scale), once for the first sample at or past the target and once for the next, and
    the middle of that interval is taken.
    """
    r = np.array(r, dtype=float)
    params = fit.params if params is None else params
    for k, tr in enumerate(trials):
        eff_old = fit.trial_effects(tr.bag) if hasattr(fit, 'trial_effects') else effects_of(k)
        eff_new = effects_of(k)
        j_old = _fracture_index(fit.params.scaled(s[k], r[k]), eff_old, tr)
        if j_old >= tr.t.size:
            continue
        target = j_old + _drop_lag(eff_old, tr) - _drop_lag(eff_new, tr)
        r[k] = scale_hitting(params, s[k], r[k], eff_new, tr, target, iterations)
    return r


def scale_hitting(params, s_k, r_k, effects, trial, target, iterations=40):
    """
    Return the fracture scale (near ``r_k``) at which the model fractures on sample ``target``.

    Bisection over the log scale (the fracture sample grows with the scale) for the first
    scale reaching ``target`` and the first reaching ``target + 1``; the middle of that
    interval is returned, or ``r_k`` when no scale within a factor 4 hits the sample.
    """
    if _fracture_index(params.scaled(s_k, r_k), effects, trial) == target:
        return r_k

    def first_scale(j):
        lo, hi = math.log(r_k) - math.log(4.0), math.log(r_k) + math.log(4.0)
        if _fracture_index(params.scaled(s_k, math.exp(lo)), effects, trial) >= j:
            return None
        for _ in range(iterations):
            mid = 0.5 * (lo + hi)
            if _fracture_index(params.scaled(s_k, math.exp(mid)), effects, trial) >= j:
                hi = mid
            else:
                lo = mid
        return hi
    a, b = first_scale(target), first_scale(target + 1)
    return math.exp(0.5 * (a + b)) if a is not None and b is not None and b > a else r_k


def remapped_stiffness(trials, fit, name, start):
    """
    Return ``fit.params`` with ``F_S`` re-expanded for an effect that remaps the depth.

    A contact offset or a tool compliance changes the depth the tissue sees (``x - x0``,
    ``x - F/k_t``); the baseline's cubic ``F_S(x)`` has absorbed most of it, so adding the
    effect alone makes the fit far worse and the joint fit starts in a narrow valley. The
    cubic is re-fitted (linear least squares over the deformation samples) so that
    ``F_S'(x_seen) = F_S(x)``: the start then differs from the baseline only where the two
    are truly different (the contact onset, the high forces).
    """
    effect = effect_object(name)
    if not effect.static_remap:
        return fit.params
    xs, xsn = [], []
    for tr, sim in zip(trials, fit.predict(trials)):
        m = (sim.phase == ph.DEFORMATION) & (tr.v > 0)
        seen = effect.seen(start, tr.t, tr.x, tr.v, sim.tissue_force)[0]
        m &= seen > 0
        xs.append(tr.x[m])
        xsn.append(seen[m])
    x, xn = np.concatenate(xs), np.concatenate(xsn)
    if x.size < 10:
        return fit.params
    a = fit.params.fs_coeffs
    target = x * (a[0] + x * (a[1] + x * a[2]))
    design = np.column_stack([xn, xn ** 2, xn ** 3])
    coef, *_ = np.linalg.lstsq(design, target, rcond=None)
    if not np.all(np.isfinite(coef)) or coef[0] <= 0:
        return fit.params
    return replace(fit.params, fs_coeffs=[float(c) for c in coef])


def warm_start(trials, fit, effects, sigma, extra_per_bag=None, params=None):
    """
    Return a warm start from ``fit`` with each fracture re-placed for ``effects``.

    An effect that shifts the measured force in time or depth (delay, offset, compliance)
    moves where the model's fracture drop lands; the fracture samples are discrete, so they
    are placed again by the discrete search before the gradient steps start.
    """
    s = [tf.stiffness_scale for tf in fit.trials]
    r = [tf.fracture_scale for tf in fit.trials]
    per_bag = dict(fit.per_bag or {})
    per_bag.update(extra_per_bag or {})
    effects_of = _effects_of(trials, fit, effects, per_bag)
    params = fit.params if params is None else params
    r = align_fractures(trials, fit, s, r, effects_of, params)
    g = [getattr(tf, 'fracture_force_scale', 1.0) for tf in fit.trials]
    c = [getattr(tf, 'cutting_scale', 1.0) for tf in fit.trials]
    r = polish_fracture_scales(trials, params, s, r, effects_of, sigma, cost=soft_l1_cost,
                               specimen=[g, c])
    return scales_start(s, r, per_bag, g, c)


def settle(trials, fit, fit_effects, per_bag, sigma, max_nfev, rounds=3):
    """
    Alternate the discrete fracture placement and gradient steps until neither gains.

    The fracture samples are fixed inside least_squares and moved between its runs, so a
    continuous parameter coupled to them (a delay shifting the drop) needs a few rounds.
    """
    def step(f):
        return refine(trials, f.params, f.held, f.effects, fit_effects=fit_effects,
                      per_bag=per_bag, start=warm_start(trials, f, f.effects, sigma),
                      max_nfev=step_budget(max_nfev), sigma=sigma)
    return alternate(fit, step, rounds)


def scored_folds(speeds: Sequence[float]) -> list:
    """
    Return, per insertion, whether its leave-one-out fold is scored.

    From each insertion's speed, m/s (0: none inwards in contact). With more than two insertions a
    fold whose speed lies outside the others' would extrapolate the speed laws X_f(v), G(v), a(v):
    it tests the polynomial, not the physics, and is not scored; one without a speed is.

    Parameters
    ----------
    speeds : sequence of float
        Each insertion's speed, m/s.

    Returns
    -------
    list of bool
        Per insertion, True when its fold is scored (outside: beyond 2 % of the others'
        range).

    """
    speeds = np.asarray(speeds, dtype=float)
    out = []
    for k, v in enumerate(speeds):
        others = np.delete(speeds, k)
        moving = others[others > 0]
        out.append(not (speeds.size > 2 and v > 0 and moving.size
                        and not 0.98 * moving.min() <= v <= 1.02 * moving.max()))
    return out


def heldout(trials: Sequence[Trial], fit: Fit, chosen: Sequence[str], sigma: float,
            max_nfev: int = 5, mapper: Callable = map) -> list:
    """
    Leave-one-insertion-out predictions: fit on the others, predict the one left out.

    The folds are mapped with ``mapper`` (:mod:`.mapping`: one task per fold with a cluster).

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
        Model evaluations per parameter of a fold's fit.
    mapper : callable, default map
        ``mapper(fn, folds)``, runs the folds (:mod:`.mapping`).

    Returns
    -------
    list
        Per insertion, the force predicted for it, N (an array), or None for a fold not
        scored (:func:`scored_folds`); with one insertion the in-sample predictions.

    """
    n = len(trials)
    if n < 2:   # one insertion: nothing to leave out, the figures are in-sample
        return [sim.force for sim in fit.predict(trials)]
    per_bag = cand.per_recording_of(chosen)
    scored = scored_folds([insertion_speed_max([tr]) for tr in trials])
    folds = [k for k in range(n) if scored[k]]
    preds = dict(zip(folds, mapper(partial(_fold, trials, fit, chosen, sigma, max_nfev,
                                           per_bag), folds)))
    return [preds.get(k) for k in range(n)]


#: Above the surface by more than this, m, a sample is out of contact (as the noise estimate)
FREE_DEPTH = -1e-4


def free_space_folds(trials: Sequence[Trial], fit: Fit, chosen: Sequence[str], sigma: float,
                     max_nfev: int = 5, mapper: Callable = map) -> list:
    """
    Return, per insertion, the force held out of the folds :func:`heldout` does not score.

    Out of contact only (depth below :data:`FREE_DEPTH`, clear of the surface; NaN elsewhere);
    None for the scored folds.

    Out of contact the model's force is the sensor's terms alone (a bias, the tool's inertia):
    none of the speed laws that a fold at a speed outside the others' would extrapolate. So
    there every fold is a fair held-out test of an effect that acts out of contact.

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
        Model evaluations per parameter of a fold's fit.
    mapper : callable, default map
        ``mapper(fn, folds)``, runs the folds (:mod:`.mapping`).

    Returns
    -------
    list
        Per insertion, an array of force, N, at the samples below :data:`FREE_DEPTH` (m) and
        NaN elsewhere, or None.

    """
    n = len(trials)
    scored = scored_folds([insertion_speed_max([tr]) for tr in trials]) if n > 1 else [True]
    folds = [k for k in range(n) if not scored[k]]
    if not folds:
        return [None] * n
    per_bag = cand.per_recording_of(chosen)
    preds = dict(zip(folds, mapper(partial(_fold, trials, fit, chosen, sigma, max_nfev,
                                           per_bag), folds)))
    return [None if k not in preds else np.where(trials[k].x < FREE_DEPTH, preds[k], np.nan)
            for k in range(n)]


def _fold(trials, fit, chosen, sigma, max_nfev, per_bag, k):
    """Return the force predicted for insertion ``k`` by a fit on the others (one fold)."""
    n = len(trials)
    keep = [j for j in range(n) if j != k]
    others = [trials[j] for j in keep]
    # tethered to the full-data solution: what the other insertions cannot see (e.g.
    # a(v) at the left-out speed) keeps its full-data value instead of drifting
    n_fold = sum(trials[j].t.size for j in keep)
    fold = refine(others, fit.params, fit.held, fit.effects, fit_effects=chosen,
                  per_bag=per_bag, start=_subset_fit(fit, keep, trials), max_nfev=max_nfev,
                  sigma=sigma, tether=0.05 * math.sqrt(n_fold))
    # the left-out insertion keeps its own specimen scales (and breathing phase),
    # estimated on it with every model and effect coefficient fixed
    # (its fracture, a specimen property too, lands on the sample where the full-data
    # model puts it: the data's drop, as the model with these effects sees it)
    tk = fit.trials[k]
    eff_k = fit.trial_effects(trials[k].bag)
    j_full = _fracture_index(fit.params.scaled(tk.stiffness_scale, tk.fracture_scale),
                             eff_k, trials[k])
    r_k = scale_hitting(fold.params, tk.stiffness_scale, tk.fracture_scale, eff_k,
                        trials[k], j_full) if j_full < trials[k].t.size else tk.fracture_scale
    own_start = scales_start([tk.stiffness_scale], [r_k],
                             {key: [vals[fit.bags.index(str(trials[k].bag))]]
                              for key, vals in (fit.per_bag or {}).items()},
                             [getattr(tk, 'fracture_force_scale', 1.0)],
                             [getattr(tk, 'cutting_scale', 1.0)])
    own = refine([trials[k]], fold.params, fold.held,
                 own_effects(fit, fold, trials[k], per_bag), fit_effects=(),
                 fit_model=False, max_nfev=8, sigma=sigma,
                 anchor_scales=False, threads=1, start=own_start)
    return own.predict([trials[k]])[0].force


#: A fit whose soft-L1 cost (in units of the noise, about n/2 at the noise) is more than this
#: times n/2 leaves residual well above the noise (RMS about 1.4 sigma): its staged base
#: estimates may carry the effect (:func:`restaged`).
EXCESS = 2.0


def _above_noise(fit, excess=EXCESS):
    """Return True when ``fit`` leaves residual well above the noise (:data:`EXCESS`)."""
    return 2.0 * float(fit.cost) > excess * int(fit.ndata)


def _undoing_moves(trials, undone, sigma):
    """Return True when the recordings with the effects undone differ by over the noise (RMS)."""
    n = sum(tr.f.size for tr in trials)
    return sum(float(np.sum((u.f - tr.f) ** 2)) for u, tr in zip(undone, trials)) > n * sigma ** 2


def _misplaced(sims, drops, reach):
    """Return True when a model fracture (``sims``) is over ``reach`` samples from its drop."""
    for sim, drop in zip(sims, drops):
        if drop is None:
            continue
        idx = sim.event_indices(ph.EV_FRACTURE)
        if idx.size == 0 or abs(int(idx[0]) - drop.index) > reach:
            return True
    return False


def restaged(trials, fit, chosen, per_bag, sigma, max_nfev, rounds=3, reach=FRACTURE_REACH,
             forced=False):
    """
    Return ``fit`` restaged on the recordings with its effects undone, while that gains.

    The baseline's staged estimates (stiffness cubic, viscous branch, fracture points, the
    speed laws X_f, G and a) were made on recordings that carry the missing effects, and the
    joint refinement does not leave that valley. Tissue motion is the plain case: the
    baseline puts fractures up to 40 samples off the measured drops, with a fracture force
    and a cutting law to match, and the joint fit from there finds half the amplitude
    (measured on the held-out seed at 125 Hz: A 0.082 mm for 0.2, cost 6.3e5; the truth's
    1.06e4).
    Each round the staged fit is redone on the recordings with the fitted effects undone
    (:func:`.backend.without_effects`), each fracture on the sample of the measured drop
    (found, as the baseline finds it, over the measured depth and speed with the force-side
    terms and the delay undone), then the joint fit with the effects runs from there. A
    round is run only while some model fracture is more than ``reach`` samples (the
    fracture search's) from its measured drop or, when undoing the effects moves the
    recordings by more than the noise, the residual is well above the noise
    (:data:`EXCESS`), and kept only when it lowers the criterion (there: 5.7e5, 4.9e4,
    3.4e4; A 0.192, 0.197, 0.199 mm). The second trigger is a second fracture (a probe
    recording: dF 25 N, w 2 mm, x2 15 mm among fractures at 10-17 mm): the cutting law staged
    on the extra peak keeps the joint fit at 6.9 times the noise's cost with every fracture
    in place; restaged, 1.05 times, and the candidate explains its region. ``forced`` runs
    the first round whatever the triggers say.
    """
    for k in range(rounds):
        undone = without_effects(trials, fit)
        drops = _drops(trials, undone)
        if not ((forced and k == 0) or _misplaced(fit.predict(trials), drops, reach)
                or (_above_noise(fit) and _undoing_moves(trials, undone, sigma))):
            break
        again = _restage_once(trials, fit, chosen, per_bag, sigma, max_nfev, undone, drops)
        if again is None:
            break
        again = settle(trials, again, chosen, per_bag, sigma, max_nfev)
        if not criterion(again) < criterion(fit):
            break
        fit = again
    return fit


def _drops(trials, undone):
    """Return the measured drop of each recording ``undone`` (over the measured depth, speed)."""
    return [find_fracture(SimpleNamespace(**dict(vars(u), x=tr.x, v=tr.v)))
            for u, tr in zip(undone, trials)]


def _restage_once(trials, fit, chosen, per_bag, sigma, max_nfev, undone=None, drops=None,
                  staged_nfev=STAGED_NFEV):
    """
    Return one round of :func:`restaged`, or None when the staging fails.

    Staged on ``undone``, its refinement given ``staged_nfev`` evaluations; then one joint fit;
    no settling.
    """
    undone = without_effects(trials, fit) if undone is None else undone
    drops = _drops(trials, undone) if drops is None else drops
    try:
        staged = fit_three_phase(undone, fracture_indices=[getattr(d, 'index', None)
                                                           for d in drops],
                                 max_nfev=staged_nfev)
    except ValueError:
        return None
    start = start_of(staged, fit.per_bag)
    return refine(trials, staged.params, staged.held, fit.effects, fit_effects=chosen,
                  per_bag=per_bag, start=start, max_nfev=step_budget(max_nfev), sigma=sigma)


def _phases_kept_at_middle(fit, span, df, name):
    """
    Return ``fit.per_bag`` with each recording's phase of ``name`` turned by ``-2 pi df t_mid``.

    After the frequency moves by ``df`` (Hz) the motion keeps its phase at the middle ``t_mid`` of
    the recording's span (s).
    """
    phase = (name, effect_object(name).phase_param)
    key = '.'.join(phase)
    per_bag = dict(fit.per_bag or {})
    if key in per_bag:
        mids = [0.5 * sum(span.get(str(b), (0.0, 0.0))) for b in fit.bags]
        per_bag[key] = [float(wrapped(phase, phi - 2.0 * math.pi * df * mid))
                        for phi, mid in zip(per_bag[key], mids)]
    return per_bag


def _periodic(effects):
    """Return the first of ``effects`` with a frequency and a phase (a tissue motion), or None."""
    return next((n for n in effects if effect_object(n).frequency_param
                 and effect_object(n).phase_param), None)


def motion_restarts(trials, fit, chosen, per_bag, sigma, max_nfev, steps=(0.15, 0.05, 0.025),
                    reach=2):
    """
    Return ``fit`` or a fit restaged from a tissue-motion frequency nearby, whichever is best.

    Over a recording of length ``T`` the motion's phase turns by ``2 pi T df`` for a frequency
    error ``df``, so the cost has many basins in ``f``, and the staged base carries what the
    motion fit misses. On a probe recording (0.1 mm at 0.5 Hz, 111 s) the reported fit ended
    at f 0.5005 Hz, A 16 % low and 16 times the noise's cost, which no restaging round
    improved; restaged from the truth's motion it reached 0.99 times. So while the fit stays
    above the noise (:data:`EXCESS`) it is restaged (:func:`restaged`, every parameter free)
    from the frequencies ``k step / T`` away (``0 < |k| <= reach``), the best by the criterion
    kept, for each of ``steps`` in turn (there: 8.2, 1.7 times; A 0.5 % off, 32 s). Each move
    keeps every recording's phase at the middle of its span (where the fit matched it; kept
    at t = 0, a move also turns the phase there by ``2 pi df T / 2``), and its first
    restaging round runs whatever the triggers of :func:`restaged` say (undoing tissue motion
    leaves the measured force as it is, so only a misplaced fracture would trigger it): on a
    short recording (the four speeds once, 50 Hz, 0.25 mm at 0.25 Hz) the fit stayed at 3.3
    times the noise's cost with f 1.2 % low; so moved, 0.96 times and f 0.06 % off (1.1 times
    and 0.2 % with the phase kept at 0).
    """
    span = recording_spans(trials)
    length = max(hi - lo for lo, hi in span.values())
    name = _periodic(fit.effects)
    key = effect_object(name).frequency_param if name is not None else None
    for step in steps:
        if name is None or not _above_noise(fit):
            break
        motion = fit.effects[name]
        best = fit
        for k in [k for k in range(-reach, reach + 1) if k]:
            # ``moved`` keeps ``fit``'s cost: restaged keeps a round only when it beats that,
            # and returns ``moved`` itself (no fit of its own) when none does; each
            # recording's phase is kept at the middle of its span, where the fit matched it
            df = k * step / length
            moved = replace(fit, effects=fit.effects.copy().add(
                name, **{**motion, key: motion[key] + df}),
                per_bag=_phases_kept_at_middle(fit, span, df, name))
            again = restaged(trials, moved, chosen, per_bag, sigma, max_nfev, forced=True)
            if again is not moved and criterion(again) < criterion(best):
                best = again
        fit = best
    return fit


#: The last-resort scan of the motion frequency (:func:`motion_scan`): its range, Hz
#: (breathing and heartbeat); the step over the scanned span T; the most frequencies; the
#: local minima of the coarse pass restaged in full. On the short-recording probe (T 56 s,
#: step 0.014 Hz) one restaging round from 0.007 Hz below the truth and 0.004 Hz above it
#: reached 19 and 25 times the noise's cost, from 0.007 Hz above 39, as low as the best
#: frequency far from the truth: hence several minima, not the lowest alone.
SCAN_RANGE = (0.05, 1.0)
SCAN_STEP_T = 0.8
SCAN_MAX = 80
SCAN_KEEP = 4


def with_motion(fit: Fit, name: str, start: dict, bags: Optional[Sequence[str]] = None) -> Fit:
    """
    Return ``fit`` with the motion ``start`` (a :func:`.candidates.motion_grid` row).

    Parameters
    ----------
    fit : Fit
        The fit the motion is added to.
    name : str
        The motion effect.
    start : dict
        ``A`` (m), ``f`` (Hz) and each recording's phase (rad) in ``_per_bag``.
    bags : sequence of str, optional
        The recordings of the per-recording phases (default: ``fit.bags``); 0 for a bag
        ``start`` has no phase of.

    Returns
    -------
    Fit
        A copy with the effect and its per-recording phases.

    """
    phis = start['_per_bag']['phi']
    effects = fit.effects.copy().add(name, A=start['A'], f=start['f'], phi=0.0)
    own = {f'{name}.phi': [phis.get(str(b), 0.0) for b in (bags or fit.bags)]}
    return replace(fit, effects=effects, per_bag={**(fit.per_bag or {}), **own})


def _lowest_minima(costs, keep):
    """Return the indices of the ``keep`` lowest local minima of the sequence ``costs``."""
    c = np.asarray(costs, dtype=float)
    idx = [k for k in range(c.size) if np.isfinite(c[k])
           and (k == 0 or c[k] <= c[k - 1]) and (k == c.size - 1 or c[k] <= c[k + 1])]
    return sorted(idx, key=lambda k: c[k])[:keep]


def _scan_trials(trials):
    """
    Return the indices of the trials :func:`motion_scan` scans.

    The first run of consecutive insertions of the longest recording that holds each of its speeds
    (within 2 %; a trial's speed is its median while it moves inwards in contact, not the
    approach's or the retraction's).
    """
    span = recording_spans(trials)
    if not span:
        return []
    bag = max(sorted(span), key=lambda b: span[b][1] - span[b][0])
    own = sorted((k for k, tr in enumerate(trials) if str(tr.bag) == bag and tr.t.size),
                 key=lambda k: trials[k].t[0])
    speeds = [insertion_speed_max([trials[k]]) for k in own]   # insertion speeds, m/s

    def seen(v, among):
        return any(abs(v - u) <= 0.02 * max(u, 1e-12) for u in among)
    keep, got = [], []
    for k, v in zip(own, speeds):
        keep.append(k)
        if not seen(v, got):
            got.append(v)
        if all(seen(u, got) for u in speeds):
            break
    return keep


def motion_scan(trials: Sequence[Trial], fit: Fit, chosen: list, name: str,
                sigma: float, max_nfev: int, progress: Progress = None) -> Optional[Fit]:
    """
    Return a fit with tissue motion found by a scan of its frequency, or None.

    When the baseline has taken the motion into its stiffness and relaxation (a short
    recording: four insertions, 0.25 mm at 0.25 Hz), the truth's motion added to it costs
    more than the baseline, so every gradient fit from a start moves away, and the
    periodograms of its residual have no line at the motion; restaged with the motion
    (:func:`restaged`), the base gives it back (``bench/motion_scan.py``). So on one
    recording's insertions of every speed (:func:`_scan_trials`: one phase to start, where
    the phases of several recordings from the periodogram of an absorbed residual start too
    far off; a short span, so few frequencies), each frequency of a grid starts the motion
    with the phase and amplitude of the periodogram there and gets one restaging round
    (:func:`_restage_once`, its staging given the budget of a joint step: the coarse pass
    only ranks the frequencies; on the tuning case half the time, the same minima); the
    :data:`SCAN_KEEP` lowest local minima of that coarse pass are restaged in full, and the
    best is carried to every recording: the base held at it, each recording's phase from
    the periodogram of what the motion-free model leaves, then the joint fit restaged.
    ``name`` must be a scanned effect (:attr:`.candidates.Candidate.scanned`, the tissue
    motion; other effects: None).

    Parameters
    ----------
    trials, fit, chosen : sequence of Trial, Fit, list of str
        The insertions, the fit of the round and the effects fitted in it.
    name : str
        The effect scanned.
    sigma : float
        The force noise, N.
    max_nfev : int
        Model evaluations per parameter of a joint step.
    progress : callable, optional
        Told what the scan does.

    Returns
    -------
    Fit or None
        The best restaged fit with the motion (carried to every recording), or None.

    """
    scanned = cand.candidate(name)
    if not scanned.scanned:
        return None
    keep = sorted(_scan_trials(trials))     # the fits keep the trials' order
    if not keep:
        return None
    sub = [trials[k] for k in keep]
    bag = str(sub[0].bag)
    span = recording_spans(sub)
    with_it = chosen + [name]
    per_bag = cand.per_recording_of(with_it)
    nfev = step_budget(max_nfev)
    sub_fit = fit if len(keep) == len(trials) else refine(
        sub, fit.params, fit.held, fit.effects, fit_effects=chosen,
        per_bag=cand.per_recording_of(chosen), start=_subset_fit(fit, keep, trials),
        max_nfev=nfev, sigma=sigma)
    lo, hi = SCAN_RANGE
    step = max(SCAN_STEP_T / max(span[bag][1] - span[bag][0], 1.0), (hi - lo) / (SCAN_MAX - 1))
    grid = lo + step * np.arange(min(SCAN_MAX, int((hi - lo) / step + 1e-9) + 1))
    say(progress, progress_step('frequency scan', 0, grid.size, f'last resort: {name} at '
                                f'{grid[0]:.3g}-{grid[-1]:.3g} Hz on {len(sub)} insertion(s) '
                                f'of {bag.rsplit("/", 1)[-1]}'))
    # the measured drops are found with the force-side effects undone: the motion (a depth
    # term) leaves them where they are, so one search serves every frequency
    drops = _drops(sub, without_effects(sub, sub_fit))
    coarse = []
    for k, start in enumerate(scanned.scan_starts(sub, sub_fit.predict(sub), grid)):
        coarse.append(_restage_once(sub, with_motion(sub_fit, name, start, [bag]), with_it,
                                    per_bag, sigma, max_nfev, drops=drops, staged_nfev=nfev))
        if (k + 1) % 10 == 0 or k + 1 == grid.size:
            say(progress, progress_step('frequency scan', k + 1, grid.size, indent=1))
    costs = [criterion(q) if q is not None else math.inf for q in coarse]
    # forced: undoing tissue motion leaves the measured force as it is (it acts on the
    # depth), so restaged's own triggers would refine only minima whose fractures are off
    fits = [restaged(sub, coarse[k], with_it, per_bag, sigma, max_nfev, forced=True)
            for k in _lowest_minima(costs, SCAN_KEEP)]
    if not fits:
        return None
    best = min(fits, key=criterion)
    if len(keep) == len(trials):
        return best
    # every recording: the base held at the scan's, each one's phase from what is left
    others = best.effects.copy()
    others.remove(name)
    held_base = refine(trials, best.params, best.held, others, fit_effects=(),
                       fit_model=False, max_nfev=8, sigma=sigma, start=None)
    motion = dict(best.effects[name])
    start = scanned.scan_starts(trials, held_base.predict(trials), [motion['f']])
    if not start:
        return None
    start = {**start[0], 'A': motion['A'], 'f': motion['f']}
    start['_per_bag']['phi'][bag] = best.per_bag[f'{name}.phi'][0]
    moved = with_motion(held_base, name, start, held_base.bags)
    joint = refine(trials, best.params, best.held, moved.effects, fit_effects=with_it,
                   per_bag=per_bag, start=moved, max_nfev=nfev, sigma=sigma)
    return restaged(trials, settle(trials, joint, with_it, per_bag, sigma, max_nfev), with_it,
                    per_bag, sigma, max_nfev, forced=True)


def final(trials, fit, chosen, per_bag, sigma, max_nfev):
    """Return the reported fit: ``fit`` settled, :func:`restaged`, :func:`motion_restarts`."""
    fit = settle(trials, fit, chosen, per_bag, sigma, max_nfev)
    fit = restaged(trials, fit, chosen, per_bag, sigma, max_nfev)
    return motion_restarts(trials, fit, chosen, per_bag, sigma, max_nfev)


def remap(trials, fit, name, start):
    """Return ``(params, held)`` of ``fit`` for a candidate's start (stiffness re-expanded)."""
    return remapped_stiffness(trials, fit, name, start), fit.held


class ThreePhaseBackend(Backend):
    """
    The three-phase model of paper 000 in the diagnosis (see the module's docstring).

    Every step is a function of this module or of :mod:`..identify.three_phase_fit`; the
    methods hold what the engine calls. Beyond the defaults of :class:`.backend.Backend`:
    the stiffness cubic re-expanded for a depth remap, a candidate converged by
    :func:`settle`, the reported fit settled, restaged and restarted (:func:`final`), the
    round's strongest candidate restaged (:func:`restaged`), a last-resort scan of the
    tissue motion's frequency (:func:`motion_scan`), the estimated entry points refined
    before the baseline (:func:`..identify.entry.refine_estimated_entries`) and each
    specimen fit started on the measured drops.
    """

    name = 'three_phase'
    model = ThreePhaseModel

    def baseline(self, trials: Sequence[Trial]) -> Fit:
        """
        Return :func:`..identify.three_phase_fit.fit_three_phase` of ``trials``.

        Parameters
        ----------
        trials : sequence of Trial
            The insertions (``t`` s, ``x`` m, ``v`` m/s, ``f`` N).

        Returns
        -------
        Fit
            The fit of the model without effects.

        """
        return fit_three_phase(trials)

    def refine(self, trials: Sequence[Trial], params: Any, held: Optional[dict] = None,
               effects: Optional[Effects] = None, **options: Any) -> Fit:
        """
        Return :func:`..identify.three_phase_fit.refine` (the same arguments).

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
        return refine(trials, params, held, effects, **options)

    def warm_start(self, trials: Sequence[Trial], fit: Fit, effects: Effects, sigma: float,
                   extra_per_bag: Optional[dict] = None, params: Any = None) -> Any:
        """
        Return :func:`warm_start` (each fracture re-placed for ``effects``).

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
        Return ``(params, held)`` with the stiffness cubic re-expanded (:func:`remap`).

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

    def settle(self, trials: Sequence[Trial], fit: Fit, fit_effects: Sequence[str],
               per_bag: Sequence[tuple], sigma: float, max_nfev: int, rounds: int = 3) -> Fit:
        """
        Return :func:`settle` (fracture placement and gradient steps alternated).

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

    def free_space_folds(self, trials: Sequence[Trial], fit: Fit, chosen: Sequence[str],
                         sigma: float, max_nfev: int = 5, mapper: Callable = map) -> list:
        """
        Return :func:`free_space_folds` (the folds at an outside speed, out of contact).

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
            Per insertion, the force predicted for it, N (NaN in contact), or None.

        """
        return free_space_folds(trials, fit, chosen, sigma, max_nfev, mapper)

    def final(self, trials: Sequence[Trial], fit: Fit, chosen: Sequence[str],
              per_bag: Sequence[tuple], sigma: float, max_nfev: int) -> Fit:
        """
        Return :func:`final` (settled, restaged, motion restarts).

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

    def restage(self, trials: Sequence[Trial], fit: Fit, chosen: Sequence[str],
                per_bag: Sequence[tuple], sigma: float, max_nfev: int) -> Fit:
        """
        Return :func:`restaged`.

        Parameters
        ----------
        trials : sequence of Trial
            The insertions (``t`` s, ``x`` m, ``v`` m/s, ``f`` N).
        fit : Fit
            The round's strongest candidate's joint fit.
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
            The restaged fit.

        """
        return restaged(trials, fit, chosen, per_bag, sigma, max_nfev)

    def scan(self, trials: Sequence[Trial], fit: Fit, chosen: Sequence[str], name: str,
             sigma: float, max_nfev: int, progress: Progress = None) -> Optional[Fit]:
        """
        Return :func:`motion_scan` (tissue motion only; None for every other effect).

        Parameters
        ----------
        trials : sequence of Trial
            The insertions (``t`` s, ``x`` m, ``v`` m/s, ``f`` N).
        fit : Fit
            The fit of the round.
        chosen : sequence of str
            The names of the effects whose parameters are fitted.
        name : str
            The candidate effect.
        sigma : float
            The force noise, N.
        max_nfev : int
            Model evaluations per parameter of a gradient run.
        progress : callable, optional
            Told what the step does, one line at a time.

        Returns
        -------
        Fit or None
            The fit with the effect, or None.

        """
        return motion_scan(trials, fit, chosen, name, sigma, max_nfev, progress)

    def refine_entries(self, trials: Sequence[Trial]) -> tuple:
        """
        Return :func:`..identify.entry.refine_estimated_entries` of ``trials``.

        Parameters
        ----------
        trials : sequence of Trial
            The insertions (``t`` s, ``x`` m, ``v`` m/s, ``f`` N).

        Returns
        -------
        tuple
            ``(trials, shifts)``; ``shifts`` is ``{bag: m}``.

        """
        return refine_estimated_entries(trials)

    def specimen_options(self, trials: Sequence[Trial]) -> dict:
        """
        Return ``{'fracs': [the measured drop of each trial]}``: the fractures' start.

        Parameters
        ----------
        trials : sequence of Trial
            The insertions (``t`` s, ``x`` m, ``v`` m/s, ``f`` N).

        Returns
        -------
        dict
            The options.

        """
        return {'fracs': [find_fracture(tr) for tr in trials]}

    def fit_extra(self, fit: Fit, trials: Sequence[Trial]) -> dict:
        """
        Return :func:`..identify.report.fit_extra` (each trial's NRMSD with the file).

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
        return fit_extra(fit, trials)


#: the backend instance (the registry's: :mod:`.registry`)
THREE_PHASE = ThreePhaseBackend()
