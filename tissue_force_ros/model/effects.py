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
The effect library (SPEC section 4): physics a model may leave out.

Each effect is a composable term with named SI parameters, defaults and bounds. An
:class:`Effects` set (name -> parameter values) can be added to either model; it compiles to
two arrays (``enabled`` flags and parameter values at fixed offsets) that the model kernels
read, so the same term acts in streaming and in batch. Parameter names accept the aliases
listed, so ``tau_2`` or ``Delta`` work on input; reports use the canonical names.

Terms (``x``, ``v`` measured depth and speed; ``t`` s since the first sample of the recording):

- ``shaft_friction``: ``F += tanh(v/v_s) (c_f + b_f|v|) l``, ``l = max(0, x - x_f*)``.
- ``slow_relaxation``: second Maxwell branch ``dF2/dt = K2 v - F2/tau2`` while in contact.
- ``secondary_fracture``: front force ``+ dF * clip((x_c - x2 + w)/w, 0, 1)`` while ``x_c <= x2``.
- ``sensor_bias_drift``: measured ``F + b0 + b1 t``.
- ``sensor_delay``: measured ``F(t - delay)`` (linear interpolation of past samples).
- ``tool_inertia``: measured ``F + m a``, ``a`` the backward difference of ``v``.
- ``contact_offset``: the model sees ``x - x0``.
- ``tissue_motion``: the model sees ``x - A sin(2 pi f t + phi)`` (and ``v`` minus its rate).
- ``tool_compliance``: the model sees ``x - F/k_t``, ``F`` the tissue force at the same sample
  (implicit: solved at each sample), and the tip's speed.

Order of the measurement chain: tissue force -> ``+ m a`` -> delay -> ``+ b0 + b1 t``.

User effects (``docs/custom_effects.md``): :func:`register_effect` adds a term of your own,
an :class:`EffectSpec` and a vectorised Python function ``term(ctx, **params)`` returning an
additive measured force in N. Its spec joins :data:`SPECS`, :class:`Effects` enables it like
the nine, and batch :meth:`~tissue_force_ros.model.base.Model.simulate` adds its output after
the kernel's measurement chain. :data:`EFFECT_NAMES` stays the nine (the kernel slot order);
:func:`effect_names` lists the nine and the registered ones. The streaming stepper (and the
force node) runs a user term registered with ``stream_window=N`` on the last ``N`` samples at
each step and takes its last value: the same function, so streaming equals batch for a causal
term that looks back at most ``N - 1`` samples; it refuses a term registered without one.

Effects as objects: each built-in effect is a subclass of :class:`Effect`, one instance each
(:data:`BUILTIN_EFFECTS`), carrying what is special about it (its spec, the side it acts on,
whether it moves the fracture drop or the depth origin, its strength parameters, its
"separate" text, its depth remap :meth:`Effect.seen`, its delay :meth:`Effect.time_shift`); a
registered :class:`UserEffect` is an :class:`Effect` with the base class's answers. Code
outside this module asks :func:`effect_object` instead of testing an effect's name
(``tests/test_effect_objects.py``). The diagnosis' side of each effect (starting values read
off a residual, the backends' hooks) is :mod:`..diagnose.candidates`, keyed by these objects:
it needs the diagnosis' region masks and the fits, which the physics core does not import.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
import math
import re
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    import os


@dataclass(frozen=True)
class ParamSpec:
    """
    One SI parameter of an effect: name, default, bounds, unit and meaning.

    Parameters
    ----------
    name : str
        Canonical parameter name.
    default : float
        Default value, in ``unit``.
    lower, upper : float
        Bounds, in ``unit``.
    unit : str
        SI unit text (e.g. ``'N/m'``).
    description : str
        What the parameter means.
    aliases : tuple of str, default ()
        Other names accepted on input.
    per_recording : bool, default False
        One value per bag (e.g. the breathing phase).
    period : float, default 0.0
        A phase: values this far apart are the same (0: none).

    """

    name: str
    default: float
    lower: float
    upper: float
    unit: str
    description: str
    aliases: tuple = ()
    per_recording: bool = False   # one value per bag (e.g. the breathing phase)
    period: float = 0.0           # a phase: values this far apart are the same (0: none)


@dataclass(frozen=True)
class EffectSpec:
    """
    A candidate effect: canonical name, parameters, where it shows and what it means.

    Parameters
    ----------
    name : str
        Canonical effect name.
    params : tuple of ParamSpec
        The effect's parameters, in kernel order.
    phases : tuple of str
        Phases/motion states where the effect is visible (:data:`EFFECT_PHASES`).
    measurement : bool
        True: acts on the sensor signal, not on the tissue.
    sentence : str
        Plain explanation, formatted with the parameters.
    neutral : dict, optional
        Parameter values meaning "no effect".

    """

    name: str
    params: tuple
    phases: tuple                 # phases/motion states where the effect is visible
    measurement: bool             # True: acts on the sensor signal, not on the tissue
    sentence: str                 # plain explanation, formatted with the parameters
    neutral: dict = field(default_factory=dict)  # parameter values meaning "no effect"

    @property
    def param_names(self) -> tuple[str, ...]:
        """The canonical parameter names, in kernel order."""
        return tuple(p.name for p in self.params)


def _p(*args, **kw):
    return ParamSpec(*args, **kw)


#: what an effect acts on: the force (a term added to the tissue's or the sensor's), the depth
#: the tissue sees (a remap of ``x``) or the time of the measured force (a delay)
FORCE_SIDE, DEPTH_SIDE, TIME_SIDE = 'force', 'depth', 'time'


class Effect:
    """
    One effect of the library: what is special about it, in one object.

    The base class holds the defaults ("nothing special"); each built-in effect is a subclass
    (one instance each, :data:`BUILTIN_EFFECTS`) and a registered user effect is a
    :class:`UserEffect`, so every caller asks the object (:func:`effect_object`) instead of
    testing the name. In the manner of pysindy's ``BaseFeatureLibrary`` / ``CustomLibrary``:
    the base defines the interface, a subclass (or a user's functions) fills it in. The
    diagnosis' side of an effect (starting values read off a residual, the backends' hooks)
    is :mod:`..diagnose.candidates`, keyed by these objects.

    Attributes
    ----------
    spec : EffectSpec
        Name, parameters (SI), phases, sentence and neutral values.
    side : str
        :data:`FORCE_SIDE` (default), :data:`DEPTH_SIDE` (the tissue sees another depth) or
        :data:`TIME_SIDE` (the force is read later).
    moves_fracture : bool
        The effect moves where the model's fracture drop lands in the measured signal (a
        depth remap or a delay; ``identify.three_phase_fit.fracture_shift`` knows it).
    static_remap : bool
        A fixed remap of the depth that the baseline's stiffness has absorbed (a surface
        offset, a compliance): the backends re-express the baseline for its starts.
    remap_needs_force : bool
        Its depth remap reads the tissue force (a compliance: ``f / k_t``), so a fit that
        places a fracture through it needs the loading force.
    origin_param : str or None
        The parameter that is the depth origin (m), when the effect is the surface's place.
    frequency_param : str or None
        The frequency parameter (Hz) of a periodic effect.
    depth_param : str or None
        The depth parameter (m) the effect's signature needs the front to pass.
    inverse_strength : bool
        No effect is the strength parameter at infinity (screened as its inverse).
    tied_lower : dict
        ``{param: (base-model parameter, factor)}``: the value at least ``factor`` times the
        base model's (SPEC section 4).
    separate : str
        Which experiment separates the effect from the base parameters it resembles.
    stream_window : int
        Samples a user term needs per streaming step (0: batch only); built-in effects are
        streamed by the model kernels and keep 0 here.

    """

    spec: EffectSpec
    side: str = FORCE_SIDE
    moves_fracture: bool = False
    static_remap: bool = False
    remap_needs_force: bool = False
    origin_param: str | None = None
    frequency_param: str | None = None
    depth_param: str | None = None
    inverse_strength: bool = False
    tied_lower: Mapping[str, tuple[str, float]] = {}
    separate: str = ''
    stream_window: int = 0

    @property
    def name(self) -> str:
        """The effect's canonical name."""
        return self.spec.name

    @property
    def params(self) -> tuple[ParamSpec, ...]:
        """The effect's parameter specs, in kernel order."""
        return self.spec.params

    @property
    def param_names(self) -> tuple[str, ...]:
        """The canonical parameter names, in kernel order."""
        return self.spec.param_names

    @property
    def strength_params(self) -> tuple[str, ...]:
        """The parameters that carry the effect's size (their neutral values: no effect)."""
        return tuple(self.spec.neutral) or (self.spec.params[0].name,)

    @property
    def phase_param(self) -> str | None:
        """The name of the effect's phase parameter (one with a period), or None."""
        return next((q.name for q in self.spec.params if q.period), None)

    def seen(self, values: Mapping[str, float], t: ArrayLike, x: np.ndarray, v: np.ndarray,
             tissue_force: ArrayLike = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """
        Return ``(x, v)`` as the tissue sees them with this effect (default: unchanged).

        Parameters
        ----------
        values : mapping of str to float
            The effect's parameter values, SI.
        t : array_like
            Time, s from the recording's first sample.
        x : numpy.ndarray
            Depth so far remapped, m.
        v : numpy.ndarray
            Speed so far remapped, m/s.
        tissue_force : array_like, default 0.0
            Tissue force at each sample (of ``x``), N: the force the tip lags by.

        Returns
        -------
        x : numpy.ndarray
            Depth the tissue sees, m.
        v : numpy.ndarray
            Speed the tissue sees, m/s.

        """
        return x, v

    def time_shift(self, values: Mapping[str, float]) -> float:
        """
        Return how much later the measured force shows the tissue's, s (default 0).

        Parameters
        ----------
        values : mapping of str to float
            The effect's parameter values, SI.

        Returns
        -------
        float
            The delay, s.

        """
        return 0.0

    def check(self, values: Mapping[str, float], base: Mapping[str, float]) -> list[str]:
        """
        Return the broken :attr:`tied_lower` conditions against base-model values ``base``.

        Parameters
        ----------
        values : mapping of str to float
            The effect's parameter values, SI.
        base : mapping of str to float
            Base-model parameter values (e.g. ``{'tau_s': 0.05}``); missing ones are not checked.

        Returns
        -------
        list of str
            One sentence per broken condition.

        """
        problems = []
        for key, (ref, factor) in self.tied_lower.items():
            if ref in base and values[key] < factor * base[ref]:
                q = next(q for q in self.spec.params if q.name == key)
                problems.append(f'{self.name}.{key} = {values[key]:.6g} {q.unit} must be >= '
                                f'{factor:g} {ref} = {factor * base[ref]:.6g} {q.unit}')
        return problems

    def start_values(self, trials: list, sims: list, sigma: float) -> list[dict[str, float]]:
        """
        Return starting values for the diagnosis' joint fit: one start at the defaults.

        Parameters
        ----------
        trials : list
            The trials (with ``t, x, v, f``).
        sims : list
            The baseline Simulations.
        sigma : float
            The noise level, N.

        Returns
        -------
        list of dict
            One ``{param: value}`` per start, canonical names, every parameter.

        """
        return [{p.name: p.default for p in self.spec.params}]

    def __repr__(self):
        return f'{type(self).__name__}({self.name!r})'


class ShaftFriction(Effect):
    """Friction along the shaft inside the cut (SPEC section 4, ``shaft_friction``)."""

    spec = EffectSpec('shaft_friction', (
        _p('c_f', 2.0e3, 0.0, 1.0e6, 'N/m', 'Coulomb friction per metre of shaft past x_f*'),
        _p('b_f', 0.0, 0.0, 1.0e8, 'N*s/m^2', 'viscous friction per metre of shaft and m/s'),
        _p('v_s', 5.0e-4, 1.0e-6, 0.1, 'm/s', 'speed scale of the tanh stick-slip smoothing'),
    ), ('cutting', 'hold', 'retract'), False,
        'Friction along the shaft inside the cut adds {c_f:.3g} N per metre of shaft past '
        'where the cut began, resisting the motion in both directions.',
        {'c_f': 0.0, 'b_f': 0.0})
    separate = ('holds and retractions after fracture separate shaft friction from the '
                'cutting slope a(v); insert-only recordings cannot')


class SlowRelaxation(Effect):
    """A second, slow Maxwell branch (``slow_relaxation``); ``tau2 >= 10 tau_s``."""

    spec = EffectSpec('slow_relaxation', (
        _p('K2', 1.0e4, 0.0, 1.0e8, 'N/m', 'stiffness of the second Maxwell branch'),
        _p('tau2', 1.0, 1.0e-3, 1.0e3, 's', 'relaxation time of the second branch (>= 10 tau_s)',
           aliases=('tau_2', 'tau')),
    ), ('deformation', 'hold', 'cutting', 'retract'), False,
        'A slow viscoelastic branch (K2 = {K2:.3g} N/m, tau2 = {tau2:.3g} s) makes the force '
        'relax during holds and depend on the speed history.', {'K2': 0.0})
    # a slow relaxation is slow against the tissue's own branch
    tied_lower = {'tau2': ('tau_s', 10.0)}
    separate = ('holds of several seconds (longer than tau2) at more than one depth '
                'separate a slow branch from K1, tau_s and the specimen scales')


class SecondaryFracture(Effect):
    """A second, deeper structure that fractures at ``x2`` (``secondary_fracture``)."""

    spec = EffectSpec('secondary_fracture', (
        _p('dF', 50.0, 0.0, 1.0e4, 'N', 'height of the extra peak before x2',
           aliases=('delta_F', 'DeltaF', 'dF_2')),
        _p('w', 1.0e-3, 1.0e-5, 5.0e-3, 'm', 'width over which the extra force rises',
           aliases=('width',)),
        _p('x2', 0.02, 0.0, 0.5, 'm', 'depth of the second fracture (> x_f*)',
           aliases=('x_2',)),
    ), ('cutting',), False,
        'A second, deeper structure fractures at {x2:.4g} m: the force rises by {dF:.3g} N over '
        'the last {w:.3g} m before it and drops when the front passes.', {'dF': 0.0})
    depth_param = 'x2'
    separate = ('insertions deeper than the suspected structure at several speeds '
                'show whether the extra peak stays at one depth')


class SensorBiasDrift(Effect):
    """An offset of the force sensor and its drift (``sensor_bias_drift``)."""

    spec = EffectSpec('sensor_bias_drift', (
        _p('b0', 0.0, -1.0e3, 1.0e3, 'N', 'sensor offset at the first sample'),
        _p('b1', 0.0, -1.0e2, 1.0e2, 'N/s', 'sensor drift rate'),
    ), ('free', 'deformation', 'cutting', 'hold', 'retract'), True,
        'The force sensor reads {b0:.3g} N off zero, drifting by {b1:.3g} N/s; it is plainest '
        'out of contact.', {'b0': 0.0, 'b1': 0.0})
    separate = ('a few seconds out of contact before and after each insertion pin '
                'the offset and its drift')


class SensorDelay(Effect):
    """The force signal read ``delay`` late (``sensor_delay``): a time-side effect."""

    spec = EffectSpec('sensor_delay', (
        _p('delay', 0.01, 0.0, 0.5, 's', 'measurement delay of the force signal',
           aliases=('Delta', 'delta', 'lag')),
    ), ('deformation', 'fracture'), True,
        'The force signal lags the motion by {delay:.3g} s, visible where the force changes '
        'fast.',
        {'delay': 0.0})
    side = TIME_SIDE
    moves_fracture = True
    separate = ('fast steps (contact, fracture, speed changes) recorded at a high sample '
                'rate separate a delay from the viscous time constant tau_s')

    def time_shift(self, values: Mapping[str, float]) -> float:
        """
        Return the delay ``values['delay']``, s.

        Parameters
        ----------
        values : mapping of str to float
            The effect's parameter values, SI.

        Returns
        -------
        float
            The delay, s.

        """
        return values['delay']


class ToolInertia(Effect):
    """The mass the sensor carries, ``m a`` (``tool_inertia``)."""

    spec = EffectSpec('tool_inertia', (
        _p('m', 0.2, 0.0, 100.0, 'kg', 'mass between the sensor and the tip (a hand-held or '
           'robot-held tool: < 5 kg; a stage, motor or arm link carried by the sensor: more)',
           aliases=('mass',)),
    ), ('free', 'deformation', 'cutting', 'hold', 'retract'), True,
        'The sensor also carries a tool mass of {m:.3g} kg, adding m*a during accelerations.',
        {'m': 0.0})
    separate = ('strong accelerations out of contact (a back-and-forth move in free '
                'space) measure the tool mass alone')


class ContactOffset(Effect):
    """The real surface at ``x0`` (``contact_offset``): the tissue sees ``x - x0``."""

    spec = EffectSpec('contact_offset', (
        _p('x0', 0.0, -0.02, 0.02, 'm', 'depth where the real surface sits', aliases=('x_0',)),
    ), ('deformation',), False,
        'The tissue surface sits at {x0:.3g} m along the axis, not at the assumed entry point.',
        {'x0': 0.0})
    side = DEPTH_SIDE
    moves_fracture = True
    static_remap = True
    origin_param = 'x0'
    separate = ('a known entry point (setup record) or a slow approach through the '
                'surface separates a surface offset from the stiffness polynomial')

    def seen(self, values: Mapping[str, float], t: ArrayLike, x: np.ndarray, v: np.ndarray,
             tissue_force: ArrayLike = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """
        Return ``(x - x0, v)``.

        Parameters
        ----------
        values : mapping of str to float
            The effect's parameter values, SI.
        t : array_like
            Time, s from the recording's first sample.
        x : numpy.ndarray
            Depth so far remapped, m.
        v : numpy.ndarray
            Speed so far remapped, m/s.
        tissue_force : array_like, default 0.0
            Tissue force at each sample (of ``x``), N: the force the tip lags by.

        Returns
        -------
        x : numpy.ndarray
            Depth the tissue sees, m.
        v : numpy.ndarray
            Speed the tissue sees, m/s.

        """
        return x - values['x0'], v


class TissueMotion(Effect):
    """The surface moves, ``A sin(2 pi f t + phi)`` (``tissue_motion``); ``phi`` per recording."""

    spec = EffectSpec('tissue_motion', (
        _p('A', 5.0e-4, 0.0, 0.02, 'm', 'amplitude of the surface motion',
           aliases=('amplitude',)),
        _p('f', 0.25, 0.01, 50.0, 'Hz', 'frequency of the surface motion',
           aliases=('frequency', 'freq')),
        _p('phi', 0.0, -math.pi, math.pi, 'rad', 'phase at the first sample of the recording',
           aliases=('phase',), per_recording=True, period=2.0 * math.pi),
    ), ('deformation', 'cutting', 'hold', 'retract'), False,
        'The tissue moves periodically ({A:.3g} m at {f:.3g} Hz, e.g. breathing), modulating '
        'the force wherever the tool is in contact.', {'A': 0.0})
    side = DEPTH_SIDE
    moves_fracture = True
    frequency_param = 'f'
    separate = ('recordings longer than several periods of the motion, and holds, '
                'separate tissue motion from specimen variability')

    def seen(self, values: Mapping[str, float], t: ArrayLike, x: np.ndarray, v: np.ndarray,
             tissue_force: ArrayLike = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """
        Return ``(x - A sin(2 pi f t + phi), v - A 2 pi f cos(2 pi f t + phi))``.

        Parameters
        ----------
        values : mapping of str to float
            The effect's parameter values, SI.
        t : array_like
            Time, s from the recording's first sample.
        x : numpy.ndarray
            Depth so far remapped, m.
        v : numpy.ndarray
            Speed so far remapped, m/s.
        tissue_force : array_like, default 0.0
            Tissue force at each sample (of ``x``), N: the force the tip lags by.

        Returns
        -------
        x : numpy.ndarray
            Depth the tissue sees, m.
        v : numpy.ndarray
            Speed the tissue sees, m/s.

        """
        w = 2.0 * math.pi * values['f']
        arg = w * np.asarray(t, dtype=float) + values['phi']
        return x - values['A'] * np.sin(arg), v - values['A'] * w * np.cos(arg)


class ToolCompliance(Effect):
    """The tool and its mount yield (``tool_compliance``): the tissue sees ``x - F/k_t``."""

    spec = EffectSpec('tool_compliance', (
        _p('k_t', 1.0e5, 1.0e2, 1.0e10, 'N/m', 'axial stiffness of the tool and its mount',
           aliases=('kt', 'k')),
    ), ('deformation', 'cutting'), False,
        'The tool and its mount yield ({k_t:.3g} N/m): the tip lags the measured pose by F/k_t '
        'at high forces.', {})
    side = DEPTH_SIDE
    moves_fracture = True
    remap_needs_force = True
    static_remap = True
    inverse_strength = True
    separate = ('holds at high force (the tip creeps forward as the force relaxes) and '
                'an independent tip measurement separate tool compliance from tissue '
                'stiffness')

    @property
    def strength_params(self) -> tuple[str, ...]:
        """Return ``('k_t',)``: no effect is ``k_t`` -> infinity, not a neutral value."""
        return ('k_t',)

    def seen(self, values: Mapping[str, float], t: ArrayLike, x: np.ndarray, v: np.ndarray,
             tissue_force: ArrayLike = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """
        Return the tip's ``(x - F/k_t, v - d(F/k_t)/dt)``, ``F`` the sample's own tissue force.

        The kernels' remap (``kernels.compliant_core``): the SPEC's ``x_tip = x - F/k_t`` with
        ``F`` the tissue force at the same sample (the implicit equation the kernels solve),
        and the tip's speed the tool's minus the backward rate of the lag ``F/k_t``
        (:func:`backward_rate`: none at the first sample, nor for scalars). With the force a
        simulation gives at each sample (``Simulation.tissue_force``), these are the tip
        depth and speed the simulation's tissue saw.

        Parameters
        ----------
        values : mapping of str to float
            The effect's parameter values, SI.
        t : array_like
            Time, s from the recording's first sample.
        x : numpy.ndarray
            Depth so far remapped, m.
        v : numpy.ndarray
            Speed so far remapped, m/s.
        tissue_force : array_like, default 0.0
            Tissue force at each sample (of ``x``), N: the force the tip lags by.

        Returns
        -------
        x : numpy.ndarray
            Depth the tissue sees, m.
        v : numpy.ndarray
            Speed the tissue sees, m/s.

        """
        lag = np.asarray(tissue_force, dtype=float) / values['k_t']
        if lag.ndim == 0 or lag.size < 2:
            return x - lag, v
        return x - lag, v - backward_rate(np.broadcast_to(np.asarray(t, dtype=float), lag.shape),
                                          lag)


#: the nine built-in effects of SPEC section 4, in kernel slot order (one object each)
BUILTIN_EFFECTS = (ShaftFriction(), SlowRelaxation(), SecondaryFracture(), SensorBiasDrift(),
                   SensorDelay(), ToolInertia(), ContactOffset(), TissueMotion(),
                   ToolCompliance())
EFFECT_SPECS = tuple(e.spec for e in BUILTIN_EFFECTS)
_BUILTIN = {e.name: e for e in BUILTIN_EFFECTS}
# the depth remaps in the kernels' order (model_kinematics)
_DEPTH_REMAPS = tuple(e for e in BUILTIN_EFFECTS if e.side == DEPTH_SIDE)

SPECS = {s.name: s for s in EFFECT_SPECS}

#: SPEC section 4's conditions that tie an effect parameter to a base-model one:
#: ``(effect, parameter) -> (base parameter, factor)``, the effect's value at least ``factor``
#: times the base's (each effect's :attr:`Effect.tied_lower`)
TIED_LOWER = {(e.name, key): tie for e in BUILTIN_EFFECTS for key, tie in e.tied_lower.items()}
EFFECT_NAMES = tuple(SPECS)
EFFECT_INDEX = {name: i for i, name in enumerate(EFFECT_NAMES)}

# Offsets of each effect's parameters in the kernel parameter vector.
PARAM_OFFSET = {}
_off = 0
for _s in EFFECT_SPECS:
    PARAM_OFFSET[_s.name] = _off
    _off += len(_s.params)
N_EFFECT_PARAMS = _off
del _off, _s


# Where an effect may show: the residual regions of the diagnosis (diagnose/regions.py).
EFFECT_PHASES = ('free', 'contact', 'deformation', 'fracture', 'cutting', 'hold', 'retract')


def canonical_param(effect: str, key: str) -> str:
    """
    Return the canonical name of parameter ``key`` (or an alias) of ``effect``.

    Parameters
    ----------
    effect : str
        Effect name (of the nine or registered).
    key : str
        Parameter name or alias.

    Returns
    -------
    str
        The canonical parameter name.

    Raises
    ------
    ValueError
        If ``effect`` is unknown or has no parameter ``key``.

    """
    spec = _spec(effect)
    for p in spec.params:
        if key == p.name or key in p.aliases:
            return p.name
    raise ValueError(f'effect {effect!r} has no parameter {key!r} '
                     f'(parameters: {", ".join(spec.param_names)})')


def _spec(effect):
    try:
        return SPECS[effect]
    except KeyError:
        raise ValueError(f'unknown effect {effect!r}; known: '
                         f'{", ".join(effect_names())}') from None


# --- user effects -----------------------------------------------------------------------------
@dataclass(frozen=True)
class TermContext:
    """
    What a user effect term receives: one trajectory, arrays of one length, SI, read-only.

    Attributes
    ----------
    t : numpy.ndarray
        Sample times, s, as given to ``simulate`` (from the recording's first sample).
    x : numpy.ndarray
        Measured depth along the insertion axis, m (before contact_offset/tissue_motion/
        tool_compliance: those change what the tissue model sees, not the measured pose).
    v : numpy.ndarray
        Measured speed, m/s.
    a : numpy.ndarray
        Backward difference of ``v``, m/s^2 (``(v[i] - v[i-1]) / (t[i] - t[i-1])``; 0 at the
        first sample and where the time step is 0), as ``tool_inertia`` uses.
    force : numpy.ndarray
        Measured model force before any user term (kernel and its measurement chain), N.
    tissue_force : numpy.ndarray
        Tissue force before the sensor effects, N.
    phase : numpy.ndarray
        Int codes of ``phases.py`` (``phases.PHASE_NAMES``).
    events : numpy.ndarray
        Int bit masks of ``phases.EV_*``.

    """

    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    a: np.ndarray
    force: np.ndarray
    tissue_force: np.ndarray
    phase: np.ndarray
    events: np.ndarray


def backward_rate(t: ArrayLike, y: ArrayLike) -> np.ndarray:
    """
    Backward-difference rate of ``y(t)``; 0 at the first sample and where dt = 0.

    Parameters
    ----------
    t : array_like
        Sample times, s.
    y : array_like
        Values at ``t``.

    Returns
    -------
    numpy.ndarray
        ``dy/dt`` (units of ``y`` per s), the shape of ``y``.

    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    r = np.zeros_like(y)
    if y.size > 1:
        dt = t[1:] - t[:-1]
        # divide only where dt > 0 (no errstate: ~10 us a call, paid per step when streaming)
        np.divide(y[1:] - y[:-1], dt, out=r[1:], where=dt > 0)
    return r


def backward_acceleration(t: ArrayLike, v: ArrayLike) -> np.ndarray:
    """
    Return ``a`` of :class:`TermContext`: backward differences of ``v``, m/s^2.

    Parameters
    ----------
    t : array_like
        Sample times, s.
    v : array_like
        Speeds, m/s.

    Returns
    -------
    numpy.ndarray
        Accelerations, m/s^2.

    """
    return backward_rate(t, v)


def seen_kinematics(effects: Effects | Mapping[str, Mapping[str, float]], t: ArrayLike,
                    x: ArrayLike, v: ArrayLike,
                    tissue_force: ArrayLike = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """
    Return ``(x_m, v_m)``: the depth (m) and speed (m/s) the tissue model sees.

    The same remap as the kernels' (``kernels.model_kinematics``, then
    ``kernels.compliant_core``), vectorised for analysis: ``x - x0`` (contact offset),
    ``x - A sin(2 pi f t + phi)`` and its rate (tissue motion), ``x - F/k_t`` and its rate
    (tool compliance, ``tissue_force`` the tissue force ``F`` at each sample, N: the SPEC's
    implicit equation, the force of the sample itself, as a simulation's ``tissue_force``).
    ``t`` in s from the recording's first sample; scalars or arrays.

    Parameters
    ----------
    effects : Effects or mapping
        The enabled effects, ``{name: {param: value}}`` (only the three above act).
    t : array_like
        Time, s from the recording's first sample.
    x : array_like
        Measured depth, m.
    v : array_like
        Measured speed, m/s.
    tissue_force : array_like, default 0.0
        Tissue force at each sample, N (tool compliance).

    Returns
    -------
    x_m : numpy.ndarray
        Depth the tissue model sees, m.
    v_m : numpy.ndarray
        Speed the tissue model sees, m/s.

    """
    xm = np.array(x, dtype=float)
    vm = np.array(v, dtype=float)
    for e in _DEPTH_REMAPS:          # the kernels' order: offset, motion, compliance
        if e.name in effects:
            xm, vm = e.seen(effects[e.name], t, xm, vm, tissue_force)
    return xm, vm


def _default_starts(spec):
    def starts(trials, sims, sigma):
        return [{p.name: p.default for p in spec.params}]
    return starts


class UserEffect(Effect):
    """
    A registered user effect: its spec, its term and what the diagnosis needs.

    An :class:`Effect` like the nine (the same questions have the same answers for it: a
    force-side term, strength parameters from its neutral values...), with the additive term
    and the starting values the user gave.

    Parameters
    ----------
    spec : EffectSpec
        The effect's spec.
    term : callable
        ``term(ctx, **params) -> array`` of N.
    starts : callable
        ``starts(trials, sims, sigma) -> [{param: value}, ...]``.
    separate : str, default ''
        Which experiment separates the effect from look-alike base parameters.
    stream_window : int, default 0
        Samples the term needs per streaming step (0: batch only).

    Attributes
    ----------
    spec : EffectSpec
        The effect's spec (also ``SPECS[name]``).
    term : callable
        ``term(ctx, **params) -> array`` of N, ``ctx`` a :class:`TermContext`.
    starts : callable
        ``starts(trials, sims, sigma) -> [ {param: value}, ... ]``, starting values for the
        diagnosis' joint fit (the default gives one start at the defaults).
    separate : str
        Which experiment separates the effect from the base parameters it resembles ('' when
        none is known).
    stream_window : int
        Samples the term needs to give its value at the last one (1: it depends on the
        current sample only; ``N``: on the last ``N``, e.g. ``ctx.a`` needs 2); 0: not
        streamable (the streaming stepper and the force node refuse it).

    """

    def __init__(self, spec: EffectSpec, term: Callable[..., ArrayLike],
                 starts: Callable[..., Iterable[Mapping[str, float]]], separate: str = '',
                 stream_window: int = 0) -> None:
        self.spec = spec
        self.term = term
        self.starts = starts
        self.separate = separate
        self.stream_window = stream_window

    def __eq__(self, other):
        return (type(other) is type(self) and
                (self.spec, self.term, self.starts, self.separate, self.stream_window)
                == (other.spec, other.term, other.starts, other.separate, other.stream_window))

    def __hash__(self):
        return hash((self.spec.name, self.term, self.starts, self.separate, self.stream_window))

    def evaluate(self, ctx: TermContext, values: Mapping[str, float]) -> np.ndarray:
        """
        Return the term's force (N, float array of ``ctx.t``'s length) at ``values``.

        Parameters
        ----------
        ctx : TermContext
            The trajectory the term is evaluated on.
        values : mapping of str to float
            The effect's parameter values, canonical names, SI.

        Returns
        -------
        numpy.ndarray
            The term's force, N, one per sample of ``ctx``.

        Raises
        ------
        ValueError
            If the term returns an array that does not broadcast to ``ctx.t``'s length.

        """
        n = ctx.t.shape[0]
        out = self.term(ctx, **{p.name: float(values[p.name]) for p in self.spec.params})
        try:
            out = np.broadcast_to(np.asarray(out, dtype=float), (n,))
        except (ValueError, TypeError):
            raise ValueError(f'user effect {self.name!r}: term returned shape '
                             f'{np.shape(out)}, expected ({n},) (one force in N per '
                             'sample)') from None
        return out

    def start_values(self, trials: list, sims: list, sigma: float) -> list[dict[str, float]]:
        """
        Call :attr:`starts` and return its starts checked: canonical names, every parameter.

        Missing parameters take their defaults; aliases are accepted.

        Parameters
        ----------
        trials : list
            The trials (with ``t, x, v, f``), passed on to :attr:`starts`.
        sims : list
            The baseline Simulations, passed on to :attr:`starts`.
        sigma : float
            The noise level, N, passed on to :attr:`starts`.

        Returns
        -------
        list of dict
            One ``{param: value}`` per start, canonical names, every parameter.

        Raises
        ------
        ValueError
            On an unknown parameter, an empty list or a value out of bounds.

        """
        raw = list(self.starts(trials, sims, sigma) or ())
        if not raw:
            raise ValueError(f'user effect {self.name!r}: starts() gave no starting values')
        out = []
        for d in raw:
            vals = Effects().add(self.name, **dict(d))
            problems = vals.validate()
            if problems:
                raise ValueError(f'user effect {self.name!r}: starts() gave {d!r}: '
                                 + '; '.join(problems))
            out.append(vals[self.name])
        return out


_USER = {}   # name -> UserEffect, in registration order
_NAME_RE = re.compile(r'^[A-Za-z_][A-Za-z0-9_]*$')


def _check_spec(spec):
    """Return the problems of a user EffectSpec (empty when it can be registered)."""
    problems = []
    if not isinstance(spec, EffectSpec):
        return [f'spec must be an EffectSpec, got {type(spec).__name__}']
    if not isinstance(spec.name, str) or not _NAME_RE.match(spec.name):
        problems.append(f'name {spec.name!r} must be an identifier (letters, digits, _)')
    params = spec.params
    if not isinstance(params, tuple) or not params:
        return problems + ['params must be a non-empty tuple of ParamSpec']
    seen = {}
    for q in params:
        if not isinstance(q, ParamSpec):
            problems.append(f'parameter {q!r} is not a ParamSpec')
            continue
        if not isinstance(q.name, str) or not _NAME_RE.match(q.name):
            problems.append(f'parameter name {q.name!r} must be an identifier')
        for key in (q.name,) + tuple(q.aliases):
            if key in seen:
                problems.append(f'parameter name or alias {key!r} used twice '
                                f'({seen[key]} and {q.name})')
            seen[key] = q.name
        bounds = (q.default, q.lower, q.upper)
        if not all(isinstance(b, (int, float)) and math.isfinite(b) for b in bounds):
            problems.append(f'{q.name}: default and bounds must be finite numbers, got '
                            f'default {q.default!r} in [{q.lower!r}, {q.upper!r}]')
        elif not q.lower < q.upper:
            problems.append(f'{q.name}: lower bound {q.lower:.6g} must be < upper bound '
                            f'{q.upper:.6g} {q.unit}')
        elif not q.lower <= q.default <= q.upper:
            problems.append(f'{q.name}: default {q.default:.6g} {q.unit} is outside '
                            f'[{q.lower:.6g}, {q.upper:.6g}]')
        if not q.unit:
            problems.append(f'{q.name}: unit is empty (SI unit text, e.g. "N/m")')
        if isinstance(q.period, bool) or not (isinstance(q.period, (int, float))
                                              and math.isfinite(q.period) and q.period >= 0):
            problems.append(f'{q.name}: period must be a finite number >= 0 (0: not a phase)')
        elif q.period and all(isinstance(b, (int, float)) and math.isfinite(b)
                              for b in (q.lower, q.upper)) \
                and abs(q.period - (q.upper - q.lower)) > 1e-9 * q.period:
            # the fits report a phase wrapped into [lower, lower + period): the library bounds
            problems.append(f'{q.name}: period {q.period:.6g} must equal upper - lower '
                            f'({q.upper - q.lower:.6g}) for a phase')
    if problems:
        return problems
    by_name = {q.name: q for q in params}
    if not spec.neutral:
        problems.append('neutral is empty: give the parameter values meaning "no effect" '
                        '(the diagnosis tests that the fitted interval excludes them)')
    for key, val in dict(spec.neutral).items():
        if key not in by_name:
            problems.append(f'neutral names {key!r}, not a parameter '
                            f'({", ".join(by_name)})')
        elif not (isinstance(val, (int, float)) and by_name[key].lower <= val
                  <= by_name[key].upper):
            q = by_name[key]
            problems.append(f'neutral {key} = {val!r} is outside [{q.lower:.6g}, '
                            f'{q.upper:.6g}] {q.unit}')
    phases = tuple(spec.phases) if isinstance(spec.phases, (tuple, list)) else None
    if not phases:
        problems.append(f'phases must be a non-empty tuple of {", ".join(EFFECT_PHASES)}')
    else:
        bad = [p for p in phases if p not in EFFECT_PHASES]
        if bad:
            problems.append(f'unknown phase(s) {", ".join(map(repr, bad))}; known: '
                            f'{", ".join(EFFECT_PHASES)}')
    if not isinstance(spec.sentence, str) or not spec.sentence.strip():
        problems.append('sentence is empty (one plain sentence, formatted with the parameters)')
    else:
        try:
            spec.sentence.format(**{q.name: q.default for q in params})
        except (KeyError, IndexError, ValueError) as exc:
            problems.append(f'sentence does not format with the parameters: {exc!r}')
    return problems


#: the longest ``stream_window`` a user effect may declare, samples (a Python term evaluated on
#: this many samples at every 1 kHz tick of the force node: about 0.1 ms a tick)
MAX_STREAM_WINDOW = 4096


def register_effect(spec: EffectSpec, term: Callable[..., ArrayLike],
                    starts: Callable[..., Iterable[Mapping[str, float]]] | None = None,
                    separate: str = '', replace: bool = False,
                    stream_window: int = 0) -> UserEffect:
    """
    Register a user effect term; return its :class:`UserEffect`.

    Parameters
    ----------
    spec : EffectSpec
        :class:`EffectSpec` with a new identifier as name, a non-empty tuple of
        :class:`ParamSpec` (SI unit, finite bounds, default inside them), the phases where
        it shows (:data:`EFFECT_PHASES`), ``measurement`` (True for a sensor-side term), a
        sentence formatted with the parameters and ``neutral`` ({param: value} meaning "no
        effect", at least one).
    term : callable
        ``term(ctx, **params) -> array``: the additive measured force, N, one per sample of
        ``ctx`` (a :class:`TermContext`), vectorised with numpy.
    starts : callable, optional
        ``starts(trials, sims, sigma) -> list of {param: value}``, starting values for the
        diagnosis (``trials`` with ``t, x, v, f``; ``sims`` the baseline Simulations;
        ``sigma`` the noise level, N); default: one start at the spec defaults.
    separate : str, default ''
        Which experiment separates the effect from look-alike base parameters.
    replace : bool, default False
        Allow re-registering a user effect of the same name (a reloaded module).
    stream_window : int, default 0
        Samples the term looks at to give its value at the last of them (1: pointwise in the
        current sample; ``N`` for a causal term with ``N - 1`` samples of memory; at most
        :data:`MAX_STREAM_WINDOW`); the streaming stepper and the force node evaluate the
        term on that many latest samples per step, so streaming equals batch exactly for such
        a term. 0 (default): batch only, the stepper refuses the effect.

    Returns
    -------
    UserEffect
        The registered effect (its spec also joins :data:`SPECS`).

    Raises
    ------
    ValueError
        On a name of the nine, an already registered name (unless ``replace``), a malformed
        spec, a term/starts that is not callable or a bad ``stream_window``.

    """
    problems = _check_spec(spec)
    if not problems:
        if spec.name in EFFECT_NAMES:
            problems.append(f'{spec.name!r} is one of the nine built-in effects of SPEC '
                            'section 4; choose another name')
        elif spec.name in _USER and not replace:
            problems.append(f'a user effect {spec.name!r} is already registered '
                            '(unregister_effect() it first, or pass replace=True)')
    if not callable(term):
        problems.append('term must be callable: term(ctx, **params) -> force array, N')
    if starts is not None and not callable(starts):
        problems.append('starts must be callable: starts(trials, sims, sigma) -> [dict]')
    if not isinstance(separate, str):
        problems.append('separate must be a str')
    if isinstance(stream_window, bool) or not isinstance(stream_window, int) \
            or not 0 <= stream_window <= MAX_STREAM_WINDOW:
        problems.append(f'stream_window must be an int in [0, {MAX_STREAM_WINDOW}] (samples '
                        f'the term looks back, 0: batch only), got {stream_window!r}')
    if problems:
        name = getattr(spec, 'name', spec)
        raise ValueError(f'cannot register effect {name!r}: ' + '; '.join(problems))
    spec = EffectSpec(spec.name, tuple(spec.params), tuple(spec.phases), bool(spec.measurement),
                      spec.sentence, dict(spec.neutral))
    user = UserEffect(spec, term, starts if starts is not None else _default_starts(spec),
                      separate, int(stream_window))
    _USER.pop(spec.name, None)
    _USER[spec.name] = user
    SPECS[spec.name] = spec
    return user


def unregister_effect(name: str) -> bool:
    """
    Remove user effect ``name``; return True if it was registered (the nine stay).

    Parameters
    ----------
    name : str
        The user effect's name.

    Returns
    -------
    bool
        True if ``name`` was registered.

    Raises
    ------
    ValueError
        If ``name`` is one of the nine built-in effects.

    """
    if name in EFFECT_NAMES:
        raise ValueError(f'{name!r} is a built-in effect and cannot be unregistered')
    SPECS.pop(name, None)
    return _USER.pop(name, None) is not None


def effect_object(name: str) -> Effect:
    """
    Return the :class:`Effect` ``name``: one of the nine or a registered user effect.

    Parameters
    ----------
    name : str
        Effect name.

    Returns
    -------
    Effect
        The effect's object (a :class:`UserEffect` for a registered one).

    Raises
    ------
    ValueError
        If no effect of that name is known.

    """
    found = _BUILTIN.get(name) or _USER.get(name)
    if found is None:
        raise ValueError(f'unknown effect {name!r}; known: {", ".join(effect_names())}')
    return found


def user_effect(name: str) -> UserEffect | None:
    """
    Return the registered :class:`UserEffect` ``name``, or None (also for the nine).

    Parameters
    ----------
    name : str
        Effect name.

    Returns
    -------
    UserEffect or None
        The registered user effect, None if there is none of that name.

    """
    return _USER.get(name)


def user_effects() -> tuple[UserEffect, ...]:
    """
    Return the registered user effects, in registration order.

    Returns
    -------
    tuple of UserEffect
        The registered user effects.

    """
    return tuple(_USER.values())


def effect_names() -> tuple[str, ...]:
    """
    Return the nine built-in effect names, then the registered user effects' names.

    Returns
    -------
    tuple of str
        :data:`EFFECT_NAMES`, then the user effects in registration order.

    """
    return EFFECT_NAMES + tuple(_USER)


def load_effects_module(module: str | os.PathLike[str]) -> tuple[str, ...]:
    """
    Import ``module`` (dotted name, or a path to a ``.py`` file) so it registers its effects.

    The diagnose CLI's ``--effects-module MODULE`` calls this. A module already imported is
    not run again (its effects stay registered).

    Parameters
    ----------
    module : str or os.PathLike
        Dotted module name, or a path to a ``.py`` file.

    Returns
    -------
    tuple of str
        The names of the user effects registered by this import, in order.

    Raises
    ------
    ValueError
        If the module cannot be found.

    """
    import importlib
    import importlib.util
    import os
    import sys
    before = set(_USER)
    text = str(module)
    if text.endswith('.py') or os.sep in text:
        path = os.path.abspath(text)
        if not os.path.isfile(path):
            raise ValueError(f'effects module {text!r}: no such file')
        mod_name = 'tissue_force_user_effects_' + re.sub(r'\W', '_', os.path.splitext(
            os.path.basename(path))[0])
        if mod_name not in sys.modules:
            spec = importlib.util.spec_from_file_location(mod_name, path)
            mod = importlib.util.module_from_spec(spec)
            sys.modules[mod_name] = mod
            try:
                spec.loader.exec_module(mod)
            except BaseException:
                sys.modules.pop(mod_name, None)
                raise
    else:
        try:
            importlib.import_module(text)
        except ModuleNotFoundError as exc:
            if exc.name and text.startswith(exc.name):
                raise ValueError(f'effects module {text!r} not found on the Python path '
                                 '(give a dotted module name or a path to a .py file)') from None
            raise
    return tuple(n for n in _USER if n not in before)


def user_force(effects: Effects, t: ArrayLike, x: ArrayLike, v: ArrayLike, force: ArrayLike,
               tissue_force: ArrayLike, phase: ArrayLike,
               events: ArrayLike) -> np.ndarray | None:
    """
    Return the summed force of the enabled user effects (N array), or None when there are none.

    Every term sees the same context (``force`` before any user term), so their sum does not
    depend on their order.

    Parameters
    ----------
    effects : Effects
        The enabled effects (only the user effects among them act here).
    t : array_like
        Sample times, s from the recording's first sample.
    x : array_like
        Measured depths, m.
    v : array_like
        Measured speeds, m/s.
    force : array_like
        Measured model force before any user term, N.
    tissue_force : array_like
        Tissue force before the sensor effects, N.
    phase : array_like
        Phase codes of ``phases.py``.
    events : array_like
        Event bit masks of ``phases.EV_*``.

    Returns
    -------
    numpy.ndarray or None
        The summed user terms, N, one per sample; None when no user effect is enabled.

    Raises
    ------
    ValueError
        If ``effects`` enables a user effect that is no longer registered.

    """
    names = effects.user_names()
    if not names:
        return None
    ctx = _context(t, x, v, force, tissue_force, phase, events)
    total = np.zeros(ctx.t.shape[0])
    for name in names:
        total = total + _USER[name].evaluate(ctx, effects[name])
    return total


def _readonly(a, dtype=float):
    a = np.array(a, dtype=dtype)
    a.flags.writeable = False
    return a


def _context(t, x, v, force, tissue_force, phase, events):
    return TermContext(_readonly(t), _readonly(x), _readonly(v),
                       _readonly(backward_acceleration(t, v)), _readonly(force),
                       _readonly(tissue_force), _readonly(phase, np.int64),
                       _readonly(events, np.int64))


class Effects:
    """
    A set of enabled effects with their parameter values (SI).

    ``Effects({'shaft_friction': {'c_f': 1500.0}})`` enables friction with ``c_f`` given and
    the other parameters at their defaults. Iterating yields the enabled effect names: the nine
    in canonical order, then registered user effects in registration order.

    Parameters
    ----------
    mapping : mapping, optional
        ``{name: {param: value}}`` (parameter names or aliases, SI; ``None`` or ``{}`` for
        all defaults); default: no effect enabled.

    Raises
    ------
    ValueError
        On an unknown effect or parameter (from :meth:`add`).

    """

    def __init__(self, mapping: Mapping[str, Mapping[str, float] | None] | None = None) -> None:
        self._values = {}
        for name, params in (mapping or {}).items():
            self.add(name, **(params or {}))

    def add(self, name: str, **params: float) -> Effects:
        """
        Enable effect ``name`` with ``params`` (others at their defaults); return self.

        Parameters
        ----------
        name : str
            Effect name (of the nine or registered).
        **params : float
            Parameter values, SI, by canonical name or alias; a parameter already set here
            and not given keeps its value.

        Returns
        -------
        Effects
            ``self``.

        Raises
        ------
        ValueError
            On an unknown effect or parameter.

        """
        spec = _spec(name)
        values = {p.name: p.default for p in spec.params}
        values.update(self._values.get(name, {}))
        for key, val in params.items():
            values[canonical_param(name, key)] = float(val)
        self._values[name] = values
        return self

    def remove(self, name: str) -> Effects:
        """
        Disable effect ``name`` (no error if it was not enabled); return self.

        Parameters
        ----------
        name : str
            Effect name.

        Returns
        -------
        Effects
            ``self``.

        """
        self._values.pop(name, None)
        return self

    def copy(self) -> Effects:
        """
        Return an independent copy.

        Returns
        -------
        Effects
            A copy whose values are not shared with this set.

        """
        out = Effects()
        out._values = {k: dict(v) for k, v in self._values.items()}
        return out

    def __iter__(self):
        user = [n for n in _USER if n in self._values]
        rest = [n for n in self._values if n not in SPECS]   # unregistered since added
        return iter([n for n in EFFECT_NAMES if n in self._values] + user + rest)

    def user_names(self) -> list[str]:
        """
        Return the enabled user effects (not of the nine), in registration order.

        Returns
        -------
        list of str
            The names of the enabled user effects.

        Raises
        ------
        ValueError
            If one was unregistered after it was enabled here.

        """
        gone = [n for n in self._values if n not in SPECS]
        if gone:
            raise ValueError(f'effect(s) {", ".join(map(repr, gone))} enabled here are no '
                             'longer registered (register_effect() them again)')
        return [n for n in _USER if n in self._values]

    def __contains__(self, name):
        return name in self._values

    def __len__(self):
        return len(self._values)

    def __getitem__(self, name):
        return dict(self._values[name])

    def __repr__(self):
        return f'Effects({self.to_dict()!r})'

    def to_dict(self) -> dict[str, dict[str, float]]:
        """
        Return ``{name: {param: value}}`` of the enabled effects, canonical names.

        Returns
        -------
        dict
            ``{name: {param: value}}``, SI, in iteration order.

        """
        return {n: dict(self._values[n]) for n in self}

    def validate(self, tau_s: float | None = None) -> list[str]:
        """
        Return a list of broken rules (empty when every value is within its bounds).

        Parameters
        ----------
        tau_s : float, optional
            The base model's relaxation time, s; when given, ``slow_relaxation.tau2`` must be
            at least 10 ``tau_s``.

        Returns
        -------
        list of str
            One sentence per broken rule.

        """
        problems = []
        for name in self:
            if name not in SPECS:
                problems.append(f'effect {name!r} is not registered any more')
                continue
            for p in SPECS[name].params:
                val = self._values[name][p.name]
                if not math.isfinite(val):
                    problems.append(f'{name}.{p.name} = {val} is not finite')
                elif not (p.lower <= val <= p.upper):
                    problems.append(f'{name}.{p.name} = {val:.6g} {p.unit} is outside '
                                    f'[{p.lower:.6g}, {p.upper:.6g}]')
        if tau_s is not None:
            for name in self:
                if name in _BUILTIN:
                    problems += _BUILTIN[name].check(self._values[name], {'tau_s': tau_s})
        return problems

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """
        Return ``(enabled, values)`` float64 arrays in kernel layout.

        Returns
        -------
        enabled : numpy.ndarray
            1.0 for each of the nine enabled, in :data:`EFFECT_NAMES` order.
        values : numpy.ndarray
            The nine effects' parameter values (defaults where not enabled), SI, at the
            offsets of ``PARAM_OFFSET``.

        """
        enabled = np.zeros(len(EFFECT_NAMES))
        values = np.zeros(max(N_EFFECT_PARAMS, 1))
        for name in EFFECT_NAMES:
            off = PARAM_OFFSET[name]
            vals = self._values.get(name)
            for j, p in enumerate(SPECS[name].params):
                values[off + j] = vals[p.name] if vals else p.default
            if vals is not None:
                enabled[EFFECT_INDEX[name]] = 1.0
        return enabled, values

    @classmethod
    def parse(cls, texts: Iterable[str] | None) -> Effects:
        """
        Build from CLI strings ``'NAME=k=v,k=v'`` (or just ``'NAME'`` for defaults).

        Parameters
        ----------
        texts : iterable of str or None
            The ``--effect`` arguments.

        Returns
        -------
        Effects
            The effects enabled by ``texts``.

        Raises
        ------
        ValueError
            On an unknown effect or parameter, or a malformed value.

        """
        eff = cls()
        for text in texts or ():
            name, _, rest = text.partition('=')
            params = {}
            for item in filter(None, rest.split(',')):
                key, sep, val = item.partition('=')
                if not sep:
                    raise ValueError(f'--effect {text!r}: expected k=v, got {item!r}')
                try:
                    params[key.strip()] = float(val)
                except ValueError:
                    raise ValueError(f'--effect {text!r}: {val!r} is not a number') from None
            eff.add(name.strip(), **params)
        return eff
