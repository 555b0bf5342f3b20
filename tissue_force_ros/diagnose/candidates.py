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

from .regions import fracture_depth, loading
from ..identify.per_recording import wrapped
from ..model import phases as ph
from ..model.effects import EFFECT_NAMES, effect_names, SPECS, user_effect


# effects that change the depth the tissue sees, which the baseline cubic F_S has absorbed
REMAPS = ('contact_offset', 'tool_compliance')


def per_recording():
    """Return the (effect, parameter) pairs with one value per recording (user effects too)."""
    return tuple((n, q.name) for n in effect_names() for q in SPECS[n].params
                 if q.per_recording)


def per_recording_of(names):
    """Return the (effect, parameter) pairs of :func:`per_recording` of the effects ``names``."""
    return [k for k in per_recording() if k[0] in names]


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


#: moving samples before a hold whose median speed is the loading speed
LOADING_SAMPLES = 20


def _hold_relaxation(trials, sims):
    """
    Return (median fall of the residual over the holds in contact, N; speed before, m/s).

    The speed before a hold is the loading speed: the median over its last
    :data:`LOADING_SAMPLES` moving samples, not the last sample's (a stop's braking sample,
    at a low rate a fraction of the speed, made the branch's start many times too stiff).
    """
    drops, speeds = [], []
    for tr, sim in zip(trials, sims):
        inside = (sim.phase != ph.FREE) & (sim.phase != ph.EXITED)
        still = inside & (np.abs(tr.v) < 1e-9)
        edges = np.flatnonzero(np.diff(still.astype(int)))
        bounds = list(edges + 1)
        if still[0]:
            bounds = [0] + bounds
        if still[-1]:
            bounds = bounds + [still.size]
        r = tr.f - sim.force
        for a, b in zip(bounds[::2], bounds[1::2]):
            if b - a < 10 or a == 0:
                continue
            k = max(2, (b - a) // 10)
            drops.append(float(np.median(r[a:a + k]) - np.median(r[b - k:b])))
            moving = np.flatnonzero(np.abs(tr.v[:a]) > 1e-9)[-LOADING_SAMPLES:]
            speeds.append(float(np.median(np.abs(tr.v[moving]))) if moving.size else 0.0)
    if not drops:
        return 0.0, 0.0
    return float(np.median(drops)), float(np.median(speeds))


def _onset_shift(trials, sims, sigma, level=3.0, run=3):
    """
    Return the median depth by which the measured force rises later than the model's, m.

    The onset is the first depth, moving in, from which the force stays above ``level``
    noise SDs for ``run`` samples; a surface deeper than the model thinks shows as a later
    measured onset (the baseline's cubic absorbs the rest of the offset).
    """
    def onset(x, f, moving):
        above = (f > level * sigma) & moving
        if above.size < run:
            return None
        ok = np.convolve(above.astype(int), np.ones(run, dtype=int), 'valid') == run
        i = np.flatnonzero(ok)
        return float(x[i[0]]) if i.size else None
    shifts = []
    for tr, sim in zip(trials, sims):
        moving = tr.v > 0
        a, b = onset(tr.x, tr.f, moving), onset(tr.x, sim.force, moving)
        if a is not None and b is not None:
            shifts.append(a - b)
    return float(np.median(shifts)) if shifts else 0.0


def _secondary_starts(trials, sims, sigma, bin_m=2.5e-4, window_s=0.15):
    """
    Return starts for a second fracture: where the cutting residual, binned over depth, peaks.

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


def _held_slope(tr, sim):
    """dF/dx of the model while moving, carried forward through holds (N/m)."""
    g = _dfdx(tr, sim)
    moving = np.abs(tr.v) > 1e-9
    idx = np.where(moving, np.arange(g.size), 0)
    np.maximum.accumulate(idx, out=idx)
    return np.where(moving, g, g[idx])


def _periodogram(y, t, g, b, bags, grid, chunk=64):
    """
    Return ``(gain, coefs)`` of ``r ~ -g (c1 sin(2 pi f t) + c2 cos(2 pi f t))`` over ``grid``.

    One ``(c1, c2)`` per recording (the phase is the recording's), solved by linear least
    squares at each frequency; ``gain`` is the explained sum of squares over all recordings
    (recordings with fewer than 8 samples are skipped: their coefficients stay 0). ``grid``
    is evenly spaced (Hz). The normal equations need the sums of ``g y e^{iw}`` and
    ``g^2 e^{2iw}`` (``sin^2 = (1 - cos 2w) / 2``, ``sin cos = sin 2w / 2``); the phasors of a
    block of frequencies are those of its first one turned by a table computed once.
    """
    gain = np.zeros(grid.size)
    coefs = np.zeros((grid.size, len(bags), 2))
    df = float(grid[1] - grid[0]) if grid.size > 1 else 0.0
    for j, bag in enumerate(bags):
        idx = np.flatnonzero(b == bag)
        if idx.size < 8:
            continue
        gy, gg, tt = g[idx] * y[idx], g[idx] ** 2, t[idx]
        g_sum = float(np.sum(gg))
        turn = np.exp(2j * math.pi * df * np.arange(chunk)[:, None] * tt[None, :])
        for a in range(0, grid.size, chunk):
            m = min(chunk, grid.size - a)
            e = turn[:m] * np.exp(2j * math.pi * grid[a] * tt)[None, :]
            z1 = e @ gy               # sum g y (cos w + i sin w)
            z2 = (e * e) @ gg         # sum g^2 (cos 2w + i sin 2w)
            s11, s22, s12 = 0.5 * (g_sum - z2.real), 0.5 * (g_sum + z2.real), 0.5 * z2.imag
            b1, b2 = -z1.imag, -z1.real
            det = s11 * s22 - s12 ** 2
            det = np.where(np.abs(det) > 0, det, np.inf)
            c1 = (s22 * b1 - s12 * b2) / det
            c2 = (s11 * b2 - s12 * b1) / det
            coefs[a:a + m, j] = np.column_stack([c1, c2])
            gain[a:a + m] += c1 * b1 + c2 * b2
    return gain, coefs


def _motion_start(k, grid, coefs, bags):
    amps = np.hypot(coefs[k, :, 0], coefs[k, :, 1])
    phis = {bag: float(math.atan2(coefs[k, j, 1], coefs[k, j, 0])) for j, bag in enumerate(bags)}
    return {'A': _clip('tissue_motion', 'A', float(np.median(amps))),
            'f': _clip('tissue_motion', 'f', float(grid[k])), 'phi': 0.0,
            '_per_bag': {'phi': phis}}


PHASE = ('tissue_motion', 'phi')


def _turned(start, q):
    """Return ``start`` with every recording's phase turned by ``q`` pi."""
    phis = {bag: float(wrapped(PHASE, p + q * math.pi))
            for bag, p in start['_per_bag']['phi'].items()}
    return {**start, '_per_bag': {'phi': phis}}


def loading_residual(trials, sims):
    """Return (residual N, time s, dF/dx N/m, bag) of the loading samples where dF/dx != 0."""
    parts = {key: [] for key in 'ytgb'}
    for tr, sim in zip(trials, sims):
        g = _dfdx(tr, sim)
        m = loading(sim) & (g != 0)
        parts['y'].append((tr.f - sim.force)[m])
        parts['t'].append(tr.t[m])
        parts['g'].append(g[m])
        parts['b'].append(np.full(int(m.sum()), str(tr.bag), dtype=object))
    return tuple(np.concatenate(parts[key]) for key in 'ytgb')


def motion_grid(trials, sims, grid, min_amp=1e-4):
    """
    Tissue-motion starts at every frequency of the evenly spaced ``grid`` (Hz).

    Each recording's phase and the amplitude (at least ``min_amp``, m: the baseline has taken part
    of the motion) from the stiffness-weighted periodogram of the residual while loading.
    """
    y, t, g, b = loading_residual(trials, sims)
    if y.size < 64:
        return []
    bags = sorted(set(b))
    coefs = _periodogram(y, t, g, b, bags, np.asarray(grid, dtype=float))[1]
    out = []
    for k in range(len(grid)):
        start = _motion_start(k, grid, coefs, bags)
        out.append({**start, 'A': _clip('tissue_motion', 'A', max(start['A'], min_amp))})
    return out


def _motion_starts(trials, sims, sigma, n_freq=2, f_lo=0.02, f_hi=5.0):
    """
    Return starts for tissue motion: scans of frequencies with amplitude and phase linear.

    The model sees ``x - A sin(2 pi f t + phi)``, so while the tip deforms the tissue
    ``r ~ -dF/dx (A cos(phi) sin(2 pi f t) + A sin(phi) cos(2 pi f t))``: for each trial
    frequency the amplitude and each recording's phase follow by linear least squares over the
    loading samples (a periodogram of the residual weighted by the model's stiffness,
    which handles the gaps that defeat an FFT; after fracture the response to a backward
    motion is the unloading, not dF/dx, so those samples are left out), on a grid fine enough
    to keep the phase over the whole recording. Where the motion acts mostly through the
    speed (a friction that changes sign as the tissue moves back and forth during a hold,
    the layered model's cavity friction) the stiffness weighting misses it, so a plain
    periodogram of the residual over every sample in contact adds its best frequency when it
    differs. Per-recording phases go in ``'_per_bag'``.
    """
    y, t, g, b = loading_residual(trials, sims)
    parts = {key: [] for key in ('yc', 'tc', 'bc')}
    for tr, sim in zip(trials, sims):
        r = tr.f - sim.force
        c = (sim.phase != ph.FREE) & (sim.phase != ph.EXITED)
        parts['yc'].append(r[c] - (r[c].mean() if c.any() else 0.0))
        parts['tc'].append(tr.t[c])
        parts['bc'].append(np.full(int(c.sum()), str(tr.bag), dtype=object))
    yc, tc, bc = (np.concatenate(parts[key]) for key in parts)
    default = [{'A': 1e-4, 'f': 0.25, 'phi': 0.0}]
    if y.size < 64:
        return default
    bags = sorted(set(b))
    span = max(float(t.max() - t.min()), 1.0)
    grid = np.arange(f_lo, f_hi, 0.25 / span)
    gain, coefs = _periodogram(y, t, g, b, bags, grid)
    out = []
    for k in np.argsort(gain)[::-1]:
        f = float(grid[k])
        if any(abs(f - o['f']) < 0.1 * f for o in out):
            continue
        out.append(_motion_start(k, grid, coefs, bags))
        if len(out) == n_freq:
            break
    if not out:
        return default
    # the linear phase is only a guess once the baseline has absorbed part of the motion:
    # the best line gets three more phases, a quarter turn apart
    found = out[:1] + [_turned(out[0], q) for q in (0.5, 1.0, -0.5)] + out[1:]
    if yc.size >= 64:
        bags_c = sorted(set(bc))
        gain_c, coefs_c = _periodogram(yc, tc, np.ones_like(yc), bc, bags_c, grid)
        k = int(np.argmax(gain_c))
        # only a line well above the noise's highest over the grid (~ 2 ln(grid) sigma^2)
        strong = gain_c[k] > 50.0 * sigma ** 2 * len(bags_c)
        if strong and all(abs(grid[k] - o['f']) > 0.02 * grid[k] for o in out):
            # its phases from the stiffness-weighted fit at that frequency; the amplitude lies
            # between that fit's (which the speed-driven part does not follow) and the force
            # amplitude over the median stiffness (which takes all of it for stiffness)
            plain = _motion_start(k, grid, coefs, bags)
            force_amp = float(np.median(np.hypot(coefs_c[k, :, 0], coefs_c[k, :, 1])))
            hi = _clip('tissue_motion', 'A', force_amp / max(float(np.median(np.abs(g))), 1e-9))
            lo = plain['A']
            mid = {**plain, 'A': math.sqrt(lo * hi) if lo > 0 and hi > lo else lo}
            found += [mid, _turned(mid, 1.0), plain, {**plain, 'A': hi}]
    return found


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
        return [{'delay': _clip(name, 'delay', v)}
                for v in sorted({lin, 0.005, 0.01, 0.02, 0.04, 0.1})]
    if name == 'tool_inertia':
        y, a = _stack(trials, sims, lambda tr, sim: (resid(tr, sim), np.gradient(tr.v, tr.t)))
        return [{'m': _clip(name, 'm', max(_ls(y, a), 1e-3))}]
    if name == 'contact_offset':
        def fn(tr, sim):
            m = loading(sim)
            g = _dfdx(tr, sim)
            return resid(tr, sim)[m], -g[m]
        y, g = _stack(trials, sims, fn)
        x0 = _ls(y, g)
        onset = _onset_shift(trials, sims, sigma)
        out = [{'x0': _clip(name, 'x0', onset)}] if onset else []
        out += [{'x0': _clip(name, 'x0', x0)}, {'x0': _clip(name, 'x0', -x0)}][:2 - len(out)]
        return out
    if name == 'tool_compliance':
        def fn(tr, sim):
            m = loading(sim)
            g = _dfdx(tr, sim)
            return resid(tr, sim)[m], -(sim.force * g)[m]
        y, g = _stack(trials, sims, fn)
        inv = _ls(y, g)
        out = [_clip(name, 'k_t', 1.0 / inv)] if inv > 0 else []
        # the linear estimate fails where the baseline has absorbed the lag: also tip lags
        # of 10 um to 1 mm at the high forces (half-decade steps)
        f_hi = np.concatenate([np.abs(sim.force[loading(sim)]) for sim in sims])
        f_hi = float(np.percentile(f_hi, 95)) if f_hi.size else 10.0
        out += [_clip(name, 'k_t', f_hi / lag) for lag in (1e-5, 3e-5, 1e-4, 3e-4, 1e-3)]
        return [{'k_t': k} for k in out]
    if name == 'shaft_friction':
        def fn(tr, sim):
            ell = np.maximum(tr.x - fracture_depth(tr, sim), 0.0)
            m = (tr.v < 0) & (ell > 0)
            return resid(tr, sim)[m], -ell[m]
        y, ell = _stack(trials, sims, fn)
        cf = max(_ls(y, ell), 10.0)
        return [{'c_f': _clip(name, 'c_f', cf), 'b_f': 0.0, 'v_s': 5e-4},
                {'c_f': _clip(name, 'c_f', cf), 'b_f': 0.0, 'v_s': 5e-5}]
    if name == 'slow_relaxation':
        drop, speed = _hold_relaxation(trials, sims)
        out = []
        for tau in (0.3, 1.5, 6.0):
            # a Maxwell branch loaded at speed v carries about K2 v tau2 when the hold starts
            # and sheds it during the hold: K2 from the residual's fall over the holds, or,
            # where that fall is within the noise, the branch it could hide (three noise SDs
            # at the hold's start: a fixed 2 kN/m was 30 times a weak branch at 0.2 N)
            fall = max(drop, 3.0 * sigma)
            k2 = fall / (speed * tau) if speed > 0 else 2e3
            out.append({'K2': _clip(name, 'K2', k2), 'tau2': tau})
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
