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
The one implementation of every model equation, as scalar step kernels.

A step kernel advances one insertion site by one sample: ``step(state, hist, params, on, ep,
t, x, v, dt) -> measured force``. The streaming steppers call it once per timer tick; the batch
simulators call it in a compiled loop over a whole trajectory, so both agree to rounding by
construction. Kernels are compiled with numba when it is importable (``NUMBA_DISABLE_JIT=1``
runs them as plain Python, e.g. to debug); numba is the field's standard for compiling
numerical Python loops and is the only way to reach millions of samples per second for a
model with history (phase switches, Maxwell branches, delay lines) without writing C.

Speed: every kernel is compiled with :data:`KERNEL_OPTIONS`. ``_nrt=False`` compiles it without
numba's reference counting: otherwise each helper call increfs and decrefs every array it is
passed, atomic calls that numba's pruning pass cannot remove across branches (numba issue
#2350), even once inlined; that was ~70 % of a sample's cost. ``forceinline`` makes LLVM inline
the helpers into ``tp_step``/``ly_step`` and those into the batch loops (no argument passing of
the array structs). Together: ~105 -> ~9 ns per sample in ``tp_batch`` without effects,
bit-identical. The kernels allocate nothing, so they need no runtime; a kernel that did
(``np.empty`` ...) would fail to compile rather than leak.

Layout: ``state`` is a float64 vector (indices ``S_*``), ``hist`` a (2, HIST_LEN) ring buffer of
(time, force) for the sensor delay, ``params`` the model vector (``P_*`` for three-phase),
``on``/``ep`` the effect flags and parameters (``effects.Effects.arrays``). Units are SI. A model
core (``tp_core``, ``layered_kernels.ly_core``) advances the first ``N_CORE`` slots only and
depends on nothing else, so ``compliant_core`` can save them at ``S_SAVE`` and evaluate the core
at trial tip depths from the same state: tool compliance is the SPEC's implicit ``x_tip = x -
F(x_tip)/k_t``, solved at every sample (``tip_solve``: a bracketed Illinois regula falsi).
"""

import math

import numpy as np

try:  # pragma: no cover - exercised implicitly
    from numba import njit
except ImportError:  # pragma: no cover
    def njit(*args, **kwargs):
        """Run kernels as plain Python when numba is not installed."""
        if args and callable(args[0]):
            return args[0]
        return lambda f: f

from . import phases as ph


def clear_stale_cache(module_file: str, *dependencies: str) -> bool:
    """
    Remove the numba cache of ``module_file`` when a file whose kernels it inlines changed.

    numba's cache is invalidated by its own source file only: a change in an imported kernel
    leaves the callers compiled with the old code (numba issue #1833). A digest of the
    ``dependencies``' sources is kept beside the in-tree cache (``__pycache__``); when it differs,
    that module's ``.nbi``/``.nbc`` files are removed before anything is compiled or loaded.

    Parameters
    ----------
    module_file : str
        The ``__file__`` of the module whose kernels call the others.
    *dependencies : str
        The source files whose kernels it calls.

    Returns
    -------
    bool
        True when a stale cache was removed (False also when the cache is not writable).

    """
    import glob
    import hashlib
    import os
    digest = hashlib.sha256()
    for path in dependencies:
        with open(path, 'rb') as fh:
            digest.update(fh.read())
    folder = os.path.join(os.path.dirname(os.path.abspath(module_file)), '__pycache__')
    stem = os.path.splitext(os.path.basename(module_file))[0]
    stamp = os.path.join(folder, f'{stem}.dependencies.sha256')
    try:
        with open(stamp) as fh:
            if fh.read().strip() == digest.hexdigest():
                return False
    except OSError:
        pass
    stale = glob.glob(os.path.join(folder, f'{stem}.*.nbi')) + glob.glob(
        os.path.join(folder, f'{stem}.*.nbc'))
    try:
        for path in stale:
            os.remove(path)
        os.makedirs(folder, exist_ok=True)
        with open(stamp, 'w') as fh:
            fh.write(digest.hexdigest() + '\n')
    except OSError:      # a read-only install: its files do not change under it
        return False
    return bool(stale)


#: numba options of every kernel (see "Speed" above); the batch loops add ``nogil``
KERNEL_OPTIONS = {'cache': True, 'forceinline': True, '_nrt': False}
kernel = njit(**KERNEL_OPTIONS)

# --- state vector -----------------------------------------------------------------------
S_PHASE = 0      # phase code (phases.py)
S_FD = 1         # Maxwell-branch force F_D, N
S_FRACT = 2      # 1 once fractured
S_XF = 3         # x_f*, m
S_VF = 4         # v_f*, m/s
S_FF = 5         # F_f*, N
S_XC = 6         # crack front x_c, m
S_FC = 7         # front force F_c, N
S_XPREV = 8      # model depth at the previous step, m
S_INIT = 9       # 1 after the first step
S_EVENTS = 10    # event bit mask of the last step
S_F2 = 11        # slow-relaxation branch force, N
S_FT_PREV = 12   # tissue force of the previous step, N (tool compliance: its lag F/k_t)
S_V_PREV = 13    # measured speed of the previous step, m/s (tool inertia)
S_FT = 14        # tissue force of the last step, N
S_FM = 15        # measured force of the last step, N
S_HHEAD = 16     # ring-buffer head
S_HCOUNT = 17    # ring-buffer fill
S_LAYER = 18     # layered model: index of the layer at the tip (-1 outside)
S_T = 19         # time of the last step, s
S_XM = 20        # model depth of the last step, m
S_VM = 21        # model speed of the last step, m/s
S_EV_LAYER = 22  # layered model: interface index of a puncture event this step (-1 none)
# 23..29 reserved for the layered model's force terms (S_L_* in layered_kernels.py)
S_REST = 30      # tool compliance: 1 while the tip rests on an upward step of the fracture
S_REST_VF = 31   # tool compliance: the tip's speed when that rest began (fracture laws), m/s
S_DMG = 32       # layered model: max cohesive opening of interface j at S_DMG + j, m
MAX_INTERFACES = 16
N_CORE = S_DMG + MAX_INTERFACES   # the slots above; a model core reads and writes no others
S_SAVE = N_CORE  # copy of slots 0 .. N_CORE - 1 while tool compliance is solved (S_SAVE + i)
N_STATE = S_SAVE + N_CORE
HIST_LEN = 8192

# --- three-phase parameter vector -----------------------------------------------------------
P_FS = 0         # a1, a2, a3 at 0..2
P_K1 = 3
P_TAU = 4
P_XF = 5         # h0, h1, h2 at 5..7
P_FF = 8         # g0, g1, g2 at 8..10
P_CUT = 11       # c0..c4 at 11..15
P_FLOOR = 16
P_BACK = 17
N_TP = 18

# --- effect slots (order of effects.EFFECT_NAMES) -----------------------------------------
E_FRICTION, E_RELAX, E_SECONDARY, E_BIAS, E_DELAY, E_INERTIA, E_OFFSET, E_MOTION, \
    E_COMPLIANCE = range(9)
# parameter offsets in ep (effects.PARAM_OFFSET)
EP_CF, EP_BF, EP_VS = 0, 1, 2
EP_K2, EP_TAU2 = 3, 4
EP_DF, EP_W, EP_X2 = 5, 6, 7
EP_B0, EP_B1 = 8, 9
EP_DELAY = 10
EP_M = 11
EP_X0 = 12
EP_A, EP_FREQ, EP_PHI = 13, 14, 15
EP_KT = 16


def new_state() -> tuple[np.ndarray, np.ndarray]:
    """
    Return a fresh (intact, out of contact) state vector and delay buffer.

    Returns
    -------
    state : numpy.ndarray
        The state vector, ``N_STATE`` floats (``S_*`` slots).
    hist : numpy.ndarray
        The delay buffer, shape ``(2, HIST_LEN)``.

    """
    st = np.zeros(N_STATE)
    st[S_LAYER] = -1.0
    return st, np.zeros((2, HIST_LEN))


# --- equations shared by both models ----------------------------------------------------------
@kernel
def poly(c, k0, n, v):
    """Return ``sum_k c[k0+k] v^k`` for k < n (Horner)."""
    acc = 0.0
    for k in range(n - 1, -1, -1):
        acc = acc * v + c[k0 + k]
    return acc


@kernel
def maxwell_update(f, k, tau, v, dt):
    """Exact Maxwell-branch update for constant ``v`` over ``dt``: ``dF/dt = k v - F/tau``."""
    if dt <= 0.0:
        return f
    a = math.exp(-dt / tau)
    return f * a + k * tau * v * (1.0 - a)


@kernel
def contact_dt(x_prev, x, v, dt):
    """Part of the step spent in contact (``x > 0``) when entering contact at speed ``v``."""
    if x_prev <= 0.0 and x > 0.0 and v > 0.0:
        return min(dt, x / v)
    return dt


@kernel
def model_kinematics(on, ep, t, x, v):
    """
    Return the depth and speed the tissue sees before the tool's lag (offset, motion).

    Tool compliance, the last remap, depends on the sample's own force: ``compliant_core``.
    """
    xm = x
    vm = v
    if on[E_OFFSET] != 0.0:
        xm -= ep[EP_X0]
    if on[E_MOTION] != 0.0:
        w = 2.0 * math.pi * ep[EP_FREQ]
        arg = w * t + ep[EP_PHI]
        xm -= ep[EP_A] * math.sin(arg)
        vm -= ep[EP_A] * w * math.cos(arg)
    return xm, vm


@kernel
def slow_branch(st, on, ep, xm, vm, dt_c):
    """Advance the slow-relaxation branch; it acts only in contact and resets out of it."""
    if on[E_RELAX] == 0.0:
        return 0.0
    if xm <= 0.0:
        st[S_F2] = 0.0
    else:
        st[S_F2] = maxwell_update(st[S_F2], ep[EP_K2], ep[EP_TAU2], vm, dt_c)
    return st[S_F2]


@kernel
def shaft_friction(st, on, ep, xm, vm):
    """Friction along the shaft past the fracture point, N (+ resisting insertion)."""
    if on[E_FRICTION] == 0.0 or st[S_FRACT] == 0.0:
        return 0.0
    ell = xm - st[S_XF]
    if ell <= 0.0:
        return 0.0
    return math.tanh(vm / ep[EP_VS]) * (ep[EP_CF] + ep[EP_BF] * abs(vm)) * ell


@kernel
def secondary_peak(on, ep, xc):
    """Extra front force rising over ``w`` before ``x2``, gone once the front passes ``x2``."""
    if on[E_SECONDARY] == 0.0 or xc > ep[EP_X2]:
        return 0.0
    r = (xc - ep[EP_X2] + ep[EP_W]) / ep[EP_W]
    if r <= 0.0:
        return 0.0
    return ep[EP_DF] * min(r, 1.0)


@kernel
def unload(f_front, xc, xm, delta_back):
    """Elastic unloading of the front force when the tip is ``xc - xm`` behind the front."""
    r = 1.0 - (xc - xm) / delta_back
    if r <= 0.0:
        return 0.0
    return f_front * r


@kernel
def delayed(st, hist, t, f, delay):
    """Push ``(t, f)`` into the ring buffer and return ``f`` at ``t - delay`` (linear interp)."""
    n = hist.shape[1]
    head = int(st[S_HHEAD])
    hist[0, head] = t
    hist[1, head] = f
    count = min(int(st[S_HCOUNT]) + 1, n)
    st[S_HCOUNT] = count
    st[S_HHEAD] = head + 1 if head + 1 < n else 0   # wrap by compare: no integer division
    tq = t - delay
    if delay <= 0.0:
        return f
    newer = head
    i = head
    for _ in range(1, count):
        i = i - 1 if i > 0 else n - 1              # (head - k) mod n, k = 1 .. count - 1
        if hist[0, i] <= tq:
            t0 = hist[0, i]
            t1 = hist[0, newer]
            if t1 <= t0:
                return hist[1, newer]
            a = (tq - t0) / (t1 - t0)
            return hist[1, i] + a * (hist[1, newer] - hist[1, i])
        newer = i
    return hist[1, newer]   # older than the buffer: the oldest value held


@kernel
def measure(st, hist, on, ep, t, v, dt, ft):
    """Measurement chain: tissue force -> + m a -> delay -> + b0 + b1 t."""
    fs = ft
    if on[E_INERTIA] != 0.0:
        if dt > 0.0 and st[S_INIT] != 0.0:
            fs += ep[EP_M] * (v - st[S_V_PREV]) / dt
    st[S_V_PREV] = v
    if on[E_DELAY] != 0.0:
        fs = delayed(st, hist, t, fs, ep[EP_DELAY])
    if on[E_BIAS] != 0.0:
        fs += ep[EP_B0] + ep[EP_B1] * t
    return fs


# --- tool compliance: the SPEC's implicit x_tip = x - F(x_tip)/k_t -----------------------------
#: stop of the tip-depth solve on ``|g|``, m, and the width below which its bracket is bisected
#: to adjacent doubles (a step of the force or a steep root). Depths are resolved far below
#: 1e-12 m, as the force's error is up to ``min(k_t, dF/dx)`` times the depth's, and a rest's
#: force ``k_t`` times it (a 1e6 N/m tool: 1e-10 N; doubles resolve 1e-2 m to 2e-18 m)
COMPLIANCE_GTOL = 1e-16
COMPLIANCE_TOL = 1e-15
#: a bracket closed to adjacent doubles with more force across it than this (N, relative above
#: 1 N) holds an upward step of the force; less: a root too steep for ``|g|``
COMPLIANCE_STEP = 1e-6
#: most core evaluations in one solve of the tip depth
COMPLIANCE_MAX_EVALS = 120


@kernel
def tip_solve(core, st, p, on, ep, x, v, vf, dt):
    """
    Solve ``g(y) = y - x + F(y)/k_t = 0`` from the state at ``S_SAVE``.

    Return ``(F, y, v_tip, rested)``. ``F(y)`` is one step of ``core`` from the saved state
    at the tip depth ``y`` and the tip speed ``v - (lag - lag_prev)/dt`` (``lag = x - y``,
    ``lag_prev = F_prev/k_t``; ``v`` at ``dt = 0``), ``vf`` its fracture speed. The bracket
    is sought from ``y0 = x - lag_prev`` (the tip carried along at an unchanged lag),
    stepping out by ``|g(y0)|`` (the explicit step), then by the secant's prediction (or
    doubling), on the side where ``g`` falls towards 0, so it holds ``g(a) < 0 < g(b)``: the
    crossing of a stable equilibrium (``g`` rising), the one the tip reaches from where it
    was, before a downward step of the force just past it. In it, regula falsi with the
    Illinois rule, bisecting after two steps that do not halve it, until ``|g|`` is
    ``COMPLIANCE_GTOL``; a bracket ``COMPLIANCE_TOL`` wide is bisected on until no double is
    left between its ends, where it holds an upward step of the force (``rested``: no root,
    below) or a root too steep for ``|g|`` (the end nearer to balance is taken). At most
    ``COMPLIANCE_MAX_EVALS`` evaluations. The state of the solution is left in ``st``.
    """
    kt = ep[EP_KT]
    lag_prev = st[S_SAVE + S_FT_PREV] / kt
    y0 = x - lag_prev
    y = y0
    g0 = 0.0
    d = 1.0             # side of the search: +1 above y0, -1 below
    s = 0.0             # its distance from y0
    y_out = y0          # the last point of the search, g of g0's sign, and its force
    g_out = f_out = 0.0
    bracketed = False
    commit = 0          # the evaluation commits: 1 a root, 2 a rest on a step
    narrow = False      # the bracket is COMPLIANCE_TOL wide: bisected to adjacent doubles
    a = b = y0          # the bracket, g(a) < 0 < g(b)
    ga = gb = 0.0       # g at its ends (Illinois: the end kept twice in a row is halved)
    fa = fb = 0.0       # the force at its ends
    last = 0            # the end the last step replaced: -1 a, +1 b
    slow = 0            # steps in a row that did not halve the bracket
    f = 0.0
    vt = v
    for it in range(COMPLIANCE_MAX_EVALS):
        for i in range(N_CORE):
            st[i] = st[S_SAVE + i]
        vt = v - ((x - y) - lag_prev) / dt if dt > 0.0 else v
        f = core(st, p, on, ep, y, vt, vf, dt)
        if commit == 1:
            return f, y, vt, False
        if commit == 2:
            return min(max(kt * (x - y), fa), fb), y, vt, True
        g = y - x + f / kt
        if abs(g) <= COMPLIANCE_GTOL:
            return f, y, vt, False
        if not bracketed:
            if it == 0:
                g0 = g
                d = 1.0 if g < 0.0 else -1.0
                s = abs(g)
            elif (g < 0.0) != (g0 < 0.0):
                bracketed = True
                if d > 0.0:
                    a, ga, fa, b, gb, fb = y_out, g_out, f_out, y, g, f
                else:
                    a, ga, fa, b, gb, fb = y, g, f, y_out, g_out, f_out
                last = 1 if d > 0.0 else -1
            else:
                # on towards the root the secant through the last two points predicts, a
                # tenth past it (a step of the force just past the root is not stepped over
                # where g is smooth); where g does not rise towards 0 there, doubling
                slope = (g - g_out) / (y - y_out) if y != y_out else 0.0
                step = -1.1 * g / slope * d if slope > 0.0 else 0.0
                s = abs(y - y0)
                s += min(step, 2.0 * s) if step > 0.0 else s
            if not bracketed:
                y_out, g_out, f_out = y, g, f
                y = y0 + d * s
                continue
        else:
            width = b - a
            if g < 0.0:
                a, ga, fa = y, g, f
                if last < 0:
                    gb *= 0.5
                last = -1
            else:
                b, gb, fb = y, g, f
                if last > 0:
                    ga *= 0.5
                last = 1
            slow = slow + 1 if b - a > 0.5 * width else 0
        cap = it >= COMPLIANCE_MAX_EVALS - 2
        narrow = narrow or b - a <= COMPLIANCE_TOL
        if narrow:          # a step of the force or a root too steep for |g|: bisect on
            y = 0.5 * (a + b)
        elif slow >= 2:
            y = 0.5 * (a + b)
            slow = 0
        else:
            y = b - gb * (b - a) / (gb - ga)
            if not a < y < b:
                y = 0.5 * (a + b)
        if a < y < b and not cap:
            continue
        # no double left between a and b (or the cap)
        if fb - fa > COMPLIANCE_STEP * max(1.0, abs(fa), abs(fb)):
            # g rises across the bracket without a root: an upward step of the force. The tip
            # rests on it, the spring carrying k_t (x - y) (within the step). Commit the state
            # of the lower side, a: the tissue as it is before the step (not yet entered, cut
            # or fractured), because the spring's force has not yet reached the force past
            # the step. The upper side's state would say the surface is cut or the tissue
            # fractured (the event, the crack front moved for good) at a force below the one
            # the model gives that event, and the next sample would find the tip behind a
            # front it has only just made. Kept on the lower side, the event happens at the
            # sample where the spring first reaches the step's upper force, where a root
            # exists again.
            if last < 0:
                return min(max(kt * (x - a), fa), fb), a, vt, True
            y = a
            commit = 2
            continue
        lower = abs(a - x + fa / kt) <= abs(b - x + fb / kt)     # a steep root: the end
        if lower == (last < 0):                                  # nearer to balance
            return f, a if lower else b, vt, False
        y = a if lower else b
        commit = 1
    return f, y, vt, False  # the cap while searching for a bracket (not met in practice)


@kernel
def compliant_core(core, fracture_laws, st, p, on, ep, x, v, dt):
    """
    Solve tool compliance at the sample; return the tissue force, tip depth and tip speed.

    SPEC section 4: the tip lags the measured pose, ``y = x - F(y)/k_t`` with ``F`` the
    tissue force at this sample (``x``, ``v`` the depth and speed after the offset and motion
    remaps), solved by :func:`tip_solve` with ``core`` (``tp_core``/``ly_core``, which read
    and write only ``st[:N_CORE]``, saved at ``S_SAVE`` and restored before each evaluation).
    The tissue sees the tip's speed, the tool's minus the rate of the lag over the step, so
    that a stiff tool gives the rigid model. (The previous step's force in place of this
    one's, an explicit lag, is a fixed-point iteration that diverges wherever the tissue is
    stiffer than the tool: the force alternates between two values sample by sample.)

    ``fracture_laws``: the core has the three-phase fracture laws ``X_f(v)``, ``G(v)``, at
    the tip's speed too, but not at the speed of the tip depth being solved: that speed moves
    by ``1/dt`` per metre of depth, and a fracture depth that moves with it makes the equation
    many-rooted (the tip could slow down to stay short of the fracture depth and never
    fracture, or fracture at a speed many times the tool's). The intact site's root is solved
    first with no fracture (``vf = 0``); where that tip reaches ``X_f`` at its own speed, the
    site fractures this sample: solved again with the fracture laws at that speed, held. If
    the fracture force is then above what the spring carries, the tip rests on the fracture
    depth (:func:`tip_solve`) with the speed of its arrival kept for the laws (``S_REST_VF``),
    as the tip stands still, until the spring reaches ``G``.
    """
    for i in range(N_CORE):
        st[S_SAVE + i] = st[i]
    if not fracture_laws or st[S_FRACT] != 0.0:
        f, y, vt, rested = tip_solve(core, st, p, on, ep, x, v, v, dt)
        return f, y, vt
    if st[S_REST] != 0.0:               # resting on the fracture depth: the arrival's speed
        vf = st[S_REST_VF]
        f, y, vt, rested = tip_solve(core, st, p, on, ep, x, v, vf, dt)
    else:
        f, y, vt, rested = tip_solve(core, st, p, on, ep, x, v, 0.0, dt)
        vf = vt
        for i in range(N_CORE):         # does the tip reach X_f at its own speed?
            st[i] = st[S_SAVE + i]
        core(st, p, on, ep, y, vt, vf, dt)
        if st[S_FRACT] != 0.0:
            f, y, vt, rested = tip_solve(core, st, p, on, ep, x, v, vf, dt)
    st[S_REST] = 1.0 if rested else 0.0
    st[S_REST_VF] = vf
    return f, y, vt


# --- three-phase model (SPEC section 2) -------------------------------------------------------
@kernel
def fs_static(p, x):
    """Return the static force ``F_S = a1 x + a2 x^2 + a3 x^3`` (eq. 12), N."""
    return x * (p[P_FS] + x * (p[P_FS + 1] + x * p[P_FS + 2]))


@kernel
def tp_core(st: np.ndarray, p: np.ndarray, on: np.ndarray, ep: np.ndarray, xm: float,
            vm: float, vf: float, dt: float) -> float:
    """
    Advance the three-phase site by one step; return its tissue force.

    The model's core (SPEC section 2 with the tissue-side effects): it reads and writes only
    ``st[:N_CORE]`` and nothing else, so a copy of those slots restores it
    (``compliant_core`` evaluates it at trial tip depths).

    Parameters
    ----------
    st : numpy.ndarray
        The state vector (``S_*`` slots), advanced in place.
    p : numpy.ndarray
        The three-phase parameter vector (``P_*``).
    on : numpy.ndarray
        The effect flags (``effects.Effects.arrays``).
    ep : numpy.ndarray
        The effect parameters (``EP_*``).
    xm : float
        Depth the tissue sees, m.
    vm : float
        Speed the tissue sees, m/s.
    vf : float
        Speed of the fracture laws ``X_f(v)``, ``G(v)``, m/s (``vm`` without tool compliance;
        0 or less: no fracture).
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
    if st[S_FRACT] == 0.0:
        if xm <= 0.0:
            st[S_PHASE] = ph.FREE
            st[S_FD] = 0.0
            return 0.0
        if st[S_PHASE] == ph.FREE:
            events |= 1 << ph.EV_CONTACT
        st[S_FD] = maxwell_update(st[S_FD], p[P_K1], p[P_TAU], vm, dt_c)
        if vf > 0.0 and xm >= poly(p, P_XF, 3, vf):
            st[S_FRACT] = 1.0
            st[S_XF] = xm
            st[S_VF] = vf
            st[S_FF] = poly(p, P_FF, 3, vf)
            st[S_XC] = xm
            st[S_FC] = st[S_FF]
            st[S_PHASE] = ph.CUTTING
            st[S_EVENTS] = events | (1 << ph.EV_FRACTURE)
            return st[S_FC] + secondary_peak(on, ep, xm) + f2 + shaft_friction(st, on, ep, xm, vm)
        st[S_PHASE] = ph.DEFORMATION
        st[S_EVENTS] = events
        f = fs_static(p, xm) + st[S_FD] + f2
        return f if f > 0.0 else 0.0
    # after fracture
    if xm <= 0.0:
        if st[S_PHASE] != ph.EXITED:
            events |= 1 << ph.EV_EXIT
        st[S_PHASE] = ph.EXITED
        st[S_EVENTS] = events
        return 0.0
    if xm >= st[S_XC]:
        dx = xm - st[S_XC]
        if dx > 0.0 and vm > 0.0:
            fc = st[S_FC] + poly(p, P_CUT, 5, vm) * dx
            st[S_FC] = fc if fc > p[P_FLOOR] else p[P_FLOOR]
        st[S_XC] = xm
        st[S_PHASE] = ph.CUTTING
        front = st[S_FC] + secondary_peak(on, ep, xm)
    else:
        st[S_PHASE] = ph.BEHIND_FRONT
        front = unload(st[S_FC] + secondary_peak(on, ep, st[S_XC]), st[S_XC], xm, p[P_BACK])
    st[S_EVENTS] = events
    return front + f2 + shaft_friction(st, on, ep, xm, vm)


@kernel
def finish_step(st, hist, on, ep, t, v, dt, ft, xm, vm):
    """Record a step's tissue force and kinematics, run the measurement chain, return it."""
    st[S_FT_PREV] = ft
    st[S_FT] = ft
    st[S_XM] = xm
    st[S_VM] = vm
    fm = measure(st, hist, on, ep, t, v, dt, ft)
    st[S_INIT] = 1.0
    st[S_T] = t
    st[S_FM] = fm
    return fm


@kernel
def tp_step(st, hist, p, on, ep, t, x, v, dt):
    """One sample of the three-phase model with effects; return the measured force, N."""
    st[S_EVENTS] = 0.0
    xm, vm = model_kinematics(on, ep, t, x, v)
    if on[E_COMPLIANCE] != 0.0:
        ft, xm, vm = compliant_core(tp_core, True, st, p, on, ep, xm, vm, dt)
    else:
        ft = tp_core(st, p, on, ep, xm, vm, vm, dt)
    return finish_step(st, hist, on, ep, t, v, dt, ft, xm, vm)


@njit(nogil=True, **KERNEL_OPTIONS)
def tp_batch(st, hist, p, on, ep, t, x, v, dt0, f_out, ft_out, phase_out, ev_out):
    """Run ``tp_step`` over a trajectory (``dt`` from consecutive ``t``; ``dt0`` for the first)."""
    n = t.shape[0]
    for i in range(n):
        dt = dt0 if i == 0 else t[i] - t[i - 1]
        f_out[i] = tp_step(st, hist, p, on, ep, t[i], x[i], v[i], dt)
        ft_out[i] = st[S_FT]
        phase_out[i] = st[S_PHASE]
        ev_out[i] = st[S_EVENTS]
