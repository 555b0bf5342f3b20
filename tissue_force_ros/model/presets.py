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
Published parameter sets, kept in the papers' own numbers and units.

Each value is stored as published with its unit and its source in the paper, and becomes SI only
through :func:`units.to_si` / :func:`units.poly_to_si`. ``load_preset(name)`` returns
``(model_name, params)``; the six puncture cases of paper 001 live in :mod:`.layered`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .three_phase import ThreePhaseParams
from .units import poly_to_si, to_si

if TYPE_CHECKING:
    from .layered import LayeredParams

PAPER_000 = ('Sadeghnejad et al., Phenomenological tissue fracture modeling for an ESSS '
             'training system, Med. Eng. Phys. 2019, doi:10.1016/j.medengphy.2019.02.004')

# sheep coronal orbital floor (COF), paper 000 section 4. Polynomial entries are
# (coeffs, y unit, x unit, power of x multiplying coeffs[0], source).
SHEEP_COF_2019 = {
    'fs_coeffs': ([8.766, 2.087, 0.008], 'N', 'mm', 1,
                  'sec. 4.1: f_s(x) = 0.008x^3 + 2.087x^2 + 8.766x (x in mm, N)'),
    'K1': (63.62, 'N/mm', 'sec. 4.1: K1 = 63.62 (unit not printed; N/mm makes K1 v tau_s a '
           'force of a few N, consistent with Fig. 7)'),
    'tau_s': (0.021, 's', 'sec. 4.1 and Table 1: average relaxation time 0.021 s'),
    'xf_coeffs': ([19.21, -0.0575, 0.0001], 'mm', 'mm/min', 0,
                  'eq. 27: X_f(v) = 0.0001v^2 - 0.0575v + 19.21'),
    'ff_coeffs': ([697.1, -1.176, 0.001], 'N', 'mm/min', 0,
                  'eq. 28: F_f = G(v) = 0.001v^2 - 1.176v + 697.1'),
    'cut_slope_coeffs': ([-79.313, 0.0485, 0.0101, -7e-5, 1e-7], 'N/mm', 'mm/min', 0,
                         'eq. 30: a4 = 1e-7, a3 = -7e-5, a2 = 0.0101, a1 = 0.0485, '
                         'a0 = -79.313'),
    'f_floor': (0.0, 'N', 'not in the paper: the front force never goes below 0 N'),
    'delta_back': (1.0, 'mm', 'not in the paper: unloading over 1 mm, a quarter of the '
                   '4 mm curette tip diameter'),
}

# Table 3 of paper 000: speeds (mm/min) -> three peak forces (N), mean, SD.
TABLE3_PEAK_FORCES = {
    10: ((709.4802, 624.3657, 750.6521), 694.8327, 52.58),
    70: ((594.8245, 572.9675, 621.3456), 596.3792, 19.78),
    100: ((579.6931, 498.3215, 609.5362), 562.5169, 46.99),
    150: ((534.6637, 502.7694, 564.6531), 534.0385, 25.27),
    250: ((490.5058, 421.6532, 512.321), 474.8267, 38.64),
    500: ((359.0062, 346.3388, 378.4221), 361.2557, 13.19),
}
TABLE3_SPEED_RANGE_MM_MIN = (10.0, 500.0)


def _convert(entry):
    if len(entry) == 5:
        coeffs, y_unit, x_unit, first_power, _ = entry
        return poly_to_si(coeffs, y_unit, x_unit, first_power)
    value, unit, _ = entry
    return float(to_si(value, unit))


def sheep_cof_2019() -> ThreePhaseParams:
    """
    Return the published three-phase parameters of paper 000 in SI.

    Returns
    -------
    ThreePhaseParams
        The sheep set, converted from the paper's units.

    """
    return ThreePhaseParams(**{name: _convert(e) for name, e in SHEEP_COF_2019.items()})


THREE_PHASE_PRESETS = {'sheep_cof_2019': sheep_cof_2019}

#: every effect of the library switched on at a value of the size it has in a needle
#: insertion with ``sheep_cof_2019`` (SI; what the speed benchmark and tests run "all nine")
ALL_EFFECTS_SHEEP = {
    'shaft_friction': {'c_f': 3000.0}, 'slow_relaxation': {'K2': 2e4, 'tau2': 0.8},
    'secondary_fracture': {'dF': 40.0, 'w': 1.5e-3, 'x2': 0.019},
    'sensor_bias_drift': {'b0': 1.5, 'b1': 0.05}, 'sensor_delay': {'delay': 0.012},
    'tool_inertia': {'m': 0.4}, 'contact_offset': {'x0': 4e-4},
    'tissue_motion': {'A': 3e-4, 'f': 0.3}, 'tool_compliance': {'k_t': 2e5},
}


def _layered():
    try:
        from .layered import LAYERED_PRESETS, layered_preset
    except ImportError:  # pragma: no cover - layered model not built
        return (), None
    return LAYERED_PRESETS, layered_preset


def preset_names() -> list[str]:
    """
    Return every preset name, three-phase first.

    Returns
    -------
    list of str
        The three-phase presets, then the layered ones.

    """
    return list(THREE_PHASE_PRESETS) + list(_layered()[0])


def load_preset(name: str) -> tuple[str, ThreePhaseParams | LayeredParams]:
    """
    Return ``(model_name, params)`` of preset ``name``.

    Parameters
    ----------
    name : str
        One of :func:`preset_names`.

    Returns
    -------
    model_name : str
        ``'three_phase'`` or ``'layered'``.
    params : ThreePhaseParams or LayeredParams
        The preset's parameters, SI.

    Raises
    ------
    ValueError
        If no preset has that name.

    """
    if name in THREE_PHASE_PRESETS:
        return 'three_phase', THREE_PHASE_PRESETS[name]()
    LAYERED_PRESETS, layered_preset = _layered()
    if name in LAYERED_PRESETS:
        return 'layered', layered_preset(name)
    raise ValueError(f'unknown preset {name!r}; known: '
                     f'{", ".join(list(THREE_PHASE_PRESETS) + list(LAYERED_PRESETS))}')
