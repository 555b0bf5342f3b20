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
Stages 2-4 of the layered fit: geometry, moduli, cutting and friction, cohesive laws, prior.

From the interface depths of :mod:`.layered_drops`: the layers' geometry (:func:`_params`),
the moduli, cutting force and friction coefficient by non-negative linear least squares with
the cohesive windows masked (variable projection over ``mu_f``), the cohesive laws from what
the non-cohesive model leaves over each drop, the fascia thickness by a profile, the prior
(:func:`resolve_prior`, :func:`nearest_preset`) and the reasons for the held parameters.
:func:`.layered_fit.fit_layered` runs these stages in order; :mod:`.layered_joint` refines
their result.
"""

from __future__ import annotations

import math
import os
from types import SimpleNamespace
from typing import Sequence

import numpy as np
from scipy.optimize import lsq_linear, minimize_scalar

from .layered_drops import _smooth, inserting_stroke, SMOOTH_LEN
from ..model.effects import Effects
from ..model.layered import layered_preset, LAYERED_PRESETS, LayeredModel, LayeredParams

TOOL_KEYS = ('tool_tip_radius', 'tool_minor_diameter', 'tool_major_diameter',
             'tool_taper_length')


def _simulate(params, effects, trial):
    return LayeredModel(params, effects, check=False).simulate(trial.t, trial.x, trial.v)


# --- stage 2: geometry -----------------------------------------------------------------------
def _geometry(depths, thickness, x_end):
    """Return ``(tops, thicknesses)`` of the layers bounded by interfaces at ``depths``."""
    tops = [0.0] + [z + h for z, h in zip(depths, thickness)]
    thick = [z - a for z, a in zip(depths, tops[:-1])]
    thick.append(max(x_end - tops[-1], 1e-3))
    return tops, thick


def _params(template, depths, thickness, mu, k, sigma, gc, cut_gc, mu_f, x_end, names):
    tops, thick = _geometry(depths, thickness, x_end)
    d = template.to_dict()
    d.update(layer_names=list(names), layer_tops=tops, layer_thicknesses=thick,
             layer_mu=list(mu), interface_depths=list(depths),
             interface_thickness=list(thickness), interface_K=list(k),
             interface_sigma_mn=list(sigma), interface_G_c=list(gc),
             interface_delta0=[s / kk if kk > 0 else 0.0 for s, kk in zip(sigma, k)],
             interface_delta_f=[2.0 * g / s if s > 0 else 0.0 for g, s in zip(gc, sigma)],
             cutting_G_c=float(cut_gc), friction_coefficient=float(mu_f))
    return LayeredParams(**d)


# --- stage 3: moduli, cutting and friction by linear least squares --------------------------
def _design(trials, geo):
    """Return per trial the columns ``cut`` (1 N), ``elastic[i]`` and ``friction[i]`` (1 Pa)."""
    n_l = geo.n_layers
    base = geo.to_dict()
    for key in list(base):
        if key.startswith('interface_'):
            base[key] = []
    unit_mu = 1.0e4

    def run(mu, cut, mu_f, tr):
        d = dict(base, layer_mu=mu, cutting_G_c=cut, friction_coefficient=mu_f)
        return _simulate(LayeredParams(**d), Effects(), tr).tissue_force

    out = []
    for tr in trials:
        cut = run([0.0] * n_l, 1.0 / geo.tool_minor_diameter, 0.0, tr)
        el, fr = [], []
        for i in range(n_l):
            mu = [0.0] * n_l
            mu[i] = unit_mu
            e = run(mu, 0.0, 0.0, tr)
            ef = run(mu, 0.0, 1.0, tr)
            el.append(e / unit_mu)
            fr.append((ef - e) / unit_mu)
        out.append((cut, np.array(el), np.array(fr)))
    return out


def _linear_stage(trials, design, masks):
    """Return ``(f_cut, mu, mu_f, sse)`` from the masked samples (variable projection)."""
    cut = np.concatenate([d[0][m] for d, m in zip(design, masks)])
    el = np.concatenate([d[1][:, m] for d, m in zip(design, masks)], axis=1)
    fr = np.concatenate([d[2][:, m] for d, m in zip(design, masks)], axis=1)
    y = np.concatenate([np.asarray(tr.f)[m] for tr, m in zip(trials, masks)])
    n_l = el.shape[0]

    def solve(mu_f):
        a = np.column_stack([cut] + [el[i] + mu_f * fr[i] for i in range(n_l)])
        col = np.linalg.norm(a, axis=0)
        col[col == 0] = 1.0
        res = lsq_linear(a / col, y, bounds=(0.0, np.inf), method='bvls')
        coef = res.x / col
        r = y - a @ coef
        return float(r @ r), coef

    grid = np.linspace(0.0, 1.5, 16)
    vals = [solve(g)[0] for g in grid]
    i = int(np.argmin(vals))
    lo, hi = grid[max(0, i - 1)], grid[min(grid.size - 1, i + 1)]
    res = minimize_scalar(lambda g: solve(g)[0], bounds=(lo, hi), method='bounded',
                          options={'xatol': 1e-4})
    mu_f = float(res.x) if res.fun <= vals[i] else float(grid[i])
    sse, coef = solve(mu_f)
    return float(coef[0]), [float(c) for c in coef[1:]], mu_f, sse


def _moduli_and_laws(trials, groups, geo, soft):
    """
    Stages 3 and 4 on the geometry of ``geo``.

    :return: ``(f_cut, mu, mu_f, sigma_mn, G_c, K_rise)``
    """
    depths, thickness = geo.interface_depths, geo.interface_thickness
    n_j = len(depths)
    x_end = geo.layer_bottoms[-1]
    names = geo.layer_names
    k_prior = geo.interface_K
    masks = []
    trough = [float(np.median([d.x_trough for d in g.values()])) for g in groups]
    for k, tr in enumerate(trials):
        x = np.asarray(tr.x)
        m = np.ones(x.size, dtype=bool)
        run_max = np.maximum.accumulate(x)
        for j, g in enumerate(groups):
            d = g.get(k)
            z0 = d.x_onset if d else depths[j]
            z1 = (d.x_trough if d else trough[j]) + 0.3e-3
            m &= ~((x >= z0 - 0.05e-3) & (x <= z1) & (x >= run_max - 1e-12))
        m &= x > 0
        masks.append(m)
    design = _design(trials, geo)
    f_cut, mu, mu_f, _ = _linear_stage(trials, design, masks)
    nc = _params(geo, depths, thickness, mu, k_prior, [1.0] * n_j, [1.0] * n_j,
                 f_cut / geo.tool_minor_diameter, mu_f, x_end, names)
    nc_d = nc.to_dict()
    for key in list(nc_d):
        if key.startswith('interface_'):
            nc_d[key] = []
    nc = LayeredParams(**nc_d)
    peaks = [[] for _ in range(n_j)]
    works = [[] for _ in range(n_j)]
    slopes = [[] for _ in range(n_j)]
    area = [math.pi * geo.tool_minor_diameter * h for h in thickness]
    for k, tr in enumerate(trials):
        idx = inserting_stroke(tr)
        x = np.asarray(tr.x)[idx]
        r = np.asarray(tr.f)[idx] - _simulate(nc, Effects(), tr).tissue_force[idx]
        dx = float(np.median(np.diff(x)))
        rs = _smooth(r, int(round(SMOOTH_LEN / dx)))
        for j, g in enumerate(groups):
            d = g.get(k)
            if d is None:
                continue
            z = d.x_onset
            end = min(z + soft, depths[j + 1] if j + 1 < n_j else np.inf, x[-1])
            w = (x >= z - 0.05e-3) & (x <= end)
            near = w & (x <= d.x_peak + 0.2e-3)
            if near.sum() < 3 or w.sum() < 3:
                continue
            peaks[j].append(float(rs[near].max()))
            works[j].append(float(np.trapezoid(r[w], x[w])) if hasattr(np, 'trapezoid')
                            else float(np.trapz(r[w], x[w])))
            slopes[j].append(d.rise_slope)
    sigma0, gc0, k_rise = [], [], []
    for j in range(n_j):
        pk = float(np.mean(peaks[j])) if peaks[j] else groups[j][next(iter(groups[j]))].rise
        wk = float(np.mean(works[j])) if works[j] else 0.5 * pk * 2e-3
        sigma0.append(max(pk, 1e-6) / area[j])
        gc0.append(max(wk, 1e-9) / area[j])
        k_rise.append(float(np.median(slopes[j])) / area[j] if slopes[j] else float('nan'))
    return f_cut, mu, mu_f, sigma0, gc0, k_rise


def _profile_fascia(trials, staged, x_end, soft, free, h_min=0.2e-3, h_max=2.5e-3):
    """
    Return ``(thickness, gain, touched)``: each interface's fascia thickness by a profile.

    For each interface with ``free[j]`` alone, ``h_f`` runs over a grid (0.1 mm, then 0.01 mm
    around the best) with the cohesive force kept (``K``, ``sigma_mn``, ``G_c`` times
    ``h_f0 / h_f``), and the one with the least squared residual of the inserting strokes
    from the interface to the softening length below it is kept. Only the samples up to the
    end of that window are simulated. ``gain[j]`` is ``(prior, resolution)``: the squared
    residual (N^2) at the starting thickness, and the least at the coarse grid's neighbours of
    the best (0.1 mm either way), less that at the best; ``touched[j]`` the number of samples
    in the window (``(0, 0)`` and 0 where ``free[j]`` is False).
    """
    depths = list(staged.interface_depths)
    out = list(staged.interface_thickness)
    n_j = len(depths)
    gain, touched = [(0.0, 0.0)] * n_j, [0] * n_j
    strokes = [inserting_stroke(tr) for tr in trials]
    for j in range(n_j):
        if not free[j]:
            continue
        z = depths[j]
        gap = (depths[j + 1] - z - 0.2e-3) if j + 1 < n_j else h_max
        top = min(h_max, gap)
        parts = _fascia_window(trials, strokes, z, soft)
        coarse = np.arange(h_min, top + 1e-12, 0.1e-3)
        if coarse.size == 0 or not parts:
            continue

        def sse(h, j=j, parts=parts):
            return _fascia_sse(staged, out, j, h, depths, x_end, parts)

        vals = [sse(h) for h in coarse]
        c = int(np.argmin(vals))
        best = float(coarse[c])
        near = [vals[c + d] for d in (-1, 1) if 0 <= c + d < coarse.size]
        fine = np.arange(max(h_min, best - 0.1e-3), min(top, best + 0.1e-3) + 1e-12, 0.01e-3)
        fvals = [sse(h) for h in fine]
        i = int(np.argmin(fvals))
        least = float(fvals[i])
        gain[j] = (max(sse(out[j]) - least, 0.0), max(min(near) - least, 0.0) if near else 0.0)
        touched[j] = int(sum(w.size for _, w, _ in parts))
        out[j] = float(fine[i])
    return out, gain, touched


def _fascia_window(trials, strokes, z, soft):
    """Return ``(head, window, force)`` per trial: the stroke from ``z`` to ``z + soft``."""
    parts = []
    for tr, idx in zip(trials, strokes):
        w = idx[(np.asarray(tr.x)[idx] >= z) & (np.asarray(tr.x)[idx] <= z + soft)]
        if w.size:
            end = int(w[-1]) + 1
            head = SimpleNamespace(t=np.asarray(tr.t)[:end], x=np.asarray(tr.x)[:end],
                                   v=np.asarray(tr.v)[:end])
            parts.append((head, w, np.asarray(tr.f)[w]))
    return parts


def _fascia_sse(staged, thickness, j, h, depths, x_end, parts):
    """Return the squared residual (N^2) over ``parts`` with fascia ``j`` ``h`` thick."""
    th = list(thickness)
    th[j] = h
    scale = thickness[j] / h
    sig = list(staged.interface_sigma_mn)
    gc = list(staged.interface_G_c)
    kk = list(staged.interface_K)
    sig[j] *= scale
    gc[j] *= scale
    kk[j] *= scale
    p = _params(staged, depths, th, staged.layer_mu, kk, sig, gc, staged.cutting_G_c,
                staged.friction_coefficient, x_end, staged.layer_names)
    total = 0.0
    for head, w, f in parts:
        r = _simulate(p, Effects(), head).tissue_force[w] - f
        total += float(r @ r)
    return total


def _fascia_why(ev):
    """Return why the fascia of :class:`.layered_fit.FasciaEvidence` ``ev`` is held, in words."""
    if not ev.step > 0:
        return (f'the layer above leaves no step where the next one restarts ({ev.step:.3g} '
                'N), so nothing in the force places the fascia bottom')
    if math.isnan(ev.best):
        return 'held on request (fit_fascia=False)'
    if ev.touched < 2:
        return 'no inserting stroke passes the softening length below the interface'
    return (f'the step where the next layer restarts is {ev.step:.3g} N; over the '
            f'{ev.touched} samples the interface touches, its best place ({ev.best * 1e3:.3g} '
            f'mm of fascia) lowers the chi^2 by {ev.dchi2:.3g} against the held value and by '
            f'{ev.dchi2_res:.3g} against 0.1 mm either way, neither more than the BIC price of '
            f'a parameter, ln {ev.touched} = {math.log(ev.touched):.3g}')


# --- prior ------------------------------------------------------------------------------------
def resolve_prior(
        prior: str | os.PathLike | LayeredParams | None) -> tuple[str, LayeredParams | None]:
    """
    Return ``(name, LayeredParams)`` of ``prior``: None/'auto', a preset name or params.

    Parameters
    ----------
    prior : str, os.PathLike, LayeredParams or None
        None or ``'auto'``, a LayeredParams, a preset name of paper 001 or a parameter file.

    Returns
    -------
    name : str
        ``'auto'``, ``'given'`` (a LayeredParams), the preset name or the file's path.
    params : LayeredParams or None
        The prior's parameters, SI (None for ``'auto'``).

    Raises
    ------
    ValueError
        If the parameter file holds another model's parameters.

    """
    if prior is None or prior == 'auto':
        return 'auto', None
    if isinstance(prior, LayeredParams):
        return 'given', prior
    if isinstance(prior, str) and prior in LAYERED_PRESETS:
        return prior, layered_preset(prior)
    from ..model.paramfile import load_params
    name, params, _, _ = load_params(prior)
    if name != 'layered':
        raise ValueError(f'prior {prior} is a {name} parameter set, not layered')
    return str(prior), params


def nearest_preset(mu: Sequence[float], sigma: Sequence[float], gc: Sequence[float],
                   floor: float = 500.0) -> str:
    """
    Return the name of the published case closest (log distance) to the estimates.

    The sum of squared log ratios of the moduli (each plus ``floor``), the strengths and the
    toughnesses to each preset's.

    Parameters
    ----------
    mu : sequence of float
        Each layer's shear modulus, Pa.
    sigma : sequence of float
        Each interface's maximum nominal stress ``sigma_mn``, Pa.
    gc : sequence of float
        Each interface's fracture toughness ``G_c``, J/m^2.
    floor : float, default 500.0
        Added to the moduli before their ratio, Pa (a modulus near 0 does not dominate).

    Returns
    -------
    str
        The preset name (``LAYERED_PRESETS``).

    """
    best = None
    for name in LAYERED_PRESETS:
        p = layered_preset(name)
        d = 0.0
        for a, b in zip(mu, p.layer_mu):
            d += math.log((max(a, 0.0) + floor) / (b + floor)) ** 2
        for vals, ref in ((sigma, p.interface_sigma_mn), (gc, p.interface_G_c)):
            for a, b in zip(vals, ref):
                d += math.log(max(a, 1e-9) / b) ** 2
        if best is None or d < best[0]:
            best = (d, name)
    return best[1]


def _held_reasons(prior_name, k_free, fascia_free, evidence, k_rise, k_held, thickness,
                  k_evidence=None):
    """
    Return ``{flat name: reason}`` of the parameters the layered fit holds.

    ``k_free`` and ``fascia_free`` say per interface whether ``K`` and ``h_f`` are estimated;
    ``evidence`` and ``k_evidence`` (:class:`.layered_fit.FasciaEvidence`,
    :class:`.layered_k.KEvidence`) give the figures of the tests that held them.
    """
    held = {}
    n_j = len(thickness)
    ks = ', '.join(f'{kr / 1e9:.3g}' for kr in k_rise)
    for j in range(n_j):
        if k_free[j]:
            continue
        why = k_evidence[j].why_held() if k_evidence else 'held on request (fit_k=False)'
        held[f'interface_K[{j}]'] = (
            f'held at the prior ({prior_name}: {k_held[j] / 1e9:.4g} MPa/mm): {why}. Paper '
            '001 could not identify K either: it fixed K = 11.2 MPa/mm from the maximum '
            'derivative of the experimental curves (10 % allowance). K only sets how steeply '
            'the traction rises over delta0 = sigma_mn/K; the peak A_c sigma_mn and the drop '
            f'work A_c G_c do not depend on it. A hinge fit of the rises gives K ~ {ks} '
            'MPa/mm (rough, not used)')
    for j in range(n_j):
        if fascia_free[j]:
            continue
        held[f'interface_thickness[{j}]'] = (
            f'held at {thickness[j] * 1e3:.3g} mm (paper 001: 1 mm fascia): '
            f'{_fascia_why(evidence[j])}. It sets the crack area A_c = pi d_minor h_f: the '
            'drops give A_c sigma_mn and A_c G_c, so sigma_mn and G_c scale as 1/h_f')
    for key in TOOL_KEYS:
        held[key] = 'tool geometry, known from the tool drawing (paper 001 Methodology)'
    held['v_eps'] = 'model choice (friction sign smoothing), not identifiable at one speed'
    held['delta_back'] = 'model choice (unloading distance behind the front)'
    held['layer_tops[0]'] = 'the entry point is the tissue surface (0)'
    held['layer_thicknesses[-1]'] = 'the last layer continues below the deepest point reached'
    return held
