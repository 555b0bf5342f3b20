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
Fitting one candidate effect: screened from each of its starts, then fitted jointly.

The screening moves only the effect's parameters and the specimen scales (a few Jacobian
columns instead of ~30) and ranks the candidates cheaply; the joint fit with the base model
follows for the promising ones. Everything model-specific goes through the backend ``be``
(:class:`.backend.Backend`).
"""

from __future__ import annotations

from typing import Sequence, TYPE_CHECKING

from . import candidates as cand
from .scoring import criterion
from ..model.effects import effect_object, SPECS

if TYPE_CHECKING:   # names for the annotations only
    from .backend import Backend
    from ..bag.trials import Trial
    from ..identify.per_recording import FitResult as Fit


def screen_candidate(be, trials, current, chosen, name, sigma, screen_nfev=6):
    """
    Fit effect ``name`` briefly from each start with the base model held; return the best.

    Only the effect's parameters and the specimen scales move (a few columns of Jacobian
    instead of ~30), which ranks the candidates cheaply; the joint fit follows for the
    promising ones (:func:`joint_candidate`).
    """
    fits = screen_fits(be, trials, current, chosen, name, sigma, screen_nfev)
    return fits[0] if fits else None


def _distinct(a, b, name):
    """Return True when the fits ``a`` and ``b`` hold effect ``name`` at values > 20 % apart."""
    return any(abs(u - v) > 0.2 * max(abs(u), abs(v))
               for u, v in zip(a.effects[name].values(), b.effects[name].values()))


def screen_fits(be, trials, current, chosen, name, sigma, screen_nfev=6):
    """Return the screening fits of effect ``name`` from each of its starts, best first."""
    sims = current.predict(trials)
    per_bag = cand.per_recording_of(chosen + [name])
    fits = []
    bags = sorted({str(tr.bag) for tr in trials})
    for start in (cand.candidate(name).starts(trials, sims, sigma)
                  + be.starts(name, trials, current)):
        start = dict(start)
        own = {f'{name}.{key}': [float(vals.get(b, start[key])) for b in bags]
               for key, vals in start.pop('_per_bag', {}).items()}
        # keys starting with '_' are for the backend (a change of the model with the start;
        # '_nfev': the evaluations a start needs, when the model moves with it)
        effects = current.effects.copy().add(name, **{k: v for k, v in start.items()
                                                      if not k.startswith('_')})
        params, held = be.remap(trials, current, name, start)
        # a start that changes the model (an interface taken out) refits the model too
        changed = any(k.startswith('_') for k in start)
        try:
            fit = be.refine(trials, params, held, effects,
                            fit_effects=chosen + [name], per_bag=per_bag, fit_model=changed,
                            start=be.warm_start(trials, current, effects, sigma, own, params),
                            max_nfev=int(start.get('_nfev', screen_nfev)), sigma=sigma)
        except (ValueError, FloatingPointError):
            continue
        fits.append(fit)
    return sorted(fits, key=lambda f: f.cost)


def joint_candidate(be, trials, screened, chosen, name, sigma, max_nfev):
    """Fit effect ``name`` jointly with the base model from its screened solution."""
    per_bag = cand.per_recording_of(chosen + [name])
    fit = be.refine(trials, screened.params, screened.held, screened.effects,
                    fit_effects=chosen + [name], per_bag=per_bag, start=screened,
                    max_nfev=max_nfev, sigma=sigma)
    return be.converge(trials, fit, chosen + [name], per_bag, sigma, max_nfev)


def refit_without(be, trials, fit, name, rest, sigma, max_nfev):
    """
    Return ``fit`` without effect ``name``, refitted from its solution (effects ``rest`` kept).

    The fair null of an effect: the same model in the same basin, credited with nothing the
    effect did not give.
    """
    return be.refine(trials, fit.params, fit.held, fit.effects.copy().remove(name),
                     fit_effects=rest, per_bag=cand.per_recording_of(rest), start=fit,
                     max_nfev=max_nfev, sigma=sigma)


def joint_starts(fits, name):
    """
    Return the screened fits the joint fit of ``name`` starts from (``fits`` best first).

    The best; for a depth remap (:attr:`..model.effects.Effect.static_remap`) also the best
    at a different value, since
    with the base held its screening cost says little (the cubic has absorbed the remap).
    """
    if not effect_object(name).static_remap:
        return fits[:1]
    return fits[:1] + [f for f in fits[1:] if _distinct(f, fits[0], name)][:1]


def joint_best(be: Backend, trials: Sequence[Trial], starts: Sequence[Fit],
               chosen: list, name: str, sigma: float, max_nfev: int) -> Fit:
    """
    Return the best (by :func:`criterion`) of the joint fits from ``starts``.

    Parameters
    ----------
    be : Backend
        The model's backend.
    trials : sequence of Trial
        The insertions.
    starts : sequence of Fit
        The screened fits of effect ``name`` the joint fits start from.
    chosen : list of str
        The effects already selected (``name`` is fitted with them).
    name : str
        The candidate effect.
    sigma : float
        The force noise, N.
    max_nfev : int
        Model evaluations per parameter of a joint fit.

    Returns
    -------
    Fit
        The joint fit of least :func:`criterion`.

    """
    return min((joint_candidate(be, trials, p, chosen, name, sigma, max_nfev)
                for p in starts), key=criterion)


def fit_candidate(be, trials, current, chosen, name, sigma, max_nfev, screen_nfev=6):
    """
    Screen effect ``name``, then fit it jointly as the diagnosis does.

    Jointly with a depth remap always; with another effect unless the screening gained nothing.
    """
    fits = screen_fits(be, trials, current, chosen, name, sigma, screen_nfev)
    if not fits:
        return None
    if not effect_object(name).static_remap and fits[0].cost > current.cost * (1.0 - 1e-4):
        return fits[0]
    return joint_best(be, trials, joint_starts(fits, name), chosen, name, sigma, max_nfev)


def k_effect(name, n_bags):
    """Return the number of coefficients effect ``name`` adds (per-recording ones per bag)."""
    return sum(n_bags if q.per_recording else 1 for q in SPECS[name].params)
