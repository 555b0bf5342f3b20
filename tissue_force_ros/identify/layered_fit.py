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
Fit the layered cohesive-derived model (paper 001) to recorded insertions: staged, then jointly.

Stages (``docs/identify_layered.md`` gives the reasoning and the measured accuracy):

1. puncture drops on the inserting stroke of every trial (:func:`find_drops`): a peak followed
   by a fall of at least ``DROP_SD`` noise SDs (noise from free space,
   :func:`.three_phase_fit.noise_level`) within the cohesive softening length (at most the major
   diameter, the paper's geometric bound on ``delta'``); the onset of the steep cohesive rise
   before the peak (a hinge fit) is the interface depth ``z_j``;
2. geometry: the interface depths are the bottoms of the layers above them, the next layer
   starts one fascia thickness ``h_f`` lower (held at the prior, 1 mm);
3. with the geometry fixed and the cohesive windows masked, the force is linear in the cutting
   force ``G_c,cut d_minor``, the moduli ``mu_i`` and ``mu_f mu_i``: non-negative linear least
   squares for each friction coefficient ``mu_f``, ``mu_f`` by a 1-D search (variable projection)
   on the rising parts, the post-puncture slopes and the (negative) retraction force;
4. the cohesive force is what the non-cohesive model leaves over each drop: its peak is
   ``A_c sigma_mn``, its integral over the drop ``A_c G_c``; ``K`` is held at the prior;
5. a joint ``scipy.optimize.least_squares`` refinement (bounds, soft-L1 loss, dimensionless
   parameters, per-trial stiffness and fracture scales with geometric means fixed to 1, an
   explicit forward-difference Jacobian that re-simulates only the trials a parameter touches)
   from the staged values, with standard errors from the Jacobian at the solution.

``fit_layered(trials)`` returns a :class:`LayeredFit`; :mod:`.layered_report` formats it and
writes the parameter file.
"""

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
import math
from types import SimpleNamespace

import numpy as np
from scipy.optimize import least_squares, lsq_linear, minimize_scalar
from scipy.signal import find_peaks

from .jacobian import by_columns, forward_step, map_batched
from .per_recording import (bounds_of, effect_columns, effect_keys, fd_step, fit_bounds,
                            PerRecordingEffects, scales_start, wrap_columns, x_scale_of)
from .three_phase_fit import noise_level, nrmsd, soft_l1_cost, TrialFit
from ..model.effects import Effects
from ..model.layered import layered_preset, LAYERED_PRESETS, LayeredModel, LayeredParams

#: a puncture drop falls by at least this many noise standard deviations
DROP_SD = 10.0
#: ... and by at least this fraction of the force range of the inserting stroke
DROP_FRACTION = 0.04
#: smoothing length of the force before peak detection, m
SMOOTH_LEN = 20e-6
#: length before a peak searched for the onset of the cohesive rise, m
ONSET_WINDOW = 1.0e-3
#: drops of different trials closer than this belong to the same interface, m
MATCH_TOL = 1.5e-3
#: finite-difference step of a depth parameter, in samples of depth (and at least 5 um)
DEPTH_STEP_SAMPLES = 4

TOOL_KEYS = ('tool_tip_radius', 'tool_minor_diameter', 'tool_major_diameter',
             'tool_taper_length')


@dataclass
class Drop:
    """
    A puncture drop on the inserting stroke of one trial.

    Attributes
    ----------
    x_onset : m, onset of the steep cohesive rise (the interface depth ``z_j``)
    x_peak, f_peak : m, N, the peak
    x_trough, f_trough : m, N, the lowest force after the peak within the softening length
    rise : N, force gained from the onset to the peak (about ``A_c sigma_mn``)
    rise_slope : N/m, slope of the rise above the baseline (about ``K A_c``)
    index : sample of the peak in the trial's arrays

    """

    x_onset: float
    x_peak: float
    f_peak: float
    x_trough: float
    f_trough: float
    rise: float
    rise_slope: float
    index: int

    @property
    def fall(self):
        """Return the size of the drop, peak minus trough, N."""
        return self.f_peak - self.f_trough


@dataclass
class LayeredFit(PerRecordingEffects):
    """
    Result of :func:`fit_layered`.

    Attributes
    ----------
    params : fitted LayeredParams (SI); ``interface_delta0 = sigma_mn / K`` and
        ``interface_delta_f = 2 G_c / sigma_mn``, so the law is consistent by construction
    effects : Effects held in the model
    staged : LayeredParams of the staged estimates (the starting point of the refinement)
    prior_name : preset (or file) that gave the held values and the layer names
    free : flat names of the parameters estimated from the data, e.g. ``layer_mu[2]``
    held : {name: reason} parameters held at their prior, in words
    stderr : {flat name: standard error, SI}, ``covar = pinv(J^T J) * redchi``
    correl : {(name_i, name_j): correlation} for |C| >= 0.1
    trials : list of :class:`.three_phase_fit.TrialFit` (``nrmsd`` keys: ``overall``,
        ``retraction`` and one per layer name, over the inserting stroke in that layer)
    drops : per trial, the :class:`Drop` list of stage 1
    k_from_rise : per interface, ``K`` implied by the rise slopes, Pa/m (reported, not used)
    nrmsd : overall NRMSD over all samples of all trials
    noise_n : force noise, N (free space)
    notes : further facts in words (unconfirmed drops, missing retraction, ...)
    success, message, nfev, cost, ndata, bic
    per_bag, bags : effect parameters with one value per recording and the recordings' order

    """

    params: LayeredParams
    effects: Effects
    staged: LayeredParams
    prior_name: str
    free: list
    held: dict
    stderr: dict
    correl: dict
    trials: list
    drops: list
    k_from_rise: list
    nrmsd: float
    noise_n: float
    success: bool
    message: str
    nfev: int
    cost: float
    ndata: int
    bic: float = float('nan')
    notes: list = field(default_factory=list)
    per_bag: dict = field(default_factory=dict)   # 'effect.param' -> value per recording
    bags: list = field(default_factory=list)      # recording names, order of per_bag values

    model_class = LayeredModel


def _simulate(params, effects, trial):
    return LayeredModel(params, effects, check=False).simulate(trial.t, trial.x, trial.v)


# --- stage 1: drops ------------------------------------------------------------------------
def inserting_stroke(trial):
    """
    Return the sample indices of the steady inserting stroke of ``trial``, at the front.

    Samples in the tissue (``x > 0``), before the deepest point, at the deepest depth reached so
    far, moving inwards at more than half the median insertion speed (the stage's acceleration
    and deceleration, where the friction sign changes, are left out).
    """
    x = np.asarray(trial.x, dtype=float)
    v = np.asarray(trial.v, dtype=float)
    if x.size == 0:
        return np.zeros(0, dtype=int)
    stop = int(np.argmax(x)) + 1
    xs, vs = x[:stop], v[:stop]
    m = (xs > 0) & (vs > 0)
    if not m.any():
        return np.zeros(0, dtype=int)
    m &= vs > 0.5 * float(np.median(vs[m]))
    m &= xs >= np.maximum.accumulate(xs) - 1e-12
    return np.flatnonzero(m)


def _smooth(f, n):
    if n <= 1:
        return f.copy()
    kernel = np.ones(n) / n
    pad = np.concatenate([np.full(n, f[0]), f, np.full(n, f[-1])])
    return np.convolve(pad, kernel, mode='same')[n:-n]


def _hinge(x, f, x_peak):
    """Return ``(onset, slope, rise)`` of ``f = b0 + b1 (x - x_peak) + c (x - z)^+``."""
    best = None
    n = x.size
    cand = np.unique(np.linspace(0, n - 3, min(n - 2, 200)).astype(int))

    def sse(i):
        z = x[i]
        a = np.column_stack([np.ones(n), x - x_peak, np.maximum(0.0, x - z)])
        coef, *_ = np.linalg.lstsq(a, f, rcond=None)
        r = f - a @ coef
        return float(r @ r), coef, z

    for i in cand:
        val = sse(i)
        if best is None or val[0] < best[0][0]:
            best = (val, i)
    step = max(1, int(cand[1] - cand[0]) if cand.size > 1 else 1)
    i0 = best[1]
    for i in range(max(0, i0 - step), min(n - 2, i0 + step + 1)):
        val = sse(i)
        if val[0] < best[0][0]:
            best = (val, i)
    (_, coef, z), _ = best
    return float(z), float(coef[2]), float(coef[2] * (x_peak - z))


def find_drops(trial, noise_n, softening_length=4.0e-3, drop_sd=DROP_SD):
    """
    Return the puncture drops (:class:`Drop`) on the inserting stroke of ``trial``.

    A drop is a peak of the (lightly smoothed) force that falls by at least
    ``max(drop_sd * noise_n, DROP_FRACTION * range)`` within ``softening_length`` after it,
    and rises by as much before it. ``softening_length`` defaults to the paper's geometric
    bound on the failure opening, ``delta' <= d_major`` (4 mm).
    """
    idx = inserting_stroke(trial)
    if idx.size < 20:
        return []
    x = np.asarray(trial.x, dtype=float)[idx]
    f = np.asarray(trial.f, dtype=float)[idx]
    dx = float(np.median(np.diff(x)))
    if not dx > 0:
        return []
    noise = noise_n if math.isfinite(noise_n) and noise_n > 0 else 0.0
    thr = max(drop_sd * noise, DROP_FRACTION * float(np.ptp(f)), 1e-9)
    fs = _smooth(f, int(round(SMOOTH_LEN / dx)))
    w = max(3, int(round(softening_length / dx)))
    peaks, _ = find_peaks(fs, prominence=thr, wlen=2 * w + 1)
    drops = []
    for p in peaks:
        seg = fs[p:p + w]
        if seg.size < 3 or fs[p] - seg.min() < thr:
            continue
        t = p + int(np.argmin(seg))
        lo = int(np.searchsorted(x, x[p] - ONSET_WINDOW))
        if p - lo < 8:
            continue
        z, slope, rise = _hinge(x[lo:p + 1], f[lo:p + 1], x[p])
        drops.append(Drop(z, float(x[p]), float(fs[p]), float(x[t]), float(fs[t]), rise,
                          slope, int(idx[p])))
    return drops


def match_drops(per_trial, n_trials):
    """
    Group the drops of all trials by depth into interfaces.

    :return: ``(groups, unconfirmed)``: ``groups`` is a list (by depth) of ``{trial: Drop}``
        found in at least half of the trials; ``unconfirmed`` lists the other groups
    """
    flat = sorted(((d.x_onset, k, d) for k, ds in enumerate(per_trial) for d in ds),
                  key=lambda item: item[0])
    groups, cur = [], []
    for item in flat:
        if cur and item[0] - cur[-1][0] > MATCH_TOL:
            groups.append(cur)
            cur = []
        cur.append(item)
    if cur:
        groups.append(cur)
    need = max(1, math.ceil(n_trials / 2))
    kept, other = [], []
    for g in groups:
        by_trial = {}
        for _, k, d in g:
            if k not in by_trial or d.fall > by_trial[k].fall:
                by_trial[k] = d
        (kept if len(by_trial) >= need else other).append(by_trial)
    return kept, other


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
    Return the fascia thickness of each interface by a profile over the next layer's top.

    For each interface with ``free[j]`` alone, ``h_f`` runs over a grid (0.1 mm, then 0.01 mm
    around the best) with the cohesive force kept (``K``, ``sigma_mn``, ``G_c`` times
    ``h_f0 / h_f``), and the one with the least squared residual of the inserting strokes
    from the interface to the softening length below it is kept. Only the samples up to the
    end of that window are simulated.
    """
    depths = list(staged.interface_depths)
    out = list(staged.interface_thickness)
    n_j = len(depths)
    strokes = [inserting_stroke(tr) for tr in trials]
    for j in range(n_j):
        if not free[j]:
            continue
        z = depths[j]
        gap = (depths[j + 1] - z - 0.2e-3) if j + 1 < n_j else h_max
        top = min(h_max, gap)
        parts = []
        for tr, idx in zip(trials, strokes):
            w = idx[(np.asarray(tr.x)[idx] >= z) & (np.asarray(tr.x)[idx] <= z + soft)]
            if w.size:
                end = int(w[-1]) + 1
                head = SimpleNamespace(t=np.asarray(tr.t)[:end], x=np.asarray(tr.x)[:end],
                                       v=np.asarray(tr.v)[:end])
                parts.append((head, w, np.asarray(tr.f)[w]))

        def sse(h):
            th = list(out)
            th[j] = h
            scale = out[j] / h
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

        coarse = np.arange(h_min, top + 1e-12, 0.1e-3)
        if coarse.size == 0 or not parts:
            continue
        vals = [sse(h) for h in coarse]
        best = float(coarse[int(np.argmin(vals))])
        fine = np.arange(max(h_min, best - 0.1e-3), min(top, best + 0.1e-3) + 1e-12, 0.01e-3)
        vals = [sse(h) for h in fine]
        out[j] = float(fine[int(np.argmin(vals))])
    return out


# --- prior ------------------------------------------------------------------------------------
def resolve_prior(prior):
    """Return ``(name, LayeredParams)`` of ``prior``: None/'auto', a preset name or params."""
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


def nearest_preset(mu, sigma, gc, floor=500.0):
    """Return the name of the published case closest (log distance) to the estimates."""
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


# --- the fit ------------------------------------------------------------------------------
def fit_layered(trials, prior=None, effects=None, fit_k=False, fit_fascia='auto', progress=None,
                max_nfev=40, threads=2, exclude=()):
    """
    Fit the layered model to ``trials`` (staged, then jointly; see the module docstring).

    :param trials: objects with ``t, x, v, f`` arrays (SI) and ``bag``, ``index``
    :param prior: ``None``/``'auto'`` (the published case nearest to the staged estimates), a
        preset name of paper 001, a parameter file or a LayeredParams: gives ``K``, the fascia
        thickness, the tool, ``v_eps``, ``delta_back`` and the layer names
    :param effects: Effects held in the model during the refinement (not fitted)
    :param fit_k: also estimate ``K`` per interface from the rise of the drops (off by default:
        paper 001 could not identify ``K`` either and fixed it)
    :param fit_fascia: estimate the fascia thickness ``h_f`` of an interface (``True``), hold it
        at the prior (``False``), or ``'auto'``: estimate it where it is identifiable, i.e.
        where the step at which the next layer's indentation restarts, ``h_f`` below the
        interface and inside the cohesive softening, is at least ``DROP_SD`` noise SDs (the
        held indentation of the layer above, ``8 mu_i I(h_i)``). ``h_f`` sets the crack area
        ``A_c = pi d_minor h_f``, so ``sigma_mn`` and ``G_c`` move with it
    :param progress: callable(stage: str) for progress reporting
    :param max_nfev: evaluation budget of the joint refinement
    :param threads: trials simulated in parallel (the numba kernels release the GIL)
    :param exclude: depths (m) of drops not to take for interfaces (the diagnosis asks whether
        a drop is a structure inside a layer instead)
    :return: LayeredFit
    :raises ValueError: with the reason when the data cannot be fitted (no contact, no
        puncture drop found)
    """
    say = progress or (lambda msg: None)
    trials = list(trials)
    if not trials:
        raise ValueError('no trials to fit: no insertion found in the bags')
    effects = effects.copy() if effects is not None else Effects()
    for tr in trials:
        if not np.any(np.asarray(tr.x) > 0):
            raise ValueError(f'{tr.bag} insertion {tr.index}: no contact found (depth never > 0)')
    prior_name, prior_p = resolve_prior(prior)
    template = prior_p if prior_p is not None else layered_preset(LAYERED_PRESETS[0])
    notes = []
    sigma_n = noise_level(trials)
    # --- 1. drops
    say('puncture drops')
    soft = template.tool_major_diameter
    per_trial = [find_drops(tr, sigma_n, softening_length=soft) for tr in trials]
    groups, other = match_drops(per_trial, len(trials))
    for z in exclude:
        gone = [g for g in groups
                if abs(float(np.median([d.x_onset for d in g.values()])) - z) < MATCH_TOL]
        groups = [g for g in groups if g not in gone]
        if gone:
            notes.append(f'drop at {z * 1e3:.2f} mm not taken for an interface (on request)')
    if not groups:
        thr = DROP_SD * sigma_n if math.isfinite(sigma_n) else float('nan')
        raise ValueError(
            'no puncture found: no force drop on the inserting stroke of any trial (a fall of '
            f'at least {DROP_SD:g} noise SDs = {thr:.3g} N and {DROP_FRACTION:.0%} of the force '
            f'range within {soft * 1e3:g} mm of a peak). The layered fit needs at least one '
            'layer transition: insert deeper, or use --model three_phase')
    for g in other:
        xs = ', '.join(f'{d.x_onset * 1e3:.2f} mm ({trials[k].bag} #{trials[k].index})'
                       for k, d in g.items())
        notes.append(f'unconfirmed drop (found in fewer than half of the trials), not used: {xs}')
    n_j = len(groups)
    n_l = n_j + 1
    for j, g in enumerate(groups):
        missing = [k for k in range(len(trials)) if k not in g]
        if missing:
            notes.append(f'interface {j}: no drop found in trial(s) '
                         f'{", ".join(str(k) for k in missing)}')
    # --- 2. geometry
    say('geometry')
    depths = [float(np.median([d.x_onset for d in g.values()])) for g in groups]
    for j in range(1, n_j):
        if depths[j] <= depths[j - 1]:
            raise ValueError('puncture drops out of order: cannot build the layers')
    hf0 = template.interface_thickness[0] if template.n_interfaces else 1e-3
    thickness = [template.interface_thickness[j] if j < template.n_interfaces else hf0
                 for j in range(n_j)]
    for j in range(1, n_j):
        if depths[j] <= depths[j - 1] + thickness[j - 1]:
            raise ValueError(f'interfaces {j - 1} and {j} at {depths[j - 1] * 1e3:.2f} and '
                             f'{depths[j] * 1e3:.2f} mm are closer than the fascia thickness')
    x_end = max(float(np.max(tr.x)) for tr in trials)
    if template.n_layers >= n_l:
        x_end = max(x_end, template.layer_bottoms[n_l - 1])
    names = (list(template.layer_names[:n_l]) if template.n_layers >= n_l
             else [f'layer {i}' for i in range(n_l)])
    k_prior = [template.interface_K[j] if j < template.n_interfaces
               else template.interface_K[-1] for j in range(n_j)]
    has_retraction = any(np.any((np.asarray(tr.v) < 0) & (np.asarray(tr.x) > 1e-3))
                         for tr in trials)
    if not has_retraction:
        notes.append('no retraction in the data: the friction coefficient rests on the '
                     'post-puncture slopes alone (wedge and friction of the cavity pressure '
                     'are told apart only by their depth profiles)')
    # --- 3. and 4.
    say('moduli, cutting and friction (linear least squares); cohesive laws from the drops')
    geo = _params(template, depths, thickness, [0.0] * n_l, k_prior, [1.0] * n_j,
                  [1.0] * n_j, 0.0, 0.0, x_end, names)
    f_cut, mu, mu_f, sigma0, gc0, k_rise = _moduli_and_laws(trials, groups, geo, soft)
    first = _params(geo, depths, thickness, mu, k_prior, sigma0, gc0,
                    f_cut / geo.tool_minor_diameter, mu_f, x_end, names)
    steps = [first.stiffness_force(j, first.layer_thicknesses[j]) for j in range(n_j)]
    noise_ok = sigma_n if math.isfinite(sigma_n) and sigma_n > 0 else 0.0
    if fit_fascia == 'auto':
        fascia_free = [st >= DROP_SD * noise_ok and st > 0 for st in steps]
    else:
        fascia_free = [bool(fit_fascia)] * n_j
    if any(fascia_free):
        say('fascia thickness (profile over the step where the next layer restarts)')
        thickness = _profile_fascia(trials, first, x_end, soft, fascia_free)
        geo = _params(template, depths, thickness, [0.0] * n_l, k_prior, [1.0] * n_j,
                      [1.0] * n_j, 0.0, 0.0, x_end, names)
        f_cut, mu, mu_f, sigma0, gc0, k_rise = _moduli_and_laws(trials, groups, geo, soft)
    if prior_name == 'auto':
        prior_name = nearest_preset(mu, sigma0, gc0)
        template = layered_preset(prior_name)
        k_prior = [template.interface_K[min(j, template.n_interfaces - 1)] for j in range(n_j)]
        thickness = [thickness[j] if fascia_free[j]
                     else template.interface_thickness[min(j, template.n_interfaces - 1)]
                     for j in range(n_j)]
    k0 = [kr if fit_k and math.isfinite(kr) and kr > 0 else kp
          for kr, kp in zip(k_rise, k_prior)]
    staged = _params(template, depths, thickness, mu, k0, sigma0, gc0,
                     f_cut / template.tool_minor_diameter, mu_f, x_end, names)
    # --- 5. joint refinement
    held = _held_reasons(prior_name, fit_k, fascia_free, steps, noise_ok, k_rise, k0,
                         thickness)
    say('joint refinement')
    ref = _refine_physical(trials, staged, effects, fit_k, fascia_free, sigma_n, x_end,
                           max_nfev, threads, notes)
    return _result(trials, ref, staged, prior_name, held, per_trial, k_rise, notes)


def _trial_fit(tr, fk, params, effects, s_k, r_k):
    f = np.asarray(tr.f)
    sim, terms = LayeredModel(params, effects, check=False).simulate_terms(tr.t, tr.x, tr.v)
    stroke = np.zeros(f.size, dtype=bool)
    stroke[inserting_stroke(tr)] = True
    out = {'overall': nrmsd(f, fk)}
    for i, name in enumerate(params.layer_names):
        m = stroke & (terms['layer'] == i)
        out[name] = nrmsd(f[m], fk[m]) if m.sum() > 2 else float('nan')
    m = (np.asarray(tr.v) < 0) & (np.asarray(tr.x) > 0)
    out['retraction'] = nrmsd(f[m], fk[m]) if m.sum() > 2 else float('nan')
    return TrialFit(tr.bag, tr.index, float(np.median(np.asarray(tr.v)[stroke]))
                    if stroke.any() else float(np.max(tr.v)), None, float(s_k), float(r_k),
                    out, f.size, fracture_force_scale=None, cutting_scale=None)


def _held_reasons(prior_name, fit_k, fascia_free, steps, noise, k_rise, k_held, thickness):
    held = {}
    n_j = len(thickness)
    if not fit_k:
        ks = ', '.join(f'{kr / 1e9:.3g}' for kr in k_rise)
        vals = ', '.join(f'{kk / 1e9:.4g}' for kk in k_held)
        held['interface_K[0]'] = (
            f'held at the prior ({prior_name}: {vals} MPa/mm). Paper 001 could not identify K '
            'either: it fixed K = 11.2 MPa/mm from the maximum derivative of the experimental '
            'curves (10 % allowance) and warns that slight changes of K render different '
            'cohesive parameters. K only sets how steeply the traction rises over delta0 = '
            'sigma_mn/K; the peak A_c sigma_mn and the drop work A_c G_c do not depend on it. '
            f'A hinge fit of the rises gives K ~ {ks} MPa/mm (rough, not used; fit_k=True '
            'estimates K in the joint fit)')
        for j in range(1, n_j):
            held[f'interface_K[{j}]'] = 'held at the prior, as interface_K[0]'
    for j in range(n_j):
        if fascia_free[j]:
            continue
        why = (f'the step where the next layer restarts is {steps[j]:.3g} N, below '
               f'{DROP_SD:g} noise SDs ({DROP_SD * noise:.3g} N)'
               if steps[j] < DROP_SD * noise else 'held on request (fit_fascia=False)')
        held[f'interface_thickness[{j}]'] = (
            f'held at {thickness[j] * 1e3:.3g} mm (paper 001: 1 mm fascia): {why}. It sets the '
            'crack area A_c = pi d_minor h_f: the drops give A_c sigma_mn and A_c G_c, so '
            'sigma_mn and G_c scale as 1/h_f')
    for key in TOOL_KEYS:
        held[key] = 'tool geometry, known from the tool drawing (paper 001 Methodology)'
    held['v_eps'] = 'model choice (friction sign smoothing), not identifiable at one speed'
    held['delta_back'] = 'model choice (unloading distance behind the front)'
    held['layer_tops[0]'] = 'the entry point is the tissue surface (0)'
    held['layer_thicknesses[-1]'] = 'the last layer continues below the deepest point reached'
    return held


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
    ndata = resid.size
    nvary = theta0.size
    redchi = float(resid @ resid) / max(ndata - nvary, 1)
    stderr, correl = {}, {}
    units = np.ones(theta0.size)
    units[:nf] = [sp[3] for sp in spec]
    labels = list(names) + [None] * (2 * n_sc) + [f'{n}.{k}' for n, k in eff_keys]
    labels += [f'{n}.{k}[{b}]' for n, k in bag_keys for b in range(n_bag)]
    try:
        d = np.linalg.norm(jac, axis=0)
        d[d == 0] = 1.0
        jn = jac / d
        cov = np.linalg.pinv(jn.T @ jn, rcond=1e-12) / np.outer(d, d) * redchi / sigma ** 2
        sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
        for j, name in enumerate(labels):
            if name is None:
                continue
            stderr[name] = float(sd[j] * units[j])
            if name.startswith('interface_thickness'):
                # the next layer's top is a step in the force: resolved to a sample at best
                stderr[name] = max(stderr[name], dx / math.sqrt(12.0))
        named = [j for j, name in enumerate(labels) if name is not None]
        for a, ja in enumerate(named):
            for jb in named[a + 1:]:
                if sd[ja] > 0 and sd[jb] > 0:
                    c = cov[ja, jb] / (sd[ja] * sd[jb])
                    if abs(c) >= 0.1:
                        correl[(labels[ja], labels[jb])] = float(c)
        for lab, off, sc in (('stiffness_scale', o_s, s), ('fracture_scale', o_r, r)):
            block = cov[off:off + n_sc, off:off + n_sc]
            for k in range(n_sc):
                stderr[f'{lab}[{k}]'] = float(math.sqrt(max(block[k, k], 0.0)) * sc[k])
            if n_sc and anchor_scales:
                stderr[f'{lab}[{n_tr - 1}]'] = float(math.sqrt(max(block.sum(), 0.0))
                                                     * sc[-1])
    except np.linalg.LinAlgError:  # pragma: no cover
        pass
    per_bag_values = {}
    for j, (n, k) in enumerate(bag_keys):
        vals = res.x[o_b + j * n_bag:o_b + (j + 1) * n_bag]
        per_bag_values[f'{n}.{k}'] = [float(v) for v in vals]
    bic = ndata * math.log(max(float(resid @ resid) / ndata, 1e-300)) + nvary * math.log(ndata)
    return SimpleNamespace(params=params, free=names, stderr=stderr, correl=correl, s=s, r=r,
                           res=res, resid=resid, sigma=sigma, bic=bic, effects=eff,
                           per_bag=per_bag_values, bags=bags,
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


def _x_end(params):
    """Return the depth the last layer of ``params`` reaches, m."""
    return float(params.layer_tops[-1] + params.layer_thicknesses[-1])


def _result(trials, ref, staged, prior_name, held, drops, k_rise, notes):
    """Return the :class:`LayeredFit` of the refinement ``ref`` (see :func:`_refine`)."""
    all_f = np.concatenate([np.asarray(tr.f) for tr in trials])
    model_f = ref.resid + all_f
    tfits = []
    off = 0
    for k, tr in enumerate(trials):
        n = np.asarray(tr.t).size
        fk = model_f[off:off + n]
        off += n
        tfits.append(_trial_fit(tr, fk, ref.params.scaled(ref.s[k], ref.r[k]),
                                ref.trial_effects(k), ref.s[k], ref.r[k]))
    res = ref.res
    return LayeredFit(ref.params, ref.effects, staged, prior_name, ref.free, held, ref.stderr,
                      ref.correl, tfits, drops, k_rise, nrmsd(all_f, model_f), ref.sigma,
                      bool(res.success), str(res.message), int(res.nfev), float(res.cost),
                      all_f.size, ref.bic, notes, ref.per_bag, ref.bags)


def refine_layered(trials, params, held=None, effects=None, fit_effects=(), per_bag=(),
                   start=None, max_nfev=20, sigma=None, fit_model=True, anchor_scales=True,
                   threads=2, **_ignored):
    """
    Jointly refine a layered model, per-trial specimen scales and effect parameters.

    The same refinement as stage 5 of :func:`fit_layered`, from ``params`` instead of the
    staged values, with the parameters of the effects ``fit_effects`` estimated next to the
    model's (the diagnosis fits each candidate effect this way). Arguments as
    :func:`.three_phase_fit.refine`; ``held`` (a fit's ``held``) says whether ``K`` and each
    fascia thickness are estimated. Options of the three-phase refinement that have no layered
    counterpart (``tether``, ``tick``, ...) are accepted and ignored.

    :return: LayeredFit
    """
    held = dict(held or {})
    effects = effects.copy() if effects is not None else Effects()
    fit_k = 'interface_K[0]' not in held
    fascia_free = [f'interface_thickness[{j}]' not in held
                   for j in range(params.n_interfaces)]
    if sigma is None:
        sigma = noise_level(trials)
    notes = list(getattr(start, 'notes', []))
    ref = _refine_physical(trials, params, effects, fit_k, fascia_free, sigma, _x_end(params),
                           max_nfev, threads, notes, fit_model=fit_model,
                           fit_effects=tuple(fit_effects), per_bag=tuple(per_bag), start=start,
                           anchor_scales=anchor_scales)
    return _result(trials, ref, params, getattr(start, 'prior_name', ''), held,
                   getattr(start, 'drops', []), getattr(start, 'k_rise', []), notes)


__all__ = ['Drop', 'find_drops', 'fit_layered', 'inserting_stroke', 'LayeredFit',
           'match_drops', 'nearest_preset', 'refine_layered', 'resolve_prior']
