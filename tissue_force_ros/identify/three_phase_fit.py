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
Fit the three-phase model to recorded insertions: staged like paper 000, then jointly.

Stages: (1) fracture point per trial (:mod:`.fracture`); (2) deformation ``a1..a3, K1,
tau_s`` from the pre-fracture parts of all trials (linear least squares for each ``tau_s``,
then a 1-D search); (3) ``X_f(v)`` and ``G(v)`` regressions across speeds, (4) the cutting
slope ``a(v)`` per trial and across speeds, with polynomial degrees limited by the number of
distinct speeds (coefficients the data cannot pin down are held at their prior and flagged);
(5) a joint ``scipy.optimize.least_squares`` refinement (bounds, robust soft-L1 loss, sparse
finite-difference Jacobian) of the free model parameters and per-trial specimen scales
(force scale ``s_k`` and fracture-depth scale ``r_k``, geometric means fixed to 1), so specimen
variability is neither averaged into bias nor mistaken for missing physics.
"""

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
import math
import threading

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.sparse import csr_matrix

from . import blas
from .cutting import cut_slopes, floor_level, unloading_distance
from .fit_core import (bic_of, Column, correlations, covariance, forward_jacobian, Layout,
                       ParameterVector, Recordings, robust_sd, solve, standard_errors,
                       uncertainty)
from .fracture import before_floor, find_fracture, fracture_at
from .per_recording import effect_keys, PerRecordingEffects, scales_start
from .population import population_term
from ..bag.trials import insertion_speed
from ..model import phases as ph
from ..model.effects import Effects, seen_kinematics
from ..model.three_phase import ThreePhaseModel, ThreePhaseParams

# free-parameter names in vector order: name, kernel-params accessor
COEFF_GROUPS = (('fs_coeffs', 3), ('K1', 1), ('tau_s', 1), ('xf_coeffs', 3), ('ff_coeffs', 3),
                ('cut_slope_coeffs', 5), ('f_floor', 1), ('delta_back', 1))


def param_names():
    """Return the flat parameter names, e.g. ``fs_coeffs[0]``, ``K1``."""
    out = []
    for name, n in COEFF_GROUPS:
        out.extend([name] if n == 1 else [f'{name}[{i}]' for i in range(n)])
    return out


def _flat(p):
    return np.array(p.fs_coeffs + [p.K1, p.tau_s] + p.xf_coeffs + p.ff_coeffs
                    + p.cut_slope_coeffs + [p.f_floor, p.delta_back])


def _unflat(vec, template):
    v = list(map(float, vec))
    return ThreePhaseParams(v[0:3], v[3], v[4], v[5:8], v[8:11], v[11:16], v[16], v[17])


@dataclass
class TrialFit:
    """Per-trial outcome: fracture found, specimen scales, NRMSD by phase (SPEC section 6)."""

    bag: str
    index: int
    speed: float                # m/s, insertion speed at fracture (or max)
    fracture: object            # FracturePoint or None
    stiffness_scale: float = 1.0
    fracture_scale: float = 1.0
    nrmsd: dict = field(default_factory=dict)   # 'deformation', 'cutting', 'overall'
    n_samples: int = 0
    # the trial's own force at rupture (times G(v)) and cutting law (times a(v)); None for a
    # model without them (layered: its fracture scale holds the strengths)
    fracture_force_scale: float | None = 1.0
    cutting_scale: float | None = 1.0
    kind: str = ''                      # what the trial is (bag.trials.classify)


@dataclass
class ThreePhaseFit(PerRecordingEffects):
    """
    Result of :func:`fit_three_phase`.

    Attributes
    ----------
    params : fitted ThreePhaseParams (SI)
    free : names of the parameters estimated from the data
    held : {name: reason} parameters held at their prior, in words
    stderr : {name: standard error} from the Jacobian, ``covar = pinv(J^T J) * redchi``
        (white residuals: what the diagnosis' tests use)
    stderr_robust : {name: HAC standard error}, residual correlation counted (what the
        reports give: :meth:`reported_stderr`)
    correl : {(name_i, name_j): correlation} for |C| >= 0.1
    trials : list of TrialFit
    nrmsd : overall NRMSD over all samples
    noise_n : estimated force noise, N (from free space)
    success, message, nfev, cost

    """

    params: ThreePhaseParams
    effects: Effects
    free: list
    held: dict
    stderr: dict
    correl: dict
    trials: list
    nrmsd: float
    noise_n: float
    success: bool
    message: str
    nfev: int
    cost: float
    ndata: int
    bic: float = float('nan')
    per_bag: dict = field(default_factory=dict)   # 'effect.param' -> value per recording
    bags: list = field(default_factory=list)      # recording names, order of per_bag values
    # beta: each trial's cutting law is a(v) s_k^beta (1: it follows the stiffness scale)
    cutting_follows_stiffness: float = 1.0
    stderr_robust: dict = field(default_factory=dict)   # fit_core.robust_sd

    model_class = ThreePhaseModel


def _simulate(params, effects, trial):
    sim = ThreePhaseModel(params, effects, check=False).simulate(trial.t, trial.x, trial.v)
    return sim


def _kernel_run(model, st, hist, t, x, v, dt0):
    """Run ``model``'s batch kernel over ``t, x, v`` from state ``st, hist`` (updated)."""
    n = t.shape[0]
    out = (np.empty(n), np.empty(n), np.empty(n), np.empty(n))    # f, ft, phase, events
    if n:
        on, ep = model.effects.arrays()
        model._batch_kernel(st, hist, model.kernel_params(), on, ep, t, x, v, float(dt0), *out)
    return out


def _assemble(model, t, x, v, head, tail):
    """Return the Simulation made of kernel outputs ``head`` then ``tail`` (as ``simulate``)."""
    from ..model.base import Simulation
    f, ft, phase, ev = (np.concatenate([a, b]) for a, b in zip(head, tail))
    return model._with_user_terms(Simulation(t, x, v, f, ft, phase.astype(np.int8),
                                             ev.astype(np.int16)))


def split_simulation(model, trial, split):
    """
    Simulate ``trial`` in two kernel runs split before sample ``split``; keep the state there.

    The kernel is a sequential state machine, so the two runs give the same samples bit for
    bit as one (``Model.simulate``). Before the fracture the kernel reads only ``F_S``, ``K1``,
    ``tau_s`` and ``X_f`` of the parameters, so when no sample before ``split`` fractured,
    :func:`continue_simulation` from the kept state gives, for parameters that differ only in
    ``G`` or ``a(v)`` (or ``f_floor``, ``delta_back``), what a whole run would give.

    :return: ``(sim, checkpoint)``: the Simulation (user effect terms added, as
        ``simulate``) and ``(split, head outputs, state, history)``, or None when ``split``
        is not inside the trial or a fracture happened before it
    """
    from ..model import kernels as kern
    t = np.ascontiguousarray(trial.t, dtype=float)
    x = np.ascontiguousarray(trial.x, dtype=float)
    v = np.ascontiguousarray(trial.v, dtype=float)
    n = t.shape[0]
    st, hist = kern.new_state()
    if split is None or not 0 < split <= n:
        full = _kernel_run(model, st, hist, t, x, v, 0.0)
        return _assemble(model, t, x, v, full, [a[:0] for a in full]), None
    head = _kernel_run(model, st, hist, t[:split], x[:split], v[:split], 0.0)
    keep = (split, head, st.copy(), hist.copy()) if st[kern.S_FRACT] == 0.0 else None
    tail = _kernel_run(model, st, hist, t[split:], x[split:], v[split:],
                       t[split] - t[split - 1] if split < n else 0.0)
    return _assemble(model, t, x, v, head, tail), keep


def continue_simulation(model, trial, checkpoint):
    """Return the Simulation of ``model`` over ``trial`` from a kept pre-fracture state."""
    split, head, st, hist = checkpoint
    t = np.ascontiguousarray(trial.t, dtype=float)
    x = np.ascontiguousarray(trial.x, dtype=float)
    v = np.ascontiguousarray(trial.v, dtype=float)
    n = t.shape[0]
    tail = _kernel_run(model, st.copy(), hist.copy(), t[split:], x[split:], v[split:],
                       t[split] - t[split - 1] if split < n else 0.0)
    return _assemble(model, t, x, v, head, tail)


def noise_level(trials):
    """Estimate the force noise (N) from the free-space samples (x < 0) of all trials."""
    parts = []
    for tr in trials:
        m = tr.x < -1e-4
        if m.sum() > 10:
            f = tr.f[m]
            parts.append(np.diff(f) / math.sqrt(2.0))   # differences remove slow bias
    if not parts:
        return float('nan')
    d = np.concatenate(parts)
    return float(1.4826 * np.median(np.abs(d - np.median(d))))


def nrmsd(measured, model):
    """RMSD / (max - min of the measured force) over the samples given (SPEC section 6)."""
    measured = np.asarray(measured)
    if measured.size == 0:
        return float('nan')
    span = float(np.ptp(measured))
    rmsd = float(np.sqrt(np.mean((measured - model) ** 2)))
    return rmsd / span if span > 0 else float('inf')


def soft_l1_cost(z, f_scale=10.0):
    """Return the cost least_squares minimises with ``loss='soft_l1'`` for residuals ``z``."""
    return float(np.sum(f_scale ** 2 * (np.sqrt(1.0 + (z / f_scale) ** 2) - 1.0)))


def _polyfit(v, y, degree, prior):
    """Fit y(v) with a polynomial of ``degree`` (coeffs low to high); pad with the prior."""
    out = list(prior)
    v = np.asarray(v, dtype=float)
    y = np.asarray(y, dtype=float)
    if degree < 0 or v.size == 0:
        return out
    rest = sum(prior[k] * v ** k for k in range(degree + 1, len(prior)))
    vref = float(np.max(np.abs(v))) or 1.0       # fit in v/vref: SI powers of v span 1e-12
    a = np.column_stack([(v / vref) ** k for k in range(degree + 1)])
    coef, *_ = np.linalg.lstsq(a, y - rest, rcond=None)
    out[:degree + 1] = [float(c) / vref ** k for k, c in enumerate(coef)]
    return out


def _pool(threads, n_items):
    """Return a thread pool for ``n_items`` independent trials, or None when serial."""
    return ThreadPoolExecutor(threads) if threads > 1 and n_items > 1 else None


def _pmap(pool, fn, items, tick=None):
    """
    ``[fn(i) for i in items]``, run on ``pool`` when given (results in order).

    ``tick(done, total)`` is called as items finish (from the worker threads).
    """
    items = list(items)
    if tick is not None:
        lock = threading.Lock()
        done = [0]
        inner = fn

        def fn(item):
            out = inner(item)
            with lock:
                done[0] += 1
                tick(done[0], len(items))
            return out
    return list(pool.map(fn, items)) if pool is not None else [fn(i) for i in items]


def _ticker(tick, stage):
    """Return ``tick`` bound to ``stage`` as a callable(done, total), or None."""
    return None if tick is None else (lambda done, total: tick(stage, done, total))


def unit_viscous_force(t, x, v, tau):
    """
    Return the viscous branch's force for K1 = 1 N/m and relaxation time ``tau`` (s), N per N/m.

    Negative while retracting: the kernel clips the tissue force at 0, so it runs on a stiff
    spring that keeps the sum positive, taken off again (meaningful where ``x > 0``).
    """
    spring = 1e9
    unit = ThreePhaseParams([spring, 0.0, 0.0], 1.0, tau, [1e9, 0, 0], [0, 0, 0], [0] * 5,
                            0.0, 1e-3)
    return ThreePhaseModel(unit, check=False).simulate(t, x, v).tissue_force - spring * x


def deformation_stage(trials, fracs, prior, pool=None):
    """Fit a1..a3, K1, tau_s on pre-fracture samples; return (params, sample masks)."""
    rows = []
    for tr, fp in zip(trials, fracs):
        stop = fp.index if fp else tr.x.size
        m = np.zeros(tr.x.size, dtype=bool)
        m[:stop] = tr.x[:stop] > 0
        if fp:   # keep clear of the fracture sample, which is located to a few samples
            m &= tr.x < 0.97 * fp.x
        rows.append(m)

    used = [(tr, m) for tr, m in zip(trials, rows) if m.any()]
    n_used = len(used)

    def viscous(tau):
        fds = _pmap(pool, lambda tm: unit_viscous_force(tm[0].t, tm[0].x, tm[0].v, tau), used)
        return [fd[m] for (_, m), fd in zip(used, fds)]

    def design(tau):
        # each trial its own cubic (its specimen's stiffness: a spread of 3 % in F_S is 15 N
        # at 500 N, which a common cubic would leave to K1 and tau_s), one viscous branch
        blocks, ys = [], []
        for k, ((tr, m), fd) in enumerate(zip(used, viscous(tau))):
            x = tr.x[m]
            block = np.zeros((x.size, 3 * n_used + 1))
            block[:, 3 * k:3 * k + 3] = np.column_stack([x, x * x, x ** 3])
            block[:, -1] = fd
            blocks.append(block)
            ys.append(tr.f[m])
        return np.vstack(blocks), np.concatenate(ys)

    def sse(log_tau):
        a, y = design(math.exp(log_tau))
        coef, *_ = np.linalg.lstsq(a, y, rcond=None)
        r = y - a @ coef
        return float(r @ r)

    grid = np.linspace(math.log(1e-3), math.log(5.0), 15)
    vals = [sse(g) for g in grid]
    i = int(np.argmin(vals))
    lo, hi = grid[max(0, i - 1)], grid[min(len(grid) - 1, i + 1)]
    res = minimize_scalar(sse, bounds=(lo, hi), method='bounded', options={'xatol': 1e-3})
    tau = math.exp(res.x)
    a, y = design(tau)
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    k1 = max(float(coef[-1]), 0.0)
    # the specimen's cubic: the trials' elastic forces as one shape times each trial's scale
    # (alternating least squares, geometric mean of the scales 1)
    fds = viscous(tau)
    xs = [tr.x[m] for tr, m in used]
    elastic = [tr.f[m] - k1 * fd for (tr, m), fd in zip(used, fds)]
    scales = np.ones(n_used)
    cubic = np.zeros(3)
    for _ in range(8):
        cols = np.vstack([s_k * np.column_stack([x, x * x, x ** 3])
                          for s_k, x in zip(scales, xs)])
        cubic, *_ = np.linalg.lstsq(cols, np.concatenate(elastic), rcond=None)
        if cubic[0] < 0:   # F_S rises from the surface (a depth zero before it: air)
            cubic = np.concatenate([[0.0], np.linalg.lstsq(cols[:, 1:], np.concatenate(
                elastic), rcond=None)[0]])
        for k, (x, e) in enumerate(zip(xs, elastic)):
            g = x * (cubic[0] + x * (cubic[1] + x * cubic[2]))
            scales[k] = float(g @ e / (g @ g)) if g @ g > 0 else 1.0
        scales = np.clip(scales, 0.2, 5.0)
        scales /= float(np.exp(np.mean(np.log(scales))))
    p = ThreePhaseParams([float(c) for c in cubic], k1, tau, prior.xf_coeffs,
                         prior.ff_coeffs, prior.cut_slope_coeffs, prior.f_floor,
                         prior.delta_back)
    return p, rows


#: Model evaluations of :func:`fit_three_phase`'s joint refinement after the staged estimates.
STAGED_NFEV = 30


def fit_three_phase(trials, prior=None, effects=None, fit_effects=(), progress=None,
                    max_nfev=STAGED_NFEV, threads=2, tick=None, blas_threads=None,
                    fracture_indices=None):
    """
    Fit the three-phase model (and optionally effect parameters) to ``trials``.

    :param trials: objects with ``t, x, v, f`` arrays (SI) and ``bag``, ``index``
    :param prior: ThreePhaseParams used for starting values and for coefficients the data
        cannot identify (default: speed-independent X_f, G and a(v))
    :param effects: Effects held in the model (their parameters fitted if in ``fit_effects``)
    :param fit_effects: names of effects whose parameters are fitted jointly
    :param progress: callable(stage: str) for progress reporting
    :param tick: callable(stage, done, total) told the trials (or, in the joint
        refinement, the model evaluations) done within a stage; may be called from worker
        threads
    :param threads: trials processed in parallel in every stage (results do not depend on it)
    :param blas_threads: limit numpy's and scipy's OpenBLAS pools to this many threads during
        the fit (None: leave them as they are). Faster on a loaded machine, but the fitted
        values depend on the BLAS thread count (see :mod:`.blas` and docs/identify.md)
    :param fracture_indices: each trial's fracture sample, when known (an entry None: found
        from the data, as without the option); the staged estimates start from these
    :raises ValueError: with the reason when the data cannot be fitted
    """
    say = progress or (lambda msg: None)
    trials = list(trials)
    if not trials:
        raise ValueError('no trials to fit: no insertion found in the bags')
    effects = effects.copy() if effects is not None else Effects()
    prior = prior or ThreePhaseParams([0, 0, 0], 0.0, 0.02, [0.01, 0, 0], [1.0, 0, 0],
                                      [0] * 5, 0.0, 1e-3)
    for tr in trials:
        if not np.any(tr.x > 0):
            raise ValueError(f'{tr.bag} insertion {tr.index}: no contact found (depth never > 0)')
    pool = _pool(threads, len(trials))
    try:
        with blas.limit(blas_threads):
            return _fit_staged(trials, prior, effects, fit_effects, say, max_nfev, threads,
                               pool, tick, fracture_indices)
    finally:
        if pool is not None:
            pool.shutdown()


def _fit_staged(trials, prior, effects, fit_effects, say, max_nfev, threads, pool, tick,
                fracture_indices=None):
    say('fracture points')
    given = list(fracture_indices or [None] * len(trials))

    def fracture_point(k):
        if given[k] is None:
            return find_fracture(trials[k])
        return fracture_at(trials[k], given[k])
    fracs = _pmap(pool, fracture_point, range(len(trials)), _ticker(tick, 'fracture points'))
    found = [fp for fp in fracs if fp is not None]
    held = {}
    speeds = np.array([fp.v for fp in found])
    n_speeds = len(np.unique(np.round(speeds / max(speeds.max(), 1e-12), 2))) if found else 0
    say('deformation stage')
    p, _ = deformation_stage(trials, fracs, prior, pool)
    if not found:
        raise ValueError('no fracture found in any trial: insert deeper than the fracture '
                         'depth, or fit only the deformation phase')
    # the speed laws from the detected fracture points; forces over each trial's stiffness
    # scale
    s0 = _force_scales(trials, fracs, p, pool)
    s_found = np.array([s0[k] for k, fp in enumerate(fracs) if fp is not None])
    sigma = noise_level(trials)
    if not math.isfinite(sigma) or sigma <= 0:
        sigma = 1e-3 * max(float(np.ptp(np.concatenate([tr.f for tr in trials]))), 1e-9)
    floor = floor_level(trials, fracs, s0, sigma)
    if floor is None:
        held['f_floor'] = ('no cut reaches a floor in these recordings (the front force never '
                           'stops falling while the front advances)')
    back = unloading_distance(trials, fracs, sigma)
    if back is None:
        held['delta_back'] = ('no retraction after a cut in these recordings: the unloading '
                              'behind the front is not seen')
    # each law's degree is limited by the distinct speeds; a(v) from the cut before the floor
    slopes = cut_slopes(trials, fracs, s0, floor, sigma)
    seen = np.isfinite(slopes)
    n_cut = len(np.unique(np.round(speeds[seen] / max(float(np.max(speeds[seen], initial=0.0)),
                                                      1e-12), 2)))
    deg = {'xf_coeffs': min(2, n_speeds - 1), 'ff_coeffs': min(2, n_speeds - 1),
           'cut_slope_coeffs': min(4, n_cut - 1)}
    # X_f(v) and G(v), one point per rupture: degree d needs d + 1 distinct speeds, terms
    # beyond are held. a(v) starts so from the cut slopes; the cutting stage then reads its
    # degree off every front-advancing sample, braking included (least BIC)
    for name, top, n in (('xf_coeffs', 2, n_speeds), ('ff_coeffs', 2, n_speeds)):
        for k in range(deg[name] + 1, top + 1):
            held[f'{name}[{k}]'] = (f'only {n} distinct insertion speed(s): a speed law of '
                                    f'degree {k} needs {k + 1}')
    xf = _polyfit(speeds, [fp.x for fp in found], deg['xf_coeffs'], prior.xf_coeffs)
    ff = _polyfit(speeds, np.array([fp.force for fp in found]) / s_found, deg['ff_coeffs'],
                  prior.ff_coeffs)
    cut = _polyfit(speeds[seen], slopes[seen], deg['cut_slope_coeffs'], prior.cut_slope_coeffs)
    p = ThreePhaseParams(p.fs_coeffs, p.K1, p.tau_s, xf, ff, cut, prior.f_floor,
                         prior.delta_back)
    # each trial's own fracture point starts where it was detected (specimen variability)
    r0 = []
    for tr, fp in zip(trials, fracs):
        ok = fp is not None and p.x_fracture(tr.v[fp.index]) > 0
        if ok:
            r0.append(fracture_scale_at(p, tr, fp.index))
            continue
        # no rupture seen (a relaxation test held before it): its own fracture point lies
        # past its deepest sample, whatever X_f(v) extrapolates to at its speed
        x_law = p.x_fracture(insertion_speed(tr))
        r0.append(max(1.0, NO_RUPTURE_MARGIN * float(np.max(tr.x)) / x_law) if x_law > 0
                  else 1.0)
    r0 = np.asarray(r0)
    say('cutting stage')
    ff, cut, deg_a, beta = _cutting_stage(trials, fracs, s0, p, deg['ff_coeffs'], 4,
                                          floor=floor, sigma=sigma)
    for k in range(deg_a + 1, 5):
        held[f'cut_slope_coeffs[{k}]'] = (
            f'the cuts support a degree-{deg_a} cutting law a(v) (least BIC over the '
            'front-advancing samples, braking included)')
    p = ThreePhaseParams(p.fs_coeffs, p.K1, p.tau_s, xf, ff, cut,
                         prior.f_floor if floor is None else floor,
                         prior.delta_back if back is None else back)
    g0 = _own_rupture(fracs, s0, p)
    start = scales_start(s0, r0, None, g0)
    if beta is None:
        held['cutting_follows_stiffness'] = (
            'the cuts do not tell whether the cutting law follows the stiffness scale (each '
            'speed has its own cut); held at 1')
    start.cutting_follows_stiffness = 1.0 if beta is None else beta
    return refine(trials, p, held, effects, fit_effects=fit_effects, fracs=fracs,
                  progress=say, max_nfev=max_nfev, start=start, threads=threads, tick=tick)


def _own_rupture(fracs, s0, p):
    """
    Return each trial's starting fracture-force scale.

    Its detected force at rupture over ``s_k G(v_k)`` (1 without a rupture; geometric mean 1). The
    cutting scales start at 1: a trial's cut slope and ``a(v)`` at its speed trade while ``a(v)``
    can pass through every speed, and the prior leaves them there.
    """
    g0 = np.ones(len(fracs))
    found = [k for k, fp in enumerate(fracs) if fp is not None]
    for k in found:
        g_pop = p.f_fracture(fracs[k].v)
        if g_pop > 0 and fracs[k].force > 0:
            g0[k] = fracs[k].force / (s0[k] * g_pop)
    np.clip(g0, 0.5, 2.0, out=g0)
    if found:
        g0[found] /= float(np.exp(np.mean(np.log(g0[found]))))
    return g0


def _force_scales(trials, fracs, p, pool=None):
    """Per-trial force scales from the pre-fracture samples (geometric mean 1)."""
    out = []
    q = ThreePhaseParams(p.fs_coeffs, p.K1, p.tau_s, [1e9, 0, 0], [0, 0, 0], [0] * 5, 0.0, 1e-3)
    sims = _pmap(pool, lambda tr: _simulate(q, Effects(), tr), trials)
    for tr, fp, sim in zip(trials, fracs, sims):
        stop = fp.index if fp else tr.x.size
        m = np.zeros(tr.x.size, dtype=bool)
        m[:stop] = tr.x[:stop] > 0
        if fp:
            m &= tr.x < 0.97 * fp.x
        fm = sim.force[m]
        out.append(float(fm @ tr.f[m] / (fm @ fm)) if m.sum() > 3 and fm @ fm > 0 else 1.0)
    out = np.clip(np.asarray(out), 0.05, 20.0)
    return out / np.exp(np.mean(np.log(out)))


def _cutting_stage(trials, fracs, scales, p, deg_g, deg_a=4, floor=None, sigma=0.0):
    """
    Fit ``G(v)`` and ``a(v)`` by linear least squares over every front-advancing sample.

    While the front advances from the fracture, ``F_c = s_k (G(v_f) + sum_n a(v_n) dx_n)``
    (eqs. 28-30 with the trial's force scale ``s_k``), which is linear in the coefficients of
    ``G`` and ``a``; accelerations and braking sample ``a(v)`` between the recorded speeds.
    With a ``floor`` (N), the samples within three noise levels (``sigma``) of it are left out:
    there the front force is ``F_floor``, not the line.

    The degree of ``a(v)`` (at most ``deg_a``) is the one of least BIC over those samples,
    each trial with its own force at rupture (as in the joint fit): the braking at the end
    of a cut samples every speed below the insertion's, so a curved law can be read from
    fewer insertion speeds than it has coefficients, and a law the cuts do not show is not
    given terms that swing between the speeds. Before it, the exponent ``beta`` of the cutting
    law's stiffness scaling (``s_k^beta a(v)``) is chosen on a grid by the same fit's error.

    :return: (ff_coeffs, cut_slope_coeffs, degree of a(v), beta or None when the cuts do
        not inform it)
    """
    rows, ys, trial_of, rupture = [], [], [], []
    v_ref = max(max(float(np.max(np.abs(tr.v))) for tr in trials), 1e-9)
    for tr, fp, sk in zip(trials, fracs, scales):
        if fp is None:
            continue
        i0 = fp.index
        x, v, f = tr.x[i0:], tr.v[i0:], tr.f[i0:]
        front = np.maximum.accumulate(x)
        dx = np.diff(front, prepend=front[0])
        adv = (v > 0) & (dx >= 0)
        stop = np.flatnonzero(~adv)
        n = stop[0] if stop.size else x.size
        x, v, f, dx = x[:n], v[:n], f[:n], dx[:n]
        keep = (f > 0.05 * max(float(f[0]) if f.size else 0.0, 1e-9)) & before_floor(f)
        if floor is not None:
            keep &= f > sk * floor + 3.0 * sigma
            if keep.any():   # the first time the front force reaches the floor ends the line
                reach = np.flatnonzero(~keep & (np.arange(n) > int(np.argmax(keep))))
                if reach.size:
                    keep[reach[0]:] = False
        if keep.sum() < 3:
            continue
        u = v / v_ref
        cum = np.column_stack([np.cumsum(u ** k * dx) for k in range(deg_a + 1)])
        rows.append((cum[keep], np.full(int(keep.sum()), math.log(sk))))
        ys.append(f[keep])
        trial_of.append(np.full(int(keep.sum()), len(trial_of)))
        rupture.append((fp.v, sk))
    if not rows:
        return p.ff_coeffs, p.cut_slope_coeffs, deg_a, 1.0
    cum = np.vstack([r[0] for r in rows])
    log_s = np.concatenate([r[1] for r in rows])
    y = np.concatenate(ys)
    trial_of = np.concatenate(trial_of)
    sse = {b: _cutting_degree(np.exp(b * log_s)[:, None] * cum, y, trial_of, deg_a)[1]
           for b in (BETA_GRID if np.ptp(log_s) > 0 else (1.0,))}
    beta = min(sse, key=sse.get)
    if not (sigma > 0 and max(sse.values()) - sse[beta] > BETA_CHI2 * sigma ** 2):
        beta = None          # the cuts do not tell: each speed's a(v) takes its own cut
    cum = np.exp((1.0 if beta is None else beta) * log_s)[:, None] * cum
    deg_a = _cutting_degree(cum, y, trial_of, deg_a)[0]
    coef = _cutting_levels(cum[:, :deg_a + 1], y, trial_of)[0]
    n_tr = len(rupture)
    cut = [float(coef[n_tr + k]) / v_ref ** k if k <= deg_a else 0.0 for k in range(5)]
    # G(v) through the trials' own forces at rupture (each over its stiffness scale)
    v_f = np.array([vf for vf, _ in rupture])
    ff = _polyfit(v_f, coef[:n_tr] / np.array([sk for _, sk in rupture]), deg_g, p.ff_coeffs)
    return ff, cut, deg_a, beta


def _cutting_levels(cum, y, trial_of):
    """
    Return (coefficients, squared error, full rank?) of the least squares of ``y``.

    ``y`` on each trial's own level (its rupture force) and the columns ``cum``.
    """
    n_tr = int(trial_of.max()) + 1
    a = np.column_stack([(trial_of[:, None] == np.arange(n_tr)[None, :]).astype(float), cum])
    norm = np.linalg.norm(a, axis=0)
    norm[norm == 0] = 1.0
    coef, _, rank, _ = np.linalg.lstsq(a / norm, y, rcond=1e-10)
    r = y - (a / norm) @ coef
    return coef / norm, float(r @ r), rank == a.shape[1]


#: exponents of the cutting law's stiffness scaling tried by the cutting stage
BETA_GRID = (-1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0)
#: the exponent is informed when the squared error over the grid spans more than this many
#: noise variances (3 standard deviations for one parameter)
BETA_CHI2 = 9.0


def _cutting_degree(cum, y, trial_of, top):
    """
    Return (degree, squared error at ``top``).

    The degree (0..``top``) of ``a(v)`` of least BIC, ``y`` fitted by each trial's own level plus
    the first ``d + 1`` columns of ``cum`` (the speed powers integrated over the front's advance).
    """
    n, n_tr = y.size, int(trial_of.max()) + 1
    best = (math.inf, 0)
    sse = math.inf
    for d in range(top + 1):
        _, sse_d, full = _cutting_levels(cum[:, :d + 1], y, trial_of)
        if not full:
            break
        sse = sse_d
        bic = n * math.log(max(sse / n, 1e-300)) + (n_tr + d + 1) * math.log(n)
        if bic < best[0]:
            best = (bic, d)
    return best[1], sse


def _rupturing(trials, fracs, simulate, least=2):
    """
    Return the indices of the trials whose own force at rupture is fitted.

    The trials found to rupture (``fracs``; without them, those the model ruptures at the
    start, ``simulate(k)``), when ``least`` or more do: where the model is fitted too, one
    rupture alone is the scale of ``G`` (``least`` 2); against fixed coefficients (a
    left-out insertion's own scales) it is that trial's own (``least`` 1).
    """
    if any(fp is not None for fp in fracs):
        ks = [k for k, fp in enumerate(fracs) if fp is not None]
    else:
        ks = [k for k in range(len(trials))
              if simulate(k).event_indices(ph.EV_FRACTURE).size]
    return np.array(ks if len(ks) >= least else [], dtype=int)


def fracture_scale_at(params, trial, j, effects=None, tissue_force=None):
    """
    Return the fracture scale that makes the model fracture exactly at sample ``j``.

    The threshold sits halfway between sample ``j`` and the deepest of the samples just before
    it (in depth over X_f(v); a measured pose with noise steps back and forth), so that a
    small shift of the depth the model sees (a contact offset, tissue motion, tool
    compliance, a finite-difference step) does not move the fracture by one sample; the
    simulated force is the same for any threshold in that interval. With ``effects`` the
    depth and speed are those the tissue sees (:func:`..model.effects.seen_kinematics`;
    ``tissue_force``, N per sample, the model's force while loading, for a compliance:
    :func:`loading_force`): a 0.5 mm offset is a hundred samples of a slow insertion.
    """
    lo_j = max(j - FRACTURE_LOOKBACK, 0)
    t, x, v = trial.t[lo_j:j + 1], trial.x[lo_j:j + 1], trial.v[lo_j:j + 1]
    if effects is not None:
        f_prev = 0.0
        if tissue_force is not None:
            f_prev = np.asarray(tissue_force)[[max(i - 1, 0) for i in range(lo_j, j + 1)]]
        x, v = seen_kinematics(effects, t, x, v, f_prev)
    hi = x[-1] / params.x_fracture(v[-1])
    if j > 0:
        xf_prev = params.x_fracture(np.asarray(v[:-1], dtype=float))
        ok = (v[:-1] > 0) & (xf_prev > 0)
        if ok.any():
            lo = float(np.max(x[:-1][ok] / xf_prev[ok]))
            if lo < hi:
                return 0.5 * (lo + hi)
    return hi * (1.0 - 1e-12)


#: samples before a fracture whose depth the threshold of :func:`fracture_scale_at` clears
FRACTURE_LOOKBACK = 20


def loading_force(params, s_k, r_k, effects, trial):
    """
    Return the tissue force, N per sample, of the loading continued past the fracture.

    What :func:`fracture_scale_at` needs for a tool compliance (``x - F/k_t``) at samples past
    the model's fracture at scale ``r_k``: the same trial with the fracture postponed. None
    when ``effects`` hold no compliance (the force is then not needed).
    """
    if 'tool_compliance' not in effects:
        return None
    return _simulate(params.scaled(s_k, 2.0 * r_k), effects, trial).tissue_force


def l1_cost(z):
    """Return the sum of absolute residuals ``z`` (the fracture search's default score)."""
    return float(np.sum(np.abs(z)))


#: samples either way of the model's fracture (and of the data's break) the search tries
FRACTURE_REACH = 8

#: relative spread of a trial's rupture force about the specimen's, a weak Gaussian prior that
#: decides only what the data leave open: with three speeds or fewer G(v) passes through
#: every rupture and trades with the trials' own scales
SPECIMEN_SPREAD = 0.02


def speed_groups(speeds, rel=0.01):
    """
    Return the index of each trial's distinct speed, numbered from 0 in order of speed.

    Speeds within ``rel`` of the fastest are one.
    """
    v = np.asarray(speeds, dtype=float)
    if v.size == 0:
        return np.zeros(0, dtype=int)
    key = np.round(v / max(float(np.max(np.abs(v))), 1e-12) / rel).astype(int)
    return np.unique(key, return_inverse=True)[1].astype(int)


def polish_fracture_scales(trials, params, s, r, effects_of, sigma, reach=FRACTURE_REACH,
                           fracs=None, pool=None, tick=None, cost=l1_cost, specimen=None):
    """
    Move each trial's fracture to the neighbouring sample that fits best.

    The fracture sample is a step function of the fracture scale, so gradients cannot place
    it; this discrete search over the samples around the model's fracture does, with the
    model (not a detector) deciding. Returns the new scales. ``cost`` scores the residuals
    over ``sigma`` (the diagnosis passes the soft-L1 loss its least_squares minimises: an L1
    score prefers leaving a two-sample misplaced drop to shifting the small residuals of the
    whole cut). Trials are searched in parallel on ``pool`` when given; ``tick(done, total)``
    is told as each finishes. ``specimen``: the trials' fracture-force and cutting scales
    (rows 0 and 1; default 1).
    """
    r = np.array(r, dtype=float)
    sp = (np.ones((2, len(trials))) if specimen is None
          else np.asarray(specimen, dtype=float).reshape(2, len(trials)))

    def search(k):
        tr = trials[k]
        eff = effects_of(k)
        sim = _simulate(params.scaled(s[k], r[k], *sp[:, k]), eff, tr)
        idx = sim.event_indices(ph.EV_FRACTURE)
        if idx.size == 0:
            return r[k]
        j0 = int(idx[0])
        best = (cost((sim.force - tr.f) / sigma), r[k])
        f_load = loading_force(params, s[k], r[k], eff, tr)
        centres = {j0}
        if fracs is not None and k < len(fracs) and fracs[k] is not None:
            centres.add(int(fracs[k].index))   # also look where the data break is
        cands = sorted({j for c in centres
                        for j in range(max(1, c - reach), min(tr.x.size, c + reach + 1))})
        scales = [fracture_scale_at(params, tr, j, eff, f_load) for j in cands
                  if j != j0 and tr.v[j] > 0 and tr.x[j] > 0
                  and params.x_fracture(tr.v[j]) > 0]
        if fracs is not None and k < len(fracs) and fracs[k] is None and tr.x[j0] > 0:
            # the data show no rupture: also a fracture point past the deepest sample
            scales.append(r[k] * NO_RUPTURE_MARGIN * float(np.max(tr.x)) / float(tr.x[j0]))
        for rk in scales:
            c = cost((_simulate(params.scaled(s[k], rk, *sp[:, k]), eff, tr).force - tr.f)
                     / sigma)
            if c < best[0]:
                best = (c, rk)
        return best[1]

    return np.array(_pmap(pool, search, range(len(trials)), tick), dtype=float)


#: a trial that does not rupture gets its fracture point this factor past its deepest sample
NO_RUPTURE_MARGIN = 1.05


def _start_beta(start, log_s, log_c):
    """
    Return the starting exponent of the cutting law's stiffness scaling.

    The start's own (a fit), else read off its trials' scales (``c_k = s_k^(beta - 1)``), else 1.
    """
    beta = getattr(start, 'cutting_follows_stiffness', None)
    if beta is not None and math.isfinite(beta):
        return float(beta)
    ss = float(log_s @ log_s)
    if ss > 1e-8 and np.any(log_c != 0):
        return float(np.clip(1.0 + float(log_s @ log_c) / ss, -1.0, 2.0))
    return 1.0


def natural_units(trials):
    """
    Return the natural scale of every flat coefficient, from the data's force, depth and speed.

    The joint fit optimises coefficients divided by these scales, so each is O(1) whether its
    starting value is 8.8e3 N/m or 0 (an a(v) term the staged fit could not see).
    """
    f_ref = max(max(float(np.max(np.abs(tr.f))) for tr in trials), 1e-9)
    x_ref = max(max(float(np.max(tr.x)) for tr in trials), 1e-6)
    v_ref = max(max(float(np.max(np.abs(tr.v))) for tr in trials), 1e-9)
    units = [f_ref / x_ref ** (k + 1) for k in range(3)]          # fs_coeffs
    units += [f_ref / x_ref, 0.1]                                  # K1, tau_s
    units += [x_ref / v_ref ** k for k in range(3)]                # xf_coeffs
    units += [f_ref / v_ref ** k for k in range(3)]                # ff_coeffs
    units += [f_ref / x_ref / v_ref ** k for k in range(5)]        # cut_slope_coeffs
    units += [f_ref, 1e-3]                                         # f_floor, delta_back
    return np.array(units)


def fracture_shift(effects, t, x, v, f):
    """
    Return how far, m, the depth the tissue sees at a measured drop lies short of ``x``.

    At a drop measured at time ``t``, depth ``x``, speed ``v`` and tissue force ``f`` just
    before it: a contact offset, tissue motion and a tool compliance remap the depth the tissue
    sees (``x0``, ``A sin(2 pi f t + phi)``, ``f / k_t``); a sensor delay shows a fracture that
    happened ``delay`` earlier, ``v delay`` shallower.
    """
    shift = x - float(seen_kinematics(effects, t, x, v, f)[0])
    if 'sensor_delay' in effects:
        shift += v * effects['sensor_delay']['delay']
    return shift


# the effects fracture_shift knows
DROP_MOVERS = ('contact_offset', 'tissue_motion', 'tool_compliance', 'sensor_delay')


def refine(trials, params, held=None, effects=None, fit_effects=(), per_bag=(), start=None,
           fracs=None, progress=None, max_nfev=60, sigma=None, fit_model=True, threads=2,
           anchor_scales=True, tether=0.0, tick=None, blas_threads=None):
    """
    Jointly refine three-phase parameters, per-trial specimen scales and effect parameters.

    :param params: starting ThreePhaseParams
    :param held: {flat name: reason} of model coefficients kept fixed
    :param effects: Effects in the model (values used as starting values)
    :param fit_effects: names of effects whose parameters are estimated
    :param per_bag: (effect, parameter) pairs with one value per recording (bag), e.g.
        ``('tissue_motion', 'phi')``; starting values from ``effects``
    :param start: a previous ThreePhaseFit to warm-start the scales (and per-bag values)
    :param fit_model: False keeps the model coefficients at ``params`` (fit only the rest)
    :param threads: trials simulated in parallel (numba kernels release the GIL)
    :param anchor_scales: pin the geometric means of the specimen scales to 1 (False to fit
        the scales of held-out trials against fixed model coefficients)
    :param tether: weight of residual rows pulling the model coefficients (in natural units)
        towards their starting values; a leave-one-out fold uses it so that directions the
        remaining insertions cannot see keep the full-data values instead of drifting
    :param tick: callable(stage, done, total) told the model evaluations of the joint
        refinement and the trials of the fracture search as they finish
    :param blas_threads: limit the OpenBLAS pools during the refinement (None: as they are;
        see :func:`fit_three_phase`)
    :return: ThreePhaseFit
    """
    with blas.limit(blas_threads):
        return _refine(trials, params, held, effects, fit_effects, per_bag, start, fracs,
                       progress, max_nfev, sigma, fit_model, threads, anchor_scales, tether,
                       tick)


#: the model coefficients that act from the fracture on (their Jacobian columns simulate from
#: the state kept just before each trial's fracture)
POST_FRACTURE = ('ff_coeffs', 'cut_slope_coeffs', 'f_floor', 'delta_back')


class _JointProblem:
    """
    The three-phase joint fit's residual over ``theta`` and its Jacobian.

    theta (blocks of :attr:`layout`): free model coefficients (``model``, multipliers of
    :func:`natural_units`) | per trial: log stiffness scale, log fracture scale, log
    fracture-force scale, log cutting scale (``stiffness``, ``fracture``, ``fracture_force``,
    ``cutting``) | effect parameters (``effects``) | per-recording effects (``per_recording``)
    | ``beta`` last: the exponent of the cutting law's stiffness scaling. Fitting the model, a
    trial's cutting law is a(v) s_k^beta (its scale c_k = s_k^(beta - 1)): beta 1 when the
    whole force follows the stiffness, 0 when the cutting law is the specimen's whatever the
    trial's stiffness (both readings of SPEC section 4 are met in recordings made elsewhere);
    one coefficient where a scale per trial would trade with a(v) and with the effects.
    Against fixed coefficients (a left-out insertion) c_k is the trial's own (not ``tied``).

    The residual: the data over ``sigma``, then the extra rows (:meth:`extra_rows`).
    """

    def __init__(self, trials, params, held, effects, fit_effects, per_bag, sigma, fit_model,
                 anchor_scales, tether, pool):
        self.trials, self.p, self.effects, self.tether = trials, params, effects, tether
        self.names = param_names()
        self.base = _flat(params)
        # X_f(v) and the fracture scales set which sample fractures: a step function that
        # gradients cannot move. They come from the fracture regression and the discrete
        # search (polish_fracture_scales), and stay fixed inside least_squares.
        self.free_idx = [i for i, n in enumerate(self.names)
                         if n not in held and not n.startswith('xf_coeffs')] if fit_model else []
        # optimise dimensionless multipliers of the starting values: the SI coefficients span
        # 1e-2 to 1e15, which would make the step-size tests of least_squares meaningless
        self.unit = natural_units(trials)[self.free_idx]
        self.n_tr = n_tr = len(trials)
        self.rec = Recordings(trials)
        self.eff_keys, bag_keys = effect_keys(fit_effects, set(per_bag))
        self.tied = bool(fit_model)
        self.layout = lay = Layout()
        for name, size in (('model', len(self.free_idx)), ('stiffness', n_tr),
                           ('fracture', n_tr), ('fracture_force', n_tr), ('cutting', n_tr)):
            lay.add(name, size)
        lay.add_effects('effects', self.eff_keys)
        lay.add_per_recording('per_recording', bag_keys, len(self.rec))
        self.o_beta = lay.add('beta', 1).start
        # each trial's fracture is pinned to the measured drop: while an effect that moves the
        # drop (offset, motion, compliance, delay: fracture_shift) changes, the fracture scale
        # follows so the drop stays on its sample; otherwise a finite-difference step in x0
        # that crosses a sample boundary gives a derivative of a whole drop and stalls the fit
        self.pins = [None] * n_tr   # (t, x, v, f at the drop, shift at the pin) per trial
        self.starts = np.concatenate([[0], np.cumsum([tr.t.size for tr in trials])]).astype(int)
        self.sigma = sigma
        self.n_data = int(self.starts[-1])
        # weight pinning the geometric means of the scales
        self.anchor = 10.0 * math.sqrt(self.n_data) if anchor_scales else 0.0
        self.pool = pool
        # a trial's own cutting law: among the trials of one speed their cutting scales have a
        # geometric mean of 1 (a(v) takes the speed's mean); a trial alone at its speed has the
        # weak prior of the rupture force instead (a(v) takes what it can, the scale what a
        # polynomial through the speeds cannot: a cutting law that does not follow the
        # stiffness)
        self.groups = speed_groups([insertion_speed(tr) for tr in trials])
        self.n_grp = int(self.groups.max()) + 1 if self.groups.size else 0
        self.o_t = 2 + n_tr + self.n_grp                    # first tether row after the data
        self.n_rows = self.n_data + self.o_t + (len(self.free_idx) if tether > 0 else 0)
        self.post_fracture = {j for j, i in enumerate(self.free_idx)
                              if self.names[i].startswith(POST_FRACTURE)}
        self.post_fracture |= set(lay.columns('fracture_force')) | set(lay.columns('cutting'))
        self.post_fracture |= {self.o_beta}
        self.split_at = [None] * n_tr   # fracture sample of each trial at the last Jacobian
        self.theta0 = None              # the start, which the tether rows pull towards
        self.evals = 0

    def unpack(self, theta):
        """Return ``(params, s, r, effects, [fracture-force; cutting] scales)`` at ``theta``."""
        lay = self.layout
        vec = self.base.copy()
        vec[self.free_idx] = theta[lay['model']] * self.unit
        q = _unflat(vec, self.p)
        q.tau_s = abs(q.tau_s) + 1e-6
        eff = lay.with_effects(self.effects, theta)
        r = np.exp(theta[lay['fracture']])
        for k, pin in enumerate(self.pins):
            if pin is not None:
                t_d, x_d, v_d, f_d, shift0 = pin
                now = fracture_shift(self.trial_effects(eff, theta, k), t_d, x_d, v_d, f_d)
                r[k] *= max(x_d - now, 0.1 * (x_d - shift0)) / (x_d - shift0)
        # the fracture-force and cutting scales of each trial: row 0 and row 1
        sp = theta[lay.span('fracture_force', 'cutting')].reshape(2, self.n_tr)
        if self.tied:
            sp = np.vstack([sp[0], sp[1] + (theta[self.o_beta] - 1.0) * theta[lay['stiffness']]])
        return q, np.exp(theta[lay['stiffness']]), r, eff, np.exp(sp)

    def pin_at(self, theta):
        """Pin every trial's fracture to the drop of the model at ``theta``."""
        self.pins[:] = [None] * self.n_tr
        q, s, r, eff, _ = self.unpack(theta)
        for k, tr in enumerate(self.trials):
            eff_k = self.trial_effects(eff, theta, k)
            if not any(n in eff_k for n in DROP_MOVERS):
                continue
            sim = _simulate(q.scaled(s[k], r[k]), eff_k, tr)
            idx = sim.event_indices(ph.EV_FRACTURE)
            if idx.size == 0:
                continue
            j = int(idx[0])
            drop = (tr.t[j], tr.x[j], tr.v[j], float(sim.tissue_force[max(j - 1, 0)]))
            shift0 = fracture_shift(eff_k, *drop)
            if tr.x[j] - shift0 > 0:
                self.pins[k] = drop + (shift0,)

    def trial_effects(self, eff, theta, k):
        """Return ``eff`` with trial ``k``'s per-recording values at ``theta``."""
        return self.rec.trial_effects(eff, self.layout, theta, k)

    def trial_residual(self, k, q, s_k, r_k, sp_k, eff):
        """Return trial ``k``'s residual over ``sigma``."""
        tr = self.trials[k]
        return (_simulate(q.scaled(s_k, r_k, *sp_k), eff, tr).force - tr.f) / self.sigma

    def data_residuals(self, theta):
        """Return ``{trial: residual over sigma}`` at ``theta``."""
        q, s, r, eff, sp = self.unpack(theta)

        def one(k):
            return k, self.trial_residual(k, q, s[k], r[k], sp[:, k],
                                          self.trial_effects(eff, theta, k))
        ks = range(self.n_tr)
        return dict(self.pool.map(one, ks) if self.pool is not None else map(one, ks))

    def group_weight(self, grp):
        """Return the weight of the cutting-scale anchor row of speed group ``grp``."""
        return (self.anchor if np.count_nonzero(self.groups == grp) >= 2
                else 1.0 / SPECIMEN_SPREAD)

    def extra_rows(self, theta, out):
        """
        Fill the rows after the data.

        Scale anchor, fixed zero, fracture-force prior, cutting scale anchors per speed, tether.
        """
        lay, n_tr = self.layout, self.n_tr
        out[0] = self.anchor * theta[lay['stiffness']].mean()
        out[1] = 0.0   # fracture scales are placed by the discrete search
        out[2:2 + n_tr] = theta[lay['fracture_force']] / SPECIMEN_SPREAD
        for grp in range(self.n_grp):
            members = self.groups == grp           # the rupturing trials of that speed
            out[2 + n_tr + grp] = (self.group_weight(grp) * theta[lay['cutting']][members].mean()
                                   if members.any() else 0.0)
        if self.tether > 0:
            nf = len(self.free_idx)
            out[self.o_t:] = self.tether * (theta[:nf] - self.theta0[:nf])
        return out

    def residuals(self, theta):
        """Return the residual at ``theta``: the data's, then the extra rows."""
        out = np.empty(self.n_rows)
        for k, rk in self.data_residuals(theta).items():
            out[self.starts[k]:self.starts[k + 1]] = rk
        self.extra_rows(theta, out[self.n_data:])
        return out

    def counted(self, tick, total, stage):
        """Return :meth:`residuals` that tells ``tick`` how many evaluations it has made."""
        if tick is None:
            return self.residuals
        self.evals = 0

        def fun(theta):
            out = self.residuals(theta)
            self.evals += 1
            tick(stage, min(self.evals, total), total)
            return out
        return fun

    def _base_one(self, k, unpacked, theta):
        q, s, r, eff, sp = unpacked
        trials = self.trials
        model = ThreePhaseModel(q.scaled(s[k], r[k], *sp[:, k]),
                                self.trial_effects(eff, theta, k), check=False)
        sim, keep = split_simulation(model, trials[k], self.split_at[k])
        idx = sim.event_indices(ph.EV_FRACTURE)
        # no fracture: G(v) and a(v) act nowhere, the whole trial is the kept head
        return ((sim.force - trials[k].f) / self.sigma, keep,
                int(idx[0]) if idx.size else trials[k].t.size)

    def jacobian(self, theta, vec, columns):
        """
        Forward differences that re-simulate only the trials a parameter touches.

        Every (column, trial) simulation of one Jacobian goes to the pool as one batch, so
        both cores stay busy; the columns are assembled in a fixed order, so the matrix is the
        same whatever the number of threads. The base point is simulated in two runs split at
        each trial's fracture sample of the previous Jacobian; the G(v) and a(v) columns then
        simulate from the kept state only (the same bits as whole runs).
        """
        unpacked = self.unpack(theta)
        based = _pmap(self.pool, lambda k: self._base_one(k, unpacked, theta), range(self.n_tr))
        base_r = np.empty(self.n_rows)
        keeps = []
        for k, (rk, keep, frac) in enumerate(based):
            base_r[self.starts[k]:self.starts[k + 1]] = rk
            keeps.append(keep)
            self.split_at[k] = frac      # where the next Jacobian splits this trial
        self.extra_rows(theta, base_r[self.n_data:])

        def one(j, k, th, unpacked):
            q, s, r, eff, sp = unpacked
            if j in self.post_fracture and keeps[k] is not None:
                model = ThreePhaseModel(q.scaled(s[k], r[k], *sp[:, k]),
                                        self.trial_effects(eff, th, k), check=False)
                return ((continue_simulation(model, self.trials[k], keeps[k]).force
                         - self.trials[k].f) / self.sigma)
            return self.trial_residual(k, q, s[k], r[k], sp[:, k],
                                       self.trial_effects(eff, th, k))
        return forward_jacobian(theta, base_r, columns, vec, self.unpack, one, self.pool,
                                self.starts, self.extra_rows)


def _start_scales(prob, start, fracs):
    """Return the start log scales ``(z0, w0, g0, c0)`` and ``beta0``."""
    n_tr, p, trials = prob.n_tr, prob.p, prob.trials
    z0, w0, g0, c0 = np.zeros(n_tr), np.zeros(n_tr), np.zeros(n_tr), np.zeros(n_tr)
    for k, fp in enumerate(fracs):   # without a warm start, fracture where it was detected
        if fp is not None and p.x_fracture(trials[k].v[fp.index]) > 0:
            w0[k] = math.log(fracture_scale_at(p, trials[k], fp.index))
    if start is not None and len(start.trials) == n_tr:
        z0 = np.log([tf.stiffness_scale for tf in start.trials])
        w0 = np.log([tf.fracture_scale for tf in start.trials])
        g0 = np.log([getattr(tf, 'fracture_force_scale', 1.0) for tf in start.trials])
        c0 = np.log([getattr(tf, 'cutting_scale', 1.0) for tf in start.trials])
    beta0 = _start_beta(start, z0, c0)
    if prob.tied:
        c0 = np.zeros(n_tr)      # the cutting scales follow from beta and the stiffness
    return z0, w0, g0, c0, beta0


def _start_vector(prob, start, fracs, held, fit_model):
    """
    Return the :class:`.fit_core.ParameterVector` of ``prob`` and the rupturing trials.

    A trial's own force at rupture is free where two or more trials rupture (one alone is the
    scale of G itself); a trial without rupture has no cut to scale: its scales are held.
    """
    lay, trials, n_tr = prob.layout, prob.trials, prob.n_tr
    z0, w0, g0, c0, beta0 = _start_scales(prob, start, fracs)
    eff0 = np.array([prob.effects[n][k] for n, k in prob.eff_keys]) if prob.eff_keys \
        else np.zeros(0)
    bag0 = np.array(prob.rec.start_values(lay.recording_keys, prob.effects, start))
    vec = ParameterVector.unbounded(lay, lay.pack(
        model=prob.base[prob.free_idx] / prob.unit, stiffness=z0, fracture=w0,
        fracture_force=g0, cutting=c0, effects=eff0, per_recording=bag0, beta=[beta0]))
    base_q = _unflat(prob.base, prob.p)
    g_free = _rupturing(trials, fracs, lambda k: _simulate(
        base_q.scaled(math.exp(z0[k]), math.exp(w0[k])), prob.effects, trials[k]),
        least=2 if fit_model else 1)
    prob.groups[np.setdiff1d(np.arange(n_tr), g_free)] = -1   # no cut: no cutting scale
    _bounds(prob, vec, g_free, held)
    vec.bring_inside()
    prob.theta0 = vec.value
    prob.pin_at(vec.value)
    _steps_and_scales(prob, vec)
    return vec, g_free


def _bounds(prob, vec, g_free, held):
    """Set the bounds of ``vec``; hold the columns that do not vary in this fit."""
    lay, lower, upper, unit = prob.layout, vec.lower, vec.upper, prob.unit
    for j, i in enumerate(prob.free_idx):
        name = prob.names[i]
        if name in ('K1', 'fs_coeffs[0]'):   # F_S rises from the surface: a1 >= 0
            lower[j] = 0.0
        if name == 'tau_s':
            lower[j], upper[j] = 1e-4 / unit[j], 100.0 / unit[j]
        if name == 'f_floor':
            lower[j] = 0.0
        if name == 'delta_back':
            lower[j], upper[j] = 1e-5 / unit[j], 0.05 / unit[j]
    lower[lay['stiffness']] = -3.0
    upper[lay['stiffness']] = 3.0
    own = lay.span('fracture_force', 'cutting')
    lower[own] = -1.0
    upper[own] = 1.0
    for k in np.setdiff1d(np.arange(prob.n_tr), g_free):   # no rupture, no cut to scale: held
        for j in (lay.start('fracture_force') + k, lay.start('cutting') + k):
            vec.hold(j)
    if prob.tied:
        vec.hold(lay['cutting'], 0.0)
        lower[prob.o_beta], upper[prob.o_beta] = -1.0, 2.0
    if not prob.tied or 'cutting_follows_stiffness' in held:
        vec.hold(prob.o_beta)
    vec.set_effect_bounds()
    vec.hold(lay['fracture'])


def _steps_and_scales(prob, vec):
    """Set the forward-difference steps and the ``x_scale`` of ``vec``."""
    lay, steps = prob.layout, vec.step
    for j, i in enumerate(prob.free_idx):
        if prob.names[i].startswith('xf_coeffs'):
            steps[j] = 1e-2
    steps[lay['fracture']] = 1e-2
    vec.set_effect_steps()
    steps[prob.o_beta] = 1e-2
    vec.scale[lay.span('stiffness', 'cutting')] = 0.05   # typical specimen variability
    vec.set_effect_scales()


def _columns(prob, vec, g_free):
    """
    Return the Jacobian's :class:`.fit_core.Column` s: global first, then local.

    A local column moves the trials it touches and at most one extra row (a scale's anchor
    or prior), by a known derivative.
    """
    lay, n_tr, n_data = prob.layout, prob.n_tr, prob.n_data
    beta_free = vec.varies(prob.o_beta) and g_free.size > 0
    glob_idx = list(lay.columns('model')) + list(lay.columns('effects'))
    cols = [Column(j, None) for j in glob_idx + ([prob.o_beta] if beta_free else [])]
    for k in range(n_tr):
        cols.append(Column(lay.start('stiffness') + k, [k], (n_data, prob.anchor / n_tr)))
    for k in g_free:
        cols.append(Column(lay.start('fracture_force') + k, [k],
                           (n_data + 2 + k, 1.0 / SPECIMEN_SPREAD)))
        if not prob.tied:
            grp = prob.groups[k]
            cols.append(Column(lay.start('cutting') + k, [k],
                               (n_data + 2 + n_tr + grp, prob.group_weight(grp)
                                / np.count_nonzero(prob.groups == grp))))
    for j in range(len(lay.recording_keys)):
        for b in range(len(prob.rec)):
            cols.append(Column(lay.recording_column(j, b), prob.rec.trials_of(b)))
    return cols


def _solve(prob, vec, g_free, fracs, max_nfev, say, tick):
    """
    Return the ``least_squares`` result of the joint fit, with the fracture search.

    After the first solve, each trial's fracture sample is placed by a discrete search
    (:func:`polish_fracture_scales`); where it moved, the rest follows in a second, shorter
    solve with the fracture samples held, kept when it lowers the cost.
    """
    lay = prob.layout
    columns = _columns(prob, vec, g_free)

    def jac(theta):
        return prob.jacobian(theta, vec, columns)
    res = solve(prob.counted(tick, max_nfev, 'joint refinement'), vec.value, jac,
                (vec.lower, vec.upper), vec.scale, max_nfev)
    res.x = lay.wrap(res.x)
    q, s, r, eff, sp = prob.unpack(res.x)
    say('fracture search')
    r_new = polish_fracture_scales(prob.trials, q, s, r,
                                   lambda k: prob.trial_effects(eff, res.x, k), prob.sigma,
                                   fracs=fracs, pool=prob.pool,
                                   tick=_ticker(tick, 'fracture search'), specimen=sp)
    if not np.any(r_new != r):
        return res
    theta1 = res.x.copy()
    theta1[lay['fracture']] = np.log(r_new)
    pins_first = list(prob.pins)
    prob.pin_at(theta1)
    # the fracture samples stay where the search put them while the rest follows
    bounds = vec.held_at(lay['fracture'], theta1[lay['fracture']])
    nfev2 = max(5, max_nfev // 3)
    stage = 'joint refinement after fracture search'
    say(stage)
    res2 = solve(prob.counted(tick, nfev2, stage), theta1, jac, bounds, vec.scale, nfev2)
    res2.x = lay.wrap(res2.x)
    if res2.cost < res.cost:
        res2.nfev += res.nfev
        return res2
    prob.pins[:] = pins_first
    return res


def _population(prob, theta, g_free):
    """
    Return ``(params, s, r, effects, sp, geometric means)`` at ``theta``, at scale 1.

    The parameters at scale 1 are the population's (what the parameter file holds): the
    geometric means of the scales go into the coefficients (the same model output; the soft
    L1 loss makes the anchor rows pull only weakly).
    """
    q, s, r, eff, sp = prob.unpack(theta)
    gm_s = float(np.exp(np.mean(np.log(s))))
    gm_g, gm_c = (np.exp(np.mean(np.log(sp[:, g_free]), axis=1)) if g_free.size
                  else np.ones(2))
    q = q.scaled(gm_s, 1.0, gm_g, gm_c)
    s = s / gm_s
    sp[:, g_free] /= np.array([[gm_g], [gm_c]])
    return q, s, r, eff, sp, (gm_s, gm_g, gm_c)


def _statistics(prob, res, vec, resid, means):
    """Return ``(nvary, stderr, correl, robust stderr)`` of the model and effect parameters."""
    lay, names, free_idx = prob.layout, prob.names, prob.free_idx
    gm_s, gm_g, gm_c = means
    # J^T J from the sparse Jacobian: a dense copy would take n_data x (parameters + 2 scales
    # per trial) doubles (2.9 GB for 64 trials of 40 k samples)
    rows = csr_matrix(res.jac)
    jac = rows[:prob.n_data]
    n_anchored = 0 if prob.tied else sum(np.count_nonzero(prob.groups == grp) >= 2
                                         for grp in range(prob.n_grp))
    # the stiffness and cutting scale means are fixed; held columns do not vary
    nvary = vec.n_varied() - 1 - n_anchored
    # the per-trial scales are not reported (they are the trials' own)
    labels = [names[i] for i in free_idx] + [None] * (4 * prob.n_tr)
    labels += lay.effect_labels() + ['cutting_follows_stiffness']
    unc = uncertainty(jac, resid, nvary, prob.sigma)
    if unc is None:
        return nvary, {}, {}, {}
    cols = [j for j, lab in enumerate(labels) if lab is not None]
    sd_rob = unc.sd.copy()
    sd_rob[cols] = _reported_sd(prob, rows, res.x, resid, unc.redchi, cols)
    out = []
    for sd in (unc.sd.copy(), sd_rob):
        sd[lay['model']] *= prob.unit
        for j, i in enumerate(free_idx):   # the force coefficients took the scales' means
            if names[i].startswith(('fs_coeffs', 'K1')):
                sd[j] *= gm_s
            elif names[i].startswith(('cut_slope_coeffs', 'f_floor')):
                sd[j] *= gm_s * gm_c
            elif names[i].startswith('ff_coeffs'):
                sd[j] *= gm_s * gm_g
        out.append(standard_errors(sd, labels))
    return nvary, out[0], correlations(unc, labels), out[1]


def _reported_sd(prob, rows, theta, resid, redchi, cols):
    """
    Return the reported (HAC) deviations of ``theta[cols]``, the fit's own priors counted.

    The estimate minimises the data's residual and the rows after it: the geometric means of
    the specimen scales held at 1, the priors of the fracture-force and cutting scales of a
    speed seen once (``SPECIMEN_SPREAD``). Its covariance takes them in (a tether, a device
    of the diagnosis, is left out): without them a direction only a prior fixes, such as a
    floor seen on one trial against that trial's own cutting scale, reads as a standard error
    of several times the value. The white ``stderr`` (the data alone) stays the tests'.

    :param rows: the solution's Jacobian over every row (sparse), ``theta`` the solution
    """
    n_cov = prob.n_data + prob.o_t
    jac = rows[:n_cov]
    extra = prob.extra_rows(theta, np.empty(prob.n_rows - prob.n_data))[:prob.o_t] * prob.sigma
    try:
        cov, _ = covariance(jac, redchi, prob.sigma)
    except np.linalg.LinAlgError:  # pragma: no cover
        return np.full(len(cols), np.nan)
    segments = list(np.diff(prob.starts)) + [1] * (n_cov - prob.n_data)
    return robust_sd(jac, np.concatenate([resid, extra]), prob.sigma, cov, redchi, cols,
                     segments)


def _trial_fits(prob, fracs, model_f, q, s, r, eff, sp, theta):
    """Return the :class:`TrialFit` of every trial at the solution ``theta``."""
    tfits = []
    for k, tr in enumerate(prob.trials):
        fk = model_f[prob.starts[k]:prob.starts[k + 1]]
        sim_phase = _simulate(q.scaled(s[k], r[k], *sp[:, k]),
                              prob.trial_effects(eff, theta, k), tr).phase
        pre = sim_phase == ph.DEFORMATION
        post = np.isin(sim_phase, (ph.CUTTING, ph.BEHIND_FRONT))
        fp = fracs[k] if k < len(fracs) else None
        kind = ('insertion with rupture' if fp is not None else
                'insertion stopped before rupture')
        tfits.append(TrialFit(tr.bag, tr.index, fp.v if fp else insertion_speed(tr), fp,
                              float(s[k]), float(r[k]),
                              {'deformation': nrmsd(tr.f[pre], fk[pre]),
                               'cutting': nrmsd(tr.f[post], fk[post]),
                               'overall': nrmsd(tr.f, fk)}, tr.t.size,
                              fracture_force_scale=float(sp[0, k]),
                              cutting_scale=float(sp[1, k]),
                              kind=kind))
    return tfits


def _refine(trials, params, held, effects, fit_effects, per_bag, start, fracs, progress,
            max_nfev, sigma, fit_model, threads, anchor_scales, tether, tick):
    say = progress or (lambda msg: None)
    held = dict(held or {})
    effects = effects.copy() if effects is not None else Effects()
    fracs = fracs if fracs is not None else [None] * len(trials)
    say('joint refinement')
    if sigma is None:
        sigma = noise_level(trials)
    if not math.isfinite(sigma) or sigma <= 0:
        sigma = 1e-3 * max(float(np.ptp(np.concatenate([tr.f for tr in trials]))), 1e-9)
    pool = _pool(threads, len(trials))
    prob = _JointProblem(trials, params, held, effects, fit_effects, per_bag, sigma, fit_model,
                         anchor_scales, tether, pool)
    vec, g_free = _start_vector(prob, start, fracs, held, fit_model)
    try:
        res = _solve(prob, vec, g_free, fracs, max_nfev, say, tick)
    finally:
        if pool is not None:
            pool.shutdown()
    q, s, r, eff, sp, means = _population(prob, res.x, g_free)
    say('uncertainty')
    prob.pool = None
    resid = prob.residuals(res.x)[:prob.n_data] * sigma
    nvary, stderr, correl, robust = _statistics(prob, res, vec, resid, means)
    all_f = np.concatenate([tr.f for tr in trials])
    model_f = resid + all_f
    tfits = _trial_fits(prob, fracs, model_f, q, s, r, eff, sp, res.x)
    flat = dict(zip(param_names(), _flat(q)))
    robust = {k: math.hypot(v, population_term(tfits, 'three_phase', k, flat[k]))
              if k in flat else v for k, v in robust.items()}
    return ThreePhaseFit(q, eff, [prob.names[i] for i in prob.free_idx], held, stderr, correl,
                         tfits, nrmsd(all_f, model_f), sigma, bool(res.success),
                         str(res.message), int(res.nfev), float(res.cost), resid.size,
                         bic_of(resid, nvary), prob.layout.per_recording_values(res.x),
                         prob.rec.names, float(res.x[prob.o_beta]), robust)
