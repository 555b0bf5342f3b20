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
Consistency facts of a parameter set, in words (SPEC sections 2 and 3; ``check-params``).

``check(model_name, params, effects, speed_range)`` returns a :class:`ConsistencyReport` with
``facts`` (sentences a researcher should know, e.g. that the published set of paper 000 is not
self-consistent) and ``violations`` (unphysical values: each names the rule broken and the
value). A set with violations must not be used by the force node.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import TYPE_CHECKING

import numpy as np

from .presets import TABLE3_PEAK_FORCES, TABLE3_SPEED_RANGE_MM_MIN
from .units import si_factor

if TYPE_CHECKING:
    from .effects import Effects
    from .layered import LayeredParams
    from .three_phase import ThreePhaseParams

MM_MIN = si_factor('mm/min')


@dataclass
class ConsistencyReport:
    """
    Facts (sentences) and violations (broken rules with values) of a parameter set.

    Attributes
    ----------
    facts : list of str
        Sentences a researcher should know about the set.
    violations : list of str
        Unphysical values, each naming the rule broken and the value.

    """

    facts: list = field(default_factory=list)
    violations: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """True when no rule is broken."""
        return not self.violations

    def text(self) -> str:
        """
        Return the report as plain text.

        Returns
        -------
        str
            The facts, then the violations (or that no rule is broken), one per line.

        """
        lines = ['Consistency facts:'] + [f'  - {f}' for f in self.facts]
        if self.violations:
            lines += ['REJECTED, unphysical parameters:'] + [f'  - {v}' for v in self.violations]
        else:
            lines += ['No physical rule is broken.']
        return '\n'.join(lines)


def default_speed_range() -> tuple[float, float]:
    """
    Return the speed range of paper 000's experiments (10-500 mm/min) in m/s.

    Returns
    -------
    tuple of float
        ``(lowest, highest)`` speed, m/s.

    """
    lo, hi = TABLE3_SPEED_RANGE_MM_MIN
    return lo * MM_MIN, hi * MM_MIN


def passive_slope(p, f_c, advance=0.0):
    """
    Return the steepest cutting slope, N/m, at which an advance stays passive.

    Behind the front the tissue unloads over ``delta_back``, so a front force ``F_c`` stores
    ``F_c delta_back / 2``. An advance ``L`` (m) from ``f_c`` (N) at slope ``a`` puts in
    ``f_c L + a L^2 / 2`` and stores ``a L delta_back / 2`` more: the cut dissipates (>= 0)
    only while ``a (delta_back - L) <= 2 f_c``. (inf for advances of ``delta_back`` or more.)
    """
    room = p.delta_back - advance
    return 2.0 * f_c / room if room > 0 else math.inf


def _passive_limit(p, hi, factor=4.0, n=3001):
    """
    Return a sentence on the speed past the range that breaks the passive slope, or None.

    The speed past the range (up to ``factor`` times ``hi``) from which the extrapolated cutting
    slope breaks :func:`passive_slope` at the floor force.
    """
    grid = np.linspace(hi, factor * hi, n)
    bad = np.flatnonzero(p.cut_slope(grid) > passive_slope(p, p.f_floor))
    if bad.size == 0 or bad[0] == 0:
        return None
    v = grid[bad[0]]
    return (f'Past {hi / MM_MIN:.4g} mm/min the speed polynomials are extrapolated: from '
            f'{v / MM_MIN:.4g} mm/min on the cutting slope a(v) exceeds 2 F_floor / delta_back '
            f'= {passive_slope(p, p.f_floor) / 1e3:.4g} N/mm (at {factor * hi / MM_MIN:.4g} '
            f'mm/min it is {p.cut_slope(factor * hi) / 1e3:.4g} N/mm), so a short advance from '
            'the floor force stores more in the unloading behind the front than it put in (not '
            'passive; an advance L from F_c stays passive while a (delta_back - L) <= 2 F_c); '
            'use the set inside its speed range.')


def three_phase_facts(p: ThreePhaseParams, speed_range: tuple[float, float] | None = None,
                      compare_table3: bool = True) -> ConsistencyReport:
    """
    Return the :class:`ConsistencyReport` of three-phase parameters ``p``.

    Parameters
    ----------
    p : ThreePhaseParams
        The parameters, SI.
    speed_range : tuple of float, optional
        ``(lowest, highest)`` insertion speed, m/s, over which the laws are checked; default
        :func:`default_speed_range`.
    compare_table3 : bool, default True
        Add how far ``G(v)`` lies from paper 000's Table 3 mean peak forces.

    Returns
    -------
    ConsistencyReport
        The facts and violations.

    """
    rep = ConsistencyReport(violations=list(p.validate()))
    lo, hi = speed_range or default_speed_range()
    grid = np.linspace(lo, hi, 491)
    xf = p.x_fracture(grid)
    g = p.f_fracture(grid)
    if np.any(xf <= 0):
        bad = grid[np.argmin(xf)]
        rep.violations.append(
            f'X_f(v) <= 0 inside the speed range: X_f({bad / MM_MIN:.4g} mm/min) = '
            f'{p.x_fracture(bad) * 1e3:.4g} mm; fracture would happen at or before contact')
    if np.any(g <= 0):
        bad = grid[np.argmin(g)]
        rep.violations.append(f'G(v) <= 0 inside the speed range: G({bad / MM_MIN:.4g} mm/min) = '
                              f'{p.f_fracture(bad):.4g} N')
    h0, h1, h2 = p.xf_coeffs
    if h2 > 0 and -h1 / (2 * h2) > 0:
        vmin = -h1 / (2 * h2)
        rep.facts.append(f'X_f(v) has its minimum {p.x_fracture(vmin) * 1e3:.4g} mm at '
                         f'v = {vmin / MM_MIN:.4g} mm/min ({vmin * 1e3:.4g} mm/s); faster or '
                         'slower insertions fracture deeper.')
    else:
        rep.facts.append(f'X_f(v) goes from {xf[0] * 1e3:.4g} mm at {lo / MM_MIN:.4g} mm/min to '
                         f'{xf[-1] * 1e3:.4g} mm at {hi / MM_MIN:.4g} mm/min.')
    # continuity of the force at fracture: F_S(X_f) (+ F_D) against G
    for v in sorted({lo, 10 * MM_MIN, 100 * MM_MIN, 250 * MM_MIN, hi}):
        if not lo <= v <= hi:
            continue
        x = p.x_fracture(v)
        if x <= 0:
            continue
        fs = p.f_static(x)
        fd = p.f_deformation_constant_speed(x, v) - fs if p.tau_s > 0 else 0.0
        gv = p.f_fracture(v)
        rel = (fs - gv) / gv if gv else float('inf')
        rep.facts.append(
            f'At {v / MM_MIN:.4g} mm/min: F_S(X_f) = {fs:.4g} N vs G(v) = {gv:.4g} N '
            f'({rel * 100:+.0f} %); with the viscous part K1 v tau_s (1 - e^(-x/(v tau_s))) = '
            f'{fd:.3g} N the force jumps by {gv - fs - fd:+.4g} N at fracture.')
    rels = (p.f_static(xf) - g) / g
    if np.max(np.abs(rels)) > 0.05:
        rep.facts.append(
            'The set is not self-consistent: the deformation force at X_f(v) and the fracture '
            f'force G(v) differ by {rels.min() * 100:+.0f} % to {rels.max() * 100:+.0f} % over '
            f'{lo / MM_MIN:.4g}-{hi / MM_MIN:.4g} mm/min, so the force jumps at fracture.')
    a = p.cut_slope(grid)
    if np.all(a < 0):
        length = (g - p.f_floor) / -a
        rep.facts.append(f'The cutting slope a(v) is negative over the whole range '
                         f'({a.min() / 1e3:.4g} to {a.max() / 1e3:.4g} N/mm): the front force '
                         f'falls to the floor {p.f_floor:.3g} N within '
                         f'{length.min() * 1e3:.3g}-{length.max() * 1e3:.3g} mm of cutting.')
    else:
        rep.facts.append(f'The cutting slope a(v) spans {a.min() / 1e3:.4g} to '
                         f'{a.max() / 1e3:.4g} N/mm over the range.')
    passive = _passive_limit(p, hi)
    if passive is not None:
        rep.facts.append(passive)
    visc = p.K1 * hi * max(p.tau_s, 0.0)
    rep.facts.append(f'The Maxwell branch saturates at K1 v tau_s = {visc:.3g} N at '
                     f'{hi / MM_MIN:.4g} mm/min (relaxation time {p.tau_s * 1e3:.3g} ms).')
    back = 0.5 * g.max() * p.delta_back
    rep.facts.append(f'Unloading behind the front returns at most F_c delta_back / 2 = '
                     f'{back:.3g} J (delta_back = {p.delta_back * 1e3:.3g} mm).')
    if compare_table3:
        worst = 0.0
        for vmm, (_, mean, sd) in TABLE3_PEAK_FORCES.items():
            worst = max(worst, abs(p.f_fracture(vmm * MM_MIN) - mean) / sd)
        rep.facts.append(f'G(v) lies within {worst:.2f} standard deviations of every Table 3 '
                         'mean peak force of paper 000 (10-500 mm/min).')
    return rep


def check(model_name: str, params: ThreePhaseParams | LayeredParams,
          effects: Effects | None = None,
          speed_range: tuple[float, float] | None = None) -> ConsistencyReport:
    """
    Return the :class:`ConsistencyReport` of any model's parameters (and effects).

    Parameters
    ----------
    model_name : str
        ``'three_phase'`` or ``'layered'``.
    params : ThreePhaseParams or LayeredParams
        The model's parameters, SI.
    effects : Effects, optional
        Enabled effects, whose values are checked too.
    speed_range : tuple of float, optional
        ``(lowest, highest)`` speed, m/s, for the three-phase checks (see
        :func:`three_phase_facts`).

    Returns
    -------
    ConsistencyReport
        The facts and violations.

    """
    if model_name == 'three_phase':
        rep = three_phase_facts(params, speed_range)
    else:
        rep = ConsistencyReport(violations=list(params.validate()))
        rep.facts.extend(params.consistency_facts())
    if effects is not None and len(effects):
        rep.violations.extend(effects.validate(getattr(params, 'tau_s', None)))
        rep.facts.append('Effects in use: ' + ', '.join(effects) + '.')
    return rep
