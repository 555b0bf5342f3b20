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

One :class:`Candidate` subclass per built-in effect holds the diagnosis' side of it: its
starts from the residual and its hooks in the backends (the layered model's own starts, remap
and interface placement; the three-phase model's frequency scan), each with the base class's
default of nothing special; :func:`candidate` returns it (the base class around a registered
user effect, whose starts are its own). The model side of the effect (what it is and moves)
is its :class:`..model.effects.Effect`. These classes live here rather than in ``model/``
because the starts read the residual through the diagnosis' region masks
(:func:`.regions.loading`, :func:`.regions.fracture_depth`) and the hooks work on the fits
of ``identify/``, which the physics core must not import; the layered cost they share with
the backend is :mod:`.layered_costs`, below both.
"""

from __future__ import annotations

import math
from typing import Sequence, TYPE_CHECKING

import numpy as np

from .layered_costs import interface_forces, robust_cost
from .regions import fracture_depth, loading
from ..identify.layered_fit import inserting_stroke
from ..identify.per_recording import bounds_of, wrapped
from ..model import phases as ph
from ..model.effects import (BUILTIN_EFFECTS, ContactOffset, Effect, EFFECT_NAMES,
                             effect_names, effect_object, SecondaryFracture, SensorBiasDrift,
                             SensorDelay, ShaftFriction, SlowRelaxation, SPECS, TissueMotion,
                             ToolCompliance, ToolInertia)

if TYPE_CHECKING:   # names for the annotations only
    from ..bag.trials import Trial
    from ..identify.layered_fit import LayeredFit
    from ..model.base import Simulation
    from ..model.layered import LayeredParams


def per_recording():
    """Return the (effect, parameter) pairs with one value per recording (user effects too)."""
    return tuple((n, q.name) for n in effect_names() for q in SPECS[n].params
                 if q.per_recording)


def per_recording_of(names: Sequence[str]) -> list:
    """
    Return the (effect, parameter) pairs of :func:`per_recording` of the effects ``names``.

    Parameters
    ----------
    names : sequence of str
        The effects.

    Returns
    -------
    list of tuple
        ``(effect, parameter)`` of each of their parameters with one value per recording.

    """
    return [k for k in per_recording() if k[0] in names]


def strength_params(name):
    """Return the parameters that carry the size of effect ``name`` (neutral = no effect)."""
    return effect_object(name).strength_params


def separate_text(name):
    """Return what experiment separates effect ``name`` from the base parameters."""
    return (effect_object(name).separate or
            'an experiment that excites the effect apart from the base model would')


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


def _secondary_starts(name, trials, sims, sigma, bin_m=2.5e-4, window_s=0.15):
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
            out.append({'dF': _clip(name, 'dF', max(med[k], sigma)),
                        'w': _clip(name, 'w', w),
                        'x2': _clip(name, 'x2', x2)})
    for tr, sim in zip(trials, sims):   # and the largest single bump
        m = (sim.phase == ph.CUTTING) & (tr.v > 0)
        if m.sum() < 5:
            continue
        rr = (tr.f - sim.force)[m]
        i = int(np.argmax(rr))
        out.append({'dF': _clip(name, 'dF', max(rr[i], sigma)), 'w': 1e-3,
                    'x2': _clip(name, 'x2', tr.x[m][i])})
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


def _motion_start(name, k, grid, coefs, bags):
    amps = np.hypot(coefs[k, :, 0], coefs[k, :, 1])
    phis = {bag: float(math.atan2(coefs[k, j, 1], coefs[k, j, 0])) for j, bag in enumerate(bags)}
    return {'A': _clip(name, 'A', float(np.median(amps))),
            'f': _clip(name, 'f', float(grid[k])), 'phi': 0.0,
            '_per_bag': {'phi': phis}}


def _turned(name, start, q):
    """Return ``start`` with every recording's phase turned by ``q`` pi."""
    phis = {bag: float(wrapped((name, 'phi'), p + q * math.pi))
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


def motion_grid(trials: Sequence[Trial], sims: Sequence[Simulation], grid: Sequence[float],
                min_amp: float = 1e-4, name: str = TissueMotion.spec.name) -> list:
    """
    Tissue-motion starts at every frequency of the evenly spaced ``grid`` (Hz).

    Each recording's phase and the amplitude (at least ``min_amp``, m: the baseline has taken part
    of the motion) from the stiffness-weighted periodogram of the residual while loading.

    Parameters
    ----------
    trials : sequence of Trial
        The insertions.
    sims : sequence of Simulation
        A fit's simulation of each.
    grid : array_like
        Evenly spaced frequencies, Hz.
    min_amp : float, default 1e-4
        The least amplitude of a start, m.
    name : str, default ``'tissue_motion'``
        The effect the starts are of (its bounds clip them).

    Returns
    -------
    list of dict
        One start per frequency (``A`` m, ``f`` Hz, ``phi`` 0 and each recording's phase,
        rad, in ``_per_bag``); empty with fewer than 64 loading samples.

    """
    y, t, g, b = loading_residual(trials, sims)
    if y.size < 64:
        return []
    bags = sorted(set(b))
    coefs = _periodogram(y, t, g, b, bags, np.asarray(grid, dtype=float))[1]
    out = []
    for k in range(len(grid)):
        start = _motion_start(name, k, grid, coefs, bags)
        out.append({**start, 'A': _clip(name, 'A', max(start['A'], min_amp))})
    return out


def _motion_starts(name, trials, sims, sigma, n_freq=2, f_lo=0.02, f_hi=5.0):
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
        out.append(_motion_start(name, k, grid, coefs, bags))
        if len(out) == n_freq:
            break
    if not out:
        return default
    # the linear phase is only a guess once the baseline has absorbed part of the motion:
    # the best line gets three more phases, a quarter turn apart
    found = out[:1] + [_turned(name, out[0], q) for q in (0.5, 1.0, -0.5)] + out[1:]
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
            plain = _motion_start(name, k, grid, coefs, bags)
            force_amp = float(np.median(np.hypot(coefs_c[k, :, 0], coefs_c[k, :, 1])))
            hi = _clip(name, 'A', force_amp / max(float(np.median(np.abs(g))), 1e-9))
            lo = plain['A']
            mid = {**plain, 'A': math.sqrt(lo * hi) if lo > 0 and hi > lo else lo}
            found += [mid, _turned(name, mid, 1.0), plain, {**plain, 'A': hi}]
    return found


def _resid(tr, sim):
    return tr.f - sim.force


def _dfdt(sim):
    return np.gradient(sim.force, sim.t)


def motion_starts(trials: Sequence[Trial], fit: LayeredFit, sigma: float,
                  freqs: Sequence[float], amp_step: float = 2.0, n_phase: int = 12,
                  name: str = TissueMotion.spec.name) -> list:
    """
    Return tissue-motion starts at each of ``freqs``, amplitude and phases from a grid, best first.

    The layered model's tissue-motion starts. The linear starts (:meth:`Candidate.starts`)
    read the response to the motion as the stiffness's (or the force's). With the layered
    model the motion acts mostly through the speed (the cavity friction turns with it), so
    their amplitude and phases can be far off (a probe recording, A = 0.15 mm at 0.2 Hz: a
    start of 0.03 mm with the phase a third of a turn off, which the screening left for 0.36
    Hz). At each frequency the amplitude (steps of ``amp_step`` from 5 um to 1 mm) and each
    recording's phase (``n_phase`` values) are chosen by the robust cost with the model held,
    by simulation (about 15 ms a pass of 3e4 samples).

    Parameters
    ----------
    trials : sequence of Trial
        The insertions.
    fit : LayeredFit
        The fit the starts depart from (its model held).
    sigma : float
        The force noise, N.
    freqs : sequence of float
        The frequencies, Hz.
    amp_step : float, default 2.0
        The ratio between amplitudes of the grid.
    n_phase : int, default 12
        The phases tried per recording.
    name : str, default ``'tissue_motion'``
        The effect the starts are of.

    Returns
    -------
    list of dict
        One start per frequency, lowest robust cost first.

    """
    lo, hi = bounds_of((name, 'A'))
    amps = np.exp(np.arange(math.log(max(lo, 5e-6)), math.log(min(hi, 1e-3)) + 1e-9,
                            math.log(amp_step)))
    phases = np.linspace(-math.pi, math.pi, n_phase, endpoint=False)
    groups = {}
    for k, tr in enumerate(trials):
        groups.setdefault(str(tr.bag), set()).add(k)
    found = []
    for f in freqs:
        best = None
        for amp in amps:
            total, phis = 0.0, {}
            for bag, idx in groups.items():   # each recording's phase on its own
                costs = [robust_cost(fit, fit.params, trials, sigma,
                                     {name: {'A': amp, 'f': f, 'phi': q}}, only=idx)
                         for q in phases]
                j = int(np.argmin(costs))
                total += costs[j]
                phis[bag] = float(phases[j])
            if best is None or total < best[0]:
                best = (total, amp, phis)
        found.append((best[0], {'A': float(best[1]), 'f': float(f), 'phi': 0.0,
                                '_per_bag': {'phi': best[2]}}))
    return [start for _, start in sorted(found, key=lambda item: item[0])]


class Candidate:
    """
    The diagnosis' side of one effect: its starting values and the backends' hooks.

    The model-level :class:`..model.effects.Effect` says what the effect is (its spec, what
    it moves, its strength); this object says how the diagnosis starts it. The base class is
    "nothing special": one start from the effect's own :meth:`~..model.effects.Effect.
    start_values` (a user effect's ``starts``, else the defaults) and no model-specific hook;
    each built-in effect has a subclass here (registered once, :func:`candidate`), and a user
    effect gets this base class around its :class:`..model.effects.UserEffect`.

    Parameters
    ----------
    effect : Effect
        The model-level effect object.

    Attributes
    ----------
    placed : tuple or None
        ``(stage, order, param)``: the layered backend places ``param`` by a search like an
        interface depth, ``stage`` ``'surface'`` (before the interfaces: it moves them all) or
        ``'peak'`` (after them), ``order`` within the stage.
    profiled : str or None
        The parameter the layered backend's reported fit profiles.
    needs_interface_forces : bool
        The layered hooks of :meth:`shifted` need the force at each interface, N.
    scanned : bool
        The three-phase backend's last-resort frequency scan applies (:meth:`scan_starts`).

    """

    placed: tuple | None = None
    profiled: str | None = None
    needs_interface_forces: bool = False
    scanned: bool = False

    def __init__(self, effect: Effect) -> None:
        self.effect = effect

    @property
    def name(self) -> str:
        """The effect's name."""
        return self.effect.name

    def starts(self, trials: list, sims: list, sigma: float) -> list[dict]:
        """
        Return starting values read off the baseline residual, one dict per start.

        Parameters
        ----------
        trials : list
            The trials (with ``t, x, v, f``, SI).
        sims : list
            The baseline's Simulation of each trial.
        sigma : float
            The noise level, N.

        Returns
        -------
        list of dict
            ``{param: value}`` per start (``'_per_bag'``: per-recording values).

        """
        return self.effect.start_values(trials, sims, sigma)

    def layered_starts(self, trials: list, fit: LayeredFit) -> list[dict]:
        """
        Return the layered backend's starts beyond :meth:`starts` (default: none).

        Parameters
        ----------
        trials : list
            The trials.
        fit : LayeredFit
            The current fit.

        Returns
        -------
        list of dict
            Extra starts (keys ``_free_model``, ``_nfev``, ``_remove_interface`` steer them).

        """
        return []

    def layered_remap(self, trials: list, fit: LayeredFit, start: dict) -> LayeredParams:
        """
        Return the layered model's parameters re-expressed for ``start`` (default: unchanged).

        Parameters
        ----------
        trials : list
            The trials.
        fit : LayeredFit
            The fit the start departs from.
        start : dict
            The candidate's start.

        Returns
        -------
        LayeredParams
            ``fit.params``, or moved where the tissue sees them.

        """
        return fit.params

    def placed_value(self, old: float, k: int, scale: float, delta: float) -> float:
        """
        Return the value of :attr:`placed` tried at step ``k`` of the search.

        Parameters
        ----------
        old : float
            The current value.
        k : int
            The step, ``-reach`` to ``reach``.
        scale : float
            The step's scale (a multiple of the depth spacing).
        delta : float
            The depth step, m (``k scale`` times half the finest spacing).

        Returns
        -------
        float
            ``old + delta`` (default: a depth).

        """
        return old + delta

    def shifted(self, params: LayeredParams, old: float, new: float, delta: float,
                forces: list) -> LayeredParams:
        """
        Return layered ``params`` with the interfaces kept where they are measured.

        Parameters
        ----------
        params : LayeredParams
            The model parameters.
        old, new : float
            The parameter of :attr:`placed` before and after the step.
        delta : float
            The depth step, m.
        forces : list of float
            The force at each interface, N (when :attr:`needs_interface_forces`).

        Returns
        -------
        LayeredParams
            ``params`` (default: the interfaces do not move).

        """
        return params

    def scan_starts(self, trials: list, sims: list, grid: Sequence[float]) -> list[dict]:
        """
        Return starts at every frequency of ``grid`` (Hz) for the scan (default: none).

        Parameters
        ----------
        trials : list
            The trials.
        sims : list
            A fit's Simulation of each trial.
        grid : array_like
            Evenly spaced frequencies, Hz.

        Returns
        -------
        list of dict
            One start per frequency (empty when :attr:`scanned` is False).

        """
        return []


class SensorBiasDriftCandidate(Candidate):
    """Offset and drift from a line through the residual out of contact."""

    effect_class = SensorBiasDrift

    def starts(self, trials, sims, sigma):
        """Return one start: the line fitted to the residual out of contact (N, N/s)."""
        name = self.name

        def fn(tr, sim):
            m = (tr.x < 0) | (sim.phase == ph.EXITED)
            return _resid(tr, sim)[m], tr.t[m]
        y, t = _stack(trials, sims, fn)
        if y.size > 3:
            b1, b0 = np.polyfit(t, y, 1)
        else:
            b0, b1 = 0.0, 0.0
        return [{'b0': _clip(name, 'b0', b0), 'b1': _clip(name, 'b1', b1)}]


class SensorDelayCandidate(Candidate):
    """A delay from ``r ~ -delay dF/dt``, and a ladder of delays."""

    effect_class = SensorDelay

    def starts(self, trials, sims, sigma):
        """Return the linear estimate and 5, 10, 20, 40 and 100 ms, sorted (s)."""
        name = self.name
        y, d = _stack(trials, sims, lambda tr, sim: (_resid(tr, sim), _dfdt(sim)))
        lin = max(-_ls(y, d), 1e-4)
        return [{'delay': _clip(name, 'delay', v)}
                for v in sorted({lin, 0.005, 0.01, 0.02, 0.04, 0.1})]


class ToolInertiaCandidate(Candidate):
    """A mass from ``r ~ m a``."""

    effect_class = ToolInertia

    def starts(self, trials, sims, sigma):
        """Return one start: the least-squares mass (kg, at least 1 g)."""
        name = self.name
        y, a = _stack(trials, sims,
                      lambda tr, sim: (_resid(tr, sim), np.gradient(tr.v, tr.t)))
        return [{'m': _clip(name, 'm', max(_ls(y, a), 1e-3))}]


class ContactOffsetCandidate(Candidate):
    """A surface offset from the onset shift and ``r ~ -x0 dF/dx``; it moves the interfaces."""

    effect_class = ContactOffset
    placed = ('surface', 1, 'x0')

    def starts(self, trials, sims, sigma):
        """Return the onset shift (when found) and the linear estimate with both signs (m)."""
        name = self.name

        def fn(tr, sim):
            m = loading(sim)
            g = _dfdx(tr, sim)
            return _resid(tr, sim)[m], -g[m]
        y, g = _stack(trials, sims, fn)
        x0 = _ls(y, g)
        onset = _onset_shift(trials, sims, sigma)
        out = [{'x0': _clip(name, 'x0', onset)}] if onset else []
        out += [{'x0': _clip(name, 'x0', x0)}, {'x0': _clip(name, 'x0', -x0)}][:2 - len(out)]
        return out

    def layered_remap(self, trials, fit, start):
        """Return ``fit.params`` with each interface at ``z - x0`` (the tissue sees ``x - x0``)."""
        return fit.params.shifted(-start['x0'])

    def shifted(self, params, old, new, delta, forces):
        """Return ``params`` moved by ``-delta``: the interfaces stay where they are measured."""
        return params.shifted(-delta)


class ToolComplianceCandidate(Candidate):
    """A tool stiffness from ``r ~ -(F/k_t) dF/dx``, and tip lags at the high forces."""

    effect_class = ToolCompliance
    placed = ('surface', 0, 'k_t')
    # a tool compliance moves every interface in measured depth and the moduli with it; the
    # joint fit stalls in that valley (k_t 28 and 48 % stiff on the bench's two seeds, with a
    # standard error of 0.02 %)
    profiled = 'k_t'
    needs_interface_forces = True

    def starts(self, trials, sims, sigma):
        """Return the linear estimate (when positive) and tip lags of 10 um to 1 mm (N/m)."""
        name = self.name

        def fn(tr, sim):
            m = loading(sim)
            g = _dfdx(tr, sim)
            return _resid(tr, sim)[m], -(sim.force * g)[m]
        y, g = _stack(trials, sims, fn)
        inv = _ls(y, g)
        out = [_clip(name, 'k_t', 1.0 / inv)] if inv > 0 else []
        # the linear estimate fails where the baseline has absorbed the lag: also tip lags
        # of 10 um to 1 mm at the high forces (half-decade steps)
        f_hi = np.concatenate([np.abs(sim.force[loading(sim)]) for sim in sims])
        f_hi = float(np.percentile(f_hi, 95)) if f_hi.size else 10.0
        out += [_clip(name, 'k_t', f_hi / lag) for lag in (1e-5, 3e-5, 1e-4, 3e-4, 1e-3)]
        return [{'k_t': k} for k in out]

    def layered_remap(self, trials, fit, start):
        """Return ``fit.params`` with each interface ``F_j / k_t`` shallower (the tip lags)."""
        k_t = max(start['k_t'], 1e-9)
        return fit.params.shifted([-f / k_t for f in interface_forces(trials, fit)])

    def placed_value(self, old, k, scale, delta):
        """Return ``old exp(0.08 k scale)``: ``k_t`` in steps of its logarithm (~8 %)."""
        return old * math.exp(k * scale * 0.08)

    def shifted(self, params, old, new, delta, forces):
        """Return ``params`` with each interface kept where it is reached (``F_j / k_t``)."""
        return params.shifted([f * (1.0 / old - 1.0 / new) for f in forces])


class ShaftFrictionCandidate(Candidate):
    """Coulomb friction from the retraction after fracture, ``r ~ -c_f l``."""

    effect_class = ShaftFriction

    def starts(self, trials, sims, sigma):
        """Return two starts of the linear ``c_f`` (N/m), at ``v_s`` 0.5 and 0.05 mm/s."""
        name = self.name

        def fn(tr, sim):
            ell = np.maximum(tr.x - fracture_depth(tr, sim), 0.0)
            m = (tr.v < 0) & (ell > 0)
            return _resid(tr, sim)[m], -ell[m]
        y, ell = _stack(trials, sims, fn)
        cf = max(_ls(y, ell), 10.0)
        return [{'c_f': _clip(name, 'c_f', cf), 'b_f': 0.0, 'v_s': 5e-4},
                {'c_f': _clip(name, 'c_f', cf), 'b_f': 0.0, 'v_s': 5e-5}]

    def layered_starts(self, trials, fit):
        """
        Return starts over ``v_s`` with the layered model refitted (``_free_model``).

        The baseline's cavity friction mu_f N(x) has taken what it could of the shaft
        friction: held there, a friction start only finds the rest (fitted as a damper, v_s
        above every speed); with the model free, mu_f can give it back. v_s, the knee of
        tanh(v / v_s), is a shape the gradient hardly moves: starts half a decade apart where
        the recorded speeds resolve the knee, a third of the typical speed to three times it
        (a knee far below every speed is Coulomb friction, the generic starts').
        """
        name = self.name
        generic = self.starts(trials, fit.predict(trials), fit.noise_n)[0]
        speed = float(np.median(np.concatenate(
            [np.abs(np.asarray(tr.v)[inserting_stroke(tr)]) for tr in trials])))
        lo, hi = bounds_of((name, 'v_s'))
        # (the ~30 model coefficients move too: 15 evaluations, where 6 left v_s wandering)
        return [{**generic, 'v_s': float(np.clip(speed * m, lo, hi)), '_free_model': 1,
                 '_nfev': 15} for m in (0.3, 1.0, 3.0)]


class SlowRelaxationCandidate(Candidate):
    """A slow branch from the residual's fall over the holds, at three time constants."""

    effect_class = SlowRelaxation

    def starts(self, trials, sims, sigma):
        """Return starts at ``tau2`` 0.3, 1.5 and 6 s with ``K2`` from the holds (N/m)."""
        name = self.name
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


class SecondaryFractureCandidate(Candidate):
    """A second structure where the cutting residual peaks over depth; a drop read as one."""

    effect_class = SecondaryFracture
    placed = ('peak', 0, 'x2')

    def starts(self, trials, sims, sigma):
        """Return :func:`_secondary_starts` (the pooled bump and the largest single one)."""
        return _secondary_starts(self.name, trials, sims, sigma)

    def layered_starts(self, trials, fit):
        """
        Return, for each interface, a start without it and a secondary fracture at its peak.

        The baseline takes every force drop for a fascia, so a structure inside a layer (a
        force rising to a peak and gone once the front passes it) became an interface of its
        own, with a layer below it. Its drop, width and depth come from the drops found, so
        the two readings of that drop compete (by the same gates as every candidate).
        """
        if fit.params.n_interfaces < 1:
            return []
        out = []
        for j, z in enumerate(fit.params.interface_depths):
            near = [d for per in (getattr(fit, 'drops', None) or []) for d in per
                    if abs(d.x_onset - z) < 1.5e-3]
            if near:
                x2 = float(np.median([d.x_peak for d in near]))
                dF = float(np.median([d.fall for d in near]))
                w = float(np.median([max(d.x_peak - d.x_onset, 5e-4) for d in near]))
            else:
                x2, dF, w = z + 5e-4, fit.params.puncture_peak_force(j), 1e-3
            out.append({'dF': dF, 'w': w, 'x2': x2, '_remove_interface': j})
        return out


class TissueMotionCandidate(Candidate):
    """Amplitude, frequency and each recording's phase from periodograms of the residual."""

    effect_class = TissueMotion
    scanned = True

    def starts(self, trials, sims, sigma):
        """Return :func:`_motion_starts` (per-recording phases in ``'_per_bag'``)."""
        return _motion_starts(self.name, trials, sims, sigma)

    def layered_starts(self, trials, fit):
        """Return :func:`motion_starts` at the frequencies of :meth:`starts`, the best two."""
        generic = self.starts(trials, fit.predict(trials), fit.noise_n)
        freqs = sorted({round(float(g['f']), 9) for g in generic})
        return motion_starts(trials, fit, fit.noise_n, freqs, name=self.name)[:2]

    def scan_starts(self, trials, sims, grid):
        """Return :func:`motion_grid` over ``grid`` (Hz)."""
        return motion_grid(trials, sims, grid, name=self.name)


#: the diagnosis side of the nine built-in effects, registered once, by effect name
_CANDIDATES = {}
for _cls in (SensorBiasDriftCandidate, SensorDelayCandidate, ToolInertiaCandidate,
             ContactOffsetCandidate, ToolComplianceCandidate, ShaftFrictionCandidate,
             SlowRelaxationCandidate, SecondaryFractureCandidate, TissueMotionCandidate):
    _effect = next(e for e in BUILTIN_EFFECTS if type(e) is _cls.effect_class)
    _CANDIDATES[_effect.name] = _cls(_effect)
del _cls, _effect


def candidate(name: str) -> Candidate:
    """
    Return the diagnosis' :class:`Candidate` of effect ``name`` (built-in or registered).

    Parameters
    ----------
    name : str
        Effect name.

    Returns
    -------
    Candidate
        The built-in effect's own subclass, or the base class around a user effect.

    Raises
    ------
    ValueError
        If no effect of that name is known.

    """
    found = _CANDIDATES.get(name)
    return found if found is not None else Candidate(effect_object(name))


def builtin_candidates() -> tuple[Candidate, ...]:
    """
    Return the candidates of the nine built-in effects, in the library's order.

    Returns
    -------
    tuple of Candidate
        One per built-in effect, in :data:`..model.effects.EFFECT_NAMES` order.

    """
    return tuple(_CANDIDATES[e.name] for e in BUILTIN_EFFECTS)


def starts(name, trials, sims, sigma):
    """Return a list of starting parameter dicts for effect ``name`` (:meth:`Candidate.starts`)."""
    return candidate(name).starts(trials, sims, sigma)


assert set(_CANDIDATES) == set(EFFECT_NAMES)
