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

A spec is validated first (:func:`validate_motion`, the schema is :data:`TOP_KEYS` and
:data:`INSERTION_KEYS`): unknown keys are refused with the nearest known one, a quantity must
be a finite number or a string with a unit of the right kind (``speed: '5 N'`` is refused),
signs and ranges are checked, and the message names the file, the key and the value.
"""

from __future__ import annotations

from dataclasses import dataclass
import difflib
import math
import os
import re

import numpy as np

from .units import to_si

LABELS = ('approach', 'insert', 'hold', 'retract', 'pause')

#: dimension exponents (length, time, force, mass, angle) of the unit symbols
_DIMS = {
    'm': (1, 0, 0, 0), 'mm': (1, 0, 0, 0), 'um': (1, 0, 0, 0), 'cm': (1, 0, 0, 0),
    's': (0, 1, 0, 0), 'ms': (0, 1, 0, 0), 'us': (0, 1, 0, 0), 'ns': (0, 1, 0, 0),
    'min': (0, 1, 0, 0), 'Hz': (0, -1, 0, 0),
    'N': (0, 0, 1, 0), 'mN': (0, 0, 1, 0), 'kN': (0, 0, 1, 0),
    'Pa': (-2, 0, 1, 0), 'kPa': (-2, 0, 1, 0), 'MPa': (-2, 0, 1, 0), 'GPa': (-2, 0, 1, 0),
    'J': (1, 0, 1, 0), 'kJ': (1, 0, 1, 0), 'mJ': (1, 0, 1, 0),
    'kg': (0, 0, 0, 1), 'g': (0, 0, 0, 1), 'rad': (0, 0, 0, 0), 'deg': (0, 0, 0, 0),
    '1': (0, 0, 0, 0),
}
_TOKEN = re.compile(r'\s*([A-Za-z1]+)(?:\^(-?\d+))?\s*')

#: kinds of quantity: (dimension, SI unit shown in messages, example)
KINDS = {
    'length': ((1, 0, 0, 0), 'm', "'20 mm'"),
    'speed': ((1, -1, 0, 0), 'm/s', "'100 mm/min'"),
    'time': ((0, 1, 0, 0), 's', "'2 s'"),
    'acceleration': ((1, -2, 0, 0), 'm/s^2', "'0.05 m/s^2'"),
    'frequency': ((0, -1, 0, 0), 'Hz', "'1000 Hz'"),
}

#: top-level keys: kind, lowest (exclusive when ``strict``), highest, default (``None``: needed)
TOP_KEYS = {
    'rate_hz': ('frequency', 1.0, False, 1.0e5, 1000.0),
    'accel': ('acceleration', 0.0, True, 100.0, 0.05),
    'approach': ('length', 0.0, False, 0.5, 0.002),
    'insertions': ('list', None, None, None, None),
    'repeats': ('count', 1, False, 10000, 1),
}
#: keys of one insertion (same layout as :data:`TOP_KEYS`)
INSERTION_KEYS = {
    'speed': ('speed', 0.0, True, 1.0, None),
    'depth': ('length', 0.0, True, 0.5, None),
    'hold': ('time', 0.0, False, 3600.0, 0.0),
    'retract_speed': ('speed', 0.0, True, 1.0, 'speed'),
    'pause': ('time', 0.0, False, 3600.0, 0.5),
}
#: largest number of samples a motion may have (memory: about 40 bytes per sample and array)
MAX_SAMPLES = 20_000_000


def unit_dimension(unit):
    """
    Return the dimension exponents (length, time, force, mass) of a unit expression.

    :raises ValueError: if a symbol is unknown
    """
    unit = (unit or '1').replace('·', '*').replace('²', '^2').replace('³', '^3')
    unit = unit.replace('µ', 'u')
    dim = [0, 0, 0, 0]
    sign = 1
    for part in re.split(r'([*/])', unit):
        if part == '*':
            continue
        if part == '/':
            sign = -1
            continue
        m = _TOKEN.fullmatch(part)
        if not m or m.group(1) not in _DIMS:
            raise ValueError(f'unknown unit {part.strip()!r} in {unit!r}')
        power = int(m.group(2) or 1) * sign
        dim = [d + power * e for d, e in zip(dim, _DIMS[m.group(1)])]
        sign = 1
    return tuple(dim)


def quantity(value, unit_hint='', where='value'):
    """
    Return ``value`` in SI: numbers as given, strings like ``'25 mm'`` converted.

    :param unit_hint: a kind of :data:`KINDS` (``'speed'``, ``'length'``, ...): the unit of a
        string must then be of that kind
    :param where: what the value is, named in the error message
    :raises ValueError: not a number, an unknown unit, a unit of the wrong kind, not finite
    """
    kind = KINDS.get(unit_hint)
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise ValueError(f'{where} = {value!r}: expected a number'
                         + (f' ({kind[1]}) or a quantity like {kind[2]}' if kind else ''))
    if isinstance(value, str):
        parts = value.split(None, 1)
        try:
            num = float(parts[0]) if parts else float('nan')
        except ValueError:
            num = None
        if num is None or not parts:
            raise ValueError(f'{where} = {value!r}: expected a number'
                             + (f' ({kind[1]}) or a quantity like {kind[2]}' if kind else ''))
        if len(parts) > 1:
            try:
                dim = unit_dimension(parts[1])
            except ValueError as exc:
                raise ValueError(f'{where} = {value!r}: {exc}') from None
            if kind and dim != kind[0]:
                raise ValueError(f'{where} = {value!r}: {parts[1]!r} is not a unit of '
                                 f'{unit_hint} (expected e.g. {kind[2]}, SI {kind[1]})')
            num = float(to_si(num, parts[1]))
    else:
        num = float(value)
    if not math.isfinite(num):
        raise ValueError(f'{where} = {value!r}: not a finite number')
    return num


def _suggest(key, known):
    near = difflib.get_close_matches(str(key), list(known), n=1, cutoff=0.6)
    return f' (did you mean {near[0]!r}?)' if near else ''


def _checked(mapping, schema, where, resolved=None):
    """Return the SI values of ``mapping`` by ``schema`` (defaults filled); raise on a problem."""
    for key in mapping:
        if key not in schema:
            raise ValueError(f'{where}: unknown key {key!r}{_suggest(key, schema)}; keys: '
                             f'{", ".join(schema)}')
    out = {}
    for key, (kind, low, strict, high, default) in schema.items():
        if kind == 'list':
            continue
        name = f'{where}: {key}'
        if key not in mapping or mapping[key] is None:
            if default is None:
                raise ValueError(f'{name} is missing (it has no default)')
            out[key] = out[default] if isinstance(default, str) else default
            continue
        value = mapping[key]
        if kind == 'count':
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f'{name} = {value!r}: expected a whole number')
            num = value
        else:
            num = quantity(value, kind, name)
        unit = KINDS[kind][1] if kind in KINDS else ''
        if (num <= low) if strict else (num < low):
            raise ValueError(f'{name} = {value!r}: must be {">" if strict else ">="} {low:g}'
                             f'{" " + unit if unit else ""}'
                             + (' (the direction is implied)' if key == 'retract_speed' else ''))
        if num > high:
            raise ValueError(f'{name} = {value!r}: more than {high:g}{" " + unit if unit else ""}'
                             ' is implausible for an insertion rig')
        out[key] = num
    return out


def validate_motion(spec: dict, source: str = 'motion') -> dict:
    """
    Return the motion ``spec`` checked and in SI.

    ``{rate_hz, accel, approach, repeats, insertions: [{speed, depth, hold, retract_speed,
    pause}]}`` (floats, s, m, m/s, m/s^2, Hz).

    Parameters
    ----------
    spec : dict
        The motion mapping (values as numbers in SI or strings with units).
    source : str, default 'motion'
        The file name, for the messages.

    Returns
    -------
    dict
        The spec with every key, values in SI (floats, s, m, m/s, m/s^2, Hz).

    Raises
    ------
    ValueError
        Naming the file, the key and the value of the first problem.

    """
    if not isinstance(spec, dict):
        raise ValueError(f'{source}: a motion file is a mapping with keys '
                         f'{", ".join(TOP_KEYS)}, not a {type(spec).__name__}')
    top = _checked(spec, TOP_KEYS, source)
    items = spec.get('insertions')
    if items is None:
        raise ValueError(f'{source}: insertions is missing: give a list of insertions like '
                         "[{speed: '100 mm/min', depth: '20 mm'}]")
    if not isinstance(items, list):
        raise ValueError(f'{source}: insertions = {items!r}: expected a list of insertions '
                         "like [{speed: '100 mm/min', depth: '20 mm'}]")
    if not items:
        raise ValueError(f'{source}: insertions is empty: at least one insertion is needed')
    checked = []
    for k, item in enumerate(items):
        where = f'{source}: insertions[{k}]'
        if not isinstance(item, dict):
            raise ValueError(f'{where} = {item!r}: expected a mapping with keys '
                             f'{", ".join(INSERTION_KEYS)}')
        checked.append(_checked(item, INSERTION_KEYS, where))
    top['insertions'] = checked
    total = 0.0
    for it in checked:
        d = it['depth'] + top['approach']
        total += (_move_duration(d, it['speed'], top['accel'])
                  + _move_duration(d, it['retract_speed'], top['accel'])
                  + it['hold'] + it['pause'])
    total *= top['repeats']
    n = total * top['rate_hz']
    if n > MAX_SAMPLES:
        raise ValueError(f'{source}: the motion lasts {total:.4g} s at {top["rate_hz"]:g} Hz: '
                         f'{n:.3g} samples, more than {MAX_SAMPLES:.3g}; lower rate_hz, '
                         'repeats or hold, or raise the speeds')
    return top


def _move_duration(d, vmax, accel):
    """Return the duration, s, of a trapezoidal move of length ``d`` (see _move_profile)."""
    ta = vmax / accel
    if accel * ta * ta >= d:
        return 2.0 * math.sqrt(d / accel)
    return 2.0 * ta + (d - accel * ta * ta) / vmax


def load_motion(path: str | os.PathLike[str]) -> tuple[dict, dict]:
    """
    Read and validate a motion YAML file; return ``(raw mapping, SI spec)``.

    Parameters
    ----------
    path : str or os.PathLike
        The motion YAML file.

    Returns
    -------
    raw : dict
        The mapping as read.
    spec : dict
        :func:`validate_motion` of it, SI.

    Raises
    ------
    ValueError
        Unreadable file, YAML syntax error (line and column), or a problem found by
        :func:`validate_motion`.

    """
    import yaml
    try:
        with open(path, encoding='utf-8') as fh:
            raw = yaml.safe_load(fh)
    except FileNotFoundError:
        raise ValueError(f'{path}: no such motion file') from None
    except IsADirectoryError:
        raise ValueError(f'{path}: is a folder, not a motion file') from None
    except UnicodeDecodeError:
        raise ValueError(f'{path}: not a text (UTF-8) file') from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f' (line {mark.line + 1}, column {mark.column + 1})' if mark else ''
        problem = getattr(exc, 'problem', None) or str(exc).splitlines()[0]
        raise ValueError(f'{path}: not valid YAML{where}: {problem}') from None
    if raw is None:
        raise ValueError(f'{path}: the motion file is empty')
    return raw, validate_motion(raw, str(path))


@dataclass
class Motion:
    """
    A sampled motion: times (s), depth (m), speed (m/s), insertion index and label code.

    Attributes
    ----------
    t : numpy.ndarray
        Sample times, s.
    x : numpy.ndarray
        Depth, m.
    v : numpy.ndarray
        Speed, m/s.
    insertion : numpy.ndarray
        Insertion index of each sample (int32).
    label : numpy.ndarray
        Label code of each sample (int8, index into ``LABELS``).

    """

    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    insertion: np.ndarray
    label: np.ndarray

    @property
    def n_insertions(self) -> int:
        """The number of insertions."""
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


def build_motion(spec: dict) -> Motion:
    """
    Sample the motion ``spec`` (see module docstring) and return a :class:`Motion`.

    Parameters
    ----------
    spec : dict
        The motion mapping (as for :func:`validate_motion`).

    Returns
    -------
    Motion
        The sampled motion, at ``rate_hz``.

    Raises
    ------
    ValueError
        When :func:`validate_motion` finds a problem.

    """
    spec = validate_motion(spec)
    rate = spec['rate_hz']
    accel = spec['accel']
    approach = spec['approach']
    items = spec['insertions'] * spec['repeats']
    pieces = []   # (duration, x_start, sign, pos, vel, label, insertion)
    for k, item in enumerate(items):
        speed = item['speed']
        depth = item['depth']
        rspeed = item['retract_speed']
        hold = item['hold']
        pause = item['pause']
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
