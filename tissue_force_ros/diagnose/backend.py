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
What the diagnosis asks of a model (:class:`Backend`), and the steps both models share.
"""

from dataclasses import dataclass, replace
from types import SimpleNamespace

import numpy as np

from ..model.effects import seen_kinematics


@dataclass(frozen=True)
class Backend:
    """
    A model's side of the diagnosis: everything the engine asks of the model goes here.

    ``baseline(trials)`` is the identification fit; ``refine`` the joint refinement of model,
    specimen scales and effect parameters (the arguments of
    :func:`..identify.three_phase_fit.refine`); ``warm_start(trials, fit, effects, sigma,
    extra_per_bag, params)`` the start of a candidate's fit; ``remap(trials, fit, name,
    start)`` the model (params, held) re-expressed for a candidate's start: for an effect
    that changes the depth the tissue sees (:data:`.candidates.REMAPS`), or a start that
    changes the model (keys starting with ``_``); ``settle`` the refinement run to
    convergence;
    ``heldout(trials, fit, chosen, sigma)`` the leave-one-insertion-out predictions;
    ``converge`` a candidate's joint fit converged as far as the backend can (``settle``'s
    arguments); ``final`` the same for the reported fit of the selected model (it may take
    longer: it runs once);
    ``starts(name, trials, fit)`` the backend's own starts of a candidate, beyond those of
    :func:`.candidates.starts`; ``restage`` (``settle``'s arguments) the joint fit of the
    round's strongest candidate redone from base estimates staged without its effects (or
    returned as it is); ``scan(trials, fit, chosen, name, sigma, max_nfev, progress)`` the
    last resort of effect ``name`` when no candidate was accepted and the residual stays far
    above the noise (a fit with it, or None: no scan); ``model`` the Model class.
    """

    model: type
    baseline: object
    refine: object
    warm_start: object
    remap: object
    settle: object
    heldout: object
    converge: object
    starts: object
    final: object
    restage: object
    scan: object = None


def say(progress, msg):
    """Tell ``progress`` (a callable of one string, or None) what the diagnosis does."""
    if progress:
        progress(msg)


def step_budget(max_nfev):
    """Return the evaluations of one joint-fit step between discrete moves (a third, >= 5)."""
    return max(5, max_nfev // 3)


def alternate(fit, step, rounds=3):
    """Return the best of ``fit`` and ``step`` (fit -> fit) repeated until it gains < 1e-4."""
    for _ in range(rounds):
        again = step(fit)
        gained = again.cost < fit.cost * (1.0 - 1e-4)
        if again.cost < fit.cost:
            fit = again
        if not gained:
            break
    return fit


def own_effects(fit, fold, trial, per_bag):
    """
    Return the effects of a left-out insertion: the fold's, with its recording's own values.

    The per-recording parameters (a breathing phase) belong to the recording, not to the
    physics the other insertions teach: they come from the full-data fit.
    """
    eff = fold.effects.copy()
    full = fit.trial_effects(trial.bag)
    for name, q in per_bag:
        if name in eff and name in full:
            eff.add(name, **{q: full[name][q]})
    return eff


# effects that change the depth the tissue sees, and the one that shifts the measured time
DEPTH_SIDE = ('contact_offset', 'tissue_motion', 'tool_compliance')
TIME_SIDE = ('sensor_delay',)


def without_effects(trials, fit):
    """
    Return ``trials`` as the tissue alone would have given them, by ``fit``'s effects.

    The measured force is the tissue's at the depth it sees, plus the force-side terms
    (friction, a slow branch, a secondary peak, inertia, bias, user terms), all read through
    the sensor's delay. Undone in reverse: the force-side terms the fit predicts are
    subtracted, the delay is taken back (``f(t + delay)``), and the depth becomes the one the
    tissue sees (``x - x0``, ``x - A sin(2 pi f t + phi)``, ``x - F/k_t`` with the fit's
    tissue force) with its speed.
    """
    force_side = [n for n in fit.effects if n not in DEPTH_SIDE + TIME_SIDE]
    kept = fit.effects.copy()
    for n in force_side:
        kept.remove(n)
    bare = replace(fit, effects=kept, per_bag={k: v for k, v in fit.per_bag.items()
                                               if k.split('.')[0] not in force_side})
    out = []
    for tr, with_e, without in zip(trials, fit.predict(trials), bare.predict(trials)):
        eff = fit.trial_effects(tr.bag)
        f = tr.f - (with_e.force - without.force)
        if 'sensor_delay' in eff:
            f = np.interp(tr.t + eff['sensor_delay']['delay'], tr.t, f)
        # (a compliance with the fit's tissue force at the sample itself)
        x, v = seen_kinematics(eff, tr.t, tr.x, tr.v, with_e.tissue_force)
        out.append(SimpleNamespace(**dict(vars(tr), t=tr.t, x=x, v=v, f=f)))
    return out


def backend(model):
    """Return the :class:`Backend` of ``model`` ('three_phase' or 'layered')."""
    if model == 'three_phase':
        from .three_phase import THREE_PHASE
        return THREE_PHASE
    if model == 'layered':
        from .layered import LAYERED
        return LAYERED
    raise ValueError(f'unknown model {model!r}: three_phase or layered')
