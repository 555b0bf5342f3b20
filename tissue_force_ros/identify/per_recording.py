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
Effect parameters in a fit: global ones and those with one value per recording (bag).

Both fitters (:mod:`.three_phase_fit`, :mod:`.layered_fit`) estimate effect parameters next
to the model's; a parameter marked ``per_recording`` in the effect library (tissue motion's
phase: breathing is not synchronised with trials) gets one value per bag. The fit results
share :class:`PerRecordingEffects` to switch an effect off and to give each trial its effects,
and :class:`FitResult`, the fields every fit result has.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
import math
from types import SimpleNamespace
from typing import Any, Iterable, Sequence, TYPE_CHECKING

from ..model.effects import SPECS

if TYPE_CHECKING:
    import numpy as np

    from ..bag.trials import Trial
    from ..model.base import Simulation
    from ..model.effects import Effects


def scales_start(stiffness: Sequence[float], fracture: Sequence[float],
                 per_bag: dict[str, list[float]] | None = None,
                 fracture_force: Sequence[float] | None = None,
                 cutting: Sequence[float] | None = None) -> SimpleNamespace:
    """
    Return the ``start`` of a refinement.

    One stiffness and fracture scale per trial (and, for the three-phase model, one fracture-force
    and one cutting scale), in the trials' order, and the per-recording effect values
    (``'effect.param'`` -> list).

    Parameters
    ----------
    stiffness : sequence of float
        Each trial's stiffness scale, dimensionless.
    fracture : sequence of float
        Each trial's fracture-depth scale, dimensionless.
    per_bag : dict of str to list of float, optional
        ``'effect.param'`` -> one value per recording (default: none).
    fracture_force : sequence of float, optional
        Each trial's fracture-force scale (three-phase model), dimensionless.
    cutting : sequence of float, optional
        Each trial's cutting scale (three-phase model), dimensionless.

    Returns
    -------
    types.SimpleNamespace
        ``trials`` (one namespace of scales per trial: ``stiffness_scale``,
        ``fracture_scale`` and, when given, ``fracture_force_scale``, ``cutting_scale``) and
        ``per_bag``.

    """
    trials = [SimpleNamespace(stiffness_scale=a, fracture_scale=b)
              for a, b in zip(stiffness, fracture)]
    if fracture_force is not None:
        for tf, g in zip(trials, fracture_force):
            tf.fracture_force_scale = g
    if cutting is not None:
        for tf, c in zip(trials, cutting):
            tf.cutting_scale = c
    return SimpleNamespace(trials=trials, per_bag={} if per_bag is None else per_bag)


#: the specimen scales of a trial, in the order of ``params.scaled`` (the layered model has
#: the first two)
SPECIMEN_NAMES = ('stiffness_scale', 'fracture_scale', 'fracture_force_scale', 'cutting_scale')


def specimen_of(tf: Any) -> tuple[float, ...]:
    """
    Return the specimen scales of a fitted trial as the arguments of ``params.scaled``.

    ``(stiffness, fracture)``, plus the fracture-force and cutting scales where the model
    has them.

    Parameters
    ----------
    tf : TrialFit or namespace
        A fitted trial (``stiffness_scale``, ``fracture_scale``, maybe
        ``fracture_force_scale`` and ``cutting_scale``).

    Returns
    -------
    tuple of float
        Two or four scales, dimensionless (a missing cutting scale is 1).

    """
    g = getattr(tf, 'fracture_force_scale', None)
    base = (tf.stiffness_scale, tf.fracture_scale)
    return base if g is None else base + (g, getattr(tf, 'cutting_scale', 1.0))


def start_of(fit: Any, per_bag: dict[str, list[float]] | None = None) -> SimpleNamespace:
    """
    Return the warm start (:func:`scales_start`) holding every specimen scale of ``fit``.

    Parameters
    ----------
    fit : FitResult
        A fit (its ``trials`` and ``per_bag``).
    per_bag : dict of str to list of float, optional
        Per-recording values to start from instead of ``fit.per_bag``.

    Returns
    -------
    types.SimpleNamespace
        The start, as :func:`scales_start` makes it.

    """
    g = [getattr(tf, 'fracture_force_scale', None) for tf in fit.trials]
    c = [getattr(tf, 'cutting_scale', None) for tf in fit.trials]
    return scales_start([tf.stiffness_scale for tf in fit.trials],
                        [tf.fracture_scale for tf in fit.trials],
                        fit.per_bag if per_bag is None else per_bag,
                        None if any(v is None for v in g) else g,
                        None if any(v is None for v in c) else c)


def per_bag_of(per_bag: dict[str, list[float]], bags: Sequence[str],
               trials: Iterable[Trial]) -> dict[str, list[float]]:
    """
    Return ``per_bag`` for the recordings of ``trials`` only: the warm start of a fit of a subset.

    ``per_bag`` is {key: one value per name of ``bags``}; the result is in the order a fit of
    them keeps (sorted names).

    Parameters
    ----------
    per_bag : dict of str to list of float
        ``'effect.param'`` -> one value per recording of ``bags``.
    bags : sequence of str
        The recordings ``per_bag`` is in the order of.
    trials : iterable of Trial
        The subset's trials (each with its ``bag``).

    Returns
    -------
    dict of str to list of float
        The values of the subset's recordings; ``per_bag`` itself when empty, ``{}`` when a
        recording of ``trials`` is not in ``bags`` (keys of another length are left out).

    """
    if not per_bag:
        return per_bag
    names = sorted({str(tr.bag) for tr in trials})
    index = {str(b): i for i, b in enumerate(bags)}
    if any(name not in index for name in names):
        return {}
    return {key: [vals[index[name]] for name in names] for key, vals in per_bag.items()
            if len(vals) == len(bags)}


def effect_keys(fit_effects: Iterable[str],
                per_bag: Any) -> tuple[list[tuple[str, str]], list[tuple[str, str]]]:
    """
    Return the (effect, parameter) pairs of ``fit_effects`` fitted globally and per bag.

    Parameters
    ----------
    fit_effects : iterable of str
        Names of the effects fitted.
    per_bag : container of tuple
        The ``(effect, parameter)`` keys fitted per recording.

    Returns
    -------
    glob : list of tuple
        The keys fitted globally, in the order of ``fit_effects`` and each effect's
        parameters.
    bag : list of tuple
        The keys fitted per recording.

    """
    glob, bag = [], []
    for name in fit_effects:
        for q in SPECS[name].params:
            key = (name, q.name)
            (bag if key in per_bag else glob).append(key)
    return glob, bag


def bounds_of(key: tuple[str, str]) -> tuple[float, float]:
    """
    Return the (lower, upper) bounds of effect parameter ``key = (effect, parameter)``.

    Parameters
    ----------
    key : tuple of str
        ``(effect, parameter)``, a parameter of the effect library.

    Returns
    -------
    lower, upper : float
        Its library bounds, the parameter's units.

    """
    q = _spec(key)
    return q.lower, q.upper


def fit_bounds(key: tuple[str, str]) -> tuple[float, float]:
    """
    Return the bounds of ``key`` inside a fit.

    A periodic parameter (a phase) gets a period more on each side, so a value near a bound can
    move across it (:func:`wrap_columns` brings it back after); other parameters their library
    bounds.

    Parameters
    ----------
    key : tuple of str
        ``(effect, parameter)``, a parameter of the effect library.

    Returns
    -------
    lower, upper : float
        The bounds in the fit, the parameter's units.

    """
    lo, hi = bounds_of(key)
    period = _spec(key).period
    return (lo - period, hi + period) if period else (lo, hi)


def wrap_columns(theta: np.ndarray,
                 columns: Iterable[tuple[int, tuple[str, str]]]) -> np.ndarray:
    """
    Return ``theta`` with every periodic parameter brought into its library bounds.

    The periodic parameters among ``columns`` (``[(column, key)]``), brought into
    ``[lower, lower + period)``: the same model.

    Parameters
    ----------
    theta : numpy.ndarray
        A fit's parameter vector (left unchanged).
    columns : iterable of tuple
        ``(column, (effect, parameter))`` of the effect parameters in ``theta``.

    Returns
    -------
    numpy.ndarray
        A copy of ``theta``, the periodic parameters wrapped.

    """
    theta = theta.copy()
    for j, key in columns:
        theta[j] = wrapped(key, theta[j])
    return theta


def wrapped(key: tuple[str, str], value: float) -> float:
    """
    Return ``value`` of ``key`` brought into ``[lower, lower + period)`` if it is periodic.

    Parameters
    ----------
    key : tuple of str
        ``(effect, parameter)``, a parameter of the effect library.
    value : float
        Its value, the parameter's units (a phase: rad).

    Returns
    -------
    float
        The value, wrapped when the parameter is periodic, else as given.

    """
    period = _spec(key).period
    if not period:
        return value
    lo = bounds_of(key)[0]
    return lo + (value - lo) % period


def recording_spans(trials: Iterable[Trial]) -> dict[str, tuple[float, float]]:
    """
    Return ``{bag: (first, last sample time)}`` over each recording's trials, s.

    Parameters
    ----------
    trials : iterable of Trial
        The trials (``t``, s; ``bag``).

    Returns
    -------
    dict of str to tuple of float
        The first and last sample time of each recording's trials, s (trials without
        samples left out).

    """
    span = {}
    for tr in trials:
        if len(tr.t):
            lo, hi = span.get(str(tr.bag), (tr.t[0], tr.t[-1]))
            span[str(tr.bag)] = (float(min(lo, tr.t[0])), float(max(hi, tr.t[-1])))
    return span


def effect_columns(eff_keys: Sequence[tuple[str, str]], bag_keys: Sequence[tuple[str, str]],
                   o_e: int, o_b: int, n_bag: int) -> list[tuple[int, tuple[str, str]]]:
    """
    Return ``[(column, key)]`` of the effect parameters in a fit's parameter vector.

    Parameters
    ----------
    eff_keys : sequence of tuple
        ``(effect, parameter)`` of the global effect columns.
    bag_keys : sequence of tuple
        ``(effect, parameter)`` of the per-recording keys.
    o_e : int
        First column of the global effect block.
    o_b : int
        First column of the per-recording block (``n_bag`` columns per key).
    n_bag : int
        Recordings.

    Returns
    -------
    list of tuple
        ``(column, key)``: the global ones, then each per-recording key's columns.

    """
    out = [(o_e + j, key) for j, key in enumerate(eff_keys)]
    for j, key in enumerate(bag_keys):
        out += [(o_b + j * n_bag + b, key) for b in range(n_bag)]
    return out


def _spec(key):
    return next(q for q in SPECS[key[0]].params if q.name == key[1])


def x_scale_of(key: tuple[str, str], value: float) -> float:
    """
    Return the characteristic size of effect parameter ``key`` at ``value``.

    It is the ``x_scale`` of least_squares: the value itself, or 1e-3 of the allowed span near 0; a
    phase's is one radian wherever it is (a phase near 0 is not a small number).

    Parameters
    ----------
    key : tuple of str
        ``(effect, parameter)``, a parameter of the effect library.
    value : float
        Its value, the parameter's units.

    Returns
    -------
    float
        The size, the parameter's units (a periodic one: one radian, ``period / (2 pi)``).

    """
    period = _spec(key).period
    if period:
        return period / (2.0 * math.pi)
    lo, hi = bounds_of(key)
    return max(abs(value), 1e-3 * (hi - lo))


def fd_step(key: tuple[str, str], value: float) -> float:
    """
    Return the relative finite-difference step of an effect parameter at ``value``.

    ``1e-3 max(|value|, 1e-4 (upper - lower)) / max(1, |value|)``.

    Parameters
    ----------
    key : tuple of str
        ``(effect, parameter)``, a parameter of the effect library.
    value : float
        Its value, the parameter's units.

    Returns
    -------
    float
        The relative step (:func:`.jacobian.forward_step`), dimensionless.

    """
    lo, hi = bounds_of(key)
    val = abs(value)
    return 1e-3 * max(val, 1e-4 * (hi - lo)) / max(1.0, val)


class PerRecordingEffects:
    """
    Mixin of fit results with per-recording effects.

    The results have ``params``, ``effects``, ``trials`` (per-trial scales), ``per_bag``
    ('effect.param' -> one value per recording) and ``bags`` (their order).

    Subclasses set ``model_class`` (the model the fit simulates).
    """

    model_class = None

    def reported_stderr(self) -> dict[str, float]:
        """
        Return ``{name: standard error}`` as reported, N and SI.

        The HAC error (``stderr_robust``: residual correlation and misfit counted) where the
        fit has one, else the white one. The white ``stderr`` stays the test statistics': under
        the null of no missing effect the residual is white.

        Returns
        -------
        dict of str to float
            The standard errors by flat name, each parameter's SI unit.

        """
        return {**self.stderr, **self.stderr_robust}

    def without(self, name: str) -> PerRecordingEffects:
        """
        Return a copy of this fit with effect ``name`` switched off (nothing refitted).

        Parameters
        ----------
        name : str
            The effect.

        Returns
        -------
        PerRecordingEffects
            A copy of the fit (its own class), without the effect and its per-recording
            values.

        """
        return replace(self, effects=self.effects.copy().remove(name),
                       per_bag={k: v for k, v in self.per_bag.items()
                                if not k.startswith(name + '.')})

    def trial_effects(self, bag: str) -> Effects:
        """
        Return the effects of recording ``bag`` (per-recording values applied).

        Parameters
        ----------
        bag : str
            The recording's name.

        Returns
        -------
        Effects
            The fit's effects, a copy with the recording's values when it has any
            (the fit's own ``effects`` otherwise).

        """
        if not self.per_bag or str(bag) not in self.bags:
            return self.effects
        eff = self.effects.copy()
        b = self.bags.index(str(bag))
        for key, vals in self.per_bag.items():
            name, param = key.split('.')
            eff.add(name, **{param: vals[b]})
        return eff

    def predict(self, trials: Iterable[Trial]) -> list[Simulation]:
        """
        Return the Simulation of each trial (per-trial scales applied when known).

        Parameters
        ----------
        trials : iterable of Trial
            The trials (``t, x, v`` arrays, SI; ``bag``, ``index``).

        Returns
        -------
        list of Simulation
            One simulation of :attr:`model_class` per trial, in order.

        """
        scales = {(tf.bag, tf.index): specimen_of(tf) for tf in self.trials}
        out = []
        for tr in trials:
            specimen = scales.get((tr.bag, tr.index), ())
            out.append(self.model_class(self.params.scaled(*specimen), self.trial_effects(tr.bag),
                                        check=False).simulate(tr.t, tr.x, tr.v))
        return out


@dataclass(kw_only=True)
class FitResult(PerRecordingEffects):
    """
    The fields every fit result has; keyword-only.

    :class:`.three_phase_fit.ThreePhaseFit` and :class:`.layered_fit.LayeredFit` add their
    model's own.

    Attributes
    ----------
    params : object
        The fitted model parameters (the model's parameter class, SI).
    effects : Effects
        The effects in the model, at their fitted values.
    free : list of str
        Flat names of the model parameters estimated from the data.
    held : dict
        ``{name: reason}``: the parameters held at their prior, and why, in words.
    stderr : dict
        ``{name: standard error}``, SI, from the Jacobian with white residuals
        (``pinv(J^T J) * redchi``): what the diagnosis' tests use.
    correl : dict
        ``{(name_i, name_j): correlation}`` for ``|C| >= 0.1``.
    trials : list
        One :class:`.three_phase_fit.TrialFit` per trial (its specimen scales and NRMSDs).
    nrmsd : float
        NRMSD over all samples (fraction of the force range).
    noise_n : float
        Force noise, N (from free space).
    success, message, nfev, cost : bool, str, int, float
        What ``scipy.optimize.least_squares`` returned (``cost``: half the sum of the squared
        residuals over the noise).
    ndata : int
        Samples fitted.
    bic : float
        Bayesian information criterion of the fit.
    per_bag : dict
        ``'effect.param'`` -> one value per recording, in the order of ``bags``.
    bags : list of str
        The recordings' names.
    stderr_robust : dict
        ``{name: HAC standard error}`` (residual correlation and misfit counted): what the
        reports give (:meth:`reported_stderr`); empty where the fit has none.

    """

    params: Any
    effects: Any
    free: list
    held: dict
    stderr: dict
    correl: dict
    trials: list
    nrmsd: float
    noise_n: float
    success: bool
    message: str
    nfev: int
    cost: float
    ndata: int
    bic: float = float('nan')
    per_bag: dict = field(default_factory=dict)
    bags: list = field(default_factory=list)
    stderr_robust: dict = field(default_factory=dict)
