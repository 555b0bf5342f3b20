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

from dataclasses import dataclass


@dataclass(frozen=True)
class Backend:
    """
    A model's side of the diagnosis: everything the engine asks of the model goes here.

    ``baseline(trials)`` is the identification fit; ``refine`` the joint refinement of model,
    specimen scales and effect parameters (the arguments of
    :func:`..identify.three_phase_fit.refine`); ``warm_start(trials, fit, effects, sigma,
    extra_per_bag, params)`` the start of a candidate's fit; ``remap(trials, fit, name,
    start)`` the model (params, held) re-expressed for a candidate's start: for an effect that
    changes the depth the tissue sees (:data:`.candidates.REMAPS`), or a start that changes the model
    (keys starting with ``_``); ``settle`` the refinement run to convergence;
    ``heldout(trials, fit, chosen, sigma)`` the leave-one-insertion-out predictions;
    ``converge`` a fit with effects converged as far as the backend can (``settle``'s
    arguments; the candidates' joint fits and the reported one);
    ``starts(name, trials, fit)`` the backend's own starts of a candidate, beyond those of
    :func:`.candidates.starts`; ``model`` the Model class.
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


def backend(model):
    """Return the :class:`Backend` of ``model`` ('three_phase' or 'layered')."""
    if model == 'three_phase':
        from .three_phase import THREE_PHASE
        return THREE_PHASE
    if model == 'layered':
        from .layered import LAYERED
        return LAYERED
    raise ValueError(f'unknown model {model!r}: three_phase or layered')
