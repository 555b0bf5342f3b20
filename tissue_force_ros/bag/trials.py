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
From bags to insertion trials: the data contract between the bag layer and the fitters.

For each bag, :func:`load_trials` picks the pose, twist and wrench topics, checks their time
bases, interpolates the pose to the wrench stamps (the measurement time base), brings the force
into the pose frame, finds the setup (entry point and insertion axis: given as options, from the
``tissue_force_setup`` metadata record, or estimated), computes depth ``x``, velocity ``v`` and
axial force ``f`` (SPEC section 1) and splits the recording into insertions.

Conventions (SPEC section 1): ``x = (p - entry_point) . u``, ``v = dx/dt``, and the axial force
``f = -(F_wrench . u)``: a WrenchStamped carries the force of the tissue on the tool, which is
``-f u`` when the tissue resists insertion.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
import copy
from dataclasses import dataclass, field
import math
import os

import numpy as np

from .errors import BagError
from .fusion import fused_depth
from .msgdefs import POSE_STAMPED, TWIST_STAMPED, WRENCH_STAMPED
from .reader import read_bag

#: SPEC section 5 default input topics
DEFAULT_TOPICS = {'pose': '/tool/pose', 'twist': '/tool/twist', 'wrench': '/tool/wrench'}

#: topics the package itself writes, never taken as inputs by type
OUTPUT_TOPICS = frozenset({'/tissue_force/wrench'})

_TYPES = {'pose': POSE_STAMPED, 'twist': TWIST_STAMPED, 'wrench': WRENCH_STAMPED}

#: positions whose range exceeds this are taken for millimetres (m)
MM_RANGE_M = 2.0
#: 95th-percentile tip speeds above this are taken for millimetres (m/s)
MM_SPEED_M_S = 2.0


@dataclass
class Trial:
    """
    One insertion.

    Free space before contact, insert, hold, retract, free space after (with any re-insertions into
    its cut site, :func:`same_site_insertions`).

    Attributes
    ----------
    bag : str
        Path of the source bag.
    index : int
        Insertion index within the bag (0-based).
    t : numpy.ndarray
        Header stamps, s, measured from the first sample of the bag (not of the trial).
    x : numpy.ndarray
        Depth along the axis (SPEC section 1), m, at the force stamps.
    v : numpy.ndarray
        dx/dt, m/s (from the twist topic when present, else from the pose).
    f : numpy.ndarray
        Measured axial force (+ resisting insertion), N, at the force stamps.
    segments : list of tuple
        ``[(label, i_start, i_stop)]``, labels ``'approach'``, ``'insert'``, ``'hold'``,
        ``'retract'``; indices into this trial's arrays, ``i_stop`` exclusive.
    setup : dict
        ``{'source': 'metadata' | 'estimated' | 'options', 'frame', 'entry_point', 'axis',
        ...}`` plus ``estimated`` (fields that were estimated), ``topics``, ``t0_ns`` (epoch
        of ``t = 0``), ``force_threshold_n``, ``warnings``.

    """

    bag: str
    index: int
    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    f: np.ndarray
    segments: list = field(default_factory=list)
    setup: dict = field(default_factory=dict)

    def summary(self) -> dict[str, float]:
        """
        Return the insertion's key figures (the ``insertions`` items of ``info --json``).

        ``t_start``/``t_end`` bound the in-tissue part (``x > 0``), in s from the bag's first
        sample; ``max_depth_m`` and ``peak_force_n`` are the maxima of ``x`` and ``f``.

        Returns
        -------
        dict of str to float
            ``t_start`` s, ``t_end`` s, ``max_depth_m`` m, ``peak_force_n`` N.

        """
        inside = np.flatnonzero(self.x > 0)
        if len(inside):
            t_start, t_end = float(self.t[inside[0]]), float(self.t[inside[-1]])
        else:
            t_start, t_end = float(self.t[0]), float(self.t[-1])
        return {'t_start': t_start, 't_end': t_end,
                'max_depth_m': float(np.max(self.x)) if len(self.x) else 0.0,
                'peak_force_n': float(np.max(self.f)) if len(self.f) else 0.0}


def insertion_speed(trial: Trial) -> float:
    """
    Return the insertion speed of ``trial``, m/s.

    The median speed while the tip advances in contact (``x > 0``, ``v > 0``); 0 when it never
    does.

    Free-space motion (jogs, the approach) and holds do not enter it.

    Parameters
    ----------
    trial : Trial
        The insertion (any object with ``x`` m and ``v`` m/s arrays).

    Returns
    -------
    float
        The insertion speed, m/s.

    """
    v = np.asarray(trial.v, dtype=float)
    inwards = (np.asarray(trial.x) > 0) & (v > 0)
    return float(np.median(v[inwards])) if inwards.any() else 0.0


# ---------------------------------------------------------------------------------------------
# geometry helpers


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """
    Rotate vectors ``v`` (n, 3) by unit quaternions ``q`` (n, 4, xyzw).

    Parameters
    ----------
    q : numpy.ndarray
        (n, 4) unit quaternions, xyzw.
    v : numpy.ndarray
        (n, 3) vectors.

    Returns
    -------
    numpy.ndarray
        (n, 3) rotated vectors.

    """
    qv = q[:, :3]
    w = q[:, 3:4]
    t = 2.0 * np.cross(qv, v)
    return v + w * t + np.cross(qv, t)


def interp_quat(t: np.ndarray, tq: np.ndarray, q: np.ndarray) -> np.ndarray:
    """
    Interpolate quaternions (normalised linear interpolation, shortest arc).

    Parameters
    ----------
    t : numpy.ndarray
        (m,) times to interpolate at, s.
    tq : numpy.ndarray
        (n,) times of the quaternions, s, non-decreasing.
    q : numpy.ndarray
        (n, 4) quaternions, xyzw.

    Returns
    -------
    numpy.ndarray
        (m, 4) unit quaternions (held at the ends; identity where the blend has zero norm).

    """
    if len(tq) == 1:
        return np.repeat(q[:1], len(t), axis=0)
    i = np.clip(np.searchsorted(tq, t, side='right') - 1, 0, len(tq) - 2)
    dt = tq[i + 1] - tq[i]
    w = np.clip(np.divide(t - tq[i], dt, out=np.zeros_like(t), where=dt > 0), 0.0, 1.0)
    q0, q1 = q[i], q[i + 1]
    q1 = np.where((np.sum(q0 * q1, axis=1) < 0)[:, None], -q1, q1)
    out = (1.0 - w)[:, None] * q0 + w[:, None] * q1
    norm = np.linalg.norm(out, axis=1, keepdims=True)
    return np.divide(out, norm, out=np.tile([0.0, 0.0, 0.0, 1.0], (len(t), 1)),
                     where=norm > 0)


def interp_rows(t, tp, values):
    """Interpolate each column of ``values`` (m, k) from ``tp`` to ``t``."""
    return np.column_stack([np.interp(t, tp, values[:, k]) for k in range(values.shape[1])])


def parse_vector(text, what):
    """Parse ``"x y z"`` (spaces or commas) into a float array of 3."""
    if isinstance(text, str):
        parts = text.replace(',', ' ').split()
    else:
        parts = list(text)
    try:
        vec = np.asarray([float(p) for p in parts], dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f'{what} must be three numbers, not {text!r}') from None
    if vec.shape != (3,) or not np.all(np.isfinite(vec)):
        raise ValueError(f'{what} must be three finite numbers, not {text!r}')
    return vec


def _unit(u, what):
    n = float(np.linalg.norm(u))
    if n == 0.0:
        raise ValueError(f'{what} must not be the zero vector')
    return u / n


# ---------------------------------------------------------------------------------------------
# force onset


def noise_level(f, window=20):
    """
    Estimate the sensor noise (N, norm over components) from the quietest stretches of ``f``.

    ``f`` (n, k) is cut into windows of ``window`` samples; each window's linear trend is
    removed and the residual standard deviation taken; the noise is the 20th percentile over
    windows, so slow ramps and contact events do not inflate it.
    """
    f = np.asarray(f, dtype=np.float64).reshape(len(f), -1)
    n = (len(f) // window) * window
    if n < window:
        return float(np.linalg.norm(np.std(f, axis=0))) if len(f) > 1 else 0.0
    seg = f[:n].reshape(-1, window, f.shape[1])
    s = np.arange(window) - (window - 1) / 2.0
    centred = seg - seg.mean(axis=1, keepdims=True)
    slope = np.tensordot(s, centred, axes=(0, 1)) / np.sum(s * s)
    resid = centred - s[None, :, None] * slope[:, None, :]
    std = np.sqrt(np.sum(resid ** 2, axis=(1, 2)) / (window - 2))
    return float(np.percentile(std, 20))


def surface_before_onset(x, f, onset, thr, reach=20.0, before=2e-3, after=3e-3):
    """
    Return where the tip meets the surface, m along the axis from the onset sample.

    The distance is 0 or negative; 0 when it cannot be told.

    The force is seen only once above the threshold ``thr`` (N), a fraction of a millimetre
    past the surface. At the surface the elastic force starts from zero (``F_S(0) = 0``) but
    the viscous branch rises to ``K1 tau_s v`` within ``v tau_s`` of travel, a step at the
    depth resolution of the noise: extrapolating the loading curve to zero force would put the
    surface ``K1 tau_s v / F_S'(0)`` too far out (0.4 mm at 100 mm/min in sheep tissue). So
    the inward samples at a new depth from ``before`` m ahead of the onset until the axial
    force ``f`` passes ``reach`` thresholds (at most ``after`` m past the onset) are fitted
    with a hinge: zero force before the surface ``x_s``, ``c0 + c1 d + c2 d^2`` after it
    (``d = x - x_s``, the step ``c0 >= 0``), ``x_s`` where the squared residual is least.
    """
    x, f = np.asarray(x, dtype=float), np.asarray(f, dtype=float)
    if onset is None or onset >= x.size - 5 or not thr > 0:
        return 0.0
    past = np.flatnonzero(f[onset:] > reach * thr)
    stop = onset + (int(past[0]) if past.size else x.size - onset)
    seg = np.arange(stop)
    seg = seg[x[seg] >= np.maximum.accumulate(x[seg])]   # inwards, at a new depth
    x_on = x[onset]
    seg = seg[(x[seg] >= x_on - before) & (x[seg] - x_on < after)]
    ahead = np.count_nonzero(x[seg] < x_on)
    if seg.size < 8 or ahead < 3 or seg.size - ahead < 5:
        return 0.0
    order = np.argsort(x[seg], kind='stable')
    xs = (x[seg][order] - x_on) * 1e3          # mm from the onset: well-conditioned sums
    fs = f[seg][order]
    # prefix sums: samples [0, i) lie ahead of a surface between xs[i-1] and xs[i]
    pw = np.vstack([xs ** j for j in range(5)])
    cw = np.concatenate([np.zeros((5, 1)), np.cumsum(pw, axis=1)], axis=1)
    cf = np.concatenate([np.zeros((3, 1)), np.cumsum(pw[:3] * fs, axis=1)], axis=1)
    cff = np.concatenate([[0.0], np.cumsum(fs * fs)])
    n = xs.size

    def sse_at(i):
        """Squared residual of the hinge with the surface at xs[i] (inf if not rising)."""
        s0 = xs[i]
        m = [cw[j, n] - cw[j, i] for j in range(5)]          # sums of x^j after
        g = [cf[j, n] - cf[j, i] for j in range(3)]          # sums of f x^j after
        md = [sum(math.comb(k, j) * m[j] * (-s0) ** (k - j) for j in range(k + 1))
              for k in range(5)]                             # ... of d = x - s0
        gd = [sum(math.comb(k, j) * g[j] * (-s0) ** (k - j) for j in range(k + 1))
              for k in range(3)]
        a = np.array([[md[r + c] for c in range(3)] for r in range(3)])
        rhs = np.array(gd)
        try:
            c = np.linalg.solve(a, rhs)
            if c[0] < 0:
                c = np.concatenate([[0.0], np.linalg.solve(a[1:, 1:], rhs[1:])])
        except np.linalg.LinAlgError:
            return math.inf
        return cff[n] - float(c @ rhs) if c[1] >= 0 else math.inf

    stride = max(1, (n - 7) // 800)          # a coarse pass, then every sample near its best
    coarse = range(3, n - 4, stride)
    i_best = min(coarse, key=sse_at)
    near = range(max(3, i_best - stride), min(n - 4, i_best + stride + 1))
    i_best = min(near, key=sse_at)
    if not math.isfinite(sse_at(i_best)):
        return 0.0
    return float(min(xs[i_best], 0.0)) * 1e-3


def force_onset(t, f, sustain_s=0.05, min_samples=5):
    """
    Find the first sustained rise of the force magnitude above its noise.

    The bias is the median force over the free-space start (refined once the onset is known),
    the threshold ``max(6 noise, 1 % of the peak excursion)``; the rise must stay above the
    threshold for ``sustain_s`` (at least ``min_samples`` samples); the onset is then walked
    back to where the excursion last was below two noise levels.

    :param t: (n,) s
    :param f: (n, 3) force vectors
    :return: (onset index or None, bias vector, threshold N, noise N)
    """
    n = len(f)
    sigma = noise_level(f)
    head = max(5, min(n // 10, 200))
    bias = np.median(f[:head], axis=0)
    onset = None
    thr = 0.0
    for _ in range(2):
        mag = np.linalg.norm(f - bias, axis=1)
        thr = max(6.0 * sigma, 0.01 * float(mag.max()), 1e-9)
        above = mag > thr
        dt = np.median(np.diff(t)) if n > 1 else 0.0
        need = max(min_samples, int(np.ceil(sustain_s / dt)) if dt > 0 else min_samples)
        onset = _first_run(above, need)
        if onset is None:
            return None, bias, thr, sigma
        low = np.flatnonzero(mag[:onset + 1] < 2.0 * sigma)
        onset = int(low[-1]) if len(low) else onset
        if onset >= 5:
            bias = np.median(f[:onset], axis=0)
        else:
            break
    return onset, bias, thr, sigma


def _first_run(mask, length):
    """Return the first index of a run of ``length`` True values, or None."""
    if len(mask) < length:
        return None
    c = np.concatenate([[0], np.cumsum(mask.astype(np.int64))])
    full = np.flatnonzero(c[length:] - c[:-length] == length)
    return int(full[0]) if len(full) else None


# ---------------------------------------------------------------------------------------------
# segmentation


def _runs(labels):
    """Return [(label, start, stop)] of consecutive equal labels."""
    if len(labels) == 0:
        return []
    cut = np.flatnonzero(labels[1:] != labels[:-1]) + 1
    starts = np.concatenate([[0], cut])
    stops = np.concatenate([cut, [len(labels)]])
    return [(str(labels[a]), int(a), int(b)) for a, b in zip(starts, stops)]


#: m, insertions whose tips pass further apart than this laterally enter different sites
SITE_RADIUS_M = 1e-3
#: a re-insertion meets a cut site when its force over the earlier loading depths stays
#: under this share of the earlier insertion's there (no tissue left to deform: friction)
CUT_SITE_SHARE = 0.25


def same_site_insertions(intervals, x, f, lateral):
    """
    Return ``(intervals, merged)``.

    Each re-insertion into a cut site joined to the insertion that cut it, so the model meets the
    site as the tissue does (SPEC section 2: the site stays fractured).

    An insertion re-enters the site of the one before it when (1) the tips pass within
    :data:`SITE_RADIUS_M` laterally (``lateral``, m, N x 3: each sample's offset from the
    axis; a pose without lateral information leaves this open) and (2) its force ``f`` over
    the depths where the earlier one was loading (20-80 % of the depth of its peak force) stays
    under :data:`CUT_SITE_SHARE` of the earlier one's: a fresh site (a specimen moved under a
    fixed tool) loads again, a cut one offers only friction.
    """
    lateral = np.asarray(lateral, dtype=float)
    if len(intervals) < 2:
        return list(intervals), 0
    out, merged = [intervals[0]], 0
    for k in range(1, len(intervals)):
        (a0, b0), (a1, b1) = intervals[k - 1], intervals[k]
        near = np.linalg.norm(np.median(lateral[a1:b1], axis=0)
                              - np.median(lateral[a0:b0], axis=0)) < SITE_RADIUS_M
        if near and _meets_cut_site(x[a0:b0], f[a0:b0], x[a1:b1], f[a1:b1]):
            out[-1] = (out[-1][0], b1)
            merged += 1
        else:
            out.append((a1, b1))
    return out, merged


def _meets_cut_site(x0, f0, x1, f1):
    """Return True when insertion 1 meets little force where insertion 0 was loading tissue."""
    peak = int(np.argmax(f0))
    if f0[peak] <= 0 or x0[peak] <= 0:
        return False
    loading = (x0[:peak] > 0.2 * x0[peak]) & (x0[:peak] < 0.8 * x0[peak])
    inward = np.concatenate([[False], np.diff(x1) > 0])
    again = inward & (x1 > 0.2 * x0[peak]) & (x1 < 0.8 * x0[peak])
    if loading.sum() < 5 or again.sum() < 5:
        return False
    return float(np.median(f1[again])) < CUT_SITE_SHARE * float(np.median(f0[:peak][loading]))


def insertion_intervals(x, hi, lo):
    """Return [(enter, exit)] index intervals where ``x`` rises above ``hi`` until below ``lo``."""
    out = []
    inside = False
    above = np.flatnonzero(x > hi)
    below = np.flatnonzero(x < lo)
    pos = 0
    n = len(x)
    while pos < n:
        if not inside:
            k = np.searchsorted(above, pos)
            if k >= len(above):
                break
            start = int(above[k])
            inside = True
            pos = start
        else:
            k = np.searchsorted(below, pos)
            stop = int(below[k]) if k < len(below) else n
            out.append((start, stop))
            inside = False
            pos = stop
    return out


def contact_span(x, enter, leave):
    """
    Widen a hysteresis interval ``[enter, leave)`` to the samples in contact.

    Contact starts after the last sample with ``x <= 0`` before ``enter`` and ends at the first
    sample with ``x <= 0`` after the deepest point (or at ``leave`` when the depth never comes
    back to 0, e.g. a tool retracted exactly to the entry point).
    """
    before = np.flatnonzero(x[:enter + 1] <= 0)
    start = int(before[-1]) + 1 if len(before) else 0
    deepest = enter + int(np.argmax(x[enter:leave])) if leave > enter else enter
    after = np.flatnonzero(x[deepest:] <= 0)
    stop = deepest + int(after[0]) if len(after) else leave
    return start, max(stop, start)


def label_segments(t, v, start, stop, min_s=0.1):
    """
    Label one trial's samples and return ``[(label, i_start, i_stop)]`` (``i_stop`` exclusive).

    Before contact (``[0, start)``): ``approach``; in contact: ``insert`` (``v`` above 5 % of
    the peak contact speed), ``retract`` (below minus that) or ``hold``; after contact
    (``[stop, n)``): ``retract`` (the tool leaving, then free space). Runs shorter than
    ``min_s`` (s) take the label of the run before them (of the run after them when that is
    the approach), so that speed noise does not cut a phase into pieces.
    """
    n = len(t)
    if n == 0:
        return []
    labels = np.empty(n, dtype=object)
    labels[:start] = 'approach'
    mid = slice(start, stop)
    vmax = float(np.max(np.abs(v[mid]))) if stop > start else 0.0
    vthr = 0.05 * vmax
    labels[mid] = np.where(v[mid] > vthr, 'insert', np.where(v[mid] < -vthr, 'retract', 'hold'))
    labels[stop:] = 'retract'
    runs = [list(r) for r in _runs(labels)]
    changed = True
    while changed and len(runs) > 1:
        changed = False
        for k, (lab, a, b) in enumerate(runs):
            if lab == 'approach' or t[b - 1] - t[a] >= min_s:
                continue
            prev = runs[k - 1][0] if k > 0 else 'approach'
            new = prev if prev != 'approach' else (runs[k + 1][0] if k + 1 < len(runs)
                                                   else lab)
            if new != lab:
                runs[k][0] = new
                changed = True
        joined = []
        for r in runs:
            if joined and joined[-1][0] == r[0]:
                joined[-1][2] = r[2]
            else:
                joined.append(r)
        runs = joined
    return [(lab, int(a), int(b)) for lab, a, b in runs]


# ---------------------------------------------------------------------------------------------
# topics


def choose_topics(bag, topics=None, notes=None):
    """
    Return ``{'pose': name, 'twist': name or None, 'wrench': name}`` for a bag.

    Explicit names (``topics`` dict) win; else the SPEC defaults when present; else the only
    topic of the type (the package's own output topics excepted). The twist is optional: an
    absent twist topic, even a named one, means "derive the speed from the pose" (a note is
    appended to ``notes``); ``topics={'twist': None}`` ignores a present one.
    """
    topics = dict(topics or {})
    out = {}
    for role, type_name in _TYPES.items():
        if role in topics:
            name = topics[role]
            if name is None:
                if role != 'twist':
                    raise BagError(f'the {role} topic is required', bag.path)
                out[role] = None
                continue
            info = bag.topics.get(name)
            if info is None and role == 'twist':
                if notes is not None:
                    notes.append(f'no twist topic {name}: speed derived from the pose')
                out[role] = None
                continue
            if info is None:
                raise BagError(f'{role} topic {name} not in the bag; it has: '
                               f'{", ".join(sorted(bag.topics)) or "no topics"}', bag.path, name)
            if info.type != type_name:
                raise BagError(f'{role} topic {name} is {info.type}, expected {type_name}',
                               bag.path, name)
            out[role] = name
            continue
        default = DEFAULT_TOPICS[role]
        if default in bag.topics and bag.topics[default].type == type_name:
            out[role] = default
            continue
        cands = [n for n in bag.topics_of_type(type_name) if n not in OUTPUT_TOPICS]
        if len(cands) == 1:
            out[role] = cands[0]
        elif not cands:
            if role == 'twist':
                out[role] = None
            else:
                raise BagError(f'no {type_name} topic for the {role} (default {default}); the '
                               f'bag has: {", ".join(sorted(bag.topics)) or "no topics"}',
                               bag.path)
        else:
            raise BagError(f'several {type_name} topics ({", ".join(cands)}): name the {role} '
                           'topic', bag.path)
    return out


def _check_stamps(bag, topic):
    d = bag[topic]
    if len(d) == 0:
        raise BagError('topic holds no messages', bag.path, topic)
    st = d.stamp_ns
    if len(st) > 1:
        back = np.flatnonzero(np.diff(st) < 0)
        if len(back):
            i = int(back[0]) + 1
            raise BagError(f'header stamps go backwards at message {i} '
                           f'({st[i - 1] * 1e-9:.9f} s then {st[i] * 1e-9:.9f} s; '
                           f'{len(back)} such steps): stamps must be non-decreasing',
                           bag.path, topic, int(d.offset[i]))
        if st[-1] == st[0]:
            raise BagError(f'all {len(st)} messages have the same header stamp: header.stamp '
                           'is not set', bag.path, topic, int(d.offset[0]))
    return d


def _check_overlap(bag, a, b):
    ra = (bag[a].stamp_ns[0], bag[a].stamp_ns[-1])
    rb = (bag[b].stamp_ns[0], bag[b].stamp_ns[-1])
    if ra[1] < rb[0] or rb[1] < ra[0]:
        raise BagError(
            f'header stamps of {a} ({ra[0] * 1e-9:.3f} to {ra[1] * 1e-9:.3f} s) and {b} '
            f'({rb[0] * 1e-9:.3f} to {rb[1] * 1e-9:.3f} s) do not overlap: mixed time bases '
            '(e.g. one topic stamped from 0, the other in epoch time)', bag.path, f'{a}, {b}')


# ---------------------------------------------------------------------------------------------
# setup


def _setup_values(bag, options):
    """Merge options and the metadata record; return (values, source of each)."""
    values, origin = {}, {}
    meta = bag.setup or {}
    for key in ('frame', 'entry_point', 'axis'):
        if options and options.get(key) is not None:
            values[key], origin[key] = options[key], 'options'
        elif key in meta and str(meta[key]).strip():
            values[key], origin[key] = meta[key], 'metadata'
    for key in ('entry_point', 'axis'):
        if key in values:
            what = f'{key} ({origin[key]})'
            try:
                values[key] = parse_vector(values[key], what)
                if key == 'axis':
                    values[key] = _unit(values[key], what)
            except ValueError as exc:
                raise BagError(str(exc), bag.path) from None
    return values, origin


def _check_units(bag, topic, t, p, position_unit):
    if position_unit == 'mm':
        return p * 1e-3, ['positions of {} scaled from mm to m as asked'.format(topic)]
    if position_unit not in (None, 'm'):
        raise ValueError(f'position_unit must be m or mm, not {position_unit!r}')
    span = float(np.max(np.ptp(p, axis=0))) if len(p) else 0.0
    speed = 0.0
    if len(p) > 2:
        dt = np.diff(t)
        ok = dt > 0
        if ok.any():
            speed = float(np.percentile(np.linalg.norm(np.diff(p, axis=0)[ok], axis=1)
                                        / dt[ok], 95))
    if position_unit is None and (span > MM_RANGE_M or speed > MM_SPEED_M_S):
        raise BagError(
            f'pose positions look like millimetres, not metres (range {span:.4g}, 95th '
            f'percentile tip speed {speed:.4g} per s; more than {MM_RANGE_M} m or '
            f'{MM_SPEED_M_S} m/s is implausible for an insertion): re-import with '
            '--position-unit mm, or pass position_unit="mm"', bag.path, topic)
    return p, []


def _estimate_axis(p_w, f_w, onset, bias, thr, bag, topic):
    """
    Return the principal direction of tip motion, oriented so that depth grows with force.

    The direction is the first right singular vector of the tip's steps between consecutive
    samples in contact (force above the threshold after the onset), so that moves between
    insertion sites in free space do not tilt it; without enough contact motion, that of the
    centred positions of every sample.
    """
    if not np.any(np.ptp(p_w, axis=0) > 1e-9):
        raise BagError('the tool does not move: the insertion axis cannot be estimated; give '
                       'the axis (--axis) or write a tissue_force_setup record', bag.path, topic)
    mag = np.linalg.norm(f_w - bias, axis=1)
    centred = p_w - p_w.mean(axis=0)
    rows = centred
    if onset is not None:
        contact = mag > thr
        contact[:onset] = False
        pairs = contact[:-1] & contact[1:]
        steps = np.diff(p_w, axis=0)[pairs]
        steps = steps[np.linalg.norm(steps, axis=1) > 0]
        if len(steps) >= 10 and np.sum(np.linalg.norm(steps, axis=1)) > 1e-6:
            rows = steps
    _, _, vt = np.linalg.svd(rows, full_matrices=False)
    u = vt[0]
    if onset is not None:
        w = np.clip(mag - thr, 0.0, None)
        w[:onset] = 0.0
        score = float(np.sum(w * ((p_w - p_w[onset]) @ u)))
    else:
        score = 0.0
    if score == 0.0:
        # no contact found: insertion goes in the direction of the first large move
        d = p_w[np.argmax(np.abs(centred @ u))] - p_w[0]
        score = float(d @ u)
    return u if score >= 0 else -u


# ---------------------------------------------------------------------------------------------
# loading


def _load_one(path, setup, topics, recover, position_unit):
    head = read_bag(path, topics=[], recover=recover)
    if head.message_count == 0:
        raise BagError('the bag holds no messages', path)
    notes = []
    names = choose_topics(head, topics, notes)
    wanted = [n for n in (names['pose'], names['twist'], names['wrench']) if n]
    bag = read_bag(path, topics=wanted, recover=recover)
    pose = _check_stamps(bag, names['pose'])
    wrench = _check_stamps(bag, names['wrench'])
    twist = _check_stamps(bag, names['twist']) if names['twist'] else None
    _check_overlap(bag, names['pose'], names['wrench'])
    if twist is not None:
        _check_overlap(bag, names['twist'], names['wrench'])
    used = [d for d in (pose, wrench, twist) if d is not None]
    t0_ns = int(min(int(d.stamp_ns[0]) for d in used))
    warnings = notes

    def rel(d):
        return (d.stamp_ns - t0_ns).astype(np.float64) * 1e-9

    tp, tw = rel(pose), rel(wrench)
    keep = (tw >= tp[0]) & (tw <= tp[-1])
    if keep.sum() < 2:
        raise BagError('fewer than 2 wrench samples lie within the pose time range',
                       path, names['wrench'])
    if not keep.all():
        warnings.append(f'{int((~keep).sum())} wrench samples outside the pose time range '
                        'were left out')
    tw = tw[keep]
    fvec = wrench.force[keep]
    pos, notes = _check_units(bag, names['pose'], tp, pose.position, position_unit)
    warnings += notes
    p_w = interp_rows(tw, tp, pos)
    pose_frame = str(pose.frame_id[0]) if len(pose.frame_id) else ''
    if len(set(pose.frame_id.tolist())) > 1:
        raise BagError('pose frame_id changes within the topic', path, names['pose'])
    wframes = wrench.frame_id[keep]
    rotate = (wframes != pose_frame) & (wframes != '')
    if rotate.any():
        q = interp_quat(tw[rotate], tp, pose.orientation)
        fvec = fvec.copy()
        fvec[rotate] = quat_rotate(q, fvec[rotate])
        warnings.append(f'wrench frame {str(wframes[rotate][0])!r} differs from the pose frame '
                        f'{pose_frame!r}: forces rotated by the pose orientation')
    values, origin = _setup_values(bag, setup)
    frame = values.get('frame', pose_frame)
    if frame and pose_frame and frame != pose_frame:
        raise BagError(f'the setup is in frame {frame!r} but the pose in {pose_frame!r}',
                       path, names['pose'])
    onset, bias, thr, sigma = force_onset(tw, fvec)
    estimated = []
    if 'axis' in values:
        u = values['axis']
    else:
        u = _estimate_axis(p_w, fvec, onset, bias, thr, bag, names['pose'])
        estimated.append('axis')
    if 'entry_point' in values:
        entry = values['entry_point']
    else:
        if onset is None:
            raise BagError('no force onset found (force never rises above its noise): the '
                           'entry point cannot be estimated; give it (--entry) or write a '
                           'tissue_force_setup record', path, names['wrench'])
        entry = p_w[onset]
        back = surface_before_onset((p_w - entry) @ u, -((fvec - bias) @ u), onset, thr)
        entry = entry + back * u
        estimated.append('entry_point')
        warnings.append('entry point estimated at the force onset, which lies past the tissue '
                        'surface (the force must first rise above the noise), moved back '
                        f'{-back * 1e3:.3g} mm to where the first loading extrapolates to '
                        'zero force; give --entry or write a tissue_force_setup record for the '
                        'surface itself')
    if 'options' in origin.values():
        source = 'options'
    elif 'metadata' in origin.values():
        source = 'metadata'
    else:
        source = 'estimated'
    x = (p_w - entry) @ u
    f = -(fvec @ u)
    fusion = 'pose used as recorded (no twist recorded)'
    if twist is not None:
        tt = rel(twist)
        lin = twist.linear
        tframes = twist.frame_id
        trot = (tframes != pose_frame) & (tframes != '')
        if trot.any():
            lin = lin.copy()
            lin[trot] = quat_rotate(interp_quat(tt[trot], tp, pose.orientation), lin[trot])
        if position_unit == 'mm':
            lin = lin * 1e-3
        v = interp_rows(tw, tt, lin) @ u
        x, fusion = fused_depth(tw, x, v)
        if not fusion.startswith('depth fused') and 'disagrees' in fusion:
            warnings.append(fusion)
    else:
        xp = (pos - entry) @ u
        if len(tp) > 1:
            good = np.concatenate([[True], np.diff(tp) > 0])
            vp = np.gradient(xp[good], tp[good]) if good.sum() > 1 else np.zeros(good.sum())
            v = np.interp(tw, tp[good], vp)
        else:
            v = np.zeros_like(tw)
    span = float(np.max(x) - np.min(x)) if len(x) else 0.0
    hi = max(0.02 * max(float(np.max(x)), 0.0), 1e-4)
    intervals = insertion_intervals(x, hi, hi / 2.0)
    intervals = [(a, b) for a, b in intervals if float(np.max(x[a:b])) > 2.0 * hi or span == 0]
    intervals, merged = same_site_insertions(intervals, x, f, p_w - entry - np.outer(x, u))
    if merged:
        warnings.append(f'{merged} insertion(s) re-enter the cut site of the one before (no '
                        'tissue to deform where it loaded): analysed with it as one trial')
    pushing = (x > hi) & (v > 0)
    if pushing.any():
        if np.median(f[pushing]) < -thr:
            warnings.append('the axial force is negative while inserting: the wrench may carry '
                            'the force of the tool on the tissue (SPEC section 1 wants the '
                            'force of the tissue on the tool); re-import with --force-sign')
    info = {'source': source, 'frame': frame, 'entry_point': [float(c) for c in entry],
            'axis': [float(c) for c in u], 'estimated': estimated,
            'topics': names, 't0_ns': t0_ns, 'force_threshold_n': float(thr),
            'noise_n': float(sigma), 'position_unit': position_unit or 'm',
            'depth': fusion,
            'warnings': warnings}
    trials = []
    n = len(tw)
    cuts = [0]
    for (a0, b0), (a1, b1) in zip(intervals[:-1], intervals[1:]):
        cuts.append((b0 + a1) // 2)
    cuts.append(n)
    for k, (a, b) in enumerate(zip(cuts[:-1], cuts[1:])):
        if not intervals:
            break
        sl = slice(a, b)
        enter, leave = intervals[k][0] - a, intervals[k][1] - a
        start, stop = contact_span(x[sl], enter, leave)
        trials.append(Trial(bag=str(path), index=k, t=tw[sl].copy(), x=x[sl].copy(),
                            v=v[sl].copy(), f=f[sl].copy(),
                            segments=label_segments(tw[sl], v[sl], start, stop),
                            setup=copy.deepcopy(info)))
    return trials, info


def load_trials(paths: str | os.PathLike[str] | Iterable[str | os.PathLike[str]],
                setup: Mapping | None = None, topics: Mapping[str, str] | None = None,
                recover: bool = False, position_unit: str | None = None) -> list[Trial]:
    """
    Load the insertions of one or many bags.

    Parameters
    ----------
    paths : str, os.PathLike or list of them
        A bag (``.mcap`` file or rosbag2 folder) or a list of them.
    setup : mapping, optional
        ``{'entry_point': [x, y, z], 'axis': [ux, uy, uz], 'frame': ...}`` (m, any subset)
        overriding the metadata record (``source`` becomes ``'options'``).
    topics : mapping, optional
        ``{'pose': ..., 'twist': ..., 'wrench': ...}`` topic names (see
        :func:`choose_topics`).
    recover : bool, default False
        Read damaged bags in recover mode.
    position_unit : {None, 'm', 'mm'}, optional
        ``None`` (metres expected; millimetres are detected and refused), ``'m'`` or ``'mm'``
        (scale positions and twist by 1e-3).

    Returns
    -------
    list of Trial
        In bag order then insertion order (empty when a bag shows no insertion).

    Raises
    ------
    BagError
        Unreadable bag, missing topics, bad stamps, mixed time bases, mm poses.

    """
    if isinstance(paths, (str, bytes, os.PathLike)):
        paths = [paths]
    out = []
    for p in paths:
        trials, _ = _load_one(os.fspath(p), setup, topics, recover, position_unit)
        out.extend(trials)
    return out


def analyse_bag(path, setup=None, topics=None, recover=False, position_unit=None):
    """Return (trials, setup info) of one bag; the setup info is there even without trials."""
    return _load_one(os.fspath(path), setup, topics, recover, position_unit)
