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
The layered model's robust cost and interface forces, for the backend and the effects' hooks.

:mod:`.layered` (the backend's steps) and :mod:`.candidates` (the effects' layered starts and
remaps: a tissue motion's grid of amplitudes and phases, a tool compliance's interfaces moved
by the force they are reached with) both need these two; they sit below both so that neither
imports the other (no circle).
"""

import numpy as np

from ..identify.layered_fit import inserting_stroke
from ..identify.three_phase_fit import soft_l1_cost
from ..model.layered import LayeredModel


def interface_forces(trials, fit):
    """Return the median model force where the tip reaches each interface, N."""
    sims = fit.predict(trials)
    out = []
    for z in fit.params.interface_depths:
        vals = []
        for tr, sim in zip(trials, sims):
            idx = inserting_stroke(tr)
            hit = idx[tr.x[idx] >= z]
            if hit.size:
                vals.append(float(sim.tissue_force[hit[0]]))
        out.append(float(np.median(vals)) if vals else 0.0)
    return out


def robust_cost(fit, params, trials, sigma, override=None, f_scale=10.0, only=None):
    """
    Return the soft-L1 cost of ``params`` with ``fit``'s scales and effects (as refined).

    :param override: {effect: {param: value}} replacing some of the fit's effect values
    :param only: indices of the trials to sum over (default: all)
    """
    cost = 0.0
    for k, (tr, tf) in enumerate(zip(trials, fit.trials)):
        if only is not None and k not in only:
            continue
        eff = fit.trial_effects(tr.bag)
        if override:
            eff = eff.copy()
            for name, vals in override.items():
                eff.add(name, **vals)
        sim = LayeredModel(params.scaled(tf.stiffness_scale, tf.fracture_scale), eff,
                           check=False).simulate(tr.t, tr.x, tr.v)
        z = (sim.force - tr.f) / sigma
        cost += soft_l1_cost(z, f_scale)
    return cost
