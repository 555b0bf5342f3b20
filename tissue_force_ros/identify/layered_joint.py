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
Stage 5 of the layered fit: the joint least-squares refinement, its Jacobian and residuals.

:func:`_refine` refines the staged model (:mod:`.layered_staged`), per-trial stiffness and
fracture scales and effect parameters at once with ``scipy.optimize.least_squares`` (bounds,
soft-L1 loss, dimensionless parameters, an explicit forward-difference Jacobian that
re-simulates only the trials a parameter touches), with standard errors from the Jacobian at
the solution; :func:`_refine_physical` refits it inside :func:`_physical_limits` when the
result leaves the region paper 001 allows. :func:`.layered_fit.fit_layered` and
:func:`.layered_fit.refine_layered` call it and build the result.
"""

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
import math

import numpy as np
from scipy.optimize import OptimizeResult

from .fit_core import (bic_of, Column, correlations, forward_jacobian, Layout, ParameterVector,
                       Recordings, solve, standard_errors, uncertainty)
from .layered_drops import inserting_stroke
from .layered_staged import _params, _simulate
from .per_recording import effect_keys, scales_start
from .three_phase_fit import soft_l1_cost

#: finite-difference step of a depth parameter, in samples of depth (and at least 5 um)
DEPTH_STEP_SAMPLES = 4
#: the arrays of LayeredParams a model parameter of the fit can be an element of
_ARRAYS = ('layer_mu', 'interface_depths', 'interface_sigma_mn', 'interface_G_c', 'interface_K',
           'interface_thickness')


@dataclass
class Refinement:
    """
    Outcome of :func:`_refine`, from which :func:`.layered_fit._result` builds a LayeredFit.

    Attributes
    ----------
    params : LayeredParams
        Refined LayeredParams (SI), at scale 1.
    free : list of str
        Flat names of the refined model parameters.
    stderr, correl : dict
        Standard errors (SI) and correlations (``|C| >= 0.1``) by flat name.
    s, r : numpy.ndarray
        Stiffness and fracture scale of each trial, dimensionless.
    res : scipy.optimize.OptimizeResult
        The ``least_squares`` result (``x``, ``success``, ``message``, ``nfev``, ``cost``).
    resid : numpy.ndarray
        Residual of every sample, N.
    sigma : float
        Force noise the residual was weighted by, N.
    bic : float
        Bayesian information criterion of ``resid``.
    effects : Effects
        Effects with the refined global parameters.
    per_bag : dict
        Per-recording effect values (``'effect.param'`` -> list), in the order of ``bags``.
    bags : list of str
        The recordings' names.
    trial_effects : callable
        ``k ->`` the effects of trial ``k`` (its recording's values applied).

    """

    params: object
    free: list
    stderr: dict
    correl: dict
    s: np.ndarray
    r: np.ndarray
    res: object
    resid: np.ndarray
    sigma: float
    bic: float
    effects: object
    per_bag: dict
    bags: list
    trial_effects: object


@dataclass
class _Free:
    """
    A model parameter of the refinement: ``theta = value / unit`` or ``(value - start) / unit``.

    ``kind`` is ``'mult'`` (the value is ``theta * unit``) or ``'offset'`` (the value is
    ``start + theta * unit``: a depth, m).
    """

    name: str
    kind: str
    start: float
    unit: float

    def value(self, th):
        """Return the SI value at ``th``."""
        return self.start + th * self.unit if self.kind == 'offset' else th * self.unit


def _k_flags(fit_k, n_j):
    """Return per interface whether ``K`` is estimated: ``fit_k`` a bool or one per interface."""
    if isinstance(fit_k, (bool, np.bool_)) or fit_k is None:
        return [bool(fit_k)] * n_j
    return [bool(f) for f in fit_k]


def _free_parameters(staged, fit_k, fascia_free):
    """
    Return the :class:`_Free` model parameters of a refinement from ``staged``.

    ``fit_k`` is a bool (every interface's ``K``) or one bool per interface.
    """
    spec = []
    k_free = _k_flags(fit_k, staged.n_interfaces)
    mu_ref = max(max(staged.layer_mu), 1.0)
    for i in range(staged.n_layers):
        spec.append(_Free(f'layer_mu[{i}]', 'mult', staged.layer_mu[i],
                          max(staged.layer_mu[i], 1e-2 * mu_ref)))
    for j in range(staged.n_interfaces):
        spec.append(_Free(f'interface_depths[{j}]', 'offset', staged.interface_depths[j], 1e-3))
        if fascia_free[j]:
            spec.append(_Free(f'interface_thickness[{j}]', 'offset',
                              staged.interface_thickness[j], 1e-3))
    for j in range(staged.n_interfaces):
        spec.append(_Free(f'interface_sigma_mn[{j}]', 'mult', staged.interface_sigma_mn[j],
                          staged.interface_sigma_mn[j]))
        spec.append(_Free(f'interface_G_c[{j}]', 'mult', staged.interface_G_c[j],
                          staged.interface_G_c[j]))
        if k_free[j]:
            spec.append(_Free(f'interface_K[{j}]', 'mult', staged.interface_K[j],
                              staged.interface_K[j]))
    spec.append(_Free('cutting_G_c', 'mult', staged.cutting_G_c, max(staged.cutting_G_c, 1.0)))
    spec.append(_Free('friction_coefficient', 'mult', staged.friction_coefficient,
                      max(staged.friction_coefficient, 0.05)))
    return spec


class _Problem:
    """
    The layered joint fit's residual over ``theta`` and its Jacobian.

    theta = [model multipliers/offsets | log stiffness scales | log fracture scales |
    global effect parameters | per-recording effect parameters] (blocks ``model``,
    ``stiffness``, ``fracture``, ``effects``, ``per_recording`` of :attr:`layout`); with
    ``anchor_scales`` the last trial's log scales are minus the sum of the others' (geometric
    means fixed to 1).
    """

    def __init__(self, trials, staged, effects, spec, eff_keys, bag_keys, sigma, x_end,
                 fit_model, anchor_scales, pool):
        self.trials, self.staged, self.effects = trials, staged, effects
        self.spec, self.eff_keys = spec, eff_keys
        self.x_end, self.fit_model, self.anchor_scales = x_end, fit_model, anchor_scales
        self.sigma, self.pool = sigma, pool
        self.n_tr = len(trials)
        self.n_sc = self.n_tr - 1 if anchor_scales else self.n_tr
        self.rec = Recordings(trials)
        self.layout = Layout()
        for name, size in (('model', len(spec)), ('stiffness', self.n_sc),
                           ('fracture', self.n_sc)):
            self.layout.add(name, size)
        self.layout.add_effects('effects', eff_keys)
        self.layout.add_per_recording('per_recording', bag_keys, len(self.rec))
        lens = [np.asarray(tr.t).size for tr in trials]
        self.starts = np.concatenate([[0], np.cumsum(lens)]).astype(int)
        self.n_data = int(self.starts[-1])
        self.f_meas = [np.asarray(tr.f, dtype=float) for tr in trials]
        self._last = {}

    def log_scales(self, part):
        """Return every trial's log scale from the free ones (the anchored last appended)."""
        return np.append(part, -part.sum()) if self.anchor_scales else part

    def unpack(self, theta):
        """Return ``(params, stiffness scales, fracture scales, effects)`` at ``theta``."""
        lay = self.layout
        staged = self.staged
        arr = {key: list(getattr(staged, key)) for key in _ARRAYS}
        scal = {'cutting_G_c': staged.cutting_G_c,
                'friction_coefficient': staged.friction_coefficient}
        for fp, th in zip(self.spec, theta[lay['model']]):
            if '[' in fp.name:
                key, i = fp.name[:-1].split('[')
                arr[key][int(i)] = fp.value(th)
            else:
                scal[fp.name] = fp.value(th)
        p = _params(staged, arr['interface_depths'], arr['interface_thickness'],
                    arr['layer_mu'], arr['interface_K'], arr['interface_sigma_mn'],
                    arr['interface_G_c'], scal['cutting_G_c'], scal['friction_coefficient'],
                    self.x_end, staged.layer_names) if self.fit_model else staged
        eff = lay.with_effects(self.effects, theta)
        return (p, np.exp(self.log_scales(theta[lay['stiffness']])),
                np.exp(self.log_scales(theta[lay['fracture']])), eff)

    def trial_effects(self, eff, theta, k):
        """Return ``eff`` with trial ``k``'s per-recording values at ``theta``."""
        return self.rec.trial_effects(eff, self.layout, theta, k)

    def trial_residual(self, k, theta, p, s, r, eff):
        """Return trial ``k``'s residual over ``sigma`` of the model unpacked from ``theta``."""
        return (_simulate(p.scaled(s[k], r[k]), self.trial_effects(eff, theta, k),
                          self.trials[k]).force - self.f_meas[k]) / self.sigma

    def residuals(self, theta):
        """Return the residual of every trial at ``theta`` (the last point's is kept)."""
        last = self._last
        if 'theta' in last and np.array_equal(last['theta'], theta):
            return last['r'].copy()       # least_squares asks for f, then J, at one point
        unpacked = self.unpack(theta)

        def one(k):
            return k, self.trial_residual(k, theta, *unpacked)
        ks = range(self.n_tr)
        out = np.empty(self.n_data)
        for k, rk in dict(self.pool.map(one, ks) if self.pool is not None
                          else map(one, ks)).items():
            out[self.starts[k]:self.starts[k + 1]] = rk
        last['theta'], last['r'] = theta.copy(), out.copy()
        return out

    def columns(self):
        """Return the Jacobian's :class:`.fit_core.Column` s: global first, then local."""
        lay = self.layout
        cols = [Column(j) for j in list(lay.columns('model')) + list(lay.columns('effects'))]
        local = []    # (column, trials it touches)
        for k in range(self.n_sc):     # with the anchor, a scale column moves the last trial
            touched = [k, self.n_tr - 1] if self.anchor_scales else [k]
            local += [(lay.start('stiffness') + k, touched),
                      (lay.start('fracture') + k, touched)]
        for j in range(len(lay.recording_keys)):
            for b in range(len(self.rec)):
                local.append((lay.recording_column(j, b), self.rec.trials_of(b)))
        return cols + [Column(j, sorted(set(touched))) for j, touched in local]

    def jacobian(self, theta, vec):
        """Forward differences; every (column, trial) simulation goes to the pool at once."""
        return forward_jacobian(
            theta, self.residuals(theta), self.columns(), vec, self.unpack,
            lambda j, k, th, unpacked: self.trial_residual(k, th, *unpacked), self.pool,
            self.starts)


def _depth_sample(trials):
    """Return the median depth step of the inserting strokes, m (1 um without one)."""
    dxs = [float(np.median(np.diff(np.asarray(tr.x)[inserting_stroke(tr)])))
           for tr in trials]
    return max([d for d in dxs if math.isfinite(d) and d > 0] or [1e-6])


def _start_vector(prob, effects, start, limits, dx):
    """
    Return the :class:`.fit_core.ParameterVector` of ``prob`` from the staged model.

    The start: the staged values, a previous fit's (``start``) scales and per-recording
    values; depth offsets within +-1 mm, moduli and strengths within factors of the staged
    values (``limits``: boxes of model parameters, SI), scales within ``e^-+1``.
    """
    lay, n_tr, n_sc = prob.layout, prob.n_tr, prob.n_sc
    z0, w0 = np.zeros(n_tr), np.zeros(n_tr)
    if start is not None and len(start.trials) == n_tr:
        z0 = np.log([tf.stiffness_scale for tf in start.trials])
        w0 = np.log([tf.fracture_scale for tf in start.trials])
        if prob.anchor_scales:
            z0, w0 = z0 - z0.mean(), w0 - w0.mean()
    vec = ParameterVector.unbounded(lay, lay.pack(
        model=np.zeros(len(prob.spec)), stiffness=z0[:n_sc], fracture=w0[:n_sc],
        effects=[effects[n][k] for n, k in prob.eff_keys],
        per_recording=prob.rec.start_values(lay.recording_keys, effects, start)))
    theta0, lower, upper, steps = vec.value, vec.lower, vec.upper, vec.step
    for j, fp in enumerate(prob.spec):
        if fp.kind == 'offset':
            theta0[j] = 0.0
            lower[j], upper[j] = -1.0, 1.0          # +-1 mm around the staged value
            if fp.name.startswith('interface_thickness'):
                lower[j] = (0.1e-3 - fp.start) / fp.unit    # at least 0.1 mm of fascia
            steps[j] = max(DEPTH_STEP_SAMPLES * dx, 5e-6) / fp.unit
        else:
            theta0[j] = fp.start / fp.unit
            if fp.name.startswith('layer_mu') or fp.name in ('cutting_G_c',
                                                             'friction_coefficient'):
                lower[j], upper[j] = 0.0, 20.0 * max(theta0[j], 1.0)
            else:
                lower[j], upper[j] = 0.2 * theta0[j], 5.0 * theta0[j]
            steps[j] = 1e-3 if fp.name.startswith(('interface_K', 'interface_sigma')) else 1e-4
        if limits and fp.name in limits:
            lo, hi = limits[fp.name]
            off = fp.start if fp.kind == 'offset' else 0.0
            lower[j], upper[j] = (lo - off) / fp.unit, (hi - off) / fp.unit
    scales = lay.span('stiffness', 'fracture')
    lower[scales], upper[scales] = -1.0, 1.0
    steps[scales] = 1e-3
    vec.set_effect_steps()
    vec.set_effect_bounds()
    vec.bring_inside()
    for j, fp in enumerate(prob.spec):
        vec.scale[j] = 0.05 if fp.kind == 'offset' else max(abs(vec.value[j]), 0.05)
    vec.scale[scales] = 0.03
    vec.set_effect_scales()
    return vec


def _solve(prob, vec, max_nfev, ftol):
    """Return ``(least_squares result, Jacobian at it (dense), residual at it, N)``."""
    if vec.value.size:
        res = solve(prob.residuals, vec.value, lambda th: prob.jacobian(th, vec),
                    (vec.lower, vec.upper), vec.scale, max_nfev, ftol=ftol, xtol=1e-6)
        res.x = prob.layout.wrap(res.x)
    else:
        z = prob.residuals(vec.value)
        res = OptimizeResult(x=vec.value, success=True, message='nothing to fit', nfev=1,
                             cost=soft_l1_cost(z))
    return res, prob.jacobian(res.x, vec).toarray(), prob.residuals(res.x) * prob.sigma


def _standard_errors(prob, jac, resid, s, r, dx):
    """Return ``(stderr, correl)`` of the model, effect and scale parameters (SI)."""
    lay, n_sc, n_tr = prob.layout, prob.n_sc, prob.n_tr
    units = np.ones(lay.size)
    units[lay['model']] = [fp.unit for fp in prob.spec]
    labels = [fp.name for fp in prob.spec] + [None] * (2 * n_sc)
    labels += lay.effect_labels()
    unc = uncertainty(jac, resid, lay.size, prob.sigma)
    if unc is None:
        return {}, {}
    stderr = standard_errors(unc.sd * units, labels)
    for name in stderr:
        if name.startswith('interface_thickness'):
            # the next layer's top is a step in the force: resolved to a sample at best
            stderr[name] = max(stderr[name], dx / math.sqrt(12.0))
    correl = correlations(unc, labels)
    for lab, block, sc in (('stiffness_scale', 'stiffness', s),
                           ('fracture_scale', 'fracture', r)):
        cov = unc.cov[lay[block], lay[block]]
        for k in range(n_sc):
            stderr[f'{lab}[{k}]'] = float(math.sqrt(max(cov[k, k], 0.0)) * sc[k])
        if n_sc and prob.anchor_scales:
            stderr[f'{lab}[{n_tr - 1}]'] = float(math.sqrt(max(cov.sum(), 0.0)) * sc[-1])
    return stderr, correl


def _refine(trials, staged, effects, fit_k, fascia_free, sigma, x_end, max_nfev, threads,
            ftol=1e-5, fit_model=True, fit_effects=(), per_bag=(), start=None,
            anchor_scales=True, limits=None):
    """
    Joint least-squares refinement; see :func:`fit_layered` and :func:`refine_layered`.

    ``limits`` ({flat name: (lo, hi)}, SI) replaces the default box of those model parameters
    (see :func:`_physical_limits`). The parameter vector: :class:`_Problem`.
    """
    spec = _free_parameters(staged, fit_k, fascia_free) if fit_model else []
    effects = effects.copy()
    eff_keys, bag_keys = effect_keys(fit_effects, set(per_bag))
    if sigma is None or not math.isfinite(sigma) or sigma <= 0:
        sigma = 1e-3 * max(float(np.ptp(np.concatenate([tr.f for tr in trials]))), 1e-9)
    pool = ThreadPoolExecutor(threads) if threads > 1 and len(trials) > 1 else None
    prob = _Problem(trials, staged, effects, spec, eff_keys, bag_keys, sigma, x_end, fit_model,
                    anchor_scales, pool)
    dx = _depth_sample(trials)
    vec = _start_vector(prob, effects, start, limits, dx)
    try:
        res, jac, resid = _solve(prob, vec, max_nfev, ftol)
    finally:
        if pool is not None:
            pool.shutdown()
    params, s, r, eff = prob.unpack(res.x)
    stderr, correl = _standard_errors(prob, jac, resid, s, r, dx)
    return Refinement(params=params, free=[fp.name for fp in spec], stderr=stderr,
                      correl=correl, s=s, r=r, res=res, resid=resid, sigma=sigma,
                      bic=bic_of(resid, vec.value.size), effects=eff,
                      per_bag=prob.layout.per_recording_values(res.x), bags=prob.rec.names,
                      trial_effects=lambda k: prob.trial_effects(eff, res.x, k))


def _physical_limits(params, staged, fit_k):
    """
    Return boxes ``{flat name: (lo, hi)}`` (SI) inside which the rules ``params`` breaks hold.

    A free fit can leave the region paper 001 allows: ``delta0 = sigma_mn / K <= d_minor``,
    ``delta_f = 2 G_c / sigma_mn <= d_major`` (a long soft decay read as one cohesive law) and
    layers of positive thickness (a fascia reaching past the next interface). Every point of
    the returned box obeys the broken rule, so a refit inside it ends physical. The layer boxes
    are built around ``staged``, whose geometry is valid (checked by :func:`fit_layered`).
    """
    lim = {}
    k_free = _k_flags(fit_k, params.n_interfaces)
    d_min, d_maj = params.tool_minor_diameter, params.tool_major_diameter
    for j in range(params.n_interfaces):
        sig, gc, kk = (params.interface_sigma_mn[j], params.interface_G_c[j],
                       params.interface_K[j])
        d0_bad, df_bad = sig / kk > d_min, 2.0 * gc / sig > d_maj
        if not (d0_bad or df_bad):
            continue
        sig_lo, sig_hi = 0.2 * sig, 5.0 * sig
        if d0_bad:
            sig_hi = 0.999 * kk * d_min
            sig_lo = min(sig_lo, 0.5 * sig_hi)
            if k_free[j]:
                lim[f'interface_K[{j}]'] = (kk, 5.0 * kk)
        if df_bad:
            sig_lo = min(0.8 * sig, 0.5 * sig_hi)
            g_hi = 0.999 * sig_lo * d_maj / 2.0
            lim[f'interface_G_c[{j}]'] = (0.1 * g_hi, g_hi)
        lim[f'interface_sigma_mn[{j}]'] = (sig_lo, sig_hi)
    for j in range(params.n_interfaces - 1):
        z, h, z_next = (params.interface_depths[j], params.interface_thickness[j],
                        params.interface_depths[j + 1])
        if z + h < z_next:
            continue
        zs, hs, zs_next = (staged.interface_depths[j], staged.interface_thickness[j],
                           staged.interface_depths[j + 1])
        part = (zs_next - zs - hs) / 4.0      # three moves of a quarter leave a quarter
        if part <= 0:
            continue      # no valid geometry to bound around: validate() reports it
        lim[f'interface_depths[{j}]'] = (zs - 1e-3, zs + part)
        lim[f'interface_thickness[{j}]'] = (min(0.1e-3, 0.5 * (hs + part)), hs + part)
        lim[f'interface_depths[{j + 1}]'] = (zs_next - part, zs_next + 1e-3)
    return lim


def _refine_physical(trials, staged, effects, fit_k, fascia_free, sigma, x_end, max_nfev,
                     threads, notes, **kw):
    """
    :func:`_refine`, refitted inside :func:`_physical_limits` when the result breaks a rule.

    A note in ``notes`` names each bound that was needed. At most two refits; a rule still
    broken after them shows in the consistency report.
    """
    ref = _refine(trials, staged, effects, fit_k, fascia_free, sigma, x_end, max_nfev,
                  threads, **kw)
    if not kw.get('fit_model', True):
        return ref
    limits = {}
    for _ in range(2):
        new = _physical_limits(ref.params, staged, fit_k)
        if not new:
            break
        broken = ', '.join(sorted(new))
        notes.append(f'the free fit left the physical region (paper 001: delta0 <= d_minor, '
                     f'delta_f <= d_major, layers of positive thickness): refitted with '
                     f'{broken} bounded')
        limits.update(new)
        start = scales_start(ref.s, ref.r, ref.per_bag)
        ref = _refine(trials, ref.params, ref.effects, fit_k, fascia_free, sigma, x_end,
                      max_nfev, threads, **dict(kw, start=start, limits=limits))
    return ref
