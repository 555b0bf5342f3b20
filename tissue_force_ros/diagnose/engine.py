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
   drops, its size parameter's interval excludes "no effect", it explains its own region
   (the residual there falls by a quarter or more) and the leave-one-insertion-out held-out
   NRMSD over that region improves. Effects are added by forward selection and re-checked
   by removal.
4. ``confidence`` is calibrated on resampled clean sets: recordings simulated from the
   selected model without the effect (same motions, the estimated noise and specimen spread)
   give the null distribution of the region gain; the confidence is the normal probability
   of the observed gain against that null (see docs/diagnose.md).
5. Structured residual left over is reported as unexplained, never forced onto a name.
"""

from dataclasses import dataclass, field
import math
from types import SimpleNamespace

import numpy as np

from . import candidates as cand
from .regions import label_samples, locate
from ..identify.fracture import find_fracture
from ..identify.three_phase_fit import fit_three_phase, nrmsd, refine
from ..model.effects import EFFECT_NAMES, SPECS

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
    for key in cand.STRENGTH[name]:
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


def _sse(trials, sims, masks):
    return sum(float(np.sum((tr.f[m] - s.force[m]) ** 2)) for tr, s, m in
               zip(trials, sims, masks))


def _fit_candidate(trials, current, chosen, name, sigma, max_nfev, screen_nfev=6):
    """Fit effect ``name`` jointly: each start briefly, then the best one to convergence."""
    sims = current.predict(trials)
    per_bag = [k for k in cand.PER_RECORDING if k[0] in chosen + [name]]
    best = None
    starts = cand.starts(name, trials, sims, sigma)
    for start in starts:
        effects = current.effects.copy().add(name, **start)
        try:
            fit = refine(trials, current.params, current.held, effects,
                         fit_effects=chosen + [name], per_bag=per_bag, start=current,
                         max_nfev=screen_nfev if len(starts) > 1 else max_nfev, sigma=sigma)
        except (ValueError, FloatingPointError):
            continue
        if best is None or fit.cost < best.cost:
            best = fit
    if best is not None and len(starts) > 1:
        best = refine(trials, best.params, best.held, best.effects,
                      fit_effects=chosen + [name], per_bag=per_bag, start=best,
                      max_nfev=max_nfev, sigma=sigma)
    return best


def heldout(trials, fit, chosen, sigma, max_nfev=5):
    """Leave-one-insertion-out predictions: fit on the others, predict the one left out."""
    n = len(trials)
    per_bag = [k for k in cand.PER_RECORDING if k[0] in chosen]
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
        own = refine([trials[k]], fold.params, fold.held, fold.effects, fit_effects=(),
                     per_bag=per_bag, fit_model=False, max_nfev=8, sigma=sigma,
                     anchor_scales=False, threads=1, fracs=[find_fracture(trials[k])])
        preds.append(own.predict([trials[k]])[0].force)
    return preds


def _nrmsd_masked(trials, preds, masks):
    use = [k for k, pr in enumerate(preds) if pr is not None]
    if not use:
        return float('nan')
    f = np.concatenate([trials[k].f[masks[k]] for k in use])
    p = np.concatenate([preds[k][masks[k]] for k in use])
    return nrmsd(f, p)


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


def _resample_clean(trials, fit, sigma, rng):
    """Recordings simulated from ``fit``: same motions, white noise, redrawn specimen scales."""
    s = np.array([tf.stiffness_scale for tf in fit.trials])
    r = np.array([tf.fracture_scale for tf in fit.trials])
    sd_s = float(np.std(np.log(s))) if s.size > 1 else 0.0
    sd_r = float(np.std(np.log(r))) if r.size > 1 else 0.0
    out = []
    for tr in trials:
        p = fit.params.scaled(math.exp(rng.normal(0, sd_s)), math.exp(rng.normal(0, sd_r)))
        from ..model.three_phase import ThreePhaseModel
        sim = ThreePhaseModel(p, fit.trial_effects(tr.bag), check=False).simulate(
            tr.t, tr.x, tr.v)
        out.append(SimpleNamespace(bag=tr.bag, index=tr.index, t=tr.t, x=tr.x, v=tr.v,
                                   f=sim.force + rng.normal(0, sigma, tr.t.size),
                                   segments=getattr(tr, 'segments', [])))
    return out


def _null_gain(trials, fit_without, chosen, name, sigma, n_sets, seed, max_nfev):
    rng = np.random.default_rng(seed)
    gains = []
    for _ in range(n_sets):
        clean = _resample_clean(trials, fit_without, sigma, rng)
        base = refine(clean, fit_without.params, fit_without.held, fit_without.effects,
                      fit_effects=chosen, per_bag=[k for k in cand.PER_RECORDING
                                                   if k[0] in chosen],
                      start=fit_without, max_nfev=max_nfev, sigma=sigma)
        c = _fit_candidate(clean, base, chosen, name, sigma, max_nfev)
        if c is None:
            continue
        masks = _effect_mask(c, name, clean, sigma)
        before = _sse(clean, base.predict(clean), masks)
        after = _sse(clean, c.predict(clean), masks)
        gains.append(1.0 - after / before if before > 0 else 0.0)
    return gains


def _confidence(gain, null):
    if not null:
        return 0.5
    mu = float(np.mean(null))
    sd = max(float(np.std(null)), 0.02, 0.25 * abs(mu))
    return float(0.5 * (1.0 + math.erf((gain - mu) / (sd * math.sqrt(2.0)))))


def diagnose_trials(trials, model='three_phase', progress=None, max_effects=3, loo=True,
                    calibration_sets=3, seed=0, max_nfev=20, candidates=None, fits=None):
    """
    Diagnose ``trials`` against ``model``; return the SPEC section 6 document (a dict).

    :param candidates: effect names to try (default: the whole library)
    :param calibration_sets: resampled clean sets per finding for the confidence
    :param fits: a dict that receives the 'baseline' and 'final' fits (for the report)
    """
    if model != 'three_phase':
        raise ValueError('diagnose supports --model three_phase for now (the layered '
                         'diagnosis is not built yet)')
    names = list(candidates or EFFECT_NAMES)
    _say(progress, 'baseline fit')
    base = fit_three_phase(trials)
    sigma = base.noise_n
    for _ in range(1):   # one more pass from the staged+joint solution
        again = refine(trials, base.params, base.held, base.effects, start=base,
                       max_nfev=max_nfev, sigma=sigma)
        done = again.cost > base.cost * (1 - 1e-3)
        if again.cost < base.cost:
            base = again
        if done:
            break
    sims = base.predict(trials)
    labels = [label_samples(tr, sim) for tr, sim in zip(trials, sims)]
    located = locate(trials, sims, labels, sigma)
    _say(progress, 'baseline held-out predictions')
    base_preds = heldout(trials, base, [], sigma) if loo else [s.force for s in sims]
    all_masks = [np.ones(tr.t.size, dtype=bool) for tr in trials]
    baseline = {'nrmsd': float(base.nrmsd),
                'heldout_nrmsd': float(_nrmsd_masked(trials, base_preds, all_masks))}
    current, chosen, findings = base, [], []
    current_preds = base_preds
    significant = [r for r in located if r.significant]
    for _ in range(max_effects if significant else 0):
        # the same optimisation budget without a new effect: candidates are compared with
        # this refit, so a candidate is not credited with what more iterations alone give
        _say(progress, 'null refit')
        null = refine(trials, current.params, current.held, current.effects,
                      fit_effects=chosen, per_bag=[k for k in cand.PER_RECORDING
                                                   if k[0] in chosen],
                      start=current, max_nfev=max_nfev, sigma=sigma)
        if null.cost < current.cost:
            current = null
        trials_c = []
        for name in names:
            if name in chosen:
                continue
            _say(progress, f'candidate {name}')
            fit = _fit_candidate(trials, current, chosen, name, sigma, max_nfev)
            if fit is None:
                continue
            # the fair null: the same model without the effect, refitted from the
            # candidate's own solution, so both end in the same basin
            rest = [k for k in cand.PER_RECORDING if k[0] in chosen]
            null_c = refine(trials, fit.params, fit.held, fit.effects.copy().remove(name),
                            fit_effects=chosen, per_bag=rest, start=fit,
                            max_nfev=max(4, max_nfev // 2), sigma=sigma)
            ref = null_c if null_c.bic < current.bic else current
            masks = _effect_mask(fit, name, trials, sigma)
            before = _sse(trials, ref.predict(trials), masks)
            after = _sse(trials, fit.predict(trials), masks)
            gain = 1.0 - after / before if before > 0 else 0.0
            z = _strength(fit, name)
            trials_c.append(Candidate(name, fit, fit.bic - ref.bic, masks, gain, z > 2.0, z,
                                      dict(fit.effects[name])))
            c = trials_c[-1]
            _say(progress, f'  {name}: dBIC {c.delta_bic:.1f}, region gain {c.region_gain:.3f}, '
                           f'z {c.z_strength:.1f}, nfev {fit.nfev}, {c.params}')
        viable = [c for c in trials_c if c.delta_bic < -10 and c.interval_ok
                  and c.region_gain > 0.25 and any(m.any() for m in c.where)]
        viable.sort(key=lambda c: c.delta_bic)
        accepted = None
        for c in viable[:2]:
            _say(progress, f'held-out proof of {c.name}')
            preds = heldout(trials, c.fit, chosen + [c.name], sigma) if loo else \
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
            null = _null_gain(trials, current, chosen, c.name, sigma, calibration_sets,
                              seed + len(chosen), max_nfev)
            c.confidence = _confidence(c.region_gain, null)
        else:
            c.confidence = min(0.99, c.region_gain)
        findings.append(c)
        chosen.append(c.name)
        current, current_preds = c.fit, preds
        # re-check: an earlier effect that the new one makes redundant is dropped
        for old in [f for f in findings[:-1]]:
            _say(progress, f're-check {old.name} given {c.name}')
            rest = [n for n in chosen if n != old.name]
            fit_wo = refine(trials, current.params, current.held,
                            current.effects.copy().remove(old.name), fit_effects=rest,
                            per_bag=[k for k in cand.PER_RECORDING if k[0] in rest],
                            start=current, max_nfev=max_nfev, sigma=sigma)
            if fit_wo.bic - current.bic < 10.0:
                _say(progress, f'  {old.name} is redundant (dBIC of removal '
                               f'{fit_wo.bic - current.bic:.1f}): dropped')
                findings.remove(old)
                chosen.remove(old.name)
                current = fit_wo
                current_preds = heldout(trials, current, chosen, sigma) if loo else \
                    [s.force for s in current.predict(trials)]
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
    if any(f['confidence'] > 0.5 for f in out_findings):
        verdict = 'missing_physics'   # low-confidence findings alone do not make a verdict
    elif unexplained:
        verdict = 'unexplained_mismatch'
    else:
        verdict = 'no_significant_mismatch'
    return {
        'schema': SCHEMA, 'model': model, 'verdict': verdict, 'baseline': baseline,
        'findings': out_findings, 'unexplained': unexplained,
        'located': [{'region': r.region, 'significant': r.significant, 'n': r.n,
                     'bias_z': r.bias_z, 'rms_ratio': r.rms_ratio,
                     'description': r.describe()} for r in located],
        'noise_n': float(sigma), 'n_trials': len(trials),
        'final': {'nrmsd': float(current.nrmsd), 'effects': chosen,
                  'params': current.params.to_dict()},
    }


def run_diagnosis(paths, model='three_phase', progress=None, **kw):
    """Load the bags at ``paths`` and return :func:`diagnose_trials` of their insertions."""
    from ..bag.trials import load_trials
    trials = load_trials(list(paths))
    if not trials:
        raise ValueError('no insertion found in the bags')
    return diagnose_trials(trials, model=model, progress=progress, **kw)
