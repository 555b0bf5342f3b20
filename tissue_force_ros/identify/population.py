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
The specimen population behind a fit: which scale each coefficient follows, and what it costs.

A fit gives each insertion site its own specimen scales (SPEC section 4: specimen
variability) and reports the population's coefficients, the scales' geometric means moved
into them. Those means are of the ``n`` sites recorded, so a population coefficient is known
no better than the sites' spread over ``sqrt(n)``: :func:`population_term`.
"""

import math
from typing import Sequence

import numpy as np

#: the specimen scale each coefficient follows (:meth:`ThreePhaseParams.scaled`,
#: :meth:`LayeredParams.scaled`): a force coefficient follows the stiffness scale, and the
#: rupture force and cutting law their own scales on top of it
SCALE_OF = {
    'three_phase': {'fs_coeffs': ('stiffness',), 'K1': ('stiffness',),
                    'xf_coeffs': ('fracture',),
                    'ff_coeffs': ('stiffness', 'fracture_force'),
                    'cut_slope_coeffs': ('stiffness', 'cutting'),
                    'f_floor': ('stiffness', 'cutting')},
    'layered': {'layer_mu': ('stiffness',), 'interface_K': ('fracture',),
                'interface_sigma_mn': ('fracture',), 'interface_G_c': ('fracture',),
                'cutting_G_c': ('fracture',)},
}

#: the attribute of a trial's fit (``TrialFit``) holding each scale
SCALE_ATTR = {'stiffness': 'stiffness_scale', 'fracture': 'fracture_scale',
              'fracture_force': 'fracture_force_scale', 'cutting': 'cutting_scale'}


def population_term(trial_fits: Sequence, model_name: str, key: str, value: float) -> float:
    """
    Return the population part of a coefficient's uncertainty, its units.

    ``|value|`` times the spread of the specimen scales it follows (their logs' sample
    standard deviations added in quadrature) over ``sqrt(n)``: how well ``n`` specimens tell
    their population's coefficient. 0 for a coefficient that follows no scale, or with one
    site.

    Parameters
    ----------
    trial_fits : sequence of TrialFit
        The fit's trials, with their scales (``stiffness_scale`` ...).
    model_name : str
        ``'three_phase'`` or ``'layered'``.
    key : str
        Flat parameter name (``'fs_coeffs[0]'``, ``'K1'``).
    value : float
        The coefficient's value, its units.

    Returns
    -------
    float
        The population term, the coefficient's units.

    """
    groups = SCALE_OF.get(model_name, {}).get(key.split('[')[0], ())
    rel2, n = 0.0, len(trial_fits)
    for group in groups:
        vals = [getattr(tf, SCALE_ATTR[group], None) for tf in trial_fits]
        logs = np.log([v for v in vals if v is not None and v > 0])
        if logs.size > 1:
            rel2 += float(np.var(logs, ddof=1))
    return abs(value) * math.sqrt(rel2 / max(n, 1))
