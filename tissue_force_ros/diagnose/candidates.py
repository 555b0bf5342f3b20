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
from ..model.effects import EFFECT_NAMES, SPECS

# (effect, parameter) pairs with one value per recording
PER_RECORDING = tuple((s.name, q.name) for s in SPECS.values() for q in s.params
                      if q.per_recording)

# parameters that carry the size of an effect: "no effect" is the neutral value
STRENGTH = {name: tuple(spec.neutral) or (spec.params[0].name,)
            for name, spec in SPECS.items()}
STRENGTH['tool_compliance'] = ('k_t',)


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
        bumps = []
        for tr, sim in zip(trials, sims):
            m = (sim.phase == ph.CUTTING) & (tr.v > 0)
            if m.sum() < 5:
                continue
            r = resid(tr, sim)[m]
            i = int(np.argmax(r))
            bumps.append((r[i], tr.x[m][i]))
        bumps.sort(reverse=True)
        out = []
        for height, x2 in bumps[:2]:
            out.append({'dF': _clip(name, 'dF', max(height, sigma)), 'w': 1e-3,
                        'x2': _clip(name, 'x2', x2)})
        return out or [{'dF': 10 * sigma, 'w': 1e-3, 'x2': 0.02}]
    if name == 'tissue_motion':
        ys, ts = [], []
        for tr, sim in zip(trials, sims):
            m = sim.phase != ph.FREE
            ys.append(resid(tr, sim)[m])
            ts.append(tr.t[m])
        y, t = np.concatenate(ys), np.concatenate(ts)
        if y.size < 64:
            return [{'A': 1e-4, 'f': 0.25, 'phi': 0.0}]
        grid = np.linspace(t.min(), t.max(), 4096)
        order = np.argsort(t)
        yy = np.interp(grid, t[order], y[order])
        spec = np.abs(np.fft.rfft((yy - yy.mean()) * np.hanning(yy.size)))
        freq = np.fft.rfftfreq(yy.size, grid[1] - grid[0])
        ok = (freq > 0.02) & (freq < 20)
        top = np.argsort(np.where(ok, spec, 0))[::-1][:2]
        slope = []
        for tr, sim in zip(trials, sims):
            g = _dfdx(tr, sim)
            slope.append(np.abs(g[sim.phase == ph.DEFORMATION]))
        g = float(np.median(np.concatenate(slope))) if slope else 1e4
        amp = float(np.std(y)) * math.sqrt(2) / max(g, 1.0)
        return [{'A': _clip(name, 'A', amp), 'f': _clip(name, 'f', float(freq[k])), 'phi': 0.0}
                for k in top]
    raise ValueError(f'no starting values for effect {name!r}')


assert set(STRENGTH) == set(EFFECT_NAMES)
