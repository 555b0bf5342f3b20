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
Three-phase tissue force model (paper 000; SPEC section 2): deformation, fracture, cutting.

``ThreePhaseParams`` holds the SI parameters. ``ThreePhaseModel(params, effects)`` gives a
streaming :class:`~tissue_force_ros.model.base.Stepper` (one ``step(x, v, dt)`` per tick) and a
batch :meth:`simulate` over whole trajectories; both run the same kernel
(``kernels.tp_step``), so they agree to rounding.

Deformation: ``F = max(0, F_S(x) + F_D)``, ``F_S = a1 x + a2 x^2 + a3 x^3`` (eq. 12),
``dF_D/dt = K1 v - F_D/tau_s`` integrated exactly for piecewise-constant ``v``. Fracture at the
first ``v > 0, x >= X_f(v) = h0 + h1 v + h2 v^2`` (eq. 27) with
``F_f* = G(v) = g0 + g1 v + g2 v^2``
(eq. 28). Cutting: each advance ``dx`` of the front at ``v > 0`` adds ``a(v) dx`` to the front
force, ``a(v) = sum_k c_k v^k`` (eq. 30), floored at ``f_floor``; behind the front the force
unloads linearly over ``delta_back``; ``x <= 0`` after fracture is the exit.

Registered user effects (``effects.register_effect``, ``docs/custom_effects.md``) are added to
the measured force by the batch :meth:`simulate` only; the stepper refuses them.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
import math

import numpy as np
from numpy.typing import ArrayLike

from . import kernels as k
from .base import Model


@dataclass
class ThreePhaseParams:
    """
    Parameters of the three-phase model, SI.

    Attributes
    ----------
    fs_coeffs : list of float
        ``[a1, a2, a3]`` of ``F_S``, N/m, N/m^2, N/m^3.
    K1 : float
        Maxwell-branch stiffness, N/m.
    tau_s : float
        Relaxation time, s.
    xf_coeffs : list of float
        ``[h0, h1, h2]`` of ``X_f(v)``, m, s, s^2/m.
    ff_coeffs : list of float
        ``[g0, g1, g2]`` of ``G(v)``, N, N*s/m, N*s^2/m^2.
    cut_slope_coeffs : list of float
        ``[c0..c4]`` of ``a(v)``, N/m, N*s/m^2, N*s^2/m^3, ...
    f_floor : float
        Lowest front force while cutting, N (not in the paper; default 0).
    delta_back : float
        Unloading distance behind the front, m (not in the paper; default 1 mm).

    Raises
    ------
    ValueError
        If a coefficient list has the wrong length (3, 3, 3 and 5 coefficients).

    """

    fs_coeffs: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    K1: float = 0.0
    tau_s: float = 0.02
    xf_coeffs: list = field(default_factory=lambda: [0.01, 0.0, 0.0])
    ff_coeffs: list = field(default_factory=lambda: [1.0, 0.0, 0.0])
    cut_slope_coeffs: list = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0, 0.0])
    f_floor: float = 0.0
    delta_back: float = 1.0e-3

    _LENGTHS = {'fs_coeffs': 3, 'xf_coeffs': 3, 'ff_coeffs': 3, 'cut_slope_coeffs': 5}

    def __post_init__(self):
        for name, n in self._LENGTHS.items():
            val = [float(c) for c in getattr(self, name)]
            if len(val) != n:
                raise ValueError(f'three_phase.{name} needs {n} coefficients, got {len(val)}')
            setattr(self, name, val)
        for name in ('K1', 'tau_s', 'f_floor', 'delta_back'):
            setattr(self, name, float(getattr(self, name)))

    # --- conversions ---------------------------------------------------------------------
    def to_array(self) -> np.ndarray:
        """
        Return the kernel parameter vector (``kernels.P_*`` layout).

        Returns
        -------
        numpy.ndarray
            The parameters, SI, float64 of length ``kernels.N_TP``.

        """
        p = np.zeros(k.N_TP)
        p[k.P_FS:k.P_FS + 3] = self.fs_coeffs
        p[k.P_K1] = self.K1
        p[k.P_TAU] = self.tau_s
        p[k.P_XF:k.P_XF + 3] = self.xf_coeffs
        p[k.P_FF:k.P_FF + 3] = self.ff_coeffs
        p[k.P_CUT:k.P_CUT + 5] = self.cut_slope_coeffs
        p[k.P_FLOOR] = self.f_floor
        p[k.P_BACK] = self.delta_back
        return p

    @classmethod
    def from_array(cls, p: ArrayLike) -> ThreePhaseParams:
        """
        Inverse of :meth:`to_array`.

        Parameters
        ----------
        p : array_like
            A kernel parameter vector (``kernels.P_*`` layout), SI.

        Returns
        -------
        ThreePhaseParams
            The parameters it holds.

        """
        p = np.asarray(p, dtype=float)
        return cls(list(p[k.P_FS:k.P_FS + 3]), p[k.P_K1], p[k.P_TAU],
                   list(p[k.P_XF:k.P_XF + 3]), list(p[k.P_FF:k.P_FF + 3]),
                   list(p[k.P_CUT:k.P_CUT + 5]), p[k.P_FLOOR], p[k.P_BACK])

    def to_dict(self) -> dict[str, float | list[float]]:
        """
        Return the ``three_phase:`` namespace of a parameter file (plain floats).

        Returns
        -------
        dict
            ``{field: value}``, floats and lists of floats, SI.

        """
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: dict[str, float | list[float]]) -> ThreePhaseParams:
        """
        Build from a ``three_phase:`` mapping; unknown keys are an error.

        Parameters
        ----------
        d : dict
            ``{field: value}``, SI; fields left out take their defaults.

        Returns
        -------
        ThreePhaseParams
            The parameters.

        Raises
        ------
        ValueError
            On an unknown key (or a coefficient list of the wrong length).

        """
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f'unknown three_phase parameter(s): {", ".join(sorted(unknown))}')
        return cls(**d)

    def scaled(self, stiffness_scale: float = 1.0, fracture_scale: float = 1.0,
               fracture_force_scale: float = 1.0, cutting_scale: float = 1.0) -> ThreePhaseParams:
        """
        Return a specimen variant (SPEC section 4: each trial its own stiffness and fracture).

        Forces (``F_S``, ``K1``, ``G``, ``a(v)``, ``F_floor``) times ``stiffness_scale``;
        ``X_f`` times ``fracture_scale``; ``G`` also times ``fracture_force_scale`` and the
        cutting law (``a(v)`` and the floor it settles on) also times ``cutting_scale``, so a
        trial's force at rupture and its cutting law can vary apart from its stiffness (paper
        000, Table 3). Specimen variability is modelled this way, not as an effect.

        Parameters
        ----------
        stiffness_scale : float, default 1.0
            Factor on the forces (``F_S``, ``K1``, ``G``, ``a(v)``, ``F_floor``).
        fracture_scale : float, default 1.0
            Factor on ``X_f``.
        fracture_force_scale : float, default 1.0
            Further factor on ``G``.
        cutting_scale : float, default 1.0
            Further factor on the cutting law (``a(v)`` and ``f_floor``).

        Returns
        -------
        ThreePhaseParams
            The variant (``tau_s`` and ``delta_back`` unchanged).

        """
        s = float(stiffness_scale)
        g = s * float(fracture_force_scale)
        c = s * float(cutting_scale)
        return ThreePhaseParams([k * s for k in self.fs_coeffs], self.K1 * s, self.tau_s,
                                [k * fracture_scale for k in self.xf_coeffs],
                                [k * g for k in self.ff_coeffs],
                                [k * c for k in self.cut_slope_coeffs],
                                self.f_floor * c, self.delta_back)

    # --- closed forms used by tests and checks ----------------------------------------------
    def f_static(self, x: ArrayLike) -> ArrayLike:
        """
        ``F_S(x)``, N (eq. 12).

        Parameters
        ----------
        x : float or numpy.ndarray
            Depth, m.

        Returns
        -------
        float or numpy.ndarray
            ``a1 x + a2 x^2 + a3 x^3``, N.

        """
        a1, a2, a3 = self.fs_coeffs
        return x * (a1 + x * (a2 + x * a3))

    def x_fracture(self, v: ArrayLike) -> ArrayLike:
        """
        ``X_f(v)``, m (eq. 27).

        Parameters
        ----------
        v : float or numpy.ndarray
            Speed, m/s.

        Returns
        -------
        float or numpy.ndarray
            ``h0 + h1 v + h2 v^2``, m.

        """
        h0, h1, h2 = self.xf_coeffs
        return h0 + v * (h1 + v * h2)

    def f_fracture(self, v: ArrayLike) -> ArrayLike:
        """
        ``G(v)``, N (eq. 28).

        Parameters
        ----------
        v : float or numpy.ndarray
            Speed, m/s.

        Returns
        -------
        float or numpy.ndarray
            ``g0 + g1 v + g2 v^2``, N.

        """
        g0, g1, g2 = self.ff_coeffs
        return g0 + v * (g1 + v * g2)

    def cut_slope(self, v: ArrayLike) -> ArrayLike:
        """
        ``a(v)``, N/m (eq. 30).

        Parameters
        ----------
        v : float or numpy.ndarray
            Speed, m/s.

        Returns
        -------
        float or numpy.ndarray
            ``sum_k c_k v^k``, N/m (not floored).

        """
        return sum(c * v ** i for i, c in enumerate(self.cut_slope_coeffs))

    def f_deformation_constant_speed(self, x: ArrayLike, v: float) -> ArrayLike:
        """
        Eq. 11: ``F_S(x) + K1 v tau (1 - exp(-x/(v tau)))`` from rest at constant ``v``.

        Parameters
        ----------
        x : float or numpy.ndarray
            Depth, m.
        v : float
            Constant speed, m/s (> 0).

        Returns
        -------
        float or numpy.ndarray
            Deformation force, N.

        """
        return self.f_static(x) + self.K1 * v * self.tau_s * (1.0 - np.exp(-x / (v * self.tau_s)))

    def validate(self) -> list[str]:
        """
        Return the list of broken physical rules (empty when the set is usable).

        Returns
        -------
        list of str
            One sentence per broken rule.

        """
        problems = []
        for f in fields(self):
            vals = getattr(self, f.name)
            for val in (vals if isinstance(vals, list) else [vals]):
                if not math.isfinite(val):
                    problems.append(f'three_phase.{f.name} has a non-finite value {val}')
        if self.K1 < 0:
            problems.append(f'negative stiffness: K1 = {self.K1:.6g} N/m < 0')
        if self.tau_s <= 0:
            problems.append(f'tau_s = {self.tau_s:.6g} s must be > 0')
        if self.fs_coeffs[0] < 0:
            problems.append(f'negative stiffness: a1 = {self.fs_coeffs[0]:.6g} N/m < 0 '
                            '(F_S must rise from the surface)')
        if self.delta_back <= 0:
            problems.append(f'delta_back = {self.delta_back:.6g} m must be > 0')
        if self.f_floor < 0:
            problems.append(f'f_floor = {self.f_floor:.6g} N must be >= 0')
        return problems


class ThreePhaseModel(Model):
    """
    Three-phase model with optional effects; see the module docstring for the equations.

    Parameters
    ----------
    params : ThreePhaseParams
        The model's parameters, SI.
    effects : Effects or mapping, optional
        The enabled effects (see :class:`~tissue_force_ros.model.base.Model`).
    check : bool, default True
        Validate the parameters and effects.

    Raises
    ------
    ValueError
        If ``check`` and a parameter or effect value breaks a rule.

    """

    name = 'three_phase'
    params_class = ThreePhaseParams

    def kernel_params(self) -> np.ndarray:
        """
        Return the kernel parameter vector.

        Returns
        -------
        numpy.ndarray
            :meth:`ThreePhaseParams.to_array` of the model's parameters.

        """
        return self.params.to_array()

    _step_kernel = staticmethod(k.tp_step)
    _batch_kernel = staticmethod(k.tp_batch)
