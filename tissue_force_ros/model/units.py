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
Unit conversion: the one place where the papers' units become SI.

The papers publish mm, mm/min, kPa, MPa/mm and kJ/m²; every interface of the package is SI
(REP 103). ``to_si`` parses a unit expression such as ``'N/mm^2'``, ``'MPa/mm'``, ``'kJ/m^2'`` or
``'mm/min'`` into its SI factor; ``poly_to_si`` converts the coefficients of a published
polynomial ``y = sum c_k x^k`` given the units of ``y`` and ``x``.
"""

from __future__ import annotations

import re

from numpy.typing import ArrayLike

# SI factor of each base symbol.
_BASE = {
    'm': 1.0, 'mm': 1e-3, 'um': 1e-6, 'cm': 1e-2,
    's': 1.0, 'ms': 1e-3, 'us': 1e-6, 'ns': 1e-9, 'min': 60.0,
    'N': 1.0, 'mN': 1e-3, 'kN': 1e3,
    'Pa': 1.0, 'kPa': 1e3, 'MPa': 1e6, 'GPa': 1e9,
    'J': 1.0, 'kJ': 1e3, 'mJ': 1e-3,
    'kg': 1.0, 'g': 1e-3,
    'rad': 1.0, 'deg': 3.141592653589793 / 180.0,
    'Hz': 1.0,
    '1': 1.0,
}

_TOKEN = re.compile(r'\s*([A-Za-z1]+)(?:\^(-?\d+))?\s*')


def to_si(value: ArrayLike, unit: str) -> ArrayLike:
    """
    Return ``value`` given in ``unit`` converted to SI.

    ``unit`` is a product/quotient of base symbols with optional integer powers, e.g.
    ``'N/mm^2'``, ``'N*s/m'``, ``'MPa/mm'``, ``'kJ/m^2'``; ``''`` or ``'1'`` is dimensionless.
    Works on floats and numpy arrays alike.

    Parameters
    ----------
    value : float or numpy.ndarray
        The value(s), in ``unit``.
    unit : str
        The unit expression.

    Returns
    -------
    float or numpy.ndarray
        ``value`` times the SI factor of ``unit``.

    Raises
    ------
    ValueError
        If a symbol is unknown.

    """
    return value * si_factor(unit)


def si_factor(unit: str | None) -> float:
    """
    Return the SI factor of a unit expression (see :func:`to_si`).

    Parameters
    ----------
    unit : str or None
        The unit expression (``None`` or ``''``: dimensionless).

    Returns
    -------
    float
        The factor that converts a value in ``unit`` to SI.

    Raises
    ------
    ValueError
        If a symbol is unknown.

    """
    unit = (unit or '1').replace('·', '*').replace('²', '^2').replace('³', '^3')
    unit = unit.replace('µ', 'u').replace('N.m', 'N*m').replace('N.mm', 'N*mm')
    factor = 1.0
    sign = 1  # a '/' divides by the next symbol only
    for part in re.split(r'([*/])', unit):
        if part == '*':
            continue
        if part == '/':
            sign = -1
            continue
        m = _TOKEN.fullmatch(part)
        if not m or m.group(1) not in _BASE:
            raise ValueError(f'unknown unit {part.strip()!r} in {unit!r}')
        power = int(m.group(2) or 1)
        factor *= _BASE[m.group(1)] ** (sign * power)
        sign = 1
    return factor


def poly_to_si(coeffs: ArrayLike, y_unit: str, x_unit: str,
               first_power: int = 0) -> list[float]:
    """
    Convert the coefficients of a published polynomial ``y = sum_k c_k x^(k + first_power)``.

    ``coeffs[k]`` multiplies ``x^(k + first_power)``; ``y`` is published in ``y_unit`` and ``x``
    in ``x_unit``; the SI coefficient of ``x^n`` is ``c * f_y / f_x^n``. Example: eq. 27 of
    paper 000, ``X_f`` in mm with ``v`` in mm/min (``first_power=0``), or ``f_s(x)`` in N with
    ``x`` in mm starting at ``x^1`` (``first_power=1``).

    Parameters
    ----------
    coeffs : sequence of float
        The published coefficients, ``coeffs[k]`` of ``x^(k + first_power)``.
    y_unit : str
        Unit ``y`` is published in.
    x_unit : str
        Unit ``x`` is published in.
    first_power : int, default 0
        Power of ``x`` that ``coeffs[0]`` multiplies.

    Returns
    -------
    list of float
        The SI coefficients, in the same order.

    Raises
    ------
    ValueError
        If a unit symbol is unknown.

    """
    fy = si_factor(y_unit)
    fx = si_factor(x_unit)
    return [float(c) * fy / fx ** (k + first_power) for k, c in enumerate(coeffs)]
