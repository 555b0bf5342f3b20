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
Layered cohesive-derived insertion profile (paper 001; SPEC section 3), a 1-D reduced model.

``LayeredParams`` holds the SI parameters as flat arrays (ROS 2 parameter compatible);
``LayeredModel(params, effects)`` gives the streaming
:class:`~tissue_force_ros.model.base.Stepper` and the batch :meth:`~LayeredModel.simulate`, both
running ``layered_kernels.ly_step``. Force = stiffness + cutting + friction (paper eq. 1):

- indentation stiffness of the layer at the front ``8 mu_i int_0^d r(s) ds`` (held across the
  fascia below the layer, restarting from 0 at the next layer's top);
- cutting ``G_c d_minor`` and, at each fascia interface, a bilinear cohesive law acting on the
  crack area ``A_c = pi d_minor h_f`` (the puncture peak and drop; drop work ``A_c G_c``);
- the neo-Hookean cavity pressure ``p = mu (ln lam + (1 - lam^-2)/2)`` on the taper and shaft:
  its axial resultant on the taper (wedge) and the friction ``mu_f N tanh(v/v_eps)``.

The derivations, assumptions and measured figures are in ``docs/layered_model.md``.
``layered_preset(name)`` returns one of the six puncture cases ``LAYERED_PRESETS``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
import math

import numpy as np
from numpy.typing import ArrayLike

from . import kernels as k
from . import layered_kernels as lk
from . import presets_layered as pl
from .base import derive_velocity, Model, Simulation

LAYER_KEYS = ('layer_tops', 'layer_thicknesses', 'layer_mu')
INTERFACE_KEYS = ('interface_depths', 'interface_thickness', 'interface_K', 'interface_sigma_mn',
                  'interface_G_c', 'interface_delta0', 'interface_delta_f')
CONSISTENCY_TOL = 0.05   # SPEC section 3: a law broken by more than 5 % is reported


def _mm(x):
    return f'{x * 1e3:.4g} mm'


@dataclass
class LayeredParams:
    """
    Parameters of the layered model, SI, as flat arrays (one value per layer or interface).

    Attributes
    ----------
    layer_names : list of str
        Muscle names, top to bottom.
    layer_tops : list of float
        Depth of each layer's top, m (the first is 0: the tissue surface).
    layer_thicknesses : list of float
        Thickness of each layer, m; the fascia gap below layer i is
        ``layer_tops[i+1] - bottom_i``; the last layer continues below its bottom.
    layer_mu : list of float
        Neo-Hookean shear modulus of each layer, Pa (Ogden alpha = 2).
    interface_depths : list of float
        Top ``z_j`` of each fascia interface (cohesive zone), m.
    interface_thickness : list of float
        Fascia thickness ``h_f`` of each interface, m (one number is used for every one).
    interface_K : list of float
        Crack opening stiffness, Pa/m.
    interface_sigma_mn : list of float
        Maximum nominal stress (damage initiation), Pa.
    interface_G_c : list of float
        Fracture toughness (area under the traction-separation law), J/m^2.
    interface_delta0 : list of float
        Published crack initiation displacement, m (checked, see below).
    interface_delta_f : list of float
        Published critical failure displacement, m (checked, see below).
    cutting_G_c : float
        Toughness of the muscle along the crack path, J/m^2 (default: the mean interface
        G_c, as the paper fits one law per case along the whole path).
    tool_tip_radius : float
        Radius R_t of the rounded nose, m.
    tool_minor_diameter : float
        Diameter where the taper starts (slit width d_minor), m.
    tool_major_diameter : float
        Shaft diameter, m.
    tool_taper_length : float
        Length of the taper from the minor to the major diameter, m.
    friction_coefficient : float
        Coulomb coefficient mu_f between tool and tissue.
    v_eps : float
        Smoothing speed of the friction sign, ``tanh(v/v_eps)``, m/s (not in the paper).
    delta_back : float
        Unloading distance of the front terms behind the front, m (not in the paper).

    Raises
    ------
    ValueError
        If the per-layer lists do not match ``layer_tops`` in length, or the per-interface
        lists ``interface_depths``.

    Notes
    -----
    The kernel builds the traction-separation law from ``K``, ``sigma_mn`` and ``G_c``, the
    three inputs of an ABAQUS cohesive section: ``delta0 = sigma_mn / K`` and
    ``delta_f = 2 G_c / sigma_mn``. The published ``delta0``/``delta_f`` are kept for the
    consistency rules of :meth:`validate` (more than 5 % off is reported) and for the paper's
    geometric constraints.

    """

    layer_names: list = field(default_factory=list)
    layer_tops: list = field(default_factory=list)
    layer_thicknesses: list = field(default_factory=list)
    layer_mu: list = field(default_factory=list)
    interface_depths: list = field(default_factory=list)
    interface_thickness: list = field(default_factory=list)
    interface_K: list = field(default_factory=list)
    interface_sigma_mn: list = field(default_factory=list)
    interface_G_c: list = field(default_factory=list)
    interface_delta0: list = field(default_factory=list)
    interface_delta_f: list = field(default_factory=list)
    cutting_G_c: float = None
    tool_tip_radius: float = 0.5e-3
    tool_minor_diameter: float = 1.0e-3
    tool_major_diameter: float = 4.0e-3
    tool_taper_length: float = 7.0e-3
    friction_coefficient: float = 0.3
    v_eps: float = 1.0e-4
    delta_back: float = 1.0e-3

    _SCALARS = ('tool_tip_radius', 'tool_minor_diameter', 'tool_major_diameter',
                'tool_taper_length', 'friction_coefficient', 'v_eps', 'delta_back')

    def __post_init__(self):
        n_l = len(self.layer_tops)
        for name in LAYER_KEYS:
            val = [float(c) for c in getattr(self, name)]
            if len(val) != n_l:
                raise ValueError(f'layered.{name} has {len(val)} values, layer_tops has {n_l}')
            setattr(self, name, val)
        names = [str(s) for s in self.layer_names] or [f'layer {i}' for i in range(n_l)]
        if len(names) != n_l:
            raise ValueError(f'layered.layer_names has {len(names)} names, layer_tops has {n_l}')
        self.layer_names = names
        n_j = len(self.interface_depths)
        if isinstance(self.interface_thickness, (int, float)):
            self.interface_thickness = [self.interface_thickness] * n_j
        for name in INTERFACE_KEYS:
            val = [float(c) for c in getattr(self, name)]
            if len(val) != n_j:
                raise ValueError(f'layered.{name} has {len(val)} values, interface_depths has '
                                 f'{n_j}')
            setattr(self, name, val)
        if self.cutting_G_c is None:
            self.cutting_G_c = float(np.mean(self.interface_G_c)) if n_j else 0.0
        self.cutting_G_c = float(self.cutting_G_c)
        for name in self._SCALARS:
            setattr(self, name, float(getattr(self, name)))

    # --- sizes and derived geometry --------------------------------------------------------
    @property
    def n_layers(self) -> int:
        """The number of muscle layers."""
        return len(self.layer_tops)

    @property
    def n_interfaces(self) -> int:
        """The number of fascia interfaces."""
        return len(self.interface_depths)

    @property
    def layer_bottoms(self) -> list[float]:
        """The depth of each layer's bottom, m."""
        return [t + h for t, h in zip(self.layer_tops, self.layer_thicknesses)]

    def crack_area(self, j: int) -> float:
        """
        Return ``A_c = pi d_minor h_f`` of interface ``j``, m^2 (the wall the nose cuts).

        Parameters
        ----------
        j : int
            Interface index.

        Returns
        -------
        float
            The crack area, m^2.

        """
        return math.pi * self.tool_minor_diameter * self.interface_thickness[j]

    def kernel_delta0(self, j: int) -> float:
        """
        Return the initiation opening the kernel uses, ``sigma_mn / K``, m.

        Parameters
        ----------
        j : int
            Interface index.

        Returns
        -------
        float
            ``delta0`` of interface ``j``, m.

        """
        return self.interface_sigma_mn[j] / self.interface_K[j]

    def kernel_delta_f(self, j: int) -> float:
        """
        Return the failure opening the kernel uses, ``2 G_c / sigma_mn``, m.

        Parameters
        ----------
        j : int
            Interface index.

        Returns
        -------
        float
            ``delta_f`` of interface ``j``, m.

        """
        return 2.0 * self.interface_G_c[j] / self.interface_sigma_mn[j]

    def puncture_peak_force(self, j: int) -> float:
        """
        Return the cohesive peak force ``A_c sigma_mn`` of interface ``j``, N.

        Parameters
        ----------
        j : int
            Interface index.

        Returns
        -------
        float
            The peak force, N.

        """
        return self.crack_area(j) * self.interface_sigma_mn[j]

    def puncture_work(self, j: int) -> float:
        """
        Return the work released by the puncture of interface ``j``, ``A_c G_c``, J.

        Parameters
        ----------
        j : int
            Interface index.

        Returns
        -------
        float
            The drop work, J.

        """
        return self.crack_area(j) * self.interface_G_c[j]

    @property
    def cutting_force(self) -> float:
        """The steady cutting force ``G_c d_minor``, N."""
        return self.cutting_G_c * self.tool_minor_diameter

    # --- conversions ---------------------------------------------------------------------
    def to_array(self) -> np.ndarray:
        """
        Return the kernel parameter vector (``layered_kernels.H_*`` header, then arrays).

        Returns
        -------
        numpy.ndarray
            The packed parameters, SI, float64, contiguous.

        Raises
        ------
        ValueError
            If there are more interfaces than the state vector holds
            (``kernels.MAX_INTERFACES``).

        """
        n_l, n_j = self.n_layers, self.n_interfaces
        if n_j > k.MAX_INTERFACES:
            raise ValueError(f'at most {k.MAX_INTERFACES} interfaces fit the state vector, '
                             f'got {n_j}')
        rt = self.tool_tip_radius
        r1 = 0.5 * self.tool_minor_diameter
        r2 = 0.5 * self.tool_major_diameter
        lt = self.tool_taper_length
        sn = rt - math.sqrt(max(rt * rt - r1 * r1, 0.0))
        tan = (r2 - r1) / lt if lt > 0 else 0.0
        lam2 = r2 / r1 if r1 > 0 else 1.0
        h = np.zeros(lk.H_LEN)
        h[lk.H_L] = n_l
        h[lk.H_J] = n_j
        h[lk.H_RT] = rt
        h[lk.H_R1] = r1
        h[lk.H_R2] = r2
        h[lk.H_LT] = lt
        h[lk.H_SN] = sn
        h[lk.H_SE] = sn + lt
        h[lk.H_TAN] = tan
        h[lk.H_DMIN] = self.tool_minor_diameter
        h[lk.H_MUF] = self.friction_coefficient
        h[lk.H_VEPS] = self.v_eps
        h[lk.H_BACK] = self.delta_back
        h[lk.H_FCUT] = self.cutting_force
        qwe = math.pi * r1 * r1 * (lam2 * lam2 - 1.0) * math.log(lam2) if lam2 > 1 else 0.0
        h[lk.H_QWE] = qwe
        h[lk.H_QNE] = qwe / tan if tan > 0 else 0.0
        h[lk.H_QSH] = 2.0 * math.pi * r2 * lk.cavity_pressure(lam2)
        h[lk.H_IN] = lk._circle_area(rt, sn) if rt > 0 else 0.0
        h[lk.H_IE] = h[lk.H_IN] + lt * 0.5 * (r1 + r2)
        spans = self.layer_tops[1:] + [lk.BIG]
        area = [self.crack_area(j) for j in range(n_j)]
        d0 = [s / kk if kk > 0 else lk.BIG
              for s, kk in zip(self.interface_sigma_mn, self.interface_K)]
        df = [2.0 * g / s if s > 0 else 0.0
              for g, s in zip(self.interface_G_c, self.interface_sigma_mn)]
        blocks = [(lk.H_OFF_TOP, self.layer_tops), (lk.H_OFF_THICK, self.layer_thicknesses),
                  (lk.H_OFF_MU, self.layer_mu), (lk.H_OFF_SPAN, spans),
                  (lk.H_OFF_Z, self.interface_depths), (lk.H_OFF_H, self.interface_thickness),
                  (lk.H_OFF_AC, area), (lk.H_OFF_K, self.interface_K),
                  (lk.H_OFF_SIG, self.interface_sigma_mn), (lk.H_OFF_D0, d0),
                  (lk.H_OFF_DF, df)]
        off = lk.H_LEN
        parts = [h]
        for slot, arr in blocks:
            h[slot] = off
            parts.append(np.asarray(arr, dtype=float).reshape(-1))
            off += len(arr)
        return np.ascontiguousarray(np.concatenate(parts))

    def to_dict(self) -> dict[str, float | list]:
        """
        Return the ``layered:`` namespace of a parameter file (flat lists and floats).

        Returns
        -------
        dict
            ``{field: value}``, SI.

        """
        out = {}
        for f in fields(self):
            val = getattr(self, f.name)
            out[f.name] = list(val) if isinstance(val, list) else val
        return out

    @classmethod
    def from_dict(cls, d: dict[str, float | list]) -> LayeredParams:
        """
        Build from a ``layered:`` mapping; unknown keys are an error.

        Parameters
        ----------
        d : dict
            ``{field: value}``, SI; fields left out take their defaults.

        Returns
        -------
        LayeredParams
            The parameters.

        Raises
        ------
        ValueError
            On an unknown key (or lists of mismatched lengths).

        """
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f'unknown layered parameter(s): {", ".join(sorted(unknown))}')
        return cls(**d)

    def scaled(self, stiffness_scale: float = 1.0, fracture_scale: float = 1.0) -> LayeredParams:
        """
        Return a specimen variant: moduli times ``stiffness_scale``, strengths ``fracture_scale``.

        ``stiffness_scale`` multiplies every shear modulus (indentation, cavity wedge and
        friction scale with it); ``fracture_scale`` multiplies ``K``, ``sigma_mn``, ``G_c`` of
        every interface and the cutting toughness, so ``delta0``, ``delta_f`` (the geometric
        constraints) and the law's consistency are kept. With both scales equal to ``s`` the
        whole force is ``s`` times the original. Specimen variability is modelled this way,
        not as an effect.

        Parameters
        ----------
        stiffness_scale : float, default 1.0
            Factor on every shear modulus.
        fracture_scale : float, default 1.0
            Factor on ``K``, ``sigma_mn``, ``G_c`` of every interface and on ``cutting_G_c``.

        Returns
        -------
        LayeredParams
            The variant.

        """
        s = float(stiffness_scale)
        f = float(fracture_scale)
        d = self.to_dict()
        d['layer_mu'] = [m * s for m in self.layer_mu]
        for key in ('interface_K', 'interface_sigma_mn', 'interface_G_c'):
            d[key] = [v * f for v in getattr(self, key)]
        d['cutting_G_c'] = self.cutting_G_c * f
        return LayeredParams(**d)

    def shifted(self, dz: float | ArrayLike) -> LayeredParams:
        """
        Return the same tissue with its interfaces ``dz`` deeper, m (one value or one each).

        The surface stays at 0 and the last layer's bottom where it was; the layer below
        interface ``j`` starts ``dz[j]`` deeper too. The diagnosis uses it to re-express a fit
        for an effect that changes the depth the tissue sees (a contact offset: every
        interface ``x0`` shallower in the tissue's own depth).

        Parameters
        ----------
        dz : float or array_like
            Shift, m: one for every interface, or one per interface.

        Returns
        -------
        LayeredParams
            The shifted tissue.

        Raises
        ------
        ValueError
            If ``dz`` is a sequence whose length is not the number of interfaces.

        """
        n_j = self.n_interfaces
        dz = [float(d) for d in (dz if np.ndim(dz) else [dz] * n_j)]
        if len(dz) != n_j:
            raise ValueError(f'shifted: {len(dz)} shifts for {n_j} interfaces')
        d = self.to_dict()
        d['interface_depths'] = [z + s for z, s in zip(self.interface_depths, dz)]
        move_top = [0.0] + [dz[min(i - 1, n_j - 1)] if n_j else 0.0
                            for i in range(1, self.n_layers)]
        move_bottom = [dz[i] if i < n_j else 0.0 for i in range(self.n_layers)]
        if self.n_layers:
            move_bottom[-1] = 0.0
        d['layer_tops'] = [t + m for t, m in zip(self.layer_tops, move_top)]
        d['layer_thicknesses'] = [h + b - m for h, b, m in
                                  zip(self.layer_thicknesses, move_bottom, move_top)]
        return LayeredParams(**d)

    def without_interface(self, j: int) -> LayeredParams:
        """
        Return the tissue without interface ``j``: the layers above and below it become one.

        The merged layer keeps the upper layer's name and modulus and reaches the lower
        layer's bottom. (The diagnosis asks whether a drop is a fascia or a structure inside
        one layer, a secondary fracture.)

        Parameters
        ----------
        j : int
            Interface index.

        Returns
        -------
        LayeredParams
            The tissue with one interface and one layer fewer.

        """
        d = self.to_dict()
        for key in INTERFACE_KEYS:
            d[key] = [v for i, v in enumerate(getattr(self, key)) if i != j]
        keep = [i for i in range(self.n_layers) if i != j + 1]
        for key in ('layer_names',) + tuple(LAYER_KEYS):
            d[key] = [getattr(self, key)[i] for i in keep]
        if j + 1 < self.n_layers:
            d['layer_thicknesses'][j] = self.layer_bottoms[j + 1] - self.layer_tops[j]
        return LayeredParams(**d)

    # --- closed forms (the kernel's own functions, vectorised) -------------------------------
    def _vec(self, fn, *args):
        p = self.to_array()
        arrs = np.broadcast_arrays(*[np.asarray(a, dtype=float) for a in args])
        out = np.array([fn(p, *vals) for vals in zip(*[a.ravel() for a in arrs])], dtype=float)
        return out.reshape(arrs[0].shape) if arrs[0].ndim else float(out[0])

    def tool_radius(self, s: ArrayLike) -> float | np.ndarray:
        """
        Return the tool radius ``r(s)`` at ``s`` behind the apex, m.

        Parameters
        ----------
        s : float or array_like
            Distance behind the apex, m.

        Returns
        -------
        float or numpy.ndarray
            The radius, m (a float for a scalar ``s``).

        """
        return self._vec(lk.tool_radius, s)

    def indentation_area(self, d: ArrayLike) -> float | np.ndarray:
        """
        Return ``I(d) = int_0^d r(s) ds``, m^2 (stiffness = ``8 mu I``).

        Parameters
        ----------
        d : float or array_like
            Penetration, m.

        Returns
        -------
        float or numpy.ndarray
            ``I(d)``, m^2 (a float for a scalar ``d``).

        """
        return self._vec(lk.tool_area, d)

    def stiffness_force(self, i: int, d: ArrayLike) -> float | np.ndarray:
        """
        Return the indentation force of layer ``i`` at penetration ``d`` into it, N.

        Parameters
        ----------
        i : int
            Layer index.
        d : float or array_like
            Penetration below the layer's top, m.

        Returns
        -------
        float or numpy.ndarray
            The force, N (a float for a scalar ``d``).

        """
        p = self.to_array()
        top = self.layer_tops[i]
        d = np.asarray(d, dtype=float)
        out = np.array([lk.stiffness(p, i, top + dd) for dd in d.ravel()])
        return out.reshape(d.shape) if d.ndim else float(out[0])

    @staticmethod
    def cavity_pressure(mu: float, lam: ArrayLike) -> float | np.ndarray:
        """
        Return the pressure of a neo-Hookean cylindrical cavity at stretch ``lam``, Pa.

        Parameters
        ----------
        mu : float
            Shear modulus, Pa.
        lam : float or array_like
            Hoop stretch of the cavity wall.

        Returns
        -------
        float or numpy.ndarray
            ``mu (ln lam + (1 - lam^-2)/2)``, Pa (a float for a scalar ``lam``).

        """
        lam = np.asarray(lam, dtype=float)
        out = np.array([lk.cavity_pressure(v) for v in lam.ravel()]).reshape(lam.shape)
        return mu * (out if lam.ndim else float(out))

    def cavity_normal_force(self, x: ArrayLike) -> float | np.ndarray:
        """
        Return ``N(x)``, the normal force of the cavity pressure on the tool at depth x, N.

        Parameters
        ----------
        x : float or array_like
            Tip depth, m.

        Returns
        -------
        float or numpy.ndarray
            ``N(x)``, N (a float for a scalar ``x``).

        """
        return self._vec(lambda p, xx: lk.cavity_forces(p, xx)[0], x)

    def cavity_wedge_force(self, x: ArrayLike) -> float | np.ndarray:
        """
        Return ``W(x)``, the axial resultant of the cavity pressure on the taper, N.

        Parameters
        ----------
        x : float or array_like
            Tip depth, m.

        Returns
        -------
        float or numpy.ndarray
            ``W(x)``, N (a float for a scalar ``x``).

        """
        return self._vec(lambda p, xx: lk.cavity_forces(p, xx)[1], x)

    def cohesive_traction(self, j: int, delta: ArrayLike,
                          dmax: ArrayLike = 0.0) -> float | np.ndarray:
        """
        Return the traction ``T_j(delta)`` of interface ``j`` with history ``dmax``, Pa.

        Parameters
        ----------
        j : int
            Interface index.
        delta : float or array_like
            Crack opening, m.
        dmax : float or array_like, default 0.0
            Largest opening so far (damage history), m.

        Returns
        -------
        float or numpy.ndarray
            The traction, Pa.

        """
        area = self.crack_area(j)
        return self._vec(lambda p, d, m: lk.cohesive_force(p, j, d, m), delta, dmax) / area

    # --- rules and facts -----------------------------------------------------------------
    def validate(self) -> list[str]:
        """
        Return the list of broken physical rules, each naming the rule and the value.

        Returns
        -------
        list of str
            One sentence per broken rule (empty when the set is usable).

        """
        problems = []
        for f in fields(self):
            if f.name == 'layer_names':
                continue
            vals = getattr(self, f.name)
            for i, val in enumerate(vals if isinstance(vals, list) else [vals]):
                if not math.isfinite(val):
                    problems.append(f'layered.{f.name}[{i}] has a non-finite value {val}')
        if problems:
            return problems
        if self.n_layers == 0:
            problems.append('layered: at least one layer is needed (layer_tops is empty)')
            return problems
        tops, thick = self.layer_tops, self.layer_thicknesses
        if tops[0] != 0.0:
            problems.append(f'layered.layer_tops[0] = {tops[0]:.6g} m must be 0: the entry '
                            'point is the tissue surface (use contact_offset for a shifted one)')
        for i in range(self.n_layers):
            name = self.layer_names[i]
            if thick[i] <= 0:
                problems.append(f'layered.layer_thicknesses[{i}] ({name}) = {thick[i]:.6g} m '
                                'must be > 0')
            if i + 1 < self.n_layers and tops[i] + thick[i] > tops[i + 1] + 1e-12:
                problems.append(f'layers overlap: {name} ends at {_mm(tops[i] + thick[i])}, '
                                f'below the top of {self.layer_names[i + 1]} at '
                                f'{_mm(tops[i + 1])}')
            if self.layer_mu[i] < 0:
                problems.append(f'negative shear modulus: layer_mu[{i}] ({name}) = '
                                f'{self.layer_mu[i]:.6g} Pa < 0')
        if self.n_interfaces > k.MAX_INTERFACES:
            problems.append(f'layered: {self.n_interfaces} interfaces, at most '
                            f'{k.MAX_INTERFACES} fit the state vector')
        d_min, d_maj = self.tool_minor_diameter, self.tool_major_diameter
        for j in range(self.n_interfaces):
            z = self.interface_depths[j]
            kk = self.interface_K[j]
            sig = self.interface_sigma_mn[j]
            gc = self.interface_G_c[j]
            d0 = self.interface_delta0[j]
            df = self.interface_delta_f[j]
            where = f'interface {j} (at {_mm(z)})'
            if z < 0 or (j and z <= self.interface_depths[j - 1]):
                problems.append(f'layered.interface_depths[{j}] = {z:.6g} m must be >= 0 and '
                                'increasing')
            if self.interface_thickness[j] <= 0:
                problems.append(f'layered.interface_thickness[{j}] = '
                                f'{self.interface_thickness[j]:.6g} m must be > 0')
            positive = True
            for label, val, unit in (('interface_K', kk, 'Pa/m'),
                                     ('interface_sigma_mn', sig, 'Pa'),
                                     ('interface_G_c', gc, 'J/m^2'),
                                     ('interface_delta0', d0, 'm'),
                                     ('interface_delta_f', df, 'm')):
                if val <= 0:
                    positive = False
                    kind = 'negative' if val < 0 else 'zero'
                    problems.append(f'{kind} {label}[{j}] = {val:.6g} {unit} at {where}: '
                                    'must be > 0')
            if not positive:
                continue
            if d0 > df:
                problems.append(f'{where}: delta0 = {_mm(d0)} > delta_f = {_mm(df)}: damage '
                                'must initiate before the interface fails')
            if d0 > d_min:
                problems.append(f'{where}: delta0 = {_mm(d0)} exceeds the minor diameter '
                                f'{_mm(d_min)} (paper 001 geometric constraint delta0 <= d_minor)')
            if df > d_maj:
                problems.append(f'{where}: delta_f = {_mm(df)} exceeds the major diameter '
                                f'{_mm(d_maj)} (paper 001 geometric constraint delta_f <= '
                                'd_major)')
            e1 = abs(sig - kk * d0) / sig
            if e1 > CONSISTENCY_TOL:
                problems.append(f'cohesive law broken at {where}: sigma_mn = K delta0 is off by '
                                f'{e1 * 100:.1f} % (K delta0 = {kk * d0 / 1e6:.4g} MPa, sigma_mn '
                                f'= {sig / 1e6:.4g} MPa; tolerance 5 %)')
            e2 = abs(gc - 0.5 * sig * df) / gc
            if e2 > CONSISTENCY_TOL:
                problems.append(f'cohesive law broken at {where}: G_c = sigma_mn delta_f / 2 is '
                                f'off by {e2 * 100:.1f} % (sigma_mn delta_f / 2 = '
                                f'{0.5 * sig * df / 1e3:.4g} kJ/m^2, G_c = {gc / 1e3:.4g} kJ/m^2; '
                                'tolerance 5 %)')
            if 2.0 * gc * kk < sig * sig:
                problems.append(f'{where}: the law (K, sigma_mn, G_c) has no softening branch: '
                                f'2 G_c / sigma_mn = {_mm(2 * gc / sig)} < sigma_mn / K = '
                                f'{_mm(sig / kk)}')
        rt, r1 = self.tool_tip_radius, 0.5 * d_min
        if d_min <= 0:
            problems.append(f'layered.tool_minor_diameter = {d_min:.6g} m must be > 0')
        if d_maj < d_min:
            problems.append(f'layered.tool_major_diameter = {d_maj:.6g} m must be >= the minor '
                            f'diameter {d_min:.6g} m')
        if rt < r1 - 1e-12:
            problems.append(f'layered.tool_tip_radius = {rt:.6g} m must be >= the minor radius '
                            f'{r1:.6g} m (a rounded nose blending into the taper)')
        if self.tool_taper_length <= 0:
            problems.append(f'layered.tool_taper_length = {self.tool_taper_length:.6g} m must '
                            'be > 0')
        if self.friction_coefficient < 0:
            problems.append(f'layered.friction_coefficient = {self.friction_coefficient:.6g} '
                            'must be >= 0')
        if self.v_eps <= 0:
            problems.append(f'layered.v_eps = {self.v_eps:.6g} m/s must be > 0')
        if self.delta_back <= 0:
            problems.append(f'layered.delta_back = {self.delta_back:.6g} m must be > 0')
        if self.cutting_G_c < 0:
            problems.append(f'negative cutting toughness: cutting_G_c = {self.cutting_G_c:.6g} '
                            'J/m^2 < 0')
        return problems

    def consistency_facts(self) -> list[str]:
        """
        Return sentences on the cohesive laws, puncture peaks, drop work and cavity terms.

        Returns
        -------
        list of str
            The facts, one sentence each.

        """
        facts = []
        groups = {}
        for j in range(self.n_interfaces):
            key = (self.interface_K[j], self.interface_sigma_mn[j], self.interface_G_c[j],
                   self.interface_delta0[j], self.interface_delta_f[j],
                   self.interface_thickness[j])
            groups.setdefault(key, []).append(j)
        for (kk, sig, gc, d0, df, hf), js in groups.items():
            depths = ', '.join(_mm(self.interface_depths[j]) for j in js)
            label = (f'Interfaces {", ".join(map(str, js))} ({depths}) share one cohesive law'
                     if len(js) > 1 else f'Interface {js[0]} ({depths})')
            e1 = abs(sig - kk * d0) / sig if sig else float('inf')
            e2 = abs(gc - 0.5 * sig * df) / gc if gc else float('inf')
            verdict = ('consistent within 5 %' if max(e1, e2) <= CONSISTENCY_TOL
                       else 'NOT consistent (more than 5 % off)')
            facts.append(f'{label}: sigma_mn = K delta0 holds to {e1 * 100:.2f} % (K delta0 = '
                         f'{kk * d0 / 1e6:.4g} MPa vs sigma_mn = {sig / 1e6:.4g} MPa) and G_c = '
                         f'sigma_mn delta_f / 2 to {e2 * 100:.2f} % ({0.5 * sig * df / 1e3:.4g} '
                         f'vs {gc / 1e3:.4g} kJ/m^2): {verdict}.')
            if kk > 0 and sig > 0:
                facts.append(f'The kernel builds the law from K, sigma_mn and G_c (the ABAQUS '
                             f'inputs): delta0 = sigma_mn / K = {_mm(sig / kk)} (published '
                             f'{_mm(d0)}), delta_f = 2 G_c / sigma_mn = {_mm(2 * gc / sig)} '
                             f'(published {_mm(df)}).')
            area = math.pi * self.tool_minor_diameter * hf
            facts.append(f'Crack area per puncture A_c = pi d_minor h_f = {area * 1e6:.4g} mm^2: '
                         f'peak puncture force A_c sigma_mn = {area * sig:.4g} N, predicted drop '
                         f'work A_c G_c = {area * gc * 1e3:.4g} mJ.')
            ok0 = d0 <= self.tool_minor_diameter
            ok1 = df <= self.tool_major_diameter
            facts.append(f'Geometric constraints of paper 001: delta0 = {_mm(d0)} '
                         f'{"<=" if ok0 else ">"} d_minor = {_mm(self.tool_minor_diameter)}, '
                         f'delta_f = {_mm(df)} {"<=" if ok1 else ">"} d_major = '
                         f'{_mm(self.tool_major_diameter)}.')
        facts.append(f'Cutting through muscle costs G_c d_minor = {self.cutting_force:.4g} N '
                     f'(G_c = {self.cutting_G_c / 1e3:.4g} kJ/m^2).')
        if self.n_layers and self.tool_minor_diameter > 0:
            lam = self.tool_major_diameter / self.tool_minor_diameter
            pr = lk.cavity_pressure(lam)
            per_mm = self.friction_coefficient * 2 * math.pi * 0.5 * self.tool_major_diameter * pr
            for i in range(self.n_layers):
                mu = self.layer_mu[i]
                s_bot = 8.0 * mu * float(self.indentation_area(self.layer_thicknesses[i]))
                facts.append(f'{self.layer_names[i]} (mu = {mu / 1e3:.4g} kPa): indentation '
                             f'stiffness 8 mu I(d) reaches {s_bot:.3g} N at the layer bottom; '
                             f'cavity pressure on the shaft {mu * pr / 1e3:.3g} kPa (lam = '
                             f'{lam:.3g}); shaft friction {per_mm * mu * 1e-3:.3g} N per mm of '
                             'shaft in it.')
        return facts


class LayeredModel(Model):
    """
    Layered model with optional effects; see the module docstring for the equations.

    Parameters
    ----------
    params : LayeredParams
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

    name = 'layered'
    params_class = LayeredParams

    def kernel_params(self) -> np.ndarray:
        """
        Return the packed kernel parameter vector.

        Returns
        -------
        numpy.ndarray
            :meth:`LayeredParams.to_array` of the model's parameters.

        """
        return self.params.to_array()

    _step_kernel = staticmethod(lk.ly_step)
    _batch_kernel = staticmethod(lk.ly_batch)

    def simulate_terms(self, t: ArrayLike, x: ArrayLike, v: ArrayLike | None = None,
                       dt0: float = 0.0) -> tuple[Simulation, dict[str, np.ndarray]]:
        """
        Run :meth:`simulate` and also return the force terms of every sample.

        ``sim.force`` includes the terms of enabled user effects (as :meth:`simulate`); the
        returned ``terms`` are the kernel's tissue terms only.

        Parameters
        ----------
        t : array_like
            Sample times, s since the start of the recording (non-decreasing).
        x : array_like
            Depths, m.
        v : array_like, optional
            Speeds, m/s (default: backward differences of ``x``).
        dt0 : float, default 0.0
            Time step assumed before the first sample, s.

        Returns
        -------
        sim : Simulation
            As :meth:`simulate` returns it.
        terms : dict of str to numpy.ndarray
            Maps ``front`` (stiffness + cutting, N), ``stiffness`` (N), ``cohesive`` (N),
            ``wedge`` (N), ``friction`` (N), ``normal`` (cavity normal force, N), ``fascia``
            (interface band at the tip, -1 none), ``layer`` (layer at the tip, -1 outside) and
            ``puncture_layer`` (interface index of a puncture event, -1 none) to arrays.

        """
        t = np.ascontiguousarray(t, dtype=float)
        x = np.ascontiguousarray(x, dtype=float)
        v = derive_velocity(t, x) if v is None else v
        v = np.ascontiguousarray(v, dtype=float)
        n = t.shape[0]
        f, ft, phase, ev, evl = (np.empty(n) for _ in range(5))
        terms = np.empty((n, lk.N_TERMS + 1))
        st, hist = k.new_state()
        on, ep = self.effects.arrays()
        lk.ly_batch_terms(st, hist, self.kernel_params(), on, ep, t, x, v, float(dt0), f, ft,
                          phase, ev, terms, evl)
        sim = self._with_user_terms(Simulation(t, x, v, f, ft, phase.astype(np.int8),
                                               ev.astype(np.int16)))
        cols = {'fascia': lk.S_L_FASCIA, 'front': lk.S_L_FRONT, 'cohesive': lk.S_L_COH,
                'wedge': lk.S_L_WEDGE, 'friction': lk.S_L_FRIC, 'normal': lk.S_L_NORMAL,
                'stiffness': lk.S_L_STIFF}
        out = {name: terms[:, slot - lk.S_L_FASCIA] for name, slot in cols.items()}
        out['layer'] = terms[:, lk.N_TERMS]
        out['puncture_layer'] = evl
        return sim, out


LAYERED_PRESETS = pl.CASES


def layered_preset(name: str) -> LayeredParams:
    """
    Return the :class:`LayeredParams` of puncture case ``name`` (Tables 1-2 of paper 001).

    Parameters
    ----------
    name : str
        One of :data:`LAYERED_PRESETS`.

    Returns
    -------
    LayeredParams
        The case's parameters, converted to SI.

    Raises
    ------
    ValueError
        If ``name`` is not one of :data:`LAYERED_PRESETS`.

    """
    return LayeredParams(**pl.preset_si(name))


__all__ = ['LAYERED_PRESETS', 'LayeredModel', 'LayeredParams', 'layered_preset']
