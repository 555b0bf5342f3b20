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
import math
from types import SimpleNamespace

import numpy as np
from scipy.optimize import least_squares

from .fit_core import (bic_of, correlations, per_recording_values, standard_errors,
                       uncertainty)
from .jacobian import by_columns, forward_step, map_batched
from .layered_drops import inserting_stroke
from .layered_staged import _params, _simulate
from .per_recording import (bounds_of, effect_columns, effect_keys, fd_step, fit_bounds,
                            scales_start, wrap_columns, x_scale_of)
from .three_phase_fit import soft_l1_cost

#: finite-difference step of a depth parameter, in samples of depth (and at least 5 um)
DEPTH_STEP_SAMPLES = 4


def _refine(trials, staged, effects, fit_k, fascia_free, sigma, x_end, max_nfev, threads,
            ftol=1e-5, fit_model=True, fit_effects=(), per_bag=(), start=None,
            anchor_scales=True, limits=None):
    """
    Joint least-squares refinement; see :func:`fit_layered` and :func:`refine_layered`.

    ``limits`` ({flat name: (lo, hi)}, SI) replaces the default box of those model parameters
    (see :func:`_physical_limits`).

    theta = [model multipliers/offsets | log stiffness scales | log fracture scales |
    global effect parameters | per-recording effect parameters]; with ``anchor_scales`` the
    last trial's log scales are minus the sum of the others' (geometric means fixed to 1).
    """
    n_tr = len(trials)
    n_l, n_j = staged.n_layers, staged.n_interfaces
    # free parameters: (flat name, kind, start, unit); 'mult' -> value = theta * unit,
    # 'offset' -> value = start + theta * unit
    spec = []
    mu_ref = max(max(staged.layer_mu), 1.0)
    for i in range(n_l):
        spec.append((f'layer_mu[{i}]', 'mult', staged.layer_mu[i],
                     max(staged.layer_mu[i], 1e-2 * mu_ref)))
    for j in range(n_j):
        spec.append((f'interface_depths[{j}]', 'offset', staged.interface_depths[j], 1e-3))
        if fascia_free[j]:
            spec.append((f'interface_thickness[{j}]', 'offset', staged.interface_thickness[j],
                         1e-3))
    for j in range(n_j):
        spec.append((f'interface_sigma_mn[{j}]', 'mult', staged.interface_sigma_mn[j],
                     staged.interface_sigma_mn[j]))
        spec.append((f'interface_G_c[{j}]', 'mult', staged.interface_G_c[j],
                     staged.interface_G_c[j]))
        if fit_k:
            spec.append((f'interface_K[{j}]', 'mult', staged.interface_K[j],
                         staged.interface_K[j]))
    spec.append(('cutting_G_c', 'mult', staged.cutting_G_c, max(staged.cutting_G_c, 1.0)))
    spec.append(('friction_coefficient', 'mult', staged.friction_coefficient,
                 max(staged.friction_coefficient, 0.05)))
    if not fit_model:
        spec = []
    nf = len(spec)
    names = [s[0] for s in spec]
    n_sc = n_tr - 1 if anchor_scales else n_tr
    o_s, o_r = nf, nf + n_sc
    bags = sorted({str(tr.bag) for tr in trials})
    bag_of = np.array([bags.index(str(tr.bag)) for tr in trials])
    n_bag = len(bags)
    effects = effects.copy()
    eff_keys, bag_keys = effect_keys(fit_effects, set(per_bag))
    o_e = o_r + n_sc
    o_b = o_e + len(eff_keys)

    def log_scales(part):
        return np.append(part, -part.sum()) if anchor_scales else part

    def unpack(theta):
        vals = {}
        for (name, kind, start_v, unit), th in zip(spec, theta[:nf]):
            vals[name] = start_v + th * unit if kind == 'offset' else th * unit
        arr = {key: list(getattr(staged, key)) for key in
               ('layer_mu', 'interface_depths', 'interface_sigma_mn', 'interface_G_c',
                'interface_K', 'interface_thickness')}
        scal = {'cutting_G_c': staged.cutting_G_c,
                'friction_coefficient': staged.friction_coefficient}
        for name, val in vals.items():
            if '[' in name:
                key, i = name[:-1].split('[')
                arr[key][int(i)] = val
            else:
                scal[name] = val
        p = _params(staged, arr['interface_depths'], arr['interface_thickness'],
                    arr['layer_mu'], arr['interface_K'], arr['interface_sigma_mn'],
                    arr['interface_G_c'], scal['cutting_G_c'], scal['friction_coefficient'],
                    x_end, staged.layer_names) if fit_model else staged
        eff = effects.copy()
        for (n, k), val in zip(eff_keys, theta[o_e:o_b]):
            eff.add(n, **{k: float(val)})
        return p, np.exp(log_scales(theta[o_s:o_r])), np.exp(log_scales(theta[o_r:o_e])), eff

    def trial_effects(eff, theta, k):
        if not bag_keys:
            return eff
        eff = eff.copy()
        for j, (n, key) in enumerate(bag_keys):
            eff.add(n, **{key: float(theta[o_b + j * n_bag + bag_of[k]])})
        return eff

    lens = [np.asarray(tr.t).size for tr in trials]
    starts = np.concatenate([[0], np.cumsum(lens)]).astype(int)
    if sigma is None or not math.isfinite(sigma) or sigma <= 0:
        sigma = 1e-3 * max(float(np.ptp(np.concatenate([tr.f for tr in trials]))), 1e-9)
    n_data = int(starts[-1])
    pool = ThreadPoolExecutor(threads) if threads > 1 and n_tr > 1 else None
    f_meas = [np.asarray(tr.f, dtype=float) for tr in trials]

    def trial_residual(k, theta, p, s, r, eff):
        return (_simulate(p.scaled(s[k], r[k]), trial_effects(eff, theta, k),
                          trials[k]).force - f_meas[k]) / sigma

    def data_residuals(theta, only=None):
        unpacked = unpack(theta)
        ks = range(n_tr) if only is None else only

        def one(k):
            return k, trial_residual(k, theta, *unpacked)
        return dict(pool.map(one, ks) if pool is not None else map(one, ks))

    last = {}

    def residuals(theta):
        if 'theta' in last and np.array_equal(last['theta'], theta):
            return last['r'].copy()       # least_squares asks for f, then J, at one point
        out = np.empty(n_data)
        for k, rk in data_residuals(theta).items():
            out[starts[k]:starts[k + 1]] = rk
        last['theta'], last['r'] = theta.copy(), out.copy()
        return out

    # starting values: the staged model, then a previous fit's scales and per-bag values
    z0, w0 = np.zeros(n_tr), np.zeros(n_tr)
    if start is not None and len(start.trials) == n_tr:
        z0 = np.log([tf.stiffness_scale for tf in start.trials])
        w0 = np.log([tf.fracture_scale for tf in start.trials])
        if anchor_scales:
            z0, w0 = z0 - z0.mean(), w0 - w0.mean()
    eff0 = [effects[n][k] for n, k in eff_keys]
    bag0 = []
    for n, k in bag_keys:
        prev = (getattr(start, 'per_bag', None) or {}).get(f'{n}.{k}')
        bag0.extend(prev if prev is not None and len(prev) == n_bag
                    else [effects[n][k]] * n_bag)
    theta0 = np.concatenate([np.zeros(nf), z0[:n_sc], w0[:n_sc], eff0, bag0])
    lower = np.full(theta0.size, -np.inf)
    upper = np.full(theta0.size, np.inf)
    steps = np.full(theta0.size, 1e-4)
    dxs = [float(np.median(np.diff(np.asarray(tr.x)[inserting_stroke(tr)])))
           for tr in trials]
    dx = max([d for d in dxs if math.isfinite(d) and d > 0] or [1e-6])
    for j, (name, kind, start_v, unit) in enumerate(spec):
        if kind == 'offset':
            theta0[j] = 0.0
            lower[j], upper[j] = -1.0, 1.0          # +-1 mm around the staged value
            if name.startswith('interface_thickness'):
                lower[j] = (0.1e-3 - start_v) / unit    # at least 0.1 mm of fascia
            steps[j] = max(DEPTH_STEP_SAMPLES * dx, 5e-6) / unit
        else:
            theta0[j] = start_v / unit
            if name.startswith('layer_mu') or name in ('cutting_G_c', 'friction_coefficient'):
                lower[j], upper[j] = 0.0, 20.0 * max(theta0[j], 1.0)
            else:
                lower[j], upper[j] = 0.2 * theta0[j], 5.0 * theta0[j]
            steps[j] = 1e-3 if name.startswith(('interface_K', 'interface_sigma')) else 1e-4
        if limits and name in limits:
            lo, hi = limits[name]
            off = start_v if kind == 'offset' else 0.0
            lower[j], upper[j] = (lo - off) / unit, (hi - off) / unit
    lower[o_s:o_e], upper[o_s:o_e] = -1.0, 1.0
    steps[o_s:o_e] = 1e-3
    for j, key in enumerate(eff_keys):
        steps[o_e + j] = fd_step(key, theta0[o_e + j])
    for j, key in enumerate(bag_keys):
        lo, hi = bounds_of(key)
        steps[o_b + j * n_bag:o_b + (j + 1) * n_bag] = 1e-3 * (hi - lo)
    eff_cols = effect_columns(eff_keys, bag_keys, o_e, o_b, n_bag)
    for j, key in eff_cols:
        lower[j], upper[j] = fit_bounds(key)
    theta0 = np.clip(wrap_columns(theta0, eff_cols), lower, upper)
    glob_idx = list(range(nf)) + list(range(o_e, o_b))
    local = []    # (column, trials it touches)
    for k in range(n_sc):     # with the anchor, a scale column moves the last trial too
        touched = [k, n_tr - 1] if anchor_scales else [k]
        local += [(o_s + k, touched), (o_r + k, touched)]
    for j in range(len(bag_keys)):
        for b in range(n_bag):
            local.append((o_b + j * n_bag + b, list(np.flatnonzero(bag_of == b))))

    all_rows = np.arange(n_data)
    trial_rows = [np.arange(starts[k], starts[k + 1]) for k in range(n_tr)]

    def jacobian(theta):
        """Forward differences; every (column, trial) simulation goes to the pool at once."""
        base_r = residuals(theta)
        columns = [(j, None) for j in glob_idx] + [(j, sorted(set(touched)))
                                                   for j, touched in local]
        perturbed = []
        for j, _ in columns:
            h, th = forward_step(theta, j, steps[j], upper[j])
            perturbed.append((h, th, unpack(th)))
        tasks = [(c, k) for c, (_, ks) in enumerate(columns)
                 for k in (range(n_tr) if ks is None else ks)]
        results = map_batched(pool, lambda task: trial_residual(
            task[1], perturbed[task[0]][1], *perturbed[task[0]][2]), tasks)
        rows, vals = {}, {}   # column -> its row ranges (increasing) and values
        for (j, ks), (h, _, _) in zip(columns, perturbed):
            if ks is None:
                out = np.empty(n_data)
                for k in range(n_tr):
                    out[starts[k]:starts[k + 1]] = next(results)
                rows[j], vals[j] = [all_rows], [(out - base_r) / h]
                continue
            rows[j] = [trial_rows[k] for k in ks]
            vals[j] = [(next(results) - base_r[starts[k]:starts[k + 1]]) / h for k in ks]
        return by_columns(rows, vals, (n_data, theta.size))

    xs = np.ones(theta0.size)
    for j, (name, kind, start_v, unit) in enumerate(spec):
        xs[j] = 0.05 if kind == 'offset' else max(abs(theta0[j]), 0.05)
    xs[o_s:o_e] = 0.03
    for j, key in eff_cols:
        xs[j] = x_scale_of(key, theta0[j])
    try:
        if theta0.size:
            res = least_squares(residuals, theta0, jac=jacobian, bounds=(lower, upper),
                                loss='soft_l1', f_scale=10.0, x_scale=xs, max_nfev=max_nfev,
                                method='trf', tr_solver='lsmr', ftol=ftol, xtol=1e-6)
            res.x = wrap_columns(res.x, eff_cols)
        else:
            z = residuals(theta0)
            res = SimpleNamespace(x=theta0, success=True, message='nothing to fit', nfev=1,
                                  cost=soft_l1_cost(z))
        jac = jacobian(res.x).toarray()
        resid = residuals(res.x) * sigma
    finally:
        if pool is not None:
            pool.shutdown()
    params, s, r, eff = unpack(res.x)
    nvary = theta0.size
    stderr, correl = {}, {}
    units = np.ones(theta0.size)
    units[:nf] = [sp[3] for sp in spec]
    labels = list(names) + [None] * (2 * n_sc) + [f'{n}.{k}' for n, k in eff_keys]
    labels += [f'{n}.{k}[{b}]' for n, k in bag_keys for b in range(n_bag)]
    unc = uncertainty(jac, resid, nvary, sigma)
    if unc is not None:
        stderr = standard_errors(unc.sd * units, labels)
        for name in stderr:
            if name.startswith('interface_thickness'):
                # the next layer's top is a step in the force: resolved to a sample at best
                stderr[name] = max(stderr[name], dx / math.sqrt(12.0))
        correl = correlations(unc, labels)
        for lab, off, sc in (('stiffness_scale', o_s, s), ('fracture_scale', o_r, r)):
            block = unc.cov[off:off + n_sc, off:off + n_sc]
            for k in range(n_sc):
                stderr[f'{lab}[{k}]'] = float(math.sqrt(max(block[k, k], 0.0)) * sc[k])
            if n_sc and anchor_scales:
                stderr[f'{lab}[{n_tr - 1}]'] = float(math.sqrt(max(block.sum(), 0.0))
                                                     * sc[-1])
    per_bag_values = per_recording_values(res.x, o_b, bag_keys, n_bag)
    return SimpleNamespace(params=params, free=names, stderr=stderr, correl=correl, s=s, r=r,
                           res=res, resid=resid, sigma=sigma, bic=bic_of(resid, nvary),
                           effects=eff, per_bag=per_bag_values, bags=bags,
                           trial_effects=lambda k: trial_effects(eff, res.x, k))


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
            if fit_k:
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
