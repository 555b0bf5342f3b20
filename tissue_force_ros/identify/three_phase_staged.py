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
The staged estimates of the three-phase fit (paper 000's procedure), before the joint fit.

Stages: (1) fracture point per trial (:mod:`.fracture`); (2) deformation ``a1..a3, K1,
tau_s`` from the pre-fracture parts of all trials (linear least squares for each ``tau_s``,
then a 1-D search); (3) ``X_f(v)`` and ``G(v)`` regressions across speeds, (4) the cutting
slope ``a(v)`` per trial and across speeds, with polynomial degrees limited by the number of
distinct speeds (coefficients the data cannot pin down are held at their prior and flagged),
the cutting floor and the unloading distance (:mod:`.cutting`); then the joint refinement
(:func:`.three_phase_joint.refine`) from these estimates.
"""

from __future__ import annotations

from concurrent.futures import Executor
import math
from typing import Sequence, TYPE_CHECKING

import numpy as np
from scipy.optimize import minimize_scalar

from .cutting import cut_slopes, floor_level, unloading_distance
from .fracture import before_floor, find_fracture, fracture_at
from .per_recording import scales_start
from .three_phase_base import _pmap, _polyfit, _simulate, _ticker, noise_level
from .three_phase_fractures import fracture_scale_at, NO_RUPTURE_MARGIN
from .three_phase_joint import refine
from ..bag.trials import insertion_speed
from ..model.effects import Effects
from ..model.three_phase import ThreePhaseModel, ThreePhaseParams

if TYPE_CHECKING:
    from .fracture import FracturePoint
    from ..bag.trials import Trial


def unit_viscous_force(t: np.ndarray, x: np.ndarray, v: np.ndarray,
                       tau: float) -> np.ndarray:
    """
    Return the viscous branch's force for K1 = 1 N/m and relaxation time ``tau`` (s), N per N/m.

    Negative while retracting: the kernel clips the tissue force at 0, so it runs on a stiff
    spring that keeps the sum positive, taken off again (meaningful where ``x > 0``).

    Parameters
    ----------
    t : numpy.ndarray
        Sample times, s.
    x : numpy.ndarray
        Depth, m.
    v : numpy.ndarray
        Speed, m/s.
    tau : float
        Relaxation time, s.

    Returns
    -------
    numpy.ndarray
        ``F_D`` per unit ``K1`` at each sample, N per N/m (that is, m).

    """
    spring = 1e9
    unit = ThreePhaseParams([spring, 0.0, 0.0], 1.0, tau, [1e9, 0, 0], [0, 0, 0], [0] * 5,
                            0.0, 1e-3)
    return ThreePhaseModel(unit, check=False).simulate(t, x, v).tissue_force - spring * x


def deformation_stage(trials: Sequence[Trial], fracs: Sequence[FracturePoint | None],
                      prior: ThreePhaseParams,
                      pool: Executor | None = None) -> tuple[ThreePhaseParams, list[np.ndarray]]:
    """
    Fit a1..a3, K1, tau_s on pre-fracture samples; return (params, sample masks).

    Each trial gets its own cubic in a linear least-squares fit for each ``tau_s`` (a 1-D
    search over 1 ms to 5 s), with one viscous branch; the specimen's cubic is then the
    trials' elastic forces as one shape times each trial's scale (geometric mean 1).

    Parameters
    ----------
    trials : sequence of Trial
        The trials (``t, x, v, f`` arrays, SI).
    fracs : sequence of FracturePoint or None
        Each trial's fracture (None: the whole trial in contact is loading).
    prior : ThreePhaseParams
        Gives the coefficients this stage does not fit (``X_f``, ``G``, ``a(v)``,
        ``f_floor``, ``delta_back``).
    pool : concurrent.futures.Executor, optional
        Where the trials' viscous forces are simulated (None: in this thread).

    Returns
    -------
    params : ThreePhaseParams
        ``prior`` with ``a1..a3`` (N/m, N/m^2, N/m^3), ``K1`` (N/m) and ``tau_s`` (s) fitted.
    masks : list of numpy.ndarray
        Each trial's samples used (boolean): in contact, before (and clear of) the fracture.

    """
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
