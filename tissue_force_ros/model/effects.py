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
- ``tool_compliance``: the model sees ``x - F/k_t`` (``F`` of the previous step).

Order of the measurement chain: tissue force -> ``+ m a`` -> delay -> ``+ b0 + b1 t``.
"""

from dataclasses import dataclass, field
import math

import numpy as np


@dataclass(frozen=True)
class ParamSpec:
    """One SI parameter of an effect: name, default, bounds, unit and meaning."""

    name: str
    default: float
    lower: float
    upper: float
    unit: str
    description: str
    aliases: tuple = ()
    per_recording: bool = False   # one value per bag (e.g. the breathing phase)


@dataclass(frozen=True)
class EffectSpec:
    """A candidate effect: canonical name, parameters, where it shows and what it means."""

    name: str
    params: tuple
    phases: tuple                 # phases/motion states where the effect is visible
    measurement: bool             # True: acts on the sensor signal, not on the tissue
    sentence: str                 # plain explanation, formatted with the parameters
    neutral: dict = field(default_factory=dict)  # parameter values meaning "no effect"

    @property
    def param_names(self):
        """Return the canonical parameter names, in kernel order."""
        return tuple(p.name for p in self.params)


def _p(*args, **kw):
    return ParamSpec(*args, **kw)


EFFECT_SPECS = (
    EffectSpec('shaft_friction', (
        _p('c_f', 2.0e3, 0.0, 1.0e6, 'N/m', 'Coulomb friction per metre of shaft past x_f*'),
        _p('b_f', 0.0, 0.0, 1.0e8, 'N*s/m^2', 'viscous friction per metre of shaft and m/s'),
        _p('v_s', 5.0e-4, 1.0e-6, 0.1, 'm/s', 'speed scale of the tanh stick-slip smoothing'),
    ), ('cutting', 'hold', 'retract'), False,
        'Friction along the shaft inside the cut adds {c_f:.3g} N per metre of shaft past the '
        'fracture point, resisting the motion in both directions.', {'c_f': 0.0, 'b_f': 0.0}),
    EffectSpec('slow_relaxation', (
        _p('K2', 1.0e4, 0.0, 1.0e8, 'N/m', 'stiffness of the second Maxwell branch'),
        _p('tau2', 1.0, 1.0e-3, 1.0e3, 's', 'relaxation time of the second branch (>= 10 tau_s)',
           aliases=('tau_2', 'tau')),
    ), ('deformation', 'hold', 'cutting', 'retract'), False,
        'A slow viscoelastic branch (K2 = {K2:.3g} N/m, tau2 = {tau2:.3g} s) makes the force '
        'relax during holds and depend on the speed history.', {'K2': 0.0}),
    EffectSpec('secondary_fracture', (
        _p('dF', 50.0, 0.0, 1.0e4, 'N', 'height of the extra peak before x2',
           aliases=('delta_F', 'DeltaF', 'dF_2')),
        _p('w', 1.0e-3, 1.0e-5, 5.0e-3, 'm', 'width over which the extra force rises',
           aliases=('width',)),
        _p('x2', 0.02, 0.0, 0.5, 'm', 'depth of the second fracture (> x_f*)',
           aliases=('x_2',)),
    ), ('cutting',), False,
        'A second, deeper structure fractures at {x2:.4g} m: the force rises by {dF:.3g} N over '
        'the last {w:.3g} m before it and drops when the front passes.', {'dF': 0.0}),
    EffectSpec('sensor_bias_drift', (
        _p('b0', 0.0, -1.0e3, 1.0e3, 'N', 'sensor offset at the first sample'),
        _p('b1', 0.0, -1.0e2, 1.0e2, 'N/s', 'sensor drift rate'),
    ), ('free', 'deformation', 'cutting', 'hold', 'retract'), True,
        'The force sensor reads {b0:.3g} N off zero, drifting by {b1:.3g} N/s; it is plainest '
        'out of contact.', {'b0': 0.0, 'b1': 0.0}),
    EffectSpec('sensor_delay', (
        _p('delay', 0.01, 0.0, 0.5, 's', 'measurement delay of the force signal',
           aliases=('Delta', 'delta', 'lag')),
    ), ('deformation', 'fracture'), True,
        'The force signal lags the motion by {delay:.3g} s, visible at contact and fracture.',
        {'delay': 0.0}),
    EffectSpec('tool_inertia', (
        _p('m', 0.2, 0.0, 5.0, 'kg', 'mass between the sensor and the tip (a hand-held or '
           'robot-held tool: < 5 kg)', aliases=('mass',)),
    ), ('free', 'deformation', 'cutting', 'hold', 'retract'), True,
        'The sensor also carries a tool mass of {m:.3g} kg, adding m*a during accelerations.',
        {'m': 0.0}),
    EffectSpec('contact_offset', (
        _p('x0', 0.0, -0.02, 0.02, 'm', 'depth where the real surface sits', aliases=('x_0',)),
    ), ('deformation',), False,
        'The tissue surface sits at {x0:.3g} m along the axis, not at the assumed entry point.',
        {'x0': 0.0}),
    EffectSpec('tissue_motion', (
        _p('A', 5.0e-4, 0.0, 0.02, 'm', 'amplitude of the surface motion',
           aliases=('amplitude',)),
        _p('f', 0.25, 0.01, 50.0, 'Hz', 'frequency of the surface motion',
           aliases=('frequency', 'freq')),
        _p('phi', 0.0, -math.pi, math.pi, 'rad', 'phase at the first sample of the recording',
           aliases=('phase',), per_recording=True),
    ), ('deformation', 'cutting', 'hold', 'retract'), False,
        'The tissue moves periodically ({A:.3g} m at {f:.3g} Hz, e.g. breathing), modulating '
        'the force wherever the tool is in contact.', {'A': 0.0}),
    EffectSpec('tool_compliance', (
        _p('k_t', 1.0e5, 1.0e2, 1.0e10, 'N/m', 'axial stiffness of the tool and its mount',
           aliases=('kt', 'k')),
    ), ('deformation', 'cutting'), False,
        'The tool and its mount yield ({k_t:.3g} N/m): the tip lags the measured pose by F/k_t '
        'at high forces.', {}),
)

SPECS = {s.name: s for s in EFFECT_SPECS}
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


def canonical_param(effect, key):
    """Return the canonical name of parameter ``key`` (or an alias) of ``effect``."""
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
        raise ValueError(f'unknown effect {effect!r}; known: {", ".join(EFFECT_NAMES)}') from None


class Effects:
    """
    A set of enabled effects with their parameter values (SI).

    ``Effects({'shaft_friction': {'c_f': 1500.0}})`` enables friction with ``c_f`` given and
    the other parameters at their defaults. Iterating yields the enabled effect names in
    canonical order.
    """

    def __init__(self, mapping=None):
        self._values = {}
        for name, params in (mapping or {}).items():
            self.add(name, **(params or {}))

    def add(self, name, **params):
        """Enable effect ``name`` with ``params`` (others at their defaults); return self."""
        spec = _spec(name)
        values = {p.name: p.default for p in spec.params}
        values.update(self._values.get(name, {}))
        for key, val in params.items():
            values[canonical_param(name, key)] = float(val)
        self._values[name] = values
        return self

    def remove(self, name):
        """Disable effect ``name`` (no error if it was not enabled); return self."""
        self._values.pop(name, None)
        return self

    def copy(self):
        """Return an independent copy."""
        return Effects({k: dict(v) for k, v in self._values.items()})

    def __iter__(self):
        return iter([n for n in EFFECT_NAMES if n in self._values])

    def __contains__(self, name):
        return name in self._values

    def __len__(self):
        return len(self._values)

    def __getitem__(self, name):
        return dict(self._values[name])

    def __repr__(self):
        return f'Effects({self.to_dict()!r})'

    def to_dict(self):
        """Return ``{name: {param: value}}`` of the enabled effects, canonical names."""
        return {n: dict(self._values[n]) for n in self}

    def validate(self, tau_s=None):
        """Return a list of broken rules (empty when every value is within its bounds)."""
        problems = []
        for name in self:
            for p in SPECS[name].params:
                val = self._values[name][p.name]
                if not math.isfinite(val):
                    problems.append(f'{name}.{p.name} = {val} is not finite')
                elif not (p.lower <= val <= p.upper):
                    problems.append(f'{name}.{p.name} = {val:.6g} {p.unit} is outside '
                                    f'[{p.lower:.6g}, {p.upper:.6g}]')
        if 'slow_relaxation' in self and tau_s is not None:
            tau2 = self._values['slow_relaxation']['tau2']
            if tau2 < 10.0 * tau_s:
                problems.append(f'slow_relaxation.tau2 = {tau2:.6g} s must be >= 10 tau_s '
                                f'= {10.0 * tau_s:.6g} s')
        return problems

    def arrays(self):
        """Return ``(enabled, values)`` float64 arrays in kernel layout."""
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
    def parse(cls, texts):
        """
        Build from CLI strings ``'NAME=k=v,k=v'`` (or just ``'NAME'`` for defaults).

        :raises ValueError: on an unknown effect or parameter, or a malformed value.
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
