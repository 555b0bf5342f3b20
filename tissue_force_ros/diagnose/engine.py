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
   parameters from several starts (:mod:`.candidates`); it is a finding only when the BIC
   drops, its size (a size parameter's interval, or the force it makes) excludes "no
   effect", it explains its own region
   (the residual there falls by a quarter or more) and the leave-one-insertion-out held-out
   NRMSD over that region improves. Effects are added by forward selection and re-checked
   by removal.
4. ``confidence`` is calibrated on resampled clean sets: recordings simulated from the
   selected model without the effect (same motions, the estimated noise and specimen spread)
   give the null distribution of the region gain; the confidence is the normal probability
   of the observed gain against that null (see docs/diagnose.md).
5. Structured residual left over is reported as unexplained, never forced onto a name.
"""

from dataclasses import dataclass, field, replace
import math
from types import SimpleNamespace

import numpy as np

from . import candidates as cand
from .regions import label_samples, locate
from ..identify.per_recording import bounds_of, scales_start
from ..identify.three_phase_fit import (fit_three_phase, nrmsd, polish_fracture_scales,
                                        refine, soft_l1_cost)
from ..model import phases as ph
from ..model.effects import effect_names, SPECS
from ..model.three_phase import ThreePhaseModel

SCHEMA = 'tissue_force.diagnosis/1'


@dataclass
class Candidate:
    """One candidate effect fitted jointly with the base model."""

    name: str
    fit: object
    delta_bic: float
    where: list          # boolean mask per trial
    region_gain: float   # 1 - SSE_after / SSE_before over its region (full data)
    interval_ok: bool
    z_strength: float
    params: dict = field(default_factory=dict)
    explained: dict = field(default_factory=dict)   # located region -> fraction of excess removed
    collinear: tuple = ()                            # (effect param, model param, correlation)
    heldout_before: float = float('nan')
    heldout_after: float = float('nan')
    confidence: float = 0.0


def _say(progress, msg):
    if progress:
        progress(msg)


def _subset_fit(fit, keep):
    """Return a shallow view of ``fit`` with only the trials in ``keep`` (for warm starts)."""
    return SimpleNamespace(trials=[fit.trials[k] for k in keep], per_bag=fit.per_bag)


def _effect_mask(fit, name, trials, sigma):
    """Samples where the fitted effect changes the predicted force by more than the noise."""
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


def criterion(fit):
    """
    Return the BIC of ``fit`` under the likelihood the fit maximises.

    The joint fit minimises a soft-L1 loss of the residuals in units of the estimated noise
    (robust to a fracture sample placed one sample off); with the noise fixed, twice that
    cost is the -2 log-likelihood, so ``2 cost + k ln n`` is the matching BIC. Comparing a
    robust fit by the Gaussian SSE instead ranks fits by a criterion they did not minimise.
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


def _sse(trials, sims, masks):
    return sum(float(np.sum((tr.f[m] - s.force[m]) ** 2)) for tr, s, m in
               zip(trials, sims, masks))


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


def _drop_lag(effects, trial):
    """Return the samples by which the measured drop trails the tissue fracture (a delay)."""
    if 'sensor_delay' not in effects or trial.t.size < 2:
        return 0
    dt = float(np.median(np.diff(trial.t)))
    return int(round(effects['sensor_delay']['delay'] / dt)) if dt > 0 else 0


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


# effects that change the depth the tissue sees, which the baseline cubic F_S has absorbed
REMAPS = ('contact_offset', 'tool_compliance')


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
    if name not in REMAPS:
        return fit.params
    xs, xsn = [], []
    for tr, sim in zip(trials, fit.predict(trials)):
        m = (sim.phase == ph.DEFORMATION) & (tr.v > 0)
        if name == 'contact_offset':
            seen = tr.x - start['x0']
        else:
            seen = tr.x - sim.tissue_force / max(start['k_t'], 1e-9)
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


def _warm_start(trials, fit, effects, sigma, extra_per_bag=None, params=None):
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
    r = polish_fracture_scales(trials, params, s, r, effects_of, sigma, cost=soft_l1_cost)
    return scales_start(s, r, per_bag)


def settle(trials, fit, fit_effects, per_bag, sigma, max_nfev, rounds=3):
    """
    Alternate the discrete fracture placement and gradient steps until neither gains.

    The fracture samples are fixed inside least_squares and moved between its runs, so a
    continuous parameter coupled to them (a delay shifting the drop) needs a few rounds.
    """
    def step(f):
        return refine(trials, f.params, f.held, f.effects, fit_effects=fit_effects,
                      per_bag=per_bag, start=_warm_start(trials, f, f.effects, sigma),
                      max_nfev=max(5, max_nfev // 3), sigma=sigma)
    return alternate(fit, step, rounds)


def alternate(fit, step, rounds=3):
    """Return the best of ``fit`` and ``step`` (fit -> fit) repeated until it gains < 1e-4."""
    for _ in range(rounds):
        again = step(fit)
        gained = again.cost < fit.cost * (1.0 - 1e-4)
        if again.cost < fit.cost:
            fit = again
        if not gained:
            break
    return fit


def _screen_candidate(be, trials, current, chosen, name, sigma, screen_nfev=6):
    """
    Fit effect ``name`` briefly from each start with the base model held; return the best.

    Only the effect's parameters and the specimen scales move (a few columns of Jacobian
    instead of ~30), which ranks the candidates cheaply; the joint fit follows for the
    promising ones (:func:`_joint_candidate`).
    """
    fits = _screen_fits(be, trials, current, chosen, name, sigma, screen_nfev)
    return fits[0] if fits else None


def _distinct(a, b, name):
    """True when the fits ``a`` and ``b`` hold effect ``name`` at different values (> 20 %)."""
    return any(abs(u - v) > 0.2 * max(abs(u), abs(v))
               for u, v in zip(a.effects[name].values(), b.effects[name].values()))


def _screen_fits(be, trials, current, chosen, name, sigma, screen_nfev=6):
    """Return the screening fits of effect ``name`` from each of its starts, best first."""
    sims = current.predict(trials)
    per_bag = [k for k in cand.per_recording() if k[0] in chosen + [name]]
    fits = []
    bags = sorted({str(tr.bag) for tr in trials})
    for start in cand.starts(name, trials, sims, sigma) + be.starts(name, trials, current):
        start = dict(start)
        own = {f'{name}.{key}': [float(vals.get(b, start[key])) for b in bags]
               for key, vals in start.pop('_per_bag', {}).items()}
        # keys starting with '_' are for the backend (a change of the model with the start;
        # '_nfev': the evaluations a start needs, when the model moves with it)
        effects = current.effects.copy().add(name, **{k: v for k, v in start.items()
                                                      if not k.startswith('_')})
        params, held = be.remap(trials, current, name, start)
        # a start that changes the model (an interface taken out) refits the model too
        changed = any(k.startswith('_') for k in start)
        try:
            fit = be.refine(trials, params, held, effects,
                            fit_effects=chosen + [name], per_bag=per_bag, fit_model=changed,
                            start=be.warm_start(trials, current, effects, sigma, own, params),
                            max_nfev=int(start.get('_nfev', screen_nfev)), sigma=sigma)
        except (ValueError, FloatingPointError):
            continue
        fits.append(fit)
    return sorted(fits, key=lambda f: f.cost)


def _joint_candidate(be, trials, screened, chosen, name, sigma, max_nfev):
    """Fit effect ``name`` jointly with the base model from its screened solution."""
    per_bag = [k for k in cand.per_recording() if k[0] in chosen + [name]]
    fit = be.refine(trials, screened.params, screened.held, screened.effects,
                    fit_effects=chosen + [name], per_bag=per_bag, start=screened,
                    max_nfev=max_nfev, sigma=sigma)
    return be.converge(trials, fit, chosen + [name], per_bag, sigma, max_nfev)


def _joint_starts(fits, name):
    """
    Return the screened fits the joint fit of ``name`` starts from (``fits`` best first).

    The best; for a depth remap (:data:`REMAPS`) also the best at a different value, since
    with the base held its screening cost says little (the cubic has absorbed the remap).
    """
    if name not in REMAPS:
        return fits[:1]
    return fits[:1] + [f for f in fits[1:] if _distinct(f, fits[0], name)][:1]


def _joint_best(be, trials, starts, chosen, name, sigma, max_nfev):
    """Return the best (by :func:`criterion`) of the joint fits from ``starts``."""
    return min((_joint_candidate(be, trials, p, chosen, name, sigma, max_nfev)
                for p in starts), key=criterion)


def _fit_candidate(be, trials, current, chosen, name, sigma, max_nfev, screen_nfev=6):
    """
    Screen effect ``name``, then fit it jointly as the diagnosis does (a depth remap always;
    another effect unless the screening gained nothing).
    """
    fits = _screen_fits(be, trials, current, chosen, name, sigma, screen_nfev)
    if not fits:
        return None
    if name not in REMAPS and fits[0].cost > current.cost * (1.0 - 1e-4):
        return fits[0]
    return _joint_best(be, trials, _joint_starts(fits, name), chosen, name, sigma, max_nfev)


def _k_effect(name, n_bags):
    """Return the number of coefficients effect ``name`` adds (per-recording ones per bag)."""
    return sum(n_bags if q.per_recording else 1 for q in SPECS[name].params)


def heldout(trials, fit, chosen, sigma, max_nfev=5):
    """Leave-one-insertion-out predictions: fit on the others, predict the one left out."""
    n = len(trials)
    if n < 2:   # one insertion: nothing to leave out, the figures are in-sample
        return [sim.force for sim in fit.predict(trials)]
    per_bag = [k for k in cand.per_recording() if k[0] in chosen]
    speeds = np.array([float(np.max(tr.v)) for tr in trials])
    preds = []
    for k in range(n):
        keep = [j for j in range(n) if j != k]
        lo, hi = speeds[keep].min(), speeds[keep].max()
        if n > 2 and not (0.98 * lo <= speeds[k] <= 1.02 * hi):
            # the speed laws X_f(v), G(v), a(v) would be extrapolated: such a fold tests the
            # polynomial, not the physics, so it is left out of the held-out score
            preds.append(None)
            continue
        others = [trials[j] for j in keep]
        # tethered to the full-data solution: what the other insertions cannot see (e.g.
        # a(v) at the left-out speed) keeps its full-data value instead of drifting
        n_fold = sum(trials[j].t.size for j in keep)
        fold = refine(others, fit.params, fit.held, fit.effects, fit_effects=chosen,
                      per_bag=per_bag, start=_subset_fit(fit, keep), max_nfev=max_nfev,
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
                                  for key, vals in (fit.per_bag or {}).items()})
        own = refine([trials[k]], fold.params, fold.held,
                     own_effects(fit, fold, trials[k], per_bag), fit_effects=(),
                     fit_model=False, max_nfev=8, sigma=sigma,
                     anchor_scales=False, threads=1, start=own_start)
        preds.append(own.predict([trials[k]])[0].force)
    return preds


def own_effects(fit, fold, trial, per_bag):
    """
    Return the effects of a left-out insertion: the fold's, with its recording's own values.

    The per-recording parameters (a breathing phase) belong to the recording, not to the
    physics the other insertions teach: they come from the full-data fit.
    """
    eff = fold.effects.copy()
    full = fit.trial_effects(trial.bag)
    for name, q in per_bag:
        if name in eff and name in full:
            eff.add(name, **{q: full[name][q]})
    return eff


def _nrmsd_masked(trials, preds, masks):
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


def _score(trials, fit, ref, name, sigma, labels, located):
    """Return the :class:`Candidate` of effect ``name`` (fit) against the fit without it."""
    ref_sims, fit_sims = ref.predict(trials), fit.predict(trials)
    # where it shows: where the effect itself changes the prediction, and where the fit
    # with it differs from the fit without it (an offset or a compliance re-expands F_S, so
    # switching the effect off alone is no measure of where it acts)
    masks = []
    for m, a, b in zip(_effect_mask(fit, name, trials, sigma), fit_sims, ref_sims):
        d = np.abs(a.force - b.force)
        masks.append(m | (d > max(0.5 * sigma, 0.05 * float(d.max()) if d.size else 0.0)))
    before = _sse(trials, ref_sims, masks)
    after = _sse(trials, fit_sims, masks)
    z = _strength(fit, name)
    if z <= 2.0 and len(SPECS[name].params) > 1:
        z = max(z, _size_z(trials, fit, name))
    c = Candidate(name, fit, criterion(fit) - criterion(ref), masks,
                  1.0 - after / before if before > 0 else 0.0, z > 2.0, z,
                  dict(fit.effects[name]),
                  explained_regions(trials, ref_sims, fit_sims, masks, labels, located, sigma))
    c.collinear = _collinear(fit, name)
    return c


def _passes(c):
    """
    Return True when candidate ``c`` passes the in-sample gates of a finding.

    BIC lower by more than 10, the size parameter's interval excludes "no effect", the SSE
    where the effect acts falls by a quarter, and it explains a located region (half of that
    region's excess residual or more): a bump fitted to one wiggle of a ripple does not.
    """
    return (c.delta_bic < -10 and c.interval_ok and c.region_gain > 0.25
            and any(m.any() for m in c.where)
            and max(c.explained.values(), default=0.0) >= 0.5)


def _where(trials, sims, masks):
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


def _resample_clean(be, trials, fit, sigma, rng):
    """
    Return recordings simulated from ``fit`` and the specimen scales they were drawn with.

    Same motions, white noise of ``sigma``, specimen scales redrawn with the spread of the
    fitted ones. The scales drawn are the start of the clean set's base fit: its fracture
    samples are where the simulated drops are, as on the recording, where the baseline placed
    them (a start from the recording's scales would leave drops tens of samples off in slow
    insertions, a misfit any candidate touching the fracture could claim).
    """
    s = np.array([tf.stiffness_scale for tf in fit.trials])
    r = np.array([tf.fracture_scale for tf in fit.trials])
    sd_s = float(np.std(np.log(s))) if s.size > 1 else 0.0
    sd_r = float(np.std(np.log(r))) if r.size > 1 else 0.0
    out, drawn = [], []
    for tr in trials:
        s_k, r_k = math.exp(rng.normal(0, sd_s)), math.exp(rng.normal(0, sd_r))
        sim = be.model(fit.params.scaled(s_k, r_k), fit.trial_effects(tr.bag),
                       check=False).simulate(tr.t, tr.x, tr.v)
        out.append(SimpleNamespace(bag=tr.bag, index=tr.index, t=tr.t, x=tr.x, v=tr.v,
                                   f=sim.force + rng.normal(0, sigma, tr.t.size),
                                   segments=getattr(tr, 'segments', [])))
        drawn.append(SimpleNamespace(stiffness_scale=s_k, fracture_scale=r_k))
    return out, SimpleNamespace(trials=drawn, per_bag=fit.per_bag)


def _null_gain(be, trials, fit_without, chosen, name, sigma, n_sets, seed, max_nfev,
               progress=None):
    """Return the region gains of candidate ``name`` on clean sets simulated without it."""
    rng = np.random.default_rng(seed)
    gains = []
    rest = [k for k in cand.per_recording() if k[0] in chosen]
    for _ in range(n_sets):
        clean, drawn = _resample_clean(be, trials, fit_without, sigma, rng)
        base = be.refine(clean, fit_without.params, fit_without.held, fit_without.effects,
                         fit_effects=chosen, per_bag=rest, start=drawn, max_nfev=max_nfev,
                         sigma=sigma)
        c = _fit_candidate(be, clean, base, chosen, name, sigma, max_nfev)
        if c is None:
            continue
        masks = _effect_mask(c, name, clean, sigma)
        before = _sse(clean, base.predict(clean), masks)
        after = _sse(clean, c.predict(clean), masks)
        # a fit that makes its region worse fakes nothing: its gain counts as none
        gains.append(max(1.0 - after / before, 0.0) if before > 0 else 0.0)
        _say(progress, f'  clean set: region gain {gains[-1]:.3f}, '
                       f'dBIC {criterion(c) - criterion(base):.1f}, {dict(c.effects[name])}')
    return gains


def _confidence(gain, null):
    if not null:
        return 0.5
    mu = float(np.mean(null))
    sd = max(float(np.std(null)), 0.02, 0.25 * abs(mu))
    return float(0.5 * (1.0 + math.erf((gain - mu) / (sd * math.sqrt(2.0)))))


def noise_of(trials, fit):
    """
    Return the force noise, N: the fit's free-space estimate, else from the residual itself.

    Without samples out of contact (a recording that starts on the surface) the noise is the
    robust spread of the residual's first differences over 2 (a model misfit changes slowly
    from sample to sample, the noise does not).
    """
    if any(int(np.sum(tr.x < -1e-4)) > 10 for tr in trials) and math.isfinite(fit.noise_n) \
            and fit.noise_n > 0:
        return float(fit.noise_n)
    d = np.concatenate([np.diff(tr.f - sim.force) / math.sqrt(2.0)
                        for tr, sim in zip(trials, fit.predict(trials)) if tr.t.size > 2])
    sigma = float(1.4826 * np.median(np.abs(d - np.median(d)))) if d.size else float('nan')
    return sigma if math.isfinite(sigma) and sigma > 0 else float(fit.noise_n)


def _origin_fit(be, trials, base, sigma, max_nfev):
    """
    Return the baseline with the depth origin fitted (a contact offset ``x0``), or None.

    The joint fit from the baseline, then, if better, the joint fit from a staged fit redone
    in the depth the tissue sees (``x - x0``): with the origin at the force onset (no setup
    record) the baseline mimics the force already there at depth zero with a fast viscous
    branch (K1 25x too stiff, tau_s 25x too short), a valley the joint fit does not leave.
    (Tried for tissue motion too: the in-sample fit gained, A 0.155 mm for 0.2 instead of
    0.086, but the held-out NRMSD doubled.)
    """
    p = _screen_candidate(be, trials, base, [], 'contact_offset', sigma)
    if p is None:
        return None
    fit = _joint_candidate(be, trials, p, [], 'contact_offset', sigma, max_nfev)
    x0 = fit.effects['contact_offset']['x0']
    moved = []
    for tr in trials:
        moved.append(SimpleNamespace(**vars(tr)))
        moved[-1].x = tr.x - x0
    try:
        staged = be.baseline(moved)
    except ValueError:
        return fit
    again = be.refine(trials, staged.params, staged.held, fit.effects,
                      fit_effects=['contact_offset'], start=staged, max_nfev=max_nfev,
                      sigma=sigma)
    again = be.settle(trials, again, ['contact_offset'], [], sigma, max_nfev)
    return again if again.cost < fit.cost else fit


@dataclass(frozen=True)
class Backend:
    """
    A model's side of the diagnosis: everything the engine asks of the model goes here.

    ``baseline(trials)`` is the identification fit; ``refine`` the joint refinement of model,
    specimen scales and effect parameters (the arguments of
    :func:`..identify.three_phase_fit.refine`); ``warm_start(trials, fit, effects, sigma,
    extra_per_bag, params)`` the start of a candidate's fit; ``remap(trials, fit, name,
    start)`` the model (params, held) re-expressed for a candidate's start: for an effect that
    changes the depth the tissue sees (:data:`REMAPS`), or a start that changes the model
    (keys starting with ``_``); ``settle`` the refinement run to convergence;
    ``heldout(trials, fit, chosen, sigma)`` the leave-one-insertion-out predictions;
    ``converge`` a fit with effects converged as far as the backend can (``settle``'s
    arguments; the candidates' joint fits and the reported one);
    ``starts(name, trials, fit)`` the backend's own starts of a candidate, beyond those of
    :func:`.candidates.starts`; ``model`` the Model class.
    """

    model: type
    baseline: object
    refine: object
    warm_start: object
    remap: object
    settle: object
    heldout: object
    converge: object
    starts: object


def _remap_three_phase(trials, fit, name, start):
    return remapped_stiffness(trials, fit, name, start), fit.held


THREE_PHASE = Backend(ThreePhaseModel, fit_three_phase, refine, _warm_start, _remap_three_phase,
                      settle, heldout, settle, lambda name, trials, fit: [])


def backend(model):
    """Return the :class:`Backend` of ``model`` ('three_phase' or 'layered')."""
    if model == 'three_phase':
        return THREE_PHASE
    if model == 'layered':
        from .layered import LAYERED
        return LAYERED
    raise ValueError(f'unknown model {model!r}: three_phase or layered')


def origin_estimated(trials):
    """Return True when a trial's entry point was estimated (no setup record, no option)."""
    return any('entry_point' in (getattr(tr, 'setup', None) or {}).get('estimated', ())
               for tr in trials)


def diagnose_trials(trials, model='three_phase', progress=None, max_effects=3, loo=True,
                    calibration_sets=3, seed=0, max_nfev=20, candidates=None, fits=None):
    """
    Diagnose ``trials`` against ``model``; return the SPEC section 6 document (a dict).

    :param candidates: effect names to try (default: the whole library)
    :param calibration_sets: resampled clean sets per finding for the confidence
    :param fits: a dict that receives the 'baseline' and 'final' fits (for the report)
    """
    be = backend(model)
    names = list(candidates or effect_names())
    _say(progress, 'baseline fit')
    base = be.baseline(trials)
    sigma = noise_of(trials, base)
    base = be.settle(trials, base, [], [], sigma, 3 * max_nfev)
    # without a setup record the depth origin is the force onset, which lags the surface: a
    # contact offset cannot be told from that estimate, so it joins the baseline
    nuisance = []
    origin_unknown = origin_estimated(trials) and 'contact_offset' in names
    if origin_unknown:
        names.remove('contact_offset')
        _say(progress, 'entry point estimated from the force onset: the depth origin is '
                       'fitted with the baseline')
        fit = _origin_fit(be, trials, base, sigma, max_nfev)
        if fit is not None and criterion(fit) < criterion(base):
            base, nuisance = fit, ['contact_offset']
    sims = base.predict(trials)
    labels = [label_samples(tr, sim) for tr, sim in zip(trials, sims)]
    located = baseline_located = locate(trials, sims, labels, sigma)
    _say(progress, 'baseline held-out predictions')
    base_preds = be.heldout(trials, base, nuisance, sigma) if loo else [s.force for s in sims]
    all_masks = [np.ones(tr.t.size, dtype=bool) for tr in trials]
    baseline = {'nrmsd': float(base.nrmsd),
                'heldout_nrmsd': float(_nrmsd_masked(trials, base_preds, all_masks))}
    current, chosen, findings = base, list(nuisance), []
    tried = {}   # effect -> its last Candidate (for the identifiability notes)
    current_preds = base_preds
    significant = [r for r in located if r.significant]
    for round_ in range(max_effects if significant else 0):
        if round_:
            sims = current.predict(trials)
            labels = [label_samples(tr, sim) for tr, sim in zip(trials, sims)]
            located = locate(trials, sims, labels, sigma)
            if not any(r.significant for r in located):
                break   # the selected model explains every region: nothing left to name
        # the same optimisation budget without a new effect: candidates are compared with
        # this refit, so a candidate is not credited with what more iterations alone give
        _say(progress, 'null refit')
        null = be.refine(trials, current.params, current.held, current.effects,
                         fit_effects=chosen, per_bag=[k for k in cand.per_recording()
                                                      if k[0] in chosen],
                         start=current, max_nfev=max_nfev, sigma=sigma)
        if null.cost < current.cost:
            current = null
        trials_c = []
        n_bags = len({str(tr.bag) for tr in trials})
        n_data = sum(tr.t.size for tr in trials)
        # the screening's null: the same brief refit of the specimen scales without a new
        # effect (the scales alone gain a little, which no candidate may claim)
        null_p = be.refine(trials, current.params, current.held, current.effects,
                           fit_effects=chosen, per_bag=[k for k in cand.per_recording()
                                                        if k[0] in chosen],
                           fit_model=False, start=current, max_nfev=6, sigma=sigma)
        floor = min(null_p.cost, current.cost)
        screened = []
        for name in names:
            if name in chosen:
                continue
            tries = _screen_fits(be, trials, current, chosen, name, sigma)
            if not tries:
                continue
            p = tries[0]
            score = 2.0 * (p.cost - floor) + _k_effect(name, n_bags) * math.log(n_data)
            _say(progress, f'screen {name}: dBIC {score:.1f}, {dict(p.effects[name])}')
            screened.append((score, name, _joint_starts(tries, name)))
        # the joint fit for every candidate the screening favours (at most five) and for at
        # least three: an effect collinear with base parameters (a contact offset with the
        # stiffness cubic) can gain only once those move with it; so the depth remaps always
        # get one (with the base held, a right compliance screens at dBIC +1e5)
        screened.sort(key=lambda item: item[0])
        joint = [item for item in screened if item[0] < -10][:5]
        joint += [item for item in screened if item not in joint][:max(0, 3 - len(joint))]
        joint += [item for item in screened if item not in joint and item[1] in REMAPS]
        for score, name, ps in joint:
            _say(progress, f'candidate {name}')
            fit = _joint_best(be, trials, ps, chosen, name, sigma, max_nfev)
            c = _score(trials, fit, current, name, sigma, labels, located)
            if _passes(c):
                # the fair null: the same model without the effect, refitted from the
                # candidate's own solution with the same treatment, so both end in the same
                # basin and the effect is not credited with what more iterations alone give
                rest = [k for k in cand.per_recording() if k[0] in chosen]
                null_c = be.refine(trials, fit.params, fit.held, fit.effects.copy().remove(name),
                                   fit_effects=chosen, per_bag=rest, start=fit,
                                   max_nfev=max(4, max_nfev // 2), sigma=sigma)
                null_c = be.settle(trials, null_c, chosen, rest, sigma, max_nfev)
                if criterion(null_c) < criterion(current):
                    c = _score(trials, fit, null_c, name, sigma, labels, located)
            trials_c.append(c)
            tried[name] = c
            _say(progress, f'  {name}: dBIC {c.delta_bic:.1f}, region gain {c.region_gain:.3f}, '
                           f'z {c.z_strength:.1f}, explains '
                           f'{ {k: round(v, 2) for k, v in c.explained.items()} }, '
                           f'nfev {fit.nfev}, {c.params}')
        # a finding must explain a located region (most of its excess residual), not only
        # the samples it touches: a bump fitted to one wiggle of a ripple explains neither
        viable = [c for c in trials_c if _passes(c)]
        viable.sort(key=lambda c: c.delta_bic)
        accepted = None
        for c in viable[:2]:
            _say(progress, f'held-out proof of {c.name}')
            preds = be.heldout(trials, c.fit, chosen + [c.name], sigma) if loo else \
                [s.force for s in c.fit.predict(trials)]
            c.heldout_before = _nrmsd_masked(trials, current_preds, c.where)
            c.heldout_after = _nrmsd_masked(trials, preds, c.where)
            _say(progress, f'  held-out NRMSD over its region: {c.heldout_before:.4%} -> '
                           f'{c.heldout_after:.4%}')
            if c.heldout_after < 0.98 * c.heldout_before:
                accepted = (c, preds)
                break
        if accepted is None:
            break
        c, preds = accepted
        if calibration_sets:
            _say(progress, f'confidence of {c.name} on resampled clean sets')
            null = _null_gain(be, trials, current, chosen, c.name, sigma, calibration_sets,
                              seed + len(chosen), max_nfev, progress)
            c.confidence = _confidence(c.region_gain, null)
            _say(progress, f'  region gain {c.region_gain:.3f} against clean sets '
                           f'{[round(g, 3) for g in null]}: confidence {c.confidence:.2f}')
        else:
            c.confidence = min(0.99, c.region_gain)
        findings.append(c)
        chosen.append(c.name)
        current, current_preds = c.fit, preds
        # re-check: an earlier effect that the new one makes redundant is dropped
        for old in [f for f in findings[:-1]]:
            _say(progress, f're-check {old.name} given {c.name}')
            rest = [n for n in chosen if n != old.name]
            fit_wo = be.refine(trials, current.params, current.held,
                               current.effects.copy().remove(old.name), fit_effects=rest,
                               per_bag=[k for k in cand.per_recording() if k[0] in rest],
                               start=current, max_nfev=max_nfev, sigma=sigma)
            d_removal = criterion(fit_wo) - criterion(current)
            if d_removal < 10.0:
                _say(progress, f'  {old.name} is redundant (dBIC of removal '
                               f'{d_removal:.1f}): dropped')
                findings.remove(old)
                chosen.remove(old.name)
                current = fit_wo
                current_preds = be.heldout(trials, current, chosen, sigma) if loo else \
                    [s.force for s in current.predict(trials)]
    if chosen:
        # the selected model, converged further: the reported parameters and what is left
        _say(progress, 'final fit of the selected model')
        current = be.converge(trials, current, chosen,
                              [k for k in cand.per_recording() if k[0] in chosen], sigma,
                              3 * max_nfev)
    if fits is not None:
        fits.update(baseline=base, final=current, trials=trials)
    # final residual: what is left unexplained
    sims = current.predict(trials)
    labels = [label_samples(tr, sim) for tr, sim in zip(trials, sims)]
    left = [r for r in locate(trials, sims, labels, sigma) if r.significant]
    unexplained = [{'where': {'phases': [r.region], 'depth_m': r.depth_m, 'time_s': r.time_s},
                    'description': f'{r.region}: {r.describe()}'} for r in left]
    out_findings = []
    for c in sorted(findings, key=lambda c: c.delta_bic):
        sims_c = c.fit.predict(trials)
        params = {k: float(v) for k, v in current.effects[c.name].items()}
        for key, vals in current.per_bag.items():
            n, k = key.split('.')
            if n == c.name:
                params[k] = float(vals[0])
                params[f'{k}_per_recording'] = vals
        params = {k: v for k, v in params.items() if isinstance(v, float)}
        out_findings.append({
            'effect': c.name, 'confidence': round(float(c.confidence), 4),
            'where': _where(trials, sims_c, c.where), 'parameters': params,
            'heldout_nrmsd_before': float(c.heldout_before),
            'heldout_nrmsd_after': float(c.heldout_after),
            'delta_bic': float(c.delta_bic),
            'explanation': SPECS[c.name].sentence.format(**current.effects[c.name]),
            'parameter_stderr': {k: float(v) for k, v in current.stderr.items()
                                 if k.startswith(c.name + '.')},
            'region_gain': float(c.region_gain),
        })
    identifiability = []
    if origin_unknown:
        fitted = (f'the origin is fitted with the baseline (x0 = '
                  f'{current.effects["contact_offset"]["x0"] * 1e3:+.3f} mm)' if nuisance else
                  'an origin fitted with the baseline did not improve on the estimate')
        identifiability.append({
            'effect': 'contact_offset', 'parameter': 'contact_offset.x0',
            'correlated_with': 'entry_point', 'correlation': 1.0,
            'note': f'the entry point was estimated from the force onset (no setup record), '
                    f'so a contact offset cannot be told apart from the depth origin; '
                    f'{fitted}; '
                    f'{cand.separate_text("contact_offset")}.'})
    for name, c in tried.items():
        if name in chosen or not c.collinear or abs(c.collinear[2]) < 0.9:
            continue
        if c.delta_bic >= -10 and max(c.explained.values(), default=0.0) < 0.25:
            continue   # nothing there to separate
        identifiability.append({
            'effect': name, 'parameter': c.collinear[0], 'correlated_with': c.collinear[1],
            'correlation': round(c.collinear[2], 3),
            'note': f'{name} could not be told apart from {c.collinear[1]} in these '
                    f'recordings (correlation {c.collinear[2]:+.2f}); '
                    f'{cand.separate_text(name)}.'})
    if any(f['confidence'] > 0.5 for f in out_findings):
        verdict = 'missing_physics'   # low-confidence findings alone do not make a verdict
    elif unexplained:
        verdict = 'unexplained_mismatch'
    else:
        verdict = 'no_significant_mismatch'
    return {
        'schema': SCHEMA, 'model': model, 'verdict': verdict, 'baseline': baseline,
        'findings': out_findings, 'unexplained': unexplained,
        'identifiability': identifiability,
        'located': [{'region': r.region, 'significant': r.significant, 'n': r.n,
                     'bias_z': r.bias_z, 'rms_ratio': r.rms_ratio,
                     'description': r.describe()} for r in baseline_located],
        'noise_n': float(sigma), 'n_trials': len(trials),
        'heldout': ('leave-one-insertion-out' if loo and len(trials) > 1 else
                    'in-sample (one insertion: nothing to leave out)' if loo else
                    'in-sample (--no-heldout)'),
        'final': {'nrmsd': float(current.nrmsd), 'effects': chosen, 'nuisance': nuisance,
                  'params': current.params.to_dict()},
    }


def run_diagnosis(paths, model='three_phase', progress=None, **kw):
    """Load the bags at ``paths`` and return :func:`diagnose_trials` of their insertions."""
    from ..bag.trials import load_trials
    trials = load_trials(list(paths))
    if not trials:
        raise ValueError('no insertion found in the bags')
    return diagnose_trials(trials, model=model, progress=progress, **kw)
