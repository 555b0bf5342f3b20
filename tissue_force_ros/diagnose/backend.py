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

A backend is the model's side of every step of :mod:`.engine`: the baseline fit, the joint
refinement of a candidate, its warm start and settling, the held-out folds, the reported fit.
:class:`Backend` is abstract: a subclass implements the steps that have no common form
(:meth:`Backend.baseline`, :meth:`Backend.refine`, :meth:`Backend.warm_start`,
:meth:`Backend.settle`, :meth:`Backend.heldout`, :meth:`Backend.fit_extra`) and may override
the others, whose defaults are documented with them (no model-specific start, no depth remap,
convergence by settling, no restaging, no last-resort scan). One subclass per model:
:class:`.three_phase.ThreePhaseBackend`, :class:`.layered.LayeredBackend`; the engine finds
them by name in :mod:`.registry`.

Units are SI throughout: time s, depth m, speed m/s, force N; ``sigma`` is the force noise, N;
``max_nfev`` counts model evaluations per parameter (scipy's ``least_squares``).

Terms of the signatures (plain objects, not classes of their own):

- ``trials``: the insertions (:class:`..bag.trials.Trial`, or anything with its ``bag``,
  ``index``, ``t``, ``x``, ``v``, ``f``);
- ``fit``: a fit result of the model (:class:`..identify.three_phase_fit.ThreePhaseFit`,
  :class:`..identify.layered_fit.LayeredFit`: ``params``, ``held``, ``effects``, ``trials``,
  ``per_bag``, ``bags``, ``cost``, ``ndata``, ``predict(trials)``, ``trial_effects(bag)``);
- ``chosen`` / ``fit_effects``: the names of the effects whose parameters are fitted;
- ``per_bag``: the ``(effect, parameter)`` pairs with one value per recording
  (:func:`.candidates.per_recording_of`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import replace
from types import SimpleNamespace
from typing import Any, Callable, ClassVar, Optional, Sequence, TYPE_CHECKING

import numpy as np

from ..model.effects import effect_object, FORCE_SIDE, seen_kinematics, TIME_SIDE

if TYPE_CHECKING:   # names for the annotations only
    from ..bag.trials import Trial
    from ..identify.per_recording import FitResult as Fit
    from ..model.effects import Effects

#: a progress callback: told one line of text at a time
Progress = Optional[Callable[[str], None]]


class Backend(ABC):
    """
    Abstract base of a model's side of the diagnosis: everything the engine asks of the model.

    Subclasses set :attr:`name` and :attr:`model` and implement the abstract methods; the
    other methods have defaults that suit a model without the corresponding step. A backend
    holds no state: one instance serves every diagnosis (the registry's, :mod:`.registry`).

    Attributes
    ----------
    name : str
        The model's name, as a parameter file and ``--model`` spell it (``'three_phase'``);
        the key of the backend in :data:`.registry.BACKENDS`.
    model : type
        The model class (:class:`..model.base.Model` subclass) the fits simulate:
        ``model(params, effects, check=False).simulate(t, x, v)``.

    """

    name: ClassVar[str] = ''
    model: ClassVar[Optional[type]] = None

    # -- what every model provides -----------------------------------------------------------

    @abstractmethod
    def baseline(self, trials: Sequence[Trial]) -> Fit:
        """
        Return the identification fit of the model alone (no effect) to ``trials``.

        Parameters
        ----------
        trials : sequence of Trial
            The insertions fitted.

        Returns
        -------
        Fit
            The fit of the model without effects.

        Raises
        ------
        ValueError
            When the recordings cannot be fitted (the reason in words); the engine ends the
            diagnosis with it.

        """

    @abstractmethod
    def refine(self, trials: Sequence[Trial], params: Any, held: Optional[dict] = None,
               effects: Optional[Effects] = None, **options: Any) -> Fit:
        """
        Return the joint refinement of model, specimen scales and effect parameters.

        Parameters
        ----------
        trials : sequence of Trial
            The insertions fitted.
        params : model parameters
            The starting model coefficients (SI).
        held : dict, optional
            ``{flat name: reason}`` of the model coefficients kept fixed.
        effects : Effects, optional
            The effects in the model; their values start the fit.
        **options
            As :func:`..identify.three_phase_fit.refine`: ``fit_effects``, ``per_bag``,
            ``start`` (a fit or warm start), ``max_nfev``, ``sigma`` (N), ``fit_model``,
            ``anchor_scales``, ``threads``, ``tether``; an option without meaning for the
            model is ignored.

        Returns
        -------
        Fit
            The refined fit.

        """

    @abstractmethod
    def warm_start(self, trials: Sequence[Trial], fit: Fit, effects: Effects, sigma: float,
                   extra_per_bag: Optional[dict] = None, params: Any = None) -> Any:
        """
        Return the ``start`` of a candidate's refinement from ``fit``, for ``effects``.

        Parameters
        ----------
        trials : sequence of Trial
            The insertions.
        fit : Fit
            The fit the candidate starts from (its specimen scales, per-recording values).
        effects : Effects
            The effects of the candidate's fit (``fit``'s and the candidate's).
        sigma : float
            The force noise, N.
        extra_per_bag : dict, optional
            ``{'effect.param': [one value per recording]}`` of the candidate's start.
        params : model parameters, optional
            The model coefficients the candidate starts from (default: ``fit.params``).

        Returns
        -------
        object
            The ``start`` option of :meth:`refine` (model-specific: a fit or warm start).

        """

    @abstractmethod
    def settle(self, trials: Sequence[Trial], fit: Fit, fit_effects: Sequence[str],
               per_bag: Sequence[tuple], sigma: float, max_nfev: int, rounds: int = 3) -> Fit:
        """
        Return ``fit`` settled: discrete placements and gradient steps until neither gains.

        The placements (fracture samples, interfaces) are moved by a search between the
        gradient runs, at most ``rounds`` rounds.

        Parameters
        ----------
        trials : sequence of Trial
            The insertions.
        fit : Fit
            The fit to settle.
        fit_effects : sequence of str
            The names of the effects whose parameters are fitted.
        per_bag : sequence of tuple
            The ``(effect, parameter)`` pairs with one value per recording.
        sigma : float
            The force noise, N.
        max_nfev : int
            Model evaluations per parameter of a gradient run.
        rounds : int, default 3
            Most rounds of placement search and gradient run.

        Returns
        -------
        Fit
            The settled fit.

        """

    @abstractmethod
    def heldout(self, trials: Sequence[Trial], fit: Fit, chosen: Sequence[str], sigma: float,
                max_nfev: int = 5, mapper: Callable = map) -> list:
        """
        Return the leave-one-insertion-out predictions of ``fit``'s model with ``chosen``.

        The folds are independent: ``mapper(fn, folds)`` (:mod:`.mapping`) runs them, one
        task each on a cluster. The engine passes ``mapper`` only when it has a cluster, so a
        backend without the parameter still diagnoses in one process.

        Parameters
        ----------
        trials : sequence of Trial
            The insertions.
        fit : Fit
            The fit whose model the folds refit on the others' insertions.
        chosen : sequence of str
            The names of the effects whose parameters are fitted.
        sigma : float
            The force noise, N.
        max_nfev : int, default 5
            Model evaluations per parameter of a gradient run.
        mapper : callable, default map
            ``mapper(fn, folds)``, runs the folds (:mod:`.mapping`).

        Returns
        -------
        list
            Per insertion, the force predicted for it by a fit on the others, N (an array
            of its samples), or None for a fold that is not scored; with one insertion the
            in-sample predictions.

        """

    @abstractmethod
    def fit_extra(self, fit: Fit, trials: Sequence[Trial]) -> dict:
        """
        Return the extra keys of a parameter file written from ``fit`` (fit statistics).

        Parameters
        ----------
        fit : Fit
            The fit written.
        trials : sequence of Trial
            The insertions it was fitted to.

        Returns
        -------
        dict
            The keys and their values (JSON-ready).

        """

    # -- steps with a default ---------------------------------------------------------------

    def free_space_folds(self, trials: Sequence[Trial], fit: Fit, chosen: Sequence[str],
                         sigma: float, max_nfev: int = 5, mapper: Callable = map) -> list:
        """
        Return the held-out predictions of the folds :meth:`heldout` does not score.

        They are valid out of contact only (NaN in contact), None for the others.

        Used by the paired held-out test of an effect below the variance test
        (:func:`.scoring.heldout_z`). Default: every fold scored, nothing more.

        Parameters
        ----------
        trials : sequence of Trial
            The insertions.
        fit : Fit
            The fit whose model the folds refit on the others' insertions.
        chosen : sequence of str
            The names of the effects whose parameters are fitted.
        sigma : float
            The force noise, N.
        max_nfev : int, default 5
            Model evaluations per parameter of a gradient run.
        mapper : callable, default map
            ``mapper(fn, folds)``, runs the folds (:mod:`.mapping`).

        Returns
        -------
        list
            Per insertion, the force predicted for it, N (an array of its samples, NaN in
            contact), or None.

        """
        return [None] * len(trials)

    def remap(self, trials: Sequence[Trial], fit: Fit, name: str, start: dict) -> tuple:
        """
        Return ``(params, held)`` of ``fit`` re-expressed for a candidate's ``start``.

        For an effect that remaps the depth (:attr:`..model.effects.Effect.static_remap`), or
        a start that changes the model (keys starting with ``_``). Default: ``fit``'s model as
        it is, ``(fit.params, fit.held)``.

        Parameters
        ----------
        trials : sequence of Trial
            The insertions.
        fit : Fit
            The fit the candidate starts from.
        name : str
            The candidate effect.
        start : dict
            The start: effect values (SI), keys starting with ``_`` for the backend.

        Returns
        -------
        tuple
            ``(params, held)``: model parameters and ``{flat name: reason}`` of those held.

        """
        return fit.params, fit.held

    def starts(self, name: str, trials: Sequence[Trial], fit: Fit) -> list:
        """
        Return the backend's own starts of candidate ``name`` (dicts of effect values).

        These come beyond those of :meth:`.candidates.Candidate.starts`. Default: none.

        Parameters
        ----------
        name : str
            The candidate effect.
        trials : sequence of Trial
            The insertions.
        fit : Fit
            The fit the candidate starts from.

        Returns
        -------
        list of dict
            The starts: effect values (SI), keys starting with ``_`` for the backend.

        """
        return []

    def converge(self, trials: Sequence[Trial], fit: Fit, chosen: Sequence[str],
                 per_bag: Sequence[tuple], sigma: float, max_nfev: int) -> Fit:
        """
        Return a candidate's joint fit converged as far as the backend can.

        Default: :meth:`settle`.

        Parameters
        ----------
        trials : sequence of Trial
            The insertions.
        fit : Fit
            The candidate's joint fit.
        chosen : sequence of str
            The names of the effects whose parameters are fitted.
        per_bag : sequence of tuple
            The ``(effect, parameter)`` pairs with one value per recording.
        sigma : float
            The force noise, N.
        max_nfev : int
            Model evaluations per parameter of a gradient run.

        Returns
        -------
        Fit
            The converged fit.

        """
        return self.settle(trials, fit, chosen, per_bag, sigma, max_nfev)

    def final(self, trials: Sequence[Trial], fit: Fit, chosen: Sequence[str],
              per_bag: Sequence[tuple], sigma: float, max_nfev: int) -> Fit:
        """
        Return the reported fit of the selected model (run once: it may take longer).

        Default: :meth:`converge`.

        Parameters
        ----------
        trials : sequence of Trial
            The insertions.
        fit : Fit
            The fit of the selected model.
        chosen : sequence of str
            The names of the effects whose parameters are fitted.
        per_bag : sequence of tuple
            The ``(effect, parameter)`` pairs with one value per recording.
        sigma : float
            The force noise, N.
        max_nfev : int
            Model evaluations per parameter of a gradient run.

        Returns
        -------
        Fit
            The reported fit.

        """
        return self.converge(trials, fit, chosen, per_bag, sigma, max_nfev)

    def restage(self, trials: Sequence[Trial], fit: Fit, chosen: Sequence[str],
                per_bag: Sequence[tuple], sigma: float, max_nfev: int) -> Fit:
        """
        Return the joint fit of a round's strongest candidate, redone from staged estimates.

        The base estimates are staged without the candidate's effects. Default: ``fit`` as
        it is.

        Parameters
        ----------
        trials : sequence of Trial
            The insertions.
        fit : Fit
            The candidate's joint fit.
        chosen : sequence of str
            The names of the effects whose parameters are fitted.
        per_bag : sequence of tuple
            The ``(effect, parameter)`` pairs with one value per recording.
        sigma : float
            The force noise, N.
        max_nfev : int
            Model evaluations per parameter of a gradient run.

        Returns
        -------
        Fit
            The restaged fit.

        """
        return fit

    def scan(self, trials: Sequence[Trial], fit: Fit, chosen: Sequence[str], name: str,
             sigma: float, max_nfev: int, progress: Progress = None) -> Optional[Fit]:
        """
        Return the last-resort fit of effect ``name``, or None when there is no scan of it.

        Tried when no candidate of a round was accepted and the residual stays far above the
        noise (:data:`.engine.SCAN_EXCESS`). Default: None for every effect.

        Parameters
        ----------
        trials : sequence of Trial
            The insertions.
        fit : Fit
            The fit of the round.
        chosen : sequence of str
            The names of the effects whose parameters are fitted.
        name : str
            The effect scanned.
        sigma : float
            The force noise, N.
        max_nfev : int
            Model evaluations per parameter of a gradient run.
        progress : callable, optional
            Told what the scan does.

        Returns
        -------
        Fit or None
            The fit with the effect, or None.

        """
        return None

    def refine_entries(self, trials: Sequence[Trial]) -> tuple:
        """
        Return ``(trials, shifts)``: the trials with estimated entry points refined.

        ``shifts`` is ``{bag: m}``, the shift of each recording's depth origin. Default: the
        trials as they are, no shift.

        Parameters
        ----------
        trials : sequence of Trial
            The insertions.

        Returns
        -------
        tuple
            ``(trials, shifts)``; ``shifts`` in m.

        """
        return trials, {}

    def specimen_options(self, trials: Sequence[Trial]) -> dict:
        """
        Return the options of :meth:`refine` for a fit of the specimen scales alone.

        These are used with every model coefficient held (a given model's specimens).
        Default: none.

        Parameters
        ----------
        trials : sequence of Trial
            The insertions.

        Returns
        -------
        dict
            The options.

        """
        return {}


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


def without_effects(trials: Sequence[Trial], fit: Fit) -> list:
    """
    Return ``trials`` as the tissue alone would have given them, by ``fit``'s effects.

    The measured force is the tissue's at the depth it sees, plus the force-side terms
    (friction, a slow branch, a secondary peak, inertia, bias, user terms), all read through
    the sensor's delay. Undone in reverse: the force-side terms the fit predicts are
    subtracted, the delay is taken back (``f(t + delay)``), and the depth becomes the one the
    tissue sees (``x - x0``, ``x - A sin(2 pi f t + phi)``, ``x - F/k_t`` with the fit's
    tissue force at the same sample, the tip's lag the kernels solve) with its speed.

    Parameters
    ----------
    trials : sequence of Trial
        The insertions as measured (``t`` s, ``x`` m, ``v`` m/s, ``f`` N).
    fit : Fit
        The fit whose effects are undone.

    Returns
    -------
    list
        Per insertion, a ``SimpleNamespace`` of the trial's attributes with the tissue's
        force ``f`` (N), depth ``x`` (m) and speed ``v`` (m/s).

    """
    force_side = [n for n in fit.effects if effect_object(n).side == FORCE_SIDE]
    kept = fit.effects.copy()
    for n in force_side:
        kept.remove(n)
    bare = replace(fit, effects=kept, per_bag={k: v for k, v in fit.per_bag.items()
                                               if k.split('.')[0] not in force_side})
    out = []
    for tr, with_e, without in zip(trials, fit.predict(trials), bare.predict(trials)):
        eff = fit.trial_effects(tr.bag)
        f = tr.f - (with_e.force - without.force)
        for n in eff:   # the time-side effects (a delay) taken back
            e = effect_object(n)
            if e.side == TIME_SIDE:
                f = np.interp(tr.t + e.time_shift(eff[n]), tr.t, f)
        # (a compliance: the tip lags by the fit's tissue force at the sample itself, the
        # implicit x - F/k_t of the kernels, and its speed by the rate of that lag)
        x, v = seen_kinematics(eff, tr.t, tr.x, tr.v, with_e.tissue_force)
        out.append(SimpleNamespace(**dict(vars(tr), t=tr.t, x=x, v=v, f=f)))
    return out
