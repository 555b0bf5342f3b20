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
The six puncture cases of paper 001 (Tables 1-2), in the paper's numbers and units.

Every value is kept as published, with its unit and where it is printed in the paper, and
becomes SI only through :func:`units.to_si` (:func:`preset_si`). ``CASES`` lists the case names
in the paper's order; :func:`tissue_force_ros.model.layered.layered_preset` builds the
:class:`~tissue_force_ros.model.layered.LayeredParams` of a case.
"""

from .units import to_si

PAPER_001 = ('Feasibility of Extracting Tissues Material Properties via Cohesive Elements: '
             'A Finite Element Approach to Probe Insertion Procedures in non-Invasive Spine '
             'Surgeries (paper 001 of ../shared/seeds)')

CASES = ('L1-L2-L', 'L1-L2-R', 'L2-L3-L', 'L2-L3-R', 'L3-L4-L', 'L3-L4-R')

LAYER_NAMES = ('latissimus dorsi', 'iliocostalis', 'longissimus', 'multifidus')

_GEOMETRY_SRC = ('Methodology, Finite Element Model: "Latissimus dorsi starts at 0 and ends at '
                 '16 mm, Iliocostalis starts at 17 and ends at 22 mm, Longissimus starts at 23 '
                 'and ends at 30 mm, and Multifidus extends from 31 mm to the very ends" of the '
                 '"50 mm depth", "with a 1mm fascial layer between"')
_TOOL_SRC = ('Methodology, Finite Element Model: "The tool conceived a 0.5 mm rounded tip, with a '
             'minor and major diameter of 1 and 4 mm, respectively, over a 7 mm length"')

# Geometry shared by the six cases: (values, unit, source).
GEOMETRY = {
    'layer_tops': ((0.0, 17.0, 23.0, 31.0), 'mm', _GEOMETRY_SRC),
    'layer_bottoms': ((16.0, 22.0, 30.0, 50.0), 'mm', _GEOMETRY_SRC),
    'interface_depths': ((16.0, 22.0, 30.0), 'mm',
                         _GEOMETRY_SRC + ' (the fascia between two muscles starts at the upper '
                         "muscle's bottom)"),
    'interface_thickness': ((1.0, 1.0, 1.0), 'mm',
                            'Discussion: "thin layers of fascia (1 mm) were placed in between the '
                            'muscle layers"'),
}

# Tool and contact: (value, unit, source).
TOOL = {
    'tool_tip_radius': (0.5, 'mm', _TOOL_SRC + ' (read as the nose radius; it equals the minor '
                        'radius, so the nose is a hemisphere)'),
    'tool_minor_diameter': (1.0, 'mm', _TOOL_SRC),
    'tool_major_diameter': (4.0, 'mm', _TOOL_SRC),
    'tool_taper_length': (7.0, 'mm', _TOOL_SRC),
    'friction_coefficient': (0.3, '1', 'Methodology, Finite Element Model: "a frictional '
                             'contact, of 0.3 friction coefficient derived from bone-muscle '
                             'interaction"'),
}

# Not in the paper: (value, unit, reason).
MODEL_CHOICES = {
    'v_eps': (0.1, 'mm/s', 'not in the paper: tanh smoothing speed of the friction sign, a fifth '
              'of the 0.5 mm/s probe speed (tanh(5) = 0.9999, so friction is fully developed '
              'at the test speed)'),
    'delta_back': (1.0, 'mm', 'not in the paper: the front terms unload over 1 mm, the minor '
                   'diameter of the probe'),
}

# Experiment (Methodology, Experimental Case-Studies): (value, unit, source).
EXPERIMENT = {
    'probe_speed': (0.5, 'mm/s', 'Methodology, Experimental Case-Studies: "The probe was '
                    'inserted at a constant 0.5 mm/s axial speed"'),
    'force_cutoff': (70.0, 'N', 'Methodology, Experimental Case-Studies: "The overall '
                     'penetration cut-off was set to 40 mm displacement and 70 N axial force"'),
    'depth_cutoff': (40.0, 'mm', 'Methodology, Experimental Case-Studies (see force_cutoff)'),
    'model_depth': (50.0, 'mm', 'Methodology, Finite Element Model: "a 50 mm depth subdivided '
                    'over four torso muscles"'),
    'initial_K': (11.2, 'MPa/mm', 'Methodology, Cohesive Elements Description: maximum-derivative '
                  'estimate "K = 11.2 MPa/mm", the starting point of the optimisation'),
}

TABLE1_UNIT = 'kPa'
TABLE1_SRC = 'Table 1: Ogden material parameters (mu_i, KPa; alpha = 2, J = 1: neo-Hookean)'
# Table 1: mu_1..mu_4 (latissimus dorsi, iliocostalis, longissimus, multifidus), average error %.
TABLE1 = {
    'L1-L2-L': ((9.3, 45.3, 52.3, 0.1), 12),
    'L1-L2-R': ((9.3, 26.0, 26.5, 7.6), 14),
    'L2-L3-L': ((6.7, 43.0, 42.6, 8.4), 12),
    'L2-L3-R': ((6.7, 30.0, 31.0, 12.8), 11),
    'L3-L4-L': ((4.3, 45.0, 50.0, 0.16), 13),
    'L3-L4-R': ((7.0, 8.0, 8.5, 0.08), 17),
}

TABLE2_SRC = 'Table 2: Cohesive zone parameters'
# Table 2 columns with their units, in the table's order.
TABLE2_COLUMNS = (
    ('sigma_mn', 'MPa', 'maximum nominal stress'),
    ('G_c', 'kJ/m^2', 'fracture toughness'),
    ('K', 'MPa/mm', 'crack opening stiffness'),
    ('delta0', 'mm', 'crack initiation displacement'),
    ('delta_f', 'mm', 'critical failure displacement'),
)
TABLE2 = {
    'L1-L2-L': (2.3, 2.71, 11.1, 0.21, 2.36),
    'L1-L2-R': (1.34, 0.99, 10.3, 0.13, 1.49),
    'L2-L3-L': (1.58, 1.35, 10.5, 0.15, 1.71),
    'L2-L3-R': (0.71, 0.42, 10.1, 0.07, 1.2),
    'L3-L4-L': (3.71, 5.34, 10.3, 0.36, 2.88),
    'L3-L4-R': (2.62, 4.45, 10.9, 0.24, 3.4),
}
CUTTING_SRC = ('Table 2 G_c, also used for cutting through the muscle: the cohesive elements line '
               'the whole crack path (Methodology, Finite Element Model: "the crack path being '
               'meshed with cohesive linear quadrilateral elements (COHAX4)"), and one set is '
               'reported per case')


def _case(name):
    if name not in TABLE1:
        raise ValueError(f'unknown layered preset {name!r}; known: {", ".join(CASES)}')
    return name


def table2_si(name: str) -> dict[str, float]:
    """
    Return Table 2 of case ``name`` in SI: ``{sigma_mn, G_c, K, delta0, delta_f}``.

    Parameters
    ----------
    name : str
        One of :data:`CASES`.

    Returns
    -------
    dict of str to float
        ``sigma_mn`` Pa, ``G_c`` J/m^2, ``K`` Pa/m, ``delta0`` m, ``delta_f`` m.

    Raises
    ------
    ValueError
        If ``name`` is not one of :data:`CASES`.

    """
    row = TABLE2[_case(name)]
    return {col: float(to_si(val, unit)) for (col, unit, _), val in zip(TABLE2_COLUMNS, row)}


def preset_si(name: str) -> dict[str, float | list]:
    """
    Return the SI keyword arguments of ``LayeredParams`` for case ``name``.

    Parameters
    ----------
    name : str
        One of :data:`CASES`.

    Returns
    -------
    dict
        Keyword arguments of ``LayeredParams``, SI.

    Raises
    ------
    ValueError
        If ``name`` is not one of :data:`CASES`.

    """
    mus, _ = TABLE1[_case(name)]
    tops = [float(to_si(v, GEOMETRY['layer_tops'][1])) for v in GEOMETRY['layer_tops'][0]]
    bottoms = [float(to_si(v, GEOMETRY['layer_bottoms'][1]))
               for v in GEOMETRY['layer_bottoms'][0]]
    n_if = len(GEOMETRY['interface_depths'][0])
    law = table2_si(name)
    kw = {
        'layer_names': list(LAYER_NAMES),
        'layer_tops': tops,
        'layer_thicknesses': [b - t for t, b in zip(tops, bottoms)],
        'layer_mu': [float(to_si(m, TABLE1_UNIT)) for m in mus],
        'interface_depths': [float(to_si(v, GEOMETRY['interface_depths'][1]))
                             for v in GEOMETRY['interface_depths'][0]],
        'interface_thickness': [float(to_si(v, GEOMETRY['interface_thickness'][1]))
                                for v in GEOMETRY['interface_thickness'][0]],
        'interface_K': [law['K']] * n_if,
        'interface_sigma_mn': [law['sigma_mn']] * n_if,
        'interface_G_c': [law['G_c']] * n_if,
        'interface_delta0': [law['delta0']] * n_if,
        'interface_delta_f': [law['delta_f']] * n_if,
        'cutting_G_c': law['G_c'],
    }
    for key, (val, unit, _) in {**TOOL, **MODEL_CHOICES}.items():
        kw[key] = float(to_si(val, unit))
    return kw


def experiment_si() -> dict[str, float]:
    """
    Return the experiment's probe speed (m/s), cut-offs (N, m) and model depth (m) in SI.

    Returns
    -------
    dict of str to float
        The experiment's values by name, SI.

    """
    return {k: float(to_si(v, u)) for k, (v, u, _) in EXPERIMENT.items()}


def sources(name: str) -> list[tuple]:
    """
    Return ``[(parameter, value, unit, source)]`` rows of case ``name`` as published.

    Parameters
    ----------
    name : str
        One of :data:`CASES`.

    Returns
    -------
    list of tuple
        ``(parameter, value, unit, source)`` rows, values in the published units.

    Raises
    ------
    ValueError
        If ``name`` is not one of :data:`CASES`.

    """
    mus, _ = TABLE1[_case(name)]
    rows = []
    for key, (vals, unit, src) in GEOMETRY.items():
        rows.append((key, vals, unit, src))
    rows.append(('layer_mu', mus, TABLE1_UNIT, TABLE1_SRC + f', row {name}'))
    for (col, unit, meaning), val in zip(TABLE2_COLUMNS, TABLE2[name]):
        rows.append((f'interface_{col}', val, unit,
                     f'{TABLE2_SRC}, row {name} ({meaning}; the same law at the three '
                     'interfaces)'))
    rows.append(('cutting_G_c', TABLE2[name][1], 'kJ/m^2', CUTTING_SRC))
    for key, (val, unit, src) in {**TOOL, **MODEL_CHOICES}.items():
        rows.append((key, val, unit, src))
    return rows
