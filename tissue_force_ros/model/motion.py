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
Insertion motions as a rig would drive them: approach, insert, hold, retract, repeat.

A motion is a mapping (the ``--motion`` YAML of ``simulate``); numbers are SI, and a string
``'100 mm/min'`` or ``'25 mm'`` is converted through :func:`units.to_si`::

    rate_hz: 1000            # sample rate, Hz
    accel: 0.05              # m/s^2, acceleration limit of the stage (trapezoidal profiles)
    approach: 0.002          # m of free space above the surface at the start and end
    insertions:              # one entry per insertion (each at a fresh site by default)
      - {speed: '100 mm/min', depth: '20 mm', hold: 2.0, retract_speed: '100 mm/min',
         pause: 0.5}
    repeats: 1               # the list is run this many times

``build_motion(spec)`` returns a :class:`Motion` with ``t`` (s), ``x`` (m, depth along the
axis), ``v`` (m/s, exact), the insertion index and the motion label of every sample.
"""

from dataclasses import dataclass

import numpy as np

from .units import to_si

LABELS = ('approach', 'insert', 'hold', 'retract', 'pause')


def quantity(value, unit_hint=''):
    """Return ``value`` in SI: numbers as given, strings like ``'25 mm'`` converted."""
    if isinstance(value, str):
        parts = value.split(None, 1)
        num = float(parts[0])
        return float(to_si(num, parts[1])) if len(parts) > 1 else num
    return float(value)


@dataclass
class Motion:
    """A sampled motion: times (s), depth (m), speed (m/s), insertion index and label code."""

    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    insertion: np.ndarray
    label: np.ndarray

    @property
    def n_insertions(self):
        """Return the number of insertions."""
        return int(self.insertion.max()) + 1 if self.insertion.size else 0


def _move_profile(d, vmax, accel):
    """Return (duration, position(t), speed(t)) of a trapezoidal move of length d >= 0."""
    if d <= 0 or vmax <= 0:
        return 0.0, (lambda tau: np.zeros_like(tau)), (lambda tau: np.zeros_like(tau))
    ta = vmax / accel
    if accel * ta * ta >= d:       # triangular profile
        ta = np.sqrt(d / accel)
        vmax = accel * ta
    tc = (d - accel * ta * ta) / vmax
    total = 2 * ta + tc

    def pos(tau):
        tau = np.clip(tau, 0.0, total)
        p1 = 0.5 * accel * tau ** 2
        p2 = 0.5 * accel * ta ** 2 + vmax * (tau - ta)
        td = total - tau
        p3 = d - 0.5 * accel * td ** 2
        return np.where(tau < ta, p1, np.where(tau < ta + tc, p2, p3))

    def vel(tau):
        tau = np.clip(tau, 0.0, total)
        return np.where(tau < ta, accel * tau,
                        np.where(tau < ta + tc, vmax, accel * np.maximum(total - tau, 0.0)))

    return total, pos, vel


def build_motion(spec):
    """Sample the motion ``spec`` (see module docstring) and return a :class:`Motion`."""
    rate = quantity(spec.get('rate_hz', 1000.0))
    accel = quantity(spec.get('accel', 0.05))
    approach = quantity(spec.get('approach', 0.002))
    items = list(spec.get('insertions') or [])
    if not items:
        raise ValueError('motion: at least one entry under insertions is needed')
    if rate <= 0 or accel <= 0 or approach < 0:
        raise ValueError('motion: rate_hz and accel must be > 0 and approach >= 0')
    items = items * int(spec.get('repeats', 1))
    pieces = []   # (duration, x_start, sign, pos, vel, label, insertion)
    for k, item in enumerate(items):
        speed = quantity(item['speed'])
        depth = quantity(item['depth'])
        if speed <= 0 or depth <= 0:
            raise ValueError(f'motion insertion {k}: speed and depth must be > 0')
        rspeed = quantity(item.get('retract_speed', speed))
        hold = quantity(item.get('hold', 0.0))
        pause = quantity(item.get('pause', 0.5))
        start = -approach
        # approach at the insertion speed up to the surface is part of the same move
        dur, pos, vel = _move_profile(depth + approach, speed, accel)
        pieces.append((dur, start, 1.0, pos, vel, 'insert', k))
        if hold > 0:
            pieces.append((hold, depth, 0.0, None, None, 'hold', k))
        dur, pos, vel = _move_profile(depth + approach, rspeed, accel)
        pieces.append((dur, depth, -1.0, pos, vel, 'retract', k))
        if pause > 0:
            pieces.append((pause, start, 0.0, None, None, 'pause', k))
    total = sum(p[0] for p in pieces)
    n = int(np.floor(total * rate)) + 1
    t = np.arange(n) / rate
    x = np.empty(n)
    v = np.empty(n)
    ins = np.empty(n, dtype=np.int32)
    lab = np.empty(n, dtype=np.int8)
    t0 = 0.0
    for i, (dur, x0, sign, pos, vel, label, k) in enumerate(pieces):
        last = i == len(pieces) - 1
        m = (t >= t0) & ((t < t0 + dur) | last)
        tau = t[m] - t0
        if pos is None:
            x[m] = x0
            v[m] = 0.0
        else:
            x[m] = x0 + sign * pos(tau)
            v[m] = sign * vel(tau)
        ins[m] = k
        lab[m] = LABELS.index(label)
        t0 += dur
    lab[(x <= 0) & (lab == LABELS.index('insert'))] = LABELS.index('approach')
    return Motion(t, x, v, ins, lab)
