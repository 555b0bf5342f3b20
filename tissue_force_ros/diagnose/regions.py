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
Locate a mismatch: residuals by motion state and phase, against the noise of the data itself.

Every sample gets a region label from the fitted model's phase and the motion: ``free`` (out
of the tissue), ``contact`` (first millimetre after contact), ``deformation``, ``fracture``
(around the model's fracture sample), ``puncture`` (the layered model loading a fascia),
``cutting``, ``hold`` and ``retract``. For each region the
residual is compared with the noise level: a bias test with an effective sample size that
accounts for the residual's autocorrelation, an excess-RMS test, and descriptors of its
structure (correlation with speed, acceleration, depth past fracture, time, force rate, and
periodicity in time and in depth).
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Sequence, TYPE_CHECKING

import numpy as np
from scipy.stats import norm

from ..model import phases as ph

if TYPE_CHECKING:   # names for the annotations only
    from ..bag.trials import Trial
    from ..model.base import Simulation

REGIONS = ('free', 'contact', 'deformation', 'fracture', 'puncture', 'cutting', 'hold',
           'retract')


def fracture_depth(trial, sim):
    """
    Return the depth ``x_f*`` past which the tool cuts, m (inf when it never does).

    The three-phase model's fracture event; the layered model cuts from the surface on
    (its front phases without a fracture event), so ``x_f* = 0`` there.
    """
    idx = sim.event_indices(ph.EV_FRACTURE)
    if idx.size:
        return float(trial.x[idx[0]])
    return 0.0 if np.any(np.isin(sim.phase, (ph.CUTTING, ph.PUNCTURING))) else math.inf


def loading(sim):
    """
    Return the samples where the force follows the depth the tissue sees (no crack behind).

    Deformation in the three-phase model; in the layered model, which cuts from the surface,
    every sample at the front (deformation of a fresh layer, cutting, a puncture).
    """
    m = sim.phase == ph.DEFORMATION
    if sim.event_indices(ph.EV_FRACTURE).size == 0:
        m |= np.isin(sim.phase, (ph.CUTTING, ph.PUNCTURING))
    return m


def label_samples(trial: Trial, sim: Simulation, fracture_window_s: float = 0.15,
                  contact_depth: float = 1e-3) -> np.ndarray:
    """
    Return an array of region names for every sample of ``trial`` (model ``sim``).

    Parameters
    ----------
    trial : Trial
        The insertion (``t`` s, ``x`` m, ``v`` m/s).
    sim : Simulation
        The model's simulation of it (its ``phase`` and events).
    fracture_window_s : float, default 0.15
        Half width of the ``fracture`` region around each fracture event, s.
    contact_depth : float, default 1e-3
        Depth past the first sample in contact that is ``contact``, m.

    Returns
    -------
    numpy.ndarray
        One of :data:`REGIONS` per sample (object dtype).

    """
    lab = np.full(trial.t.size, 'free', dtype=object)
    x, v = trial.x, trial.v
    vmax = max(float(np.max(np.abs(v))), 1e-12)
    inside = sim.phase != ph.FREE
    inside &= sim.phase != ph.EXITED
    moving_in = v > 0.02 * vmax
    moving_out = v < -0.02 * vmax
    still = ~moving_in & ~moving_out
    lab[inside & moving_in & (sim.phase == ph.DEFORMATION)] = 'deformation'
    lab[inside & moving_in & (sim.phase == ph.CUTTING)] = 'cutting'
    lab[inside & moving_in & (sim.phase == ph.PUNCTURING)] = 'puncture'   # layered model
    lab[inside & still] = 'hold'
    lab[inside & moving_out] = 'retract'
    first = np.flatnonzero(inside)
    if first.size:
        x0 = x[first[0]]
        lab[inside & moving_in & (x - x0 < contact_depth) & (sim.phase == ph.DEFORMATION)] = \
            'contact'
    for i in sim.event_indices(ph.EV_FRACTURE):
        m = np.abs(trial.t - trial.t[i]) <= fracture_window_s
        lab[m & inside] = 'fracture'
    return lab


@dataclass
class RegionStat:
    """Residual statistics of one region over all trials (forces in N, noise-normalised)."""

    region: str
    n: int
    bias_z: float            # mean / (sigma / sqrt(n_eff))
    rms_ratio: float         # RMS residual / noise
    significant: bool
    depth_m: list = field(default_factory=list)
    time_s: list = field(default_factory=list)
    descriptors: dict = field(default_factory=dict)

    def describe(self):
        """Return one sentence of what the residual looks like here."""
        parts = [f'residual RMS {self.rms_ratio:.1f}x the noise, bias z = {self.bias_z:+.1f}']
        d = self.descriptors
        for key, text in (('corr_v', 'speed'), ('corr_a', 'acceleration'),
                          ('corr_ell', 'depth past fracture'), ('corr_t', 'time'),
                          ('corr_dfdt', 'force rate')):
            if abs(d.get(key, 0.0)) > 0.5:
                parts.append(f'correlated with {text} ({d[key]:+.2f})')
        names = {'a': 'acceleration', 'dfdt': 'force rate', 'v': 'speed', 't': 'time',
                 'ell': 'depth past fracture'}
        strong = [f'{names[k]} (z = {z:+.0f})' for k, z in d.get('structure_z', {}).items()
                  if abs(z) > 8 and abs(d.get(f'corr_{k}', 0.0)) <= 0.5]
        if strong:
            parts.append('follows ' + ', '.join(strong))
        if d.get('excess_z', 0.0) > 8 and d.get('excess_variance', 0.0) > 0.1:
            parts.append(f'variance {d["excess_variance"]:.2f} times the noise\'s beyond '
                         f'it out of contact (z = {d["excess_z"]:.0f})')
        if d.get('period_time_s'):
            parts.append(f'periodic in time (period {d["period_time_s"]:.3g} s)')
        if d.get('period_depth_m'):
            parts.append(f'periodic in depth (period {d["period_depth_m"] * 1e3:.3g} mm)')
        return '; '.join(parts)


def _corr(a, b):
    if a.size < 3 or np.std(a) == 0 or np.std(b) == 0:
        return 0.0
    return float(np.corrcoef(a, b)[0, 1])


def _n_eff(r):
    if r.size < 3:
        return max(r.size, 1)
    rho = _corr(r[:-1], r[1:])
    rho = min(max(rho, 0.0), 0.99)
    return max(1.0, r.size * (1 - rho) / (1 + rho))


def _trim(parts, frac=0.02, per_part=2):
    """Return one mask per part without the part's largest residuals."""
    masks = []
    for p in parts:
        m = np.ones(p.size, dtype=bool)
        k = min(p.size - 1, max(per_part, int(frac * p.size)))
        if k > 0:
            m[np.argpartition(np.abs(p), -k)[-k:]] = False
        masks.append(m)
    return masks


def _trimmed_noise_moments(n, kept):
    """
    Return the mean and variance of ``(r / sigma)^2`` over trimmed white Gaussian noise.

    Over the ``kept`` of ``n`` samples of white Gaussian noise that remain after the largest
    ``n - kept`` are trimmed (the truncated normal's second and fourth moments at the kept
    fraction's quantile).
    """
    q = kept / n
    if q >= 1.0:
        return 1.0, 2.0
    c = float(norm.ppf(0.5 + 0.5 * q))
    pdf = float(norm.pdf(c))
    m2 = 1.0 - 2.0 * c * pdf / q
    m4 = 3.0 - 2.0 * pdf * (c ** 3 + 3.0 * c) / q
    return m2, max(m4 - m2 * m2, 1e-12)


#: samples a part needs to enter the excess-variance test: on shorter ones the two samples
#: :func:`_trim` takes at least are more than the asymptotic moments allow for (white noise
#: reads +5 % excess over parts of 20 samples, +1 % over 75)
MIN_PART = 100


def excess_variance(parts: Sequence[np.ndarray], masks: Sequence[np.ndarray],
                    sigma: float) -> tuple:
    """
    Return ``(excess, se)``.

    The trimmed residual's variance beyond white noise of level ``sigma`` trimmed alike
    (:func:`_trim`), in units of that noise's variance, and its standard error (parts shorter than
    :data:`MIN_PART` left out).

    Parameters
    ----------
    parts : sequence of numpy.ndarray
        The residual of each part (an insertion's samples of a region), N.
    masks : sequence of numpy.ndarray
        Boolean mask per part: the samples kept by the trimming.
    sigma : float
        The noise level, N.

    Returns
    -------
    tuple of float
        ``(excess, se)``, dimensionless; ``(0, inf)`` when no part counts.

    """
    ss = expect = var = 0.0
    for p, m in zip(parts, masks):
        k = int(np.sum(m))
        if k == 0 or p.size < MIN_PART:
            continue
        m2, v2 = _trimmed_noise_moments(p.size, k)
        ss += float(np.sum((p[m] / sigma) ** 2))
        expect += k * m2
        var += k * v2
    if expect <= 0:
        return 0.0, math.inf
    return ss / expect - 1.0, math.sqrt(var) / expect


def excess_over_free(region: tuple, free: tuple) -> tuple:
    """
    Return ``(excess, z)`` of a region's variance over the free region's.

    Both are from :func:`excess_variance`: out of contact the model force is zero and the residual
    is the sensor's own noise, so the comparison does not hang on the noise estimate (a few per
    cent low on a short recording) the way a test against ``sigma`` alone does.

    Parameters
    ----------
    region, free : tuple of float
        ``(excess, se)`` of the region and of the free region (:func:`excess_variance`).

    Returns
    -------
    tuple of float
        ``(excess, z)``: the region's variance relative to the free region's, less 1, and
        that over its standard error (0 when the error is 0).

    """
    (e, se), (e_f, se_f) = region, free
    rel = (1.0 + e) / (1.0 + e_f) - 1.0
    se_rel = (1.0 + rel) * math.hypot(se / (1.0 + e), se_f / (1.0 + e_f))
    return rel, (rel / se_rel if se_rel > 0 else 0.0)


#: samples out of contact the excess-variance test needs as its noise reference
MIN_FREE = 200


def _noise_reference(rs, xs, sigma):
    """
    Return :func:`excess_variance` of the sensor's own noise, or None (too few samples).

    The free region's residual where the tip is out of the tissue (``x < 0``), each part's mean
    removed (a tare offset is a bias, not noise).
    """
    parts = [r[x < 0] - np.mean(r[x < 0]) for r, x in zip(rs, xs) if np.sum(x < 0) >= MIN_PART]
    if sum(p.size for p in parts) < MIN_FREE:
        return None
    return excess_variance(parts, _trim(parts), sigma)


def _period_range(parts, min_cycles=1.5, samples_per_cycle=8):
    """
    Return the (shortest, longest) period one insertion's samples in ``parts`` can show.

    A period must repeat within one insertion (``min_cycles`` of it inside the median
    insertion's span: else the line is the cycle of the insertions themselves) and be
    resolved by its samples (``samples_per_cycle`` of the median step between consecutive
    samples that move: else it is the interleaving of insertions at the same depth, or the
    pose noise of a hold).
    """
    spans = [float(np.ptp(c)) for c in parts if c.size > 1]
    steps = np.concatenate([np.abs(np.diff(c)) for c in parts if c.size > 1] or [np.zeros(0)])
    steps = steps[steps > 0]
    if not spans or steps.size == 0:
        return math.inf, 0.0
    return samples_per_cycle * float(np.median(steps)), float(np.median(spans)) / min_cycles


def _insertion_cycle(parts):
    """Return the median time between the starts of consecutive insertions, s (None: < 3)."""
    starts = np.sort([float(c[0]) for c in parts if c.size])
    return float(np.median(np.diff(starts))) if starts.size >= 3 else None


def _periodicity(y, coord, parts=None, cycle=None, min_cycles=3.0):
    """
    Return the dominant period of y(coord) when one spectral line stands out, else None.

    ``parts``: the coordinate of each insertion, which bounds the periods it can show
    (:func:`_period_range`); ``cycle``: the insertion cycle, s, whose harmonics are not
    reported (a misfit repeated in every insertion is periodic in time with it).
    """
    if y.size < 64:
        return None
    shortest, longest = _period_range(parts) if parts is not None else (0.0, math.inf)
    if shortest >= longest:
        return None
    order = np.argsort(coord)
    c = coord[order]
    span = c[-1] - c[0]
    if span <= 0:
        return None
    grid = np.linspace(c[0], c[-1], min(4096, y.size))
    yy = np.interp(grid, c, y[order])
    u = (grid - grid[0]) / span
    yy = yy - np.polyval(np.polyfit(u, yy, 2), u)
    spec = np.abs(np.fft.rfft(yy * np.hanning(yy.size))) ** 2
    freq = np.fft.rfftfreq(yy.size, grid[1] - grid[0])
    period = np.where(freq > 0, 1.0 / np.maximum(freq, 1e-300), math.inf)
    ok = (freq * span >= min_cycles) & (period >= shortest) & (period <= longest)
    if cycle:
        harmonic = cycle / np.where(np.isfinite(period), period, 1.0)
        ok &= np.abs(harmonic - np.round(harmonic)) > 0.05
    if not ok.any():
        return None
    k = np.argmax(np.where(ok, spec, 0))
    if spec[k] < 12 * np.median(spec[ok]) or spec[k] < 0.3 * spec[ok].sum():
        return None
    return float(1.0 / freq[k])


SIGNALS = ('a', 'dfdt', 'v', 't', 'ell')


def _structure(r, cat, parts, sigma):
    """
    Return {signal: (z, explained variance)} of the residual regressed on each signal.

    A residual can be small on average and still structured: a tool mass gives short pulses
    with the acceleration, a delay a lag proportional to the force rate. The z-score of each
    one-signal regression uses the effective sample size of what the regression leaves (its
    autocorrelation), and the explained variance (N^2) over the samples where the signal acts
    (above a tenth of its largest value) says how much of the residual it is there.
    """
    out = {}
    n = r.size
    for key in SIGNALS:
        sc = cat[key] - cat[key].mean()
        ss = float(sc @ sc)
        if ss <= 0 or not np.isfinite(ss):
            continue
        beta = float(sc @ r) / ss
        left = r - beta * sc
        bounds = np.cumsum([0] + [p.size for p in parts['r']])
        n_eff = sum(_n_eff(left[a:b]) for a, b in zip(bounds[:-1], bounds[1:]))
        z = beta * math.sqrt(ss) / sigma * math.sqrt(min(n_eff, n) / n)
        # explained variance where the signal acts (a sparse signal, the acceleration of a
        # stage that starts and stops, acts on a few samples only)
        active = np.abs(sc) > 0.1 * float(np.max(np.abs(sc)))
        n_act = max(int(active.sum()), 1)
        out[key] = (float(z), beta * beta * float(sc[active] @ sc[active]) / n_act)
    return out


def locate(trials: Sequence[Trial], sims: Sequence[Simulation], labels: Sequence[np.ndarray],
           sigma: float, z_thresh: float = 6.0, rms_thresh: float = 1.5, min_n: int = 20,
           struct_z: float = 8.0, struct_var: float = 0.1) -> list:
    """
    Return the list of :class:`RegionStat`, one per region present.

    A region is significant when its residual is biased (``|z| > z_thresh``), larger than the
    noise (RMS over ``rms_thresh`` sigma, or a variance beyond the free region's of more than
    ``struct_var`` of it with ``z > struct_z``, :func:`excess_over_free`) or structured: one of
    :data:`SIGNALS` explains more than ``struct_var`` sigma^2 of it where it acts, with
    ``|z| > struct_z``.

    Parameters
    ----------
    trials, sims, labels : sequence
        The insertions, the model's simulation of each and its labels (:func:`label_samples`).
    sigma : float
        The force noise, N.
    z_thresh, rms_thresh, min_n, struct_z, struct_var : float or int
        The thresholds above (z-scores, sigma, sigma^2; ``min_n``: samples a region needs).

    Returns
    -------
    list of RegionStat
        One per region present with ``min_n`` samples or more, in :data:`REGIONS`' order.

    """
    out = []
    free_ref = None
    for region in REGIONS:
        parts = {k: [] for k in ('r', 'x', 't', 'v', 'a', 'ell', 'dfdt')}
        for tr, sim, lab in zip(trials, sims, labels):
            m = lab == region
            if not m.any():
                continue
            r = tr.f - sim.force
            a = np.gradient(tr.v, tr.t) if tr.t.size > 2 else np.zeros_like(tr.v)
            dfdt = np.gradient(sim.force, tr.t) if tr.t.size > 2 else np.zeros_like(tr.v)
            xf = fracture_depth(tr, sim)
            parts['r'].append(r[m])
            parts['x'].append(tr.x[m])
            parts['t'].append(tr.t[m])
            parts['v'].append(tr.v[m])
            parts['a'].append(a[m])
            parts['ell'].append(np.maximum(tr.x[m] - xf, 0.0))
            parts['dfdt'].append(dfdt[m])
        if not parts['r']:
            continue
        cat = {k: np.concatenate(v) for k, v in parts.items()}
        r = cat['r']
        if r.size < min_n:
            continue
        # trimmed statistics: a fracture mis-timed by one sample leaves one huge residual per
        # trial, which says nothing about missing physics; systematic residual survives trimming
        trimmed = _trim(parts['r'])
        keep = np.concatenate(trimmed)
        rt = r[keep]
        n_eff = sum(_n_eff(p) for p in parts['r']) * rt.size / r.size
        bias_z = float(rt.mean() / (sigma / math.sqrt(max(n_eff, 1.0))))
        rms_ratio = float(np.sqrt(np.mean(rt ** 2)) / sigma)
        desc = {'corr_v': _corr(r, cat['v']), 'corr_a': _corr(r, cat['a']),
                'corr_ell': _corr(r, cat['ell']), 'corr_t': _corr(r, cat['t']),
                'corr_dfdt': _corr(r, cat['dfdt'])}
        if rms_ratio > rms_thresh:
            desc['period_time_s'] = _periodicity(r, cat['t'], parts['t'],
                                                 _insertion_cycle(parts['t']))
            desc['period_depth_m'] = _periodicity(r, cat['x'], parts['x'])
        # the structure regression without each insertion's two largest residuals: a puncture
        # one sample off is one sample with a large force rate and a residual of the drop's
        # size, which a regression on the force rate reads as a lag; a lag at every drop, a
        # mass's pulse at every start and stop hold over more samples than that
        masks = _trim(parts['r'], frac=0.0)
        few = np.concatenate(masks)
        structure = _structure(r[few], {k: v[few] for k, v in cat.items()},
                               {'r': [p[m] for p, m in zip(parts['r'], masks)]}, sigma)
        desc['structure_z'] = {k: z for k, (z, _) in structure.items()}
        structured = any(abs(z) > struct_z and expl > struct_var * sigma ** 2
                         for z, expl in structure.values())
        # variance beyond the noise's, the free region's residual the reference: a residual
        # too small in every sample for the RMS test (a compliance's few tenths of the noise
        # over a whole loading) but over so many samples that its excess is no chance; held
        # to the size a structure must explain
        ev = excess_variance(parts['r'], trimmed, sigma)
        excess = excess_z = 0.0
        if region == 'free':
            free_ref = _noise_reference(parts['r'], parts['x'], sigma)
        elif free_ref is not None:
            excess, excess_z = excess_over_free(ev, free_ref)
        desc['excess_variance'] = excess
        desc['excess_z'] = excess_z
        sig = ((abs(bias_z) > z_thresh and abs(r.mean()) > 0.2 * sigma)
               or rms_ratio > rms_thresh or structured
               or (excess_z > struct_z and excess > struct_var))
        big = np.abs(r) > 2 * sigma
        xs = cat['x'][big] if big.any() else cat['x']
        ts = cat['t'][big] if big.any() else cat['t']
        out.append(RegionStat(region, int(r.size), bias_z, rms_ratio, bool(sig),
                              [float(xs.min()), float(xs.max())],
                              [float(ts.min()), float(ts.max())], desc))
    return out


def located_of(trials, fit, sigma, sims=None):
    """
    Return the region labels of every sample and the located regions of ``fit``'s residual.

    ``sims``: ``fit.predict(trials)`` when the caller has it already.
    """
    sims = fit.predict(trials) if sims is None else sims
    labels = [label_samples(tr, sim) for tr, sim in zip(trials, sims)]
    return labels, locate(trials, sims, labels, sigma)
