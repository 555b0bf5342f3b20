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
Step kernels of the layered cohesive-derived insertion model (paper 001; SPEC section 3).

Same contract as the three-phase kernels of :mod:`.kernels`: ``ly_step(state, hist, params, on,
ep, t, x, v, dt) -> measured force`` advances one site by one sample; ``ly_batch`` runs it in a
compiled loop. The shared helpers (``model_kinematics``, ``compliant_core``, ``contact_dt``,
``slow_branch``, ``shaft_friction``, ``secondary_peak``, ``unload``, ``measure``) are called
exactly as ``tp_core``/``tp_step`` call them, so every effect acts on this model in streaming and
batch.
All are compiled with ``kernels.KERNEL_OPTIONS`` (inlined, without reference counting).

The parameter vector ``params`` is one float64 array: a header of ``H_LEN`` scalars (tool
geometry, derived constants, array offsets) followed by the layer arrays (``L`` values each) and
the interface arrays (``J`` values each); ``layered.LayeredParams.to_array`` packs it. All tool
integrals (indentation area, cavity normal force, cavity wedge force) have closed forms, so the
kernel evaluates them exactly instead of interpolating tables; a step costs well under 1 us.

Equations (derived in ``docs/layered_model.md``), ``x`` the tip depth, ``x_c`` the front:

- stiffness at the front: ``S(x_c) = 8 mu_i I(x_c - top_i)``, ``I(d) = int_0^d r(s) ds``,
  held at the layer's bottom value across the fascia below it, restarting at 0 at the next top;
- cutting: ``F_cut = G_c,cut d_minor``;
- behind the front (``u = x_c - x``): ``F_cut (1 - u/delta_back)^+ +
  (S(x) - S(x_c) u/delta_back)^+``;
- cohesive puncture of interface ``j``: ``A_c T_j(x - z_j)``, bilinear with damage;
- cavity: ``W(x) + mu_f N(x) tanh(v/v_eps)``, ``N``/``W`` the normal/axial resultants of the
  neo-Hookean cavity pressure ``p = mu (ln lam + (1 - lam^-2)/2)`` on the taper and shaft.
"""

import math

import numpy as np

from . import kernels as _kernels, phases as ph
from .kernels import (
    compliant_core, contact_dt, E_COMPLIANCE, finish_step, kernel, KERNEL_OPTIONS,
    model_kinematics, njit, S_DMG, S_EV_LAYER, S_EVENTS, S_FC, S_FRACT, S_FT, S_LAYER, S_PHASE,
    S_XC, S_XF, S_XPREV, secondary_peak, shaft_friction, slow_branch, unload)

# these kernels inline the three-phase module's helpers: a change there recompiles them
_kernels.clear_stale_cache(__file__, _kernels.__file__)

# --- state slots the shared layout leaves free (23..31), used by the layered model only ------
S_L_FASCIA = 23   # interface band at the tip (z_j <= x < z_j + h_j), -1 none
S_L_FRONT = 24    # front terms at the tip (stiffness + cutting, unloaded behind the front), N
S_L_COH = 25      # sum of the cohesive (puncture) forces, N
S_L_WEDGE = 26    # axial resultant of the cavity pressure on the taper, N
S_L_FRIC = 27     # cavity friction mu_f N tanh(v/v_eps), N
S_L_NORMAL = 28   # cavity normal force N(x), N
S_L_STIFF = 29    # stiffness part of the front terms at the tip, N
N_TERMS = 7       # S_L_FASCIA..S_L_STIFF are recorded by ly_batch_terms

# --- parameter header ------------------------------------------------------------------------
H_L = 0           # number of layers
H_J = 1           # number of interfaces
H_RT = 2          # tip (nose) radius R_t, m
H_R1 = 3          # minor radius r1 = slit radius a0, m
H_R2 = 4          # major radius r2, m
H_LT = 5          # taper length L_t, m
H_SN = 6          # nose length s_n = R_t - sqrt(R_t^2 - r1^2), m
H_SE = 7          # end of the taper s_e = s_n + L_t, m
H_TAN = 8         # taper slope tan(theta) = (r2 - r1) / L_t
H_DMIN = 9        # minor diameter d_minor (slit width), m
H_MUF = 10        # friction coefficient
H_VEPS = 11       # friction smoothing speed, m/s
H_BACK = 12       # delta_back, m
H_FCUT = 13       # cutting force G_c,cut * d_minor, N
H_QNE = 14        # Q_N(s_e), m^2 (normal-force kernel at the end of the taper, per Pa)
H_QWE = 15        # Q_W(s_e), m^2 (wedge-force kernel at the end of the taper, per Pa)
H_QSH = 16        # dQ_N/ds on the shaft = 2 pi r2 P(r2/r1), m
H_IN = 17         # I(s_n), m^2
H_IE = 18         # I(s_e), m^2
H_OFF_TOP = 19    # offsets of the arrays in the vector
H_OFF_THICK = 20
H_OFF_MU = 21
H_OFF_SPAN = 22   # end of the depth span whose tissue has mu_i (next top; last: +inf)
H_OFF_Z = 23
H_OFF_H = 24
H_OFF_AC = 25
H_OFF_K = 26
H_OFF_SIG = 27
H_OFF_D0 = 28     # delta0 used by the kernel: sigma_mn / K, m
H_OFF_DF = 29     # delta_f used by the kernel: 2 G_c / sigma_mn, m
H_LEN = 32
BIG = 1.0e300


# --- tool geometry and its closed-form integrals ------------------------------------------
@kernel
def cavity_pressure(lam):
    """Return ``p/mu = ln lam + (1 - lam^-2)/2`` of a cylindrical cavity (0 for ``lam <= 1``)."""
    if lam <= 1.0:
        return 0.0
    return math.log(lam) + 0.5 * (1.0 - 1.0 / (lam * lam))


@kernel
def tool_radius(p, s):
    """Return the tool radius ``r(s)`` at ``s`` behind the apex, m (0 for ``s <= 0``)."""
    if s <= 0.0:
        return 0.0
    rt = p[H_RT]
    if s <= p[H_SN]:
        return math.sqrt(s * (2.0 * rt - s))
    if s <= p[H_SE]:
        return p[H_R1] + p[H_TAN] * (s - p[H_SN])
    return p[H_R2]


@kernel
def _circle_area(rt, s):
    """Return ``int_0^s sqrt(u (2 rt - u)) du`` for ``0 <= s <= rt``."""
    arg = (s - rt) / rt
    if arg < -1.0:
        arg = -1.0
    return 0.5 * (s - rt) * math.sqrt(max(s * (2.0 * rt - s), 0.0)) + \
        0.5 * rt * rt * (math.asin(arg) + 0.5 * math.pi)


@kernel
def tool_area(p, s):
    """Return ``I(s) = int_0^s r(u) du``, m^2 (the indentation integral)."""
    if s <= 0.0:
        return 0.0
    if s <= p[H_SN]:
        return _circle_area(p[H_RT], s)
    if s <= p[H_SE]:
        u = s - p[H_SN]
        return p[H_IN] + u * (p[H_R1] + 0.5 * p[H_TAN] * u)
    return p[H_IE] + p[H_R2] * (s - p[H_SE])


@kernel
def q_wedge(p, s):
    """Return ``Q_W(s) = int_0^s 2 pi r r' P(r/r1) du = pi r1^2 (lam^2 - 1) ln lam``, m^2."""
    if s <= p[H_SN]:
        return 0.0
    if s >= p[H_SE]:
        return p[H_QWE]
    lam = tool_radius(p, s) / p[H_R1]
    return math.pi * p[H_R1] * p[H_R1] * (lam * lam - 1.0) * math.log(lam)


@kernel
def q_normal(p, s):
    """Return ``Q_N(s) = int_0^s 2 pi r P(r/r1) du``, m^2 (``Q_W / tan(theta)`` on the taper)."""
    if s <= p[H_SN]:
        return 0.0
    if s >= p[H_SE]:
        return p[H_QNE] + p[H_QSH] * (s - p[H_SE])
    if p[H_TAN] <= 0.0:
        return 0.0
    return q_wedge(p, s) / p[H_TAN]


@kernel
def cavity_forces(p, x):
    """
    Return ``(N, W)``: normal force and axial (wedge) force of the cavity pressure, N.

    ``N(x) = sum_i mu_i [Q_N(x - a_i) - Q_N(x - b_i)]`` over the depth spans ``[a_i, b_i)`` of
    the layers (a fascia band counts with the layer above it), likewise ``W`` with ``Q_W``.
    """
    n_l = int(p[H_L])
    o_top = int(p[H_OFF_TOP])
    o_mu = int(p[H_OFF_MU])
    o_span = int(p[H_OFF_SPAN])
    nn = 0.0
    ww = 0.0
    for i in range(n_l):
        a = p[o_top + i]
        if a >= x:
            break
        b = p[o_span + i]
        mu = p[o_mu + i]
        nn += mu * (q_normal(p, x - a) - q_normal(p, x - b))
        ww += mu * (q_wedge(p, x - a) - q_wedge(p, x - b))
    return nn, ww


# --- layers, stiffness, cohesive law ---------------------------------------------------------
@kernel
def layer_at(p, x):
    """Return the index of the deepest layer whose top is at or above ``x`` (-1 if none)."""
    n_l = int(p[H_L])
    o_top = int(p[H_OFF_TOP])
    idx = -1
    for i in range(n_l):
        if p[o_top + i] <= x:
            idx = i
        else:
            break
    return idx


@kernel
def stiffness(p, i, y):
    """Return ``8 mu_i I(d)``, ``d = y - top_i`` (held at the layer thickness but in the last)."""
    if i < 0:
        return 0.0
    d = y - p[int(p[H_OFF_TOP]) + i]
    if d <= 0.0:
        return 0.0
    if i < int(p[H_L]) - 1:
        h = p[int(p[H_OFF_THICK]) + i]
        if d > h:
            d = h
    return 8.0 * p[int(p[H_OFF_MU]) + i] * tool_area(p, d)


@kernel
def cohesive_force(p, j, delta, dmax):
    """
    Return ``A_c T_j`` of interface ``j`` at opening ``delta`` with history ``dmax``, N.

    Bilinear envelope ``K d`` up to ``d0 = sigma/K``, linear softening to 0 at
    ``df = 2 G_c / sigma``; below the largest opening ``dmax`` the interface unloads and reloads
    on the damaged secant ``T(dmax) / dmax``; it carries nothing once ``dmax >= df``.
    """
    if delta <= 0.0:
        return 0.0
    d0 = p[int(p[H_OFF_D0]) + j]
    df = p[int(p[H_OFF_DF]) + j]
    if dmax >= df:
        return 0.0
    k = p[int(p[H_OFF_K]) + j]
    sig = p[int(p[H_OFF_SIG]) + j]
    d = delta if delta > dmax else dmax
    if d <= d0:
        t_env = k * d
    elif d < df:
        t_env = sig * (df - d) / (df - d0)
    else:
        return 0.0
    t = t_env if delta >= dmax else t_env * delta / dmax
    return p[int(p[H_OFF_AC]) + j] * t


# --- the model ------------------------------------------------------------------------------
@kernel
def ly_core(st: np.ndarray, p: np.ndarray, on: np.ndarray, ep: np.ndarray, xm: float,
            vm: float, vf: float, dt: float) -> float:
    """
    Advance the layered site by one step; return its tissue force.

    The model's core, as ``kernels.tp_core`` is the three-phase one: it reads and writes only
    ``st[:kernels.N_CORE]``.

    Parameters
    ----------
    st : numpy.ndarray
        The state vector (``kernels.S_*`` and ``S_L_*`` slots), advanced in place.
    p : numpy.ndarray
        The layered parameter vector (``H_*`` header, then the arrays).
    on : numpy.ndarray
        The effect flags (``effects.Effects.arrays``).
    ep : numpy.ndarray
        The effect parameters (``kernels.EP_*``).
    xm : float
        Depth the tissue sees, m.
    vm : float
        Speed the tissue sees, m/s.
    vf : float
        Unused (no fracture law of this model depends on the speed): the core signature of
        ``kernels.tp_core``, for ``kernels.compliant_core``.
    dt : float
        Time since the previous step, s.

    Returns
    -------
    float
        The tissue force, N.

    """
    events = 0
    x_prev = st[S_XPREV]
    st[S_XPREV] = xm
    dt_c = contact_dt(x_prev, xm, vm, dt)
    f2 = slow_branch(st, on, ep, xm, vm, dt_c)
    st[S_EV_LAYER] = -1.0
    if xm <= 0.0:
        st[S_LAYER] = -1.0
        st[S_L_FASCIA] = -1.0
        for k in range(S_L_FRONT, S_L_STIFF + 1):
            st[k] = 0.0
        if st[S_FRACT] == 0.0:
            st[S_PHASE] = ph.FREE
        else:
            if st[S_PHASE] != ph.EXITED:
                events |= 1 << ph.EV_EXIT
            st[S_PHASE] = ph.EXITED
        st[S_EVENTS] = events
        return 0.0
    if st[S_FRACT] == 0.0:          # first entry: the probe cuts from the surface on
        st[S_FRACT] = 1.0
        st[S_XF] = 0.0
        st[S_XC] = 0.0
        events |= 1 << ph.EV_CONTACT
    elif st[S_PHASE] == ph.EXITED:  # re-entry into the existing cavity
        events |= 1 << ph.EV_CONTACT
    n_j = int(p[H_J])
    o_z = int(p[H_OFF_Z])
    o_h = int(p[H_OFF_H])
    o_d0 = int(p[H_OFF_D0])
    o_df = int(p[H_OFF_DF])
    xc = st[S_XC]
    at_front = xm >= xc
    if at_front:
        xc = xm
        st[S_XC] = xc
        for j in range(n_j):
            d = xc - p[o_z + j]
            old = st[S_DMG + j]
            if d > old:
                d0 = p[o_d0 + j]
                if old <= d0 and d > d0:
                    events |= 1 << ph.EV_PUNCTURE
                    if st[S_EV_LAYER] < 0.0:
                        st[S_EV_LAYER] = j
                st[S_DMG + j] = d
    # front terms: stiffness of the front's layer + cutting, elastic unloading behind the front
    ic = layer_at(p, xc)
    s_c = stiffness(p, ic, xc)
    f_cut = p[H_FCUT]
    sp = secondary_peak(on, ep, xc)
    st[S_FC] = f_cut + s_c
    if at_front:
        s_t = s_c
        front = f_cut + s_c
        extra = sp
    else:
        u = (xc - xm) / p[H_BACK]
        s_t = stiffness(p, ic, xm) - s_c * u
        if s_t < 0.0:
            s_t = 0.0
        c_t = f_cut * (1.0 - u) if u < 1.0 else 0.0
        front = c_t + s_t
        extra = unload(sp, xc, xm, p[H_BACK])
    # cohesive puncture terms
    coh = 0.0
    fascia = -1
    puncturing = False
    for j in range(n_j):
        z = p[o_z + j]
        delta = xm - z
        if delta > 0.0:
            dmax = st[S_DMG + j]
            coh += cohesive_force(p, j, delta, dmax)
            if at_front and dmax < p[o_df + j]:
                puncturing = True
            if delta < p[o_h + j] and fascia < 0:
                fascia = j
    # cavity pressure: wedge (axial resultant on the taper) and friction
    nn, ww = cavity_forces(p, xm)
    fric = p[H_MUF] * nn * math.tanh(vm / p[H_VEPS])
    il = layer_at(p, xm)
    st[S_LAYER] = il
    st[S_L_FASCIA] = fascia
    st[S_L_FRONT] = front
    st[S_L_COH] = coh
    st[S_L_WEDGE] = ww
    st[S_L_FRIC] = fric
    st[S_L_NORMAL] = nn
    st[S_L_STIFF] = s_t
    if not at_front:
        st[S_PHASE] = ph.BEHIND_FRONT
    elif puncturing:
        st[S_PHASE] = ph.PUNCTURING
    elif fascia < 0 and il >= 0 and xm - p[int(p[H_OFF_TOP]) + il] < p[H_SN]:
        st[S_PHASE] = ph.DEFORMATION   # the nose is loading a fresh muscle layer
    else:
        st[S_PHASE] = ph.CUTTING
    st[S_EVENTS] = events
    return front + extra + coh + ww + fric + f2 + shaft_friction(st, on, ep, xm, vm)


@kernel
def ly_step(st, hist, p, on, ep, t, x, v, dt):
    """One sample of the layered model with effects; return the measured force, N."""
    st[S_EVENTS] = 0.0
    xm, vm = model_kinematics(on, ep, t, x, v)
    if on[E_COMPLIANCE] != 0.0:
        ft, xm, vm = compliant_core(ly_core, False, st, p, on, ep, xm, vm, dt)
    else:
        ft = ly_core(st, p, on, ep, xm, vm, vm, dt)
    return finish_step(st, hist, on, ep, t, v, dt, ft, xm, vm)


@njit(nogil=True, **KERNEL_OPTIONS)
def ly_batch(st, hist, p, on, ep, t, x, v, dt0, f_out, ft_out, phase_out, ev_out):
    """Run ``ly_step`` over a trajectory (``dt`` from consecutive ``t``; ``dt0`` for the first)."""
    n = t.shape[0]
    for i in range(n):
        dt = dt0 if i == 0 else t[i] - t[i - 1]
        f_out[i] = ly_step(st, hist, p, on, ep, t[i], x[i], v[i], dt)
        ft_out[i] = st[S_FT]
        phase_out[i] = st[S_PHASE]
        ev_out[i] = st[S_EVENTS]


@kernel
def ly_batch_terms(st, hist, p, on, ep, t, x, v, dt0, f_out, ft_out, phase_out, ev_out,
                   terms_out, ev_layer_out):
    """Run ``ly_batch`` and also record the state slots ``S_L_FASCIA..S_L_STIFF`` per sample."""
    n = t.shape[0]
    for i in range(n):
        dt = dt0 if i == 0 else t[i] - t[i - 1]
        f_out[i] = ly_step(st, hist, p, on, ep, t[i], x[i], v[i], dt)
        ft_out[i] = st[S_FT]
        phase_out[i] = st[S_PHASE]
        ev_out[i] = st[S_EVENTS]
        ev_layer_out[i] = st[S_EV_LAYER]
        for k in range(N_TERMS):
            terms_out[i, k] = st[S_L_FASCIA + k]
        terms_out[i, N_TERMS] = st[S_LAYER]
