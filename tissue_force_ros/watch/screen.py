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
The fast effect screen: a region's residual projected onto each library effect's sensitivity.

For every effect of the library (:func:`..model.effects.effect_names`, user effects included)
the sensitivity of the measured force to the effect's strength parameters
(:attr:`..model.effects.Effect.strength_params`) is the difference of two batch runs of the
model over the samples (:meth:`..model.base.Model.simulate`, the kernel the node steps): the
effect at its current strength (neutral when the model lacks it) and one step ``h`` stronger,
``S = (F(theta + h) - F(theta)) / h``; the other parameters of the effect keep their defaults
(a tissue motion is screened at the residual's period when it has one, in two phases). The
residual over the region's samples, and the columns, are first made orthogonal to the region's
specimen terms (:data:`.stats.TERMS`); the score of an effect is the fraction of the residual's
sum of squares its columns explain (least squares). An effect whose fitted strength leaves its
parameter's bounds (a negative friction or mass) scores 0. One screen is a few batch runs over
the samples, not a fit: no parameter but the strengths moves, nothing is iterated.
"""

from dataclasses import dataclass
import math

import numpy as np
from scipy.optimize import lsq_linear

from ..model.effects import effect_names, effect_object, SPECS

#: relative size of the strength step (of the default or of the upper bound)
STEP = 0.05


@dataclass
class Match:
    """
    One effect's screen result.

    Attributes
    ----------
    effect : canonical name
    score : fraction of the region's residual sum of squares its sensitivity explains, 0..1
    strengths : the fitted strength parameters, SI (``{param: value}``)

    """

    effect: str
    score: float
    strengths: dict


def _strength_params(name: str) -> tuple:
    return effect_object(name).strength_params


def _step(p, current: float) -> float:
    """Return the strength step of parameter spec ``p`` from ``current`` (inside its bounds)."""
    base = abs(p.default) if p.default else 0.0
    h = STEP * (base if base > 0 else min(abs(p.upper), 1e6))
    if h <= 0 or not math.isfinite(h):
        h = 1e-6
    if current + h > p.upper:
        h = -h
    return h


def _columns(model, name: str, t, x, v, base, period_s=None):
    """
    Yield ``(param, value, h, column)`` of effect ``name``'s sensitivities over the samples.

    ``column`` is ``(F(theta + h) - F(theta)) / h`` in N per unit of the parameter.
    """
    spec = SPECS[name]
    effect = effect_object(name)
    current = dict(model.effects[name]) if name in model.effects else {}
    params = {p.name: p for p in spec.params}
    if effect.inverse_strength:
        # no compliance is k_t -> infinity: screen 1/k_t from a stiff tool
        (key,) = effect.strength_params
        k0 = float(current.get(key, 0.0)) or 1e7
        eff = model.effects.copy()
        eff.add(name, **{**current, key: k0})
        col = (type(model)(model.params, eff, check=False).simulate(t, x, v).force - base)
        # F(1/k) - F(0) ~ (1/k) S: the column per unit of 1/k_t, the value the compliance 1/k_t
        yield key, k0, 1.0 / k0, col * k0
        return
    phases = [None]
    extra = {}
    if effect.frequency_param and effect.phase_param:   # a periodic effect: two phases
        if period_s:
            extra[effect.frequency_param] = 1.0 / period_s
        phases = [0.0, 0.5 * math.pi]
    for key in _strength_params(name):
        p = params.get(key)
        if p is None:
            continue
        for phi in phases:
            value = float(current.get(key, spec.neutral.get(key, p.default)))
            h = _step(p, value)
            eff = model.effects.copy()
            settings = {q.name: float(current.get(q.name, q.default)) for q in spec.params}
            settings.update(extra)
            if phi is not None:
                settings[effect.phase_param] = phi
            settings[key] = value
            ref = base
            if name not in model.effects or any(settings[k] != current.get(k) for k in
                                                settings if k != key):
                eff.add(name, **settings)
                ref = type(model)(model.params, eff, check=False).simulate(t, x, v).force
            settings[key] = value + h
            eff.add(name, **settings)
            col = (type(model)(model.params, eff, check=False).simulate(t, x, v).force - ref)
            yield key, value, h, col / h


def _bounded_fit(X, y, found, name):
    """
    Return the least-squares steps of the strengths ``found`` within their parameters' bounds.

    ``found`` holds ``(param, value, h, column)``; the fit is scipy's ``lsq_linear``: two collinear
    strengths (a friction's ``c_f`` and ``b_f |v|`` at one speed) split a residual arbitrarily, and
    an unbounded split can give one a negative value and the effect a score of 0. A tissue motion's
    two phases and a compliance's ``1/k_t`` stay unbounded (checked after).
    """
    spec = {p.name: p for p in SPECS[name].params}
    keys = [key for key, *_ in found]
    lo, hi = np.full(len(found), -np.inf), np.full(len(found), np.inf)
    if not effect_object(name).inverse_strength:
        for j, (key, value, _h, _c) in enumerate(found):
            if keys.count(key) == 1 and key in spec:
                lo[j], hi[j] = spec[key].lower - value, spec[key].upper - value
    if np.all(np.isinf(lo)) and np.all(np.isinf(hi)):
        return np.linalg.lstsq(X, y, rcond=None)[0]
    scale = np.sqrt(np.sum(X * X, axis=0))      # columns of very different units
    res = lsq_linear(X / scale, y, bounds=(lo * scale, hi * scale), method='bvls')
    return res.x / scale


def _orthogonal(y, basis):
    """Return ``y`` minus its least-squares projection on the columns of ``basis``."""
    if basis is None or basis.shape[1] == 0:
        return y
    coef = np.linalg.lstsq(basis, y, rcond=None)[0]
    return y - basis @ coef


def screen(model, t, x, v, r, mask, terms=(), model_force=None, model_slope=None, names=None,
           period_s=None, top=3, front=None, off_cruise=None) -> list:
    """
    Screen the library effects against a region's residual; return the best :class:`Match`es.

    :param model: the model the node runs (:class:`..model.base.Model`, its effects included)
    :param t: sample times, s from the site's first sample (the effects' time)
    :param x: depths, m; :param v: speeds, m/s (the node's prediction at each sample)
    :param r: residuals ``F_measured - F_model``, N
    :param mask: the region's samples (bool), where the residual is judged
    :param terms: the region's specimen terms (:data:`.stats.TERMS`), removed first
    :param model_force: the model force at the samples for the ``'F'`` term (default: the
        batch run of ``model``), N
    :param model_slope: the model's slope along the path for the ``'g'`` term, N/m (default:
        differences of the model force over depth)
    :param front: the front fraction for the ``'1'`` term (default: 1 where the model force is
        positive); :param off_cruise: the off-cruise front force for the ``'q'`` term, N
        (default 0: no column)
    :param names: effects to screen (default: the whole library)
    :param period_s: the residual's period in time, s, if it has one (tissue motion)
    :param top: how many matches to return (best first; scores of 0 left out)
    :return: list of :class:`Match`, highest score first
    """
    t = np.ascontiguousarray(t, dtype=float)
    x = np.ascontiguousarray(x, dtype=float)
    v = np.ascontiguousarray(v, dtype=float)
    r = np.asarray(r, dtype=float)
    mask = np.asarray(mask, dtype=bool)
    if mask.sum() < 3 or t.size < 3:
        return []
    base = model.simulate(t, x, v).force
    f = base if model_force is None else np.asarray(model_force, dtype=float)
    if model_slope is None:
        dx = np.diff(x, prepend=x[0])
        big = np.abs(dx) > 1e-7
        model_slope = np.zeros_like(f)
        model_slope[big] = np.diff(f, prepend=f[0])[big] / dx[big]
    g = np.asarray(model_slope, dtype=float)
    w = (f > 0).astype(float) if front is None else np.asarray(front, dtype=float)
    q = None if off_cruise is None else np.asarray(off_cruise, dtype=float)[mask]
    cols = [c for c in (f[mask] if 'F' in terms else None, g[mask] if 'g' in terms else None,
                        w[mask] if '1' in terms else None,
                        q if 'q' in terms and q is not None and np.any(q) else None)
            if c is not None]
    basis = np.column_stack(cols) if cols else None
    y = _orthogonal(r[mask], basis)
    total = float(y @ y)
    if total <= 0.0:
        return []
    out = []
    for name in (names or effect_names()):
        try:
            found = list(_columns(model, name, t, x, v, base, period_s))
        except (ValueError, TypeError, FloatingPointError, KeyError):
            continue
        if not found:
            continue
        X = np.column_stack([_orthogonal(c[mask], basis) for *_, c in found])
        norms = np.sqrt(np.sum(X * X, axis=0))
        ok = norms > 1e-12 * max(1.0, float(np.sqrt(total)))
        if not ok.any():
            continue
        beta = np.zeros(X.shape[1])
        beta[ok] = _bounded_fit(X[:, ok], y, [f for f, use in zip(found, ok) if use], name)
        rss = float(np.sum((y - X @ beta) ** 2))
        score = max(0.0, 1.0 - rss / total)
        fitted = {}
        for (key, value, _h, _c), b in zip(found, beta):
            fitted.setdefault(key, []).append((value, float(b)))
        strengths = {}
        spec = {p.name: p for p in SPECS[name].params}
        for key, rows in fitted.items():
            if effect_object(name).inverse_strength:   # the fitted 1/k_t, 1/(N/m)
                inv = rows[0][1]
                strengths[key] = 1.0 / inv if inv > 0 else math.inf
                score = score if inv > 0 else 0.0
                continue
            if len(rows) > 1:                   # a motion in two phases: its amplitude
                value = math.hypot(*(val + b for val, b in rows))
            else:
                value = rows[0][0] + rows[0][1]
            strengths[key] = value
            p = spec[key]
            if value < p.lower - 1e-12 * max(1.0, abs(p.lower)) or \
                    value > p.upper + 1e-12 * max(1.0, abs(p.upper)):
                score = 0.0                     # unphysical: a negative friction or mass
        out.append(Match(name, float(score), strengths))
    out.sort(key=lambda m: -m.score)
    return [m for m in out if m.score > 0.0][:top]
