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
Starting values for each candidate effect, read off the baseline residual (its signature).

Every effect of SPEC section 4 is a candidate. Linearised residual terms give good starting
values (``r ~ -delay * dF/dt``, ``r ~ m a``, ``r ~ -x0 dF/dx``...), but they are only starting
values: each candidate is then simulated inside the model and fitted jointly with the base
parameters, because linearisations fail for delays, relaxation time constants and tissue
motion. Nonconvex parameters get several starts.
"""

import math

import numpy as np

from ..model import phases as ph
from ..model.effects import EFFECT_NAMES, effect_names, SPECS, user_effect


def per_recording():
    """Return the (effect, parameter) pairs with one value per recording (user effects too)."""
    return tuple((n, q.name) for n in effect_names() for q in SPECS[n].params
                 if q.per_recording)


def strength_params(name):
    """Return the parameters that carry the size of effect ``name`` (neutral = no effect)."""
    if name == 'tool_compliance':
        return ('k_t',)        # no effect is k_t -> infinity, not a neutral value
    spec = SPECS[name]
    return tuple(spec.neutral) or (spec.params[0].name,)


def separate_text(name):
    """Return what experiment separates effect ``name`` from the base parameters."""
    if name in SEPARATE:
        return SEPARATE[name]
    user = user_effect(name)
    return (user.separate if user is not None and user.separate else
            'an experiment that excites the effect apart from the base model would')


# what experiment separates an effect from the base parameters it resembles (issue 6 item 7)
SEPARATE = {
    'shaft_friction': 'holds and retractions after fracture separate shaft friction from the '
                      'cutting slope a(v); insert-only recordings cannot',
    'slow_relaxation': 'holds of several seconds (longer than tau2) at more than one depth '
                       'separate a slow branch from K1, tau_s and the specimen scales',
    'secondary_fracture': 'insertions deeper than the suspected structure at several speeds '
                          'show whether the extra peak stays at one depth',
    'sensor_bias_drift': 'a few seconds out of contact before and after each insertion pin '
                         'the offset and its drift',
    'sensor_delay': 'fast steps (contact, fracture, speed changes) recorded at a high sample '
                    'rate separate a delay from the viscous time constant tau_s',
    'tool_inertia': 'strong accelerations out of contact (a back-and-forth move in free '
                    'space) measure the tool mass alone',
    'contact_offset': 'a known entry point (setup record) or a slow approach through the '
                      'surface separates a surface offset from the stiffness polynomial',
    'tissue_motion': 'recordings longer than several periods of the motion, and holds, '
                     'separate tissue motion from specimen variability',
    'tool_compliance': 'holds at high force (the tip creeps forward as the force relaxes) and '
                       'an independent tip measurement separate tool compliance from tissue '
                       'stiffness',
}


def _ls(y, x):
    d = float(x @ x)
    return float(x @ y) / d if d > 0 else 0.0


def _stack(trials, sims, fn):
    ys, xs = [], []
    for tr, sim in zip(trials, sims):
        y, x = fn(tr, sim)
        ys.append(y)
        xs.append(x)
    return np.concatenate(ys), np.concatenate(xs)


def _dfdx(tr, sim):
    """Slope of the model force over depth, N/m (0 where the tool does not move)."""
    dfdt = np.gradient(sim.force, tr.t) if tr.t.size > 2 else np.zeros_like(tr.t)
    moving = np.abs(tr.v) > 1e-9
    return np.where(moving, dfdt / np.where(moving, tr.v, 1.0), 0.0)


def _clip(name, key, value):
    q = next(q for q in SPECS[name].params if q.name == key)
    return float(min(max(value, q.lower), q.upper))


def _secondary_starts(trials, sims, sigma, bin_m=2.5e-4, window_s=0.15):
    """
    Starts for a second fracture: where the cutting residual, binned over depth, peaks.

    A deeper structure sits at one depth in every insertion, so the residual is pooled over
    trials by depth (median per bin, robust to one trial's mistimed fracture) and the bump's
    far edge gives ``x2``; the samples within ``window_s`` of the model's fracture are left out.
    """
    xs, rs = [], []
    for tr, sim in zip(trials, sims):
        m = (sim.phase == ph.CUTTING) & (tr.v > 0)
        for i in sim.event_indices(ph.EV_FRACTURE):
            m &= np.abs(tr.t - tr.t[i]) > window_s
        xs.append(tr.x[m])
        rs.append((tr.f - sim.force)[m])
    x, r = np.concatenate(xs), np.concatenate(rs)
    out = []
    if x.size >= 20:
        edges = np.arange(x.min(), x.max() + bin_m, bin_m)
        idx = np.digitize(x, edges) - 1
        med = np.array([np.median(r[idx == k]) if np.sum(idx == k) >= 3 else 0.0
                        for k in range(edges.size)])
        k = int(np.argmax(med))
        if med[k] > 0:
            half = med > 0.5 * med[k]
            lo = k
            while lo > 0 and half[lo - 1]:
                lo -= 1
            hi = k
            while hi + 1 < half.size and half[hi + 1]:
                hi += 1
            x2 = edges[min(hi + 1, edges.size - 1)]
            w = max((hi + 1 - lo) * bin_m, 5e-4)
            out.append({'dF': _clip('secondary_fracture', 'dF', max(med[k], sigma)),
                        'w': _clip('secondary_fracture', 'w', w),
                        'x2': _clip('secondary_fracture', 'x2', x2)})
    for tr, sim in zip(trials, sims):   # and the largest single bump
        m = (sim.phase == ph.CUTTING) & (tr.v > 0)
        if m.sum() < 5:
            continue
        rr = (tr.f - sim.force)[m]
        i = int(np.argmax(rr))
        out.append({'dF': _clip('secondary_fracture', 'dF', max(rr[i], sigma)), 'w': 1e-3,
                    'x2': _clip('secondary_fracture', 'x2', tr.x[m][i])})
        break
    return out[:2] or [{'dF': 10 * sigma, 'w': 1e-3, 'x2': 0.02}]


def _motion_starts(trials, sims, sigma, n_freq=2):
    """
    Starts for tissue motion: frequency from the residual spectrum, amplitude and phase linear.

    The model sees ``x - A sin(2 pi f t + phi)``, so ``r ~ -dF/dx (A cos(phi) sin(2 pi f t) +
    A sin(phi) cos(2 pi f t))``: for a trial frequency the amplitude and each recording's
    phase follow by linear least squares; the frequency is scanned around the spectral peaks
    for the best linear fit. Per-recording phases go in ``'_per_bag'``.
    """
    ys, ts, gs, bs = [], [], [], []
    for tr, sim in zip(trials, sims):
        m = (sim.phase != ph.FREE) & (sim.phase != ph.EXITED)
        ys.append((tr.f - sim.force)[m])
        ts.append(tr.t[m])
        gs.append(_dfdx(tr, sim)[m])
        bs.append(np.full(int(m.sum()), str(tr.bag), dtype=object))
    y, t, g, b = (np.concatenate(a) for a in (ys, ts, gs, bs))
    default = [{'A': 1e-4, 'f': 0.25, 'phi': 0.0}]
    if y.size < 64:
        return default
    grid = np.linspace(t.min(), t.max(), 4096)
    order = np.argsort(t)
    yy = np.interp(grid, t[order], y[order])
    spec = np.abs(np.fft.rfft((yy - yy.mean()) * np.hanning(yy.size)))
    freq = np.fft.rfftfreq(yy.size, grid[1] - grid[0])
    ok = (freq > 0.02) & (freq < 20)
    peaks = [float(freq[k]) for k in np.argsort(np.where(ok, spec, 0))[::-1][:3]]
    bags = sorted(set(b))
    use = g != 0

    def linear(f):
        amps, phis, gain = [], {}, 0.0
        for bag in bags:
            m = use & (b == bag)
            if m.sum() < 8:
                phis[bag] = 0.0
                continue
            w = 2 * math.pi * f * t[m]
            design = np.column_stack([-g[m] * np.sin(w), -g[m] * np.cos(w)])
            coef, *_ = np.linalg.lstsq(design, y[m], rcond=None)
            fit = design @ coef
            gain += float(y[m] @ y[m] - (y[m] - fit) @ (y[m] - fit))
            amps.append(math.hypot(*coef))
            phis[bag] = math.atan2(coef[1], coef[0])
        return gain, (float(np.median(amps)) if amps else 1e-4), phis

    scored = []
    for f0 in peaks:
        for f in f0 * np.linspace(0.8, 1.2, 21):
            if f > 0.01:
                scored.append((linear(f), f))
    scored.sort(key=lambda item: -item[0][0])
    out = []
    for (gain, amp, phis), f in scored:
        if any(abs(f - o['f']) < 0.05 * f for o in out):
            continue
        out.append({'A': _clip('tissue_motion', 'A', amp), 'f': _clip('tissue_motion', 'f', f),
                    'phi': 0.0, '_per_bag': {'phi': phis}})
        if len(out) == n_freq:
            break
    return out or default


def starts(name, trials, sims, sigma):
    """Return a list of starting parameter dicts for effect ``name``."""
    def resid(tr, sim):
        return tr.f - sim.force

    def dfdt(sim):
        return np.gradient(sim.force, sim.t)

    if name == 'sensor_bias_drift':
        def fn(tr, sim):
            m = (tr.x < 0) | (sim.phase == ph.EXITED)
            return resid(tr, sim)[m], tr.t[m]
        y, t = _stack(trials, sims, fn)
        if y.size > 3:
            b1, b0 = np.polyfit(t, y, 1)
        else:
            b0, b1 = 0.0, 0.0
        return [{'b0': _clip(name, 'b0', b0), 'b1': _clip(name, 'b1', b1)}]
    if name == 'sensor_delay':
        y, d = _stack(trials, sims, lambda tr, sim: (resid(tr, sim), dfdt(sim)))
        lin = max(-_ls(y, d), 1e-4)
        return [{'delay': _clip(name, 'delay', v)} for v in sorted({lin, 0.005, 0.03, 0.1})]
    if name == 'tool_inertia':
        y, a = _stack(trials, sims, lambda tr, sim: (resid(tr, sim), np.gradient(tr.v, tr.t)))
        return [{'m': _clip(name, 'm', max(_ls(y, a), 1e-3))}]
    if name == 'contact_offset':
        def fn(tr, sim):
            m = sim.phase == ph.DEFORMATION
            g = _dfdx(tr, sim)
            return resid(tr, sim)[m], -g[m]
        y, g = _stack(trials, sims, fn)
        x0 = _ls(y, g)
        return [{'x0': _clip(name, 'x0', x0)}, {'x0': _clip(name, 'x0', -x0)}]
    if name == 'tool_compliance':
        def fn(tr, sim):
            m = sim.phase == ph.DEFORMATION
            g = _dfdx(tr, sim)
            return resid(tr, sim)[m], -(sim.force * g)[m]
        y, g = _stack(trials, sims, fn)
        inv = _ls(y, g)
        return [{'k_t': _clip(name, 'k_t', 1.0 / inv)} if inv > 0 else {'k_t': 1e6},
                {'k_t': 1e5}]
    if name == 'shaft_friction':
        def fn(tr, sim):
            i_f = sim.event_indices(ph.EV_FRACTURE)
            xf = tr.x[i_f[0]] if i_f.size else np.inf
            ell = np.maximum(tr.x - xf, 0.0)
            m = (tr.v < 0) & (ell > 0)
            return resid(tr, sim)[m], -ell[m]
        y, ell = _stack(trials, sims, fn)
        cf = max(_ls(y, ell), 10.0)
        return [{'c_f': _clip(name, 'c_f', cf), 'b_f': 0.0, 'v_s': 5e-4},
                {'c_f': _clip(name, 'c_f', cf), 'b_f': 0.0, 'v_s': 5e-5}]
    if name == 'slow_relaxation':
        out = []
        for tau in (0.3, 1.5, 6.0):
            out.append({'K2': 2e3, 'tau2': tau})
        return out
    if name == 'secondary_fracture':
        return _secondary_starts(trials, sims, sigma)
    if name == 'tissue_motion':
        return _motion_starts(trials, sims, sigma)
    user = user_effect(name)
    if user is not None:
        return user.start_values(trials, sims, sigma)
    raise ValueError(f'no starting values for effect {name!r}')


assert set(SEPARATE) == set(EFFECT_NAMES)
