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
Reference simulator for the outside-style evaluation (bench/outside.py, issue 22 item 5).

Written straight from SPEC.md section 2 (three-phase model) and section 4 (effects) in plain
numpy/python. It imports NOTHING from ``tissue_force_ros``, so a misreading of the SPEC in the
package's kernels cannot hide behind a shared implementation. Bags are written with the ``mcap``
and ``mcap_ros2`` (mcap-ros2-support) libraries directly, in the layout of the recordings in
``../shared/outside/`` (ros2 profile, zstd chunks of 1 MiB, /tool/pose, /tool/twist, /tool/wrench
stamped alike with log times 0/1/2 us apart, the ``tissue_force_setup`` metadata record).

Model, per insertion site (SPEC section 2), ``x`` the depth the tissue sees. Two speeds per
sample: the step's mean ``(x_i - x_{i-1})/dt`` (what the exact Maxwell integration and an
advance of the front use) and the instantaneous ``v = dx/dt`` at the sample (the motion's
analytic speed, what /tool/twist carries; what the algebraic terms in ``v`` use: the fracture
test X_f(v), G(v_f*), shaft friction's tanh(v/v_s)(c_f + b_f|v|), the unknown drag). At
constant speed the two are equal.

- FREE (``x <= 0``, intact): F = 0, F_D = 0.
- DEFORMATION: F = max(0, s_k F_S(x) + F_D), F_D integrated exactly over the in-contact part of the
  step: F_D <- F_D e^{-dt/tau} + K1 tau v (1 - e^{-dt/tau}). A step that crosses the surface is
  integrated from the crossing (x/v before the sample), so constant v from x = 0 gives eq. 11 to
  rounding.
- FRACTURE: first sample with v > 0 and x >= X_f(v) + dh0_k: x_f* = x, v_f* = v,
  F_f* = g_k G(v_f*); the front x_c = x, F_c = F_f*.
- CUTTING at the front (x >= x_c): on an advance dx = x - x_c > 0 at v > 0,
  F_c <- max(F_floor, F_c + a(v) dx); F = F_c. A stopped tool holds F_c.
- behind the front (0 < x < x_c): F = F_c max(0, 1 - (x_c - x)/delta_back).
- EXIT (x <= 0 after fracture): F = 0; the site stays fractured (a re-entry meets the cut site).
- The clip at 0 belongs to the DEFORMATION row only (SPEC table); the cutting rows have none, so
  after fracture the effect terms add to F_c unclipped (a retraction can pull: F < 0).

Checked against ../shared/outside (an independent implementation; ``bench/outside.py
--check-refsim``, bench/results/outside_refsim_check.json): replayed on the measured motion of
each of the 20 bags, with each trial's spread (F_S scale, G scale, h0 shift) fitted, the
residual is 0.78-0.82 N rms against the recordings' 0.8 N noise in every bag and every region.
Two readings were wrong in the first draft of this file and were settled by the SPEC text,
which the independent recordings follow:

1. The second Maxwell branch after fracture was clipped with the front (max(0, F_c + F_2)).
   The SPEC's max(0, .) is written in the DEFORMATION row only, and slow_relaxation is a term
   that adds. p03's retractions after rupture show F = -K2 tau2 |v| = -12.8 N (residual -12.8 N
   over every retraction, 4-6 N rms per insertion bag, with the clip); without it, noise. Before
   fracture the branch sits inside the clip with F_D, as the SPEC's row has it (p03's
   stress-relaxation retraction agrees to noise that way).
2. Shaft friction's tanh(v/v_s) was evaluated at the step's mean speed. The SPEC's ``v =
   dx/dt`` is the speed at the sample; at the one or two samples where the tool decelerates to
   a stop the two differ, and p02's bags showed 6-7 N residuals there (8 noise sigma) until the
   instantaneous speed was used.

Trial spread (as ../shared/outside/README.md): each insertion site k has its own F_S scale s_k =
1 + N(0, s), its own G scale g_k = 1 + N(0, s), drawn independently, and h0 shifted by
N(0, 0.15 mm). The cutting law, floor and delta_back are the specimen's.

Effects (SPEC section 4), choices where the SPEC is silent written down here:

- shaft_friction: F += tanh(v/v_s) (c_f + b_f |v|) max(0, x - x_f*), after fracture, in contact
  (zero before fracture and out of contact; negative while retracting).
- slow_relaxation: a second Maxwell branch F_2 (K2, tau2) driven by v whenever x > 0 (exact
  integration like F_D), reset to 0 out of contact; before fracture it sits with F_D inside the
  clip, F = max(0, s F_S + F_D + F_2); after fracture F = F_front + F_2 (+ friction), unclipped.
- secondary_fracture: after fracture, while the front has not passed x_2, the front force gets
  dF * clip((x - (x_2 - w))/w, 0, 1) (a linear rise over w up to dF just before x_2), unloaded
  behind the front like F_c; gone for good once x_c >= x_2.
- sensor_bias_drift: measured F + b0 + b1 t (t from the first sample of the bag).
- sensor_delay: measured F(t - delay) (linear interpolation, the first value before the start).
- tool_inertia: measured F + m a, a = d^2 x/dt^2 of the measured pose (analytic for our motions).
- contact_offset: the model sees x - x0.
- tissue_motion: the model sees x - A sin(2 pi f t + phi), phi drawn per bag.
- tool_compliance: x_tip = x - F(x_tip)/k_t, solved per sample (secant iterations in a bracket,
  bisection when they stall).

Order: physical force (model + friction + relaxation + secondary + unknown terms) -> + m a ->
delay -> + bias drift -> + white noise on each axis of the wrench vector.

Recording, as ../shared/outside's bags are: /tool/wrench = -F u + N(0, sigma) on each axis;
/tool/pose = entry + x u (+ a lateral offset between sites) + white noise of U(0, 3) um per
case on each axis (the outside bags carry ~2 um); /tool/twist = the motion's analytic
velocity, without noise; one stamp for the three.

Unknown effects (not in the library, for the ``unexplained_mismatch`` cases):

- velocity_squared: F += c v |v| in contact (a drag the library has no term for).
- stick_slip: at the front after fracture, F += A (frac((x_c - x_f*)/lam) - 1/2) (a sawtooth).
- depth_ripple: F += A sin(2 pi x / lam) while the tip loads tissue (deformation or at the front).
"""

import json
import math
import os

import numpy as np

# ---------------------------------------------------------------------------------------------
# Preset sheep_cof_2019 in SI, copied once from
#   python -c "from tissue_force_ros.model.presets import *; print(sheep_cof_2019())"
# (paper 000 sec. 4 values converted by the package's tested unit function). Literals on purpose:
# nothing is imported from the package.
SHEEP_COF_2019 = {
    'fs_coeffs': [8766.0, 2087000.0, 8000000.0],
    'K1': 63620.0,
    'tau_s': 0.021,
    'xf_coeffs': [0.01921, -3.45, 360.0],
    'ff_coeffs': [697.1, -70560.0, 3600000.0],
    'cut_slope_coeffs': [-79313.0, 2910000.0, 36360000000.0, -15120000000000.0,
                         1296000000000000.0],
    'f_floor': 0.0,
    'delta_back': 0.001,
}

EFFECTS = ('shaft_friction', 'slow_relaxation', 'secondary_fracture', 'sensor_bias_drift',
           'sensor_delay', 'tool_inertia', 'contact_offset', 'tissue_motion', 'tool_compliance')
UNKNOWN_EFFECTS = ('velocity_squared', 'stick_slip', 'depth_ripple')

MM_MIN = 1e-3 / 60.0          # 1 mm/min in m/s
SPEED_RANGE = (10.0, 500.0)   # mm/min


def poly(c, v):
    """sum_k c[k] v^k."""
    out = 0.0
    for k in range(len(c) - 1, -1, -1):
        out = out * v + c[k]
    return out


def fs_of(spec, x):
    """F_S(x) = a1 x + a2 x^2 + a3 x^3."""
    a1, a2, a3 = spec['fs_coeffs']
    return ((a3 * x + a2) * x + a1) * x


# ---------------------------------------------------------------------------------------------
# Specimens

def _curves_ok(spec):
    """Plausibility of a drawn specimen over the speeds of the protocols."""
    v = np.linspace(SPEED_RANGE[0], SPEED_RANGE[1], 60) * MM_MIN
    xf = np.array([poly(spec['xf_coeffs'], s) for s in v])
    g = np.array([poly(spec['ff_coeffs'], s) for s in v])
    a = np.array([poly(spec['cut_slope_coeffs'], s) for s in v])
    if xf.min() < 0.006 or xf.max() > 0.028:
        return False
    if g.min() < 80.0 or g.max() > 1500.0:
        return False
    fsx = np.array([fs_of(spec, x) for x in xf]) + spec['K1'] * spec['tau_s'] * v
    ratio = g / fsx
    if ratio.min() < 0.4 or ratio.max() > 2.5:
        return False
    if a.min() < -1.0e6 or a.max() > 1.0e5:
        return False
    return True


def draw_specimen(rng, base=SHEEP_COF_2019, rel=0.4):
    """
    Return a specimen around ``base``.

    Each parameter of F_S, K1, tau_s, X_f and G scaled by its own U(1 - rel, 1 + rel);
    f_floor U(0, 60) N; delta_back U(0.1, 1) mm. The quartic cutting slope a(v) is perturbed as a
    curve (its values at five speeds each scaled by U(1 - rel, 1 + rel), the quartic through
    them), because the preset's coefficients cancel each other by two orders of magnitude and
    scaling them one by one gives slopes of thousands of N/mm. Draws whose curves are implausible
    over 10-500 mm/min (X_f outside 6-28 mm, G outside 80-1500 N, G far from F_S(X_f), a(v)
    outside -1000..+100 N/mm) are drawn again.
    """
    nodes = np.array([10.0, 60.0, 180.0, 330.0, 500.0]) * MM_MIN
    for _ in range(1000):
        f = lambda n: (1.0 + rng.uniform(-rel, rel, n))  # noqa: E731
        spec = {
            'fs_coeffs': list(np.array(base['fs_coeffs']) * f(3)),
            'K1': base['K1'] * f(1)[0],
            'tau_s': base['tau_s'] * f(1)[0],
            'xf_coeffs': list(np.array(base['xf_coeffs']) * f(3)),
            'ff_coeffs': list(np.array(base['ff_coeffs']) * f(3)),
        }
        a_nodes = np.array([poly(base['cut_slope_coeffs'], s) for s in nodes]) * f(5)
        van = np.vander(nodes, 5, increasing=True)
        spec['cut_slope_coeffs'] = list(np.linalg.solve(van, a_nodes))
        spec['f_floor'] = float(rng.uniform(0.0, 60.0))
        spec['delta_back'] = float(rng.uniform(0.1e-3, 1.0e-3))
        if _curves_ok(spec):
            return {k: ([float(x) for x in v] if isinstance(v, list) else float(v))
                    for k, v in spec.items()}
    raise RuntimeError('no plausible specimen drawn')


# ---------------------------------------------------------------------------------------------
# The model at one insertion site

class Site:
    """
    State of one insertion site (SPEC section 2 table) plus the effects that live in the tissue.

    ``trial``: {'fs_scale', 'g_scale', 'dh0'}; ``effects``: {name: {param: value}}.
    """

    def __init__(self, spec, trial, effects):
        self.spec = spec
        self.s = trial.get('fs_scale', 1.0)
        self.gs = trial.get('g_scale', 1.0)
        self.dh0 = trial.get('dh0', 0.0)
        self.eff = effects
        self.fractured = False
        self.F_D = 0.0
        self.F_2 = 0.0
        self.x_prev = None       # model depth at the previous sample at this site
        self.x_f = self.v_f = self.F_f = None
        self.x_c = 0.0
        self.F_c = 0.0
        self.sec_passed = False
        self.events = []

    def state(self):
        return (self.fractured, self.F_D, self.F_2, self.x_prev, self.x_f, self.v_f, self.F_f,
                self.x_c, self.F_c, self.sec_passed, len(self.events))

    def restore(self, st):
        (self.fractured, self.F_D, self.F_2, self.x_prev, self.x_f, self.v_f, self.F_f,
         self.x_c, self.F_c, self.sec_passed, n_ev) = st
        del self.events[n_ev:]

    def step(self, x, dt, t=0.0, v_now=None):
        """
        Advance to model depth ``x`` over ``dt``; return the physical axial force.

        ``v_now`` is the instantaneous speed dx/dt at the sample (what /tool/twist carries);
        without it the step's mean speed stands in for it.
        """
        f = self._step(x, dt, t, v_now)
        self._last_F = f
        return f

    def _step(self, x, dt, t, v_now):
        sp = self.spec
        eff = self.eff
        x_prev = x if self.x_prev is None else self.x_prev
        v = (x - x_prev) / dt if dt > 0 else 0.0        # mean speed of the step
        vi = v if v_now is None else float(v_now)        # speed at the sample
        self.x_prev = x
        # part of the step spent in contact
        if x > 0.0:
            if x_prev > 0.0 or v <= 0.0:
                dtc = dt
            else:
                dtc = min(dt, x / v)
        else:
            dtc = 0.0
        # slow relaxation: second Maxwell branch, in contact only
        F2 = 0.0
        if 'slow_relaxation' in eff:
            p = eff['slow_relaxation']
            if x > 0.0:
                e = math.exp(-dtc / p['tau2'])
                self.F_2 = self.F_2 * e + p['K2'] * p['tau2'] * v * (1.0 - e)
            else:
                self.F_2 = 0.0
            F2 = self.F_2
        extra = 0.0
        if not self.fractured:
            if x <= 0.0:
                self.F_D = 0.0
                return 0.0
            tau = sp['tau_s']
            e = math.exp(-dtc / tau)
            self.F_D = self.F_D * e + sp['K1'] * tau * v * (1.0 - e)
            if vi > 0.0 and x >= poly(sp['xf_coeffs'], vi) + self.dh0:
                self.fractured = True
                self.x_f, self.v_f = x, vi
                self.F_f = self.gs * poly(sp['ff_coeffs'], vi)
                self.x_c = x
                self.F_c = self.F_f
                self.events.append(('fracture', t, x, vi, self.F_f))
                front = self.F_c
                at_front = True
            else:
                F = max(0.0, self.s * fs_of(sp, x) + self.F_D + F2)
                if 'velocity_squared' in eff:
                    F += eff['velocity_squared']['c'] * vi * abs(vi)
                if 'depth_ripple' in eff and F > 0.0:
                    p = eff['depth_ripple']
                    F += p['A'] * math.sin(2.0 * math.pi * x / p['lam'])
                return F
        else:
            if x <= 0.0:
                return 0.0
            if x >= self.x_c:
                if x > self.x_c and v > 0.0:
                    # the advance dx happens over the step, at the step's speed
                    self.F_c = max(sp['f_floor'],
                                   self.F_c + poly(sp['cut_slope_coeffs'], v) * (x - self.x_c))
                    self.x_c = x
                front = self.F_c
                at_front = True
            else:
                front = self.F_c * max(0.0, 1.0 - (self.x_c - x) / sp['delta_back'])
                at_front = False
        # after fracture, in contact: the SPEC's cutting rows have no clip at 0, the terms add
        if 'secondary_fracture' in eff and not self.sec_passed:
            p = eff['secondary_fracture']
            if self.x_c >= p['x2']:
                self.sec_passed = True
            else:
                ramp = min(1.0, max(0.0, (min(x, self.x_c) - (p['x2'] - p['w'])) / p['w']))
                unload = 1.0 if at_front else max(0.0, 1.0 - (self.x_c - x) / sp['delta_back'])
                extra = p['dF'] * ramp * unload
        F = front + extra + F2
        if 'shaft_friction' in eff:
            p = eff['shaft_friction']
            ell = max(0.0, x - self.x_f)
            F += math.tanh(vi / p['v_s']) * (p['c_f'] + p['b_f'] * abs(vi)) * ell
        if 'velocity_squared' in eff:
            F += eff['velocity_squared']['c'] * vi * abs(vi)
        if 'stick_slip' in eff and at_front:
            p = eff['stick_slip']
            ph = (self.x_c - self.x_f) / p['lam']
            F += p['A'] * (ph - math.floor(ph) - 0.5)
        if 'depth_ripple' in eff and at_front:
            p = eff['depth_ripple']
            F += p['A'] * math.sin(2.0 * math.pi * x / p['lam'])
        return F


def constant_speed_force(spec, v, t, trial=None, effects=None):
    """Force of one fresh site driven at constant ``v`` from x = 0 at t = 0 (for closed forms)."""
    site = Site(spec, trial or {}, effects or {})
    out = np.empty(len(t))
    for i, ti in enumerate(t):
        out[i] = site.step(v * ti, ti - t[i - 1] if i else 0.0, ti, v)
    return out, site


# ---------------------------------------------------------------------------------------------
# Motions: analytic segments (x, v, a, lateral) sampled at the recording's times

class Motion:
    """A piecewise analytic motion along the axis, plus a lateral offset (site changes)."""

    def __init__(self, x0=-0.005):
        self.segs = []     # (t0, T, fn) with fn(tau) -> (x, v, a, lat, dlat)
        self.t = 0.0
        self.x = x0
        self.lat = 0.0
        self.site = 0
        self.site_of = []  # (t0, site)
        self.marks = []    # (t, label)

    def _add(self, T, fn, label=None):
        self.segs.append((self.t, T, fn, self.site))
        if label:
            self.marks.append((self.t, label))
        self.t += T

    def hold(self, T, label='hold'):
        x, lat = self.x, self.lat
        self._add(T, lambda tau: (x + 0 * tau, 0 * tau, 0 * tau, lat + 0 * tau, 0 * tau), label)

    def move(self, x1, vmax, acc, label='move'):
        """Rest-to-rest trapezoidal move to x1."""
        x0, lat = self.x, self.lat
        d = abs(x1 - x0)
        if d == 0:
            return
        s = 1.0 if x1 > x0 else -1.0
        if d < vmax * vmax / acc:
            vp = math.sqrt(d * acc)
            ta, tc = vp / acc, 0.0
        else:
            vp = vmax
            ta, tc = vp / acc, (d - vp * vp / acc) / vp
        T = 2 * ta + tc

        def fn(tau):
            tau = np.asarray(tau, float)
            x = np.empty_like(tau)
            v = np.empty_like(tau)
            a = np.empty_like(tau)
            m1 = tau < ta
            m2 = (tau >= ta) & (tau < ta + tc)
            m3 = tau >= ta + tc
            x[m1] = 0.5 * acc * tau[m1] ** 2
            v[m1] = acc * tau[m1]
            a[m1] = acc
            x[m2] = 0.5 * acc * ta * ta + vp * (tau[m2] - ta)
            v[m2] = vp
            a[m2] = 0.0
            r = np.clip(T - tau[m3], 0.0, None)
            x[m3] = d - 0.5 * acc * r ** 2
            v[m3] = acc * r
            a[m3] = -acc
            return x0 + s * x, s * v, s * a, lat + 0 * tau, 0 * tau
        self._add(T, fn, label)
        self.x = x1

    def jog(self, A, f, n, label='jog'):
        """Add ``n`` cycles of x = x_c - A/2 (1 - cos 2 pi f tau) (free space)."""
        x0, lat = self.x, self.lat
        w = 2 * math.pi * f

        def fn(tau):
            tau = np.asarray(tau, float)
            return (x0 - 0.5 * A * (1 - np.cos(w * tau)), -0.5 * A * w * np.sin(w * tau),
                    -0.5 * A * w * w * np.cos(w * tau), lat + 0 * tau, 0 * tau)
        self._add(n / f, fn, label)

    def lateral(self, d, T, new_site):
        """Move sideways by d over T (cosine ramp) in free space, to another site."""
        x0, lat0 = self.x, self.lat

        def fn(tau):
            tau = np.asarray(tau, float)
            return (x0 + 0 * tau, 0 * tau, 0 * tau,
                    lat0 + 0.5 * d * (1 - np.cos(math.pi * tau / T)),
                    0.5 * d * math.pi / T * np.sin(math.pi * tau / T))
        self._add(T, fn, 'lateral')
        self.lat = lat0 + d
        self.site = new_site

    def sample(self, rate):
        n = int(math.floor(self.t * rate)) + 1
        t = np.arange(n) / rate
        x = np.empty(n)
        v = np.empty(n)
        a = np.empty(n)
        lat = np.empty(n)
        dlat = np.empty(n)
        site = np.empty(n, int)
        starts = np.array([s[0] for s in self.segs])
        idx = np.clip(np.searchsorted(starts, t, side='right') - 1, 0, len(self.segs) - 1)
        for k, (t0, T, fn, st) in enumerate(self.segs):
            m = idx == k
            if not m.any():
                continue
            tau = np.minimum(t[m] - t0, T)
            x[m], v[m], a[m], lat[m], dlat[m] = fn(tau)
            site[m] = st
        return t, x, v, a, lat, dlat, site


# ---------------------------------------------------------------------------------------------
# Recording one bag

def _perp(u):
    z = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e = np.cross(u, z)
    return e / np.linalg.norm(e)


def quat_z_to(u):
    """Quaternion (x, y, z, w) turning the tool's z axis onto u."""
    z = np.array([0.0, 0.0, 1.0])
    c = float(np.dot(z, u))
    if c < -0.999999:
        return np.array([1.0, 0.0, 0.0, 0.0])
    ax = np.cross(z, u)
    q = np.array([ax[0], ax[1], ax[2], 1.0 + c])
    return q / np.linalg.norm(q)


def _solve_compliant(site, x_meas, off, dt, t, k_t, F_guess, v_meas=None):
    """
    Solve y = x_meas - F(y - off)/k_t for the tip depth y; commit the site to it.

    ``v_meas``: the measured (pose) speed at the sample; the tip's is that minus the rate of
    its lag over the step, ``(lag(y) - F_guess/k_t)/dt``, so that a stiff tool (k_t -> inf)
    gives the rigid model's speeds, instantaneous ones included. Without it the step's mean.
    """
    st = site.state()
    lag_prev = F_guess / k_t

    def g(y):
        site.restore(st)
        v_tip = None
        if v_meas is not None:
            v_tip = v_meas - ((x_meas - y) - lag_prev) / dt if dt > 0 else v_meas
        return y - x_meas + site.step(y - off, dt, t, v_tip) / k_t

    y0 = x_meas - F_guess / k_t
    g0 = g(y0)
    if abs(g0) < 1e-12:
        return
    y1 = y0 - g0 * 0.5
    g1 = g(y1)
    for _ in range(12):
        if abs(g1) < 1e-12 or g1 == g0:
            break
        y2 = y1 - g1 * (y1 - y0) / (g1 - g0)
        y0, g0 = y1, g1
        y1, g1 = y2, g(y2)
    if abs(g1) > 1e-10:
        # bisection in a bracket: g(x_meas) >= 0 when F >= 0, g(x_meas - 5000/k_t) < 0
        lo, hi = x_meas - 5000.0 / k_t, x_meas + 200.0 / k_t
        glo = g(lo)
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            gm = g(mid)
            if (gm < 0) == (glo < 0):
                lo, glo = mid, gm
            else:
                hi = mid
            if hi - lo < 1e-12:
                break
        g(hi)  # commit at the upper end (force continuous from the right)
    else:
        g(y1)


def physical_force(t, x, site_idx, sites, effects, phi, v=None):
    """
    Physical axial force (before sensor effects) of one bag; sites: {index: Site}.

    ``v``: the motion's instantaneous axial speed at the samples (the twist); the model's speed
    is that minus the surface's own speed under ``tissue_motion``. With ``tool_compliance`` the
    tip's speed is that minus the rate of the tip's lag (the lag is solved per sample).
    """
    n = len(t)
    F = np.zeros(n)
    co = effects.get('contact_offset', {}).get('x0', 0.0)
    tm = effects.get('tissue_motion')
    kt = effects.get('tool_compliance', {}).get('k_t')
    Fprev = 0.0
    for i in range(n):
        dt = t[i] - t[i - 1] if i else 0.0
        off = co
        v_now = None if v is None else v[i]
        if tm:
            w = 2 * math.pi * tm['f']
            off += tm['A'] * math.sin(w * t[i] + phi)
            if v_now is not None:
                v_now = v_now - tm['A'] * w * math.cos(w * t[i] + phi)
        site = sites[site_idx[i]]
        # other sites are out of contact: their state does not change while the tool is away
        if kt and x[i] - off > -1e-3:
            _solve_compliant(site, x[i], off, dt, t[i], kt, Fprev, v_now)
            F[i] = site._last_F      # the force at the committed solution
        else:
            F[i] = site.step(x[i] - off, dt, t[i], v_now)
        Fprev = F[i]
    return F


def sensor(t, F, a, effects):
    """Measured axial force from the physical one (no noise)."""
    y = F.copy()
    if 'tool_inertia' in effects:
        y = y + effects['tool_inertia']['m'] * a
    if 'sensor_delay' in effects:
        d = effects['sensor_delay']['delay']
        y = np.interp(t - d, t, y, left=y[0])
    if 'sensor_bias_drift' in effects:
        p = effects['sensor_bias_drift']
        y = y + p['b0'] + p['b1'] * (t - t[0])
    return y


def simulate_bag(bag, spec, trials, effects):
    """
    Noise-free simulation of one bag.

    ``bag``: {'motion': Motion, 'rate_hz', 'sites': [trial indices by site slot], 'phi'}; returns
    dict with t, x, v, a, lat, dlat, F (physical), y (measured axial, no noise), events.
    """
    t, x, v, a, lat, dlat, slot = bag['motion'].sample(bag['rate_hz'])
    sites = {k: Site(spec, trials[ti], effects) for k, ti in enumerate(bag['sites'])}
    F = physical_force(t, x, slot, sites, effects, bag.get('phi', 0.0), v)
    y = sensor(t, F, a, effects)
    events = {k: s.events for k, s in sites.items()}
    return {'t': t, 'x': x, 'v': v, 'a': a, 'lat': lat, 'dlat': dlat, 'slot': slot,
            'F': F, 'y': y, 'events': events}


# ---------------------------------------------------------------------------------------------
# MCAP writing (mcap + mcap_ros2 directly)

POSE_DEF = """std_msgs/Header header
geometry_msgs/Pose pose
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: geometry_msgs/Pose
Point position
Quaternion orientation
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
================================================================================
MSG: geometry_msgs/Quaternion
float64 x 0
float64 y 0
float64 z 0
float64 w 1"""

TWIST_DEF = """std_msgs/Header header
geometry_msgs/Twist twist
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: geometry_msgs/Twist
Vector3  linear
Vector3  angular
================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z"""

WRENCH_DEF = """std_msgs/Header header
geometry_msgs/Wrench wrench
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: geometry_msgs/Wrench
Vector3  force
Vector3  torque
================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z"""


def write_bag(path, t0_ns, t, pos, quat, vel, force, frame='tissue', setup=None):
    """Write pose/twist/wrench at stamps t0_ns + t (s) to an MCAP bag, ros2 profile."""
    from mcap_ros2.writer import Writer
    tmp = path + '.part'
    with open(tmp, 'wb') as fh:
        w = Writer(fh)
        s_pose = w.register_msgdef('geometry_msgs/msg/PoseStamped', POSE_DEF)
        s_twist = w.register_msgdef('geometry_msgs/msg/TwistStamped', TWIST_DEF)
        s_wrench = w.register_msgdef('geometry_msgs/msg/WrenchStamped', WRENCH_DEF)
        qx, qy, qz, qw = (float(c) for c in quat)
        for i in range(len(t)):
            ns = t0_ns + int(round(t[i] * 1e9))
            hdr = {'stamp': {'sec': ns // 1000000000, 'nanosec': ns % 1000000000},
                   'frame_id': frame}
            p = pos[i]
            w.write_message('/tool/pose', s_pose, {
                'header': hdr,
                'pose': {'position': {'x': float(p[0]), 'y': float(p[1]), 'z': float(p[2])},
                         'orientation': {'x': qx, 'y': qy, 'z': qz, 'w': qw}}},
                log_time=ns, publish_time=ns)
            q = vel[i]
            w.write_message('/tool/twist', s_twist, {
                'header': hdr,
                'twist': {'linear': {'x': float(q[0]), 'y': float(q[1]), 'z': float(q[2])},
                          'angular': {'x': 0.0, 'y': 0.0, 'z': 0.0}}},
                log_time=ns + 1000, publish_time=ns + 1000)
            f = force[i]
            w.write_message('/tool/wrench', s_wrench, {
                'header': hdr,
                'wrench': {'force': {'x': float(f[0]), 'y': float(f[1]), 'z': float(f[2])},
                           'torque': {'x': 0.0, 'y': 0.0, 'z': 0.0}}},
                log_time=ns + 2000, publish_time=ns + 2000)
        if setup is not None:
            w.add_metadata('tissue_force_setup', setup)
        w.finish()
    os.replace(tmp, path)


def read_bag(path):
    """
    Read a recording written like ours or ../shared/outside's (mcap + mcap_ros2 only).

    Returns dict: ``t`` (s from the first pose stamp), ``pos`` (n, 3), ``vel`` (n, 3), ``force``
    (n, 3), ``setup`` (the tissue_force_setup record or None), and with a setup record also
    ``x`` (axial depth of the pose), ``v`` (axial twist) and ``F`` (axial force, positive
    resisting: -force . u). Samples are matched by header stamp.
    """
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    rows = {'/tool/pose': {}, '/tool/twist': {}, '/tool/wrench': {}}
    setup = None
    with open(path, 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for rec in reader.iter_metadata():
            if rec.name == 'tissue_force_setup':
                setup = dict(rec.metadata)
        for _, ch, _, msg in reader.iter_decoded_messages(topics=list(rows)):
            ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            if ch.topic == '/tool/pose':
                q = msg.pose.position
            elif ch.topic == '/tool/twist':
                q = msg.twist.linear
            else:
                q = msg.wrench.force
            rows[ch.topic][ns] = (q.x, q.y, q.z)
    stamps = sorted(set(rows['/tool/pose']) & set(rows['/tool/wrench']))
    out = {'t': (np.array(stamps, dtype=np.int64) - stamps[0]) * 1e-9,
           'stamp0_ns': stamps[0],
           'pos': np.array([rows['/tool/pose'][k] for k in stamps]),
           'vel': np.array([rows['/tool/twist'].get(k, (np.nan,) * 3) for k in stamps]),
           'force': np.array([rows['/tool/wrench'][k] for k in stamps]),
           'setup': setup}
    if setup:
        u = np.array([float(c) for c in setup['axis'].split()])
        u /= np.linalg.norm(u)
        e = np.array([float(c) for c in setup['entry_point'].split()])
        out.update(u=u, x=(out['pos'] - e) @ u, v=out['vel'] @ u, F=-(out['force'] @ u))
    return out


def replay(spec, t, x, v, trial=None, effects=None):
    """
    Force of one site driven through measured samples (depth ``x``, twist ``v``) (tests, checks).

    Returns (measured axial force without noise, the Site). Sensor effects are applied, with
    the acceleration taken as the gradient of ``v``.
    """
    effects = effects or {}
    site = Site(spec, trial or {}, effects)
    F = np.empty(len(t))
    for i in range(len(t)):
        F[i] = site.step(x[i], t[i] - t[i - 1] if i else 0.0, t[i], v[i])
    return sensor(t, F, np.gradient(v, t), effects), site


# ---------------------------------------------------------------------------------------------
# Random cases

def _loguniform(rng, lo, hi):
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def draw_bags(rng, groups, features, free_p, free_f_max, free_n_max):
    """
    Return one bag per group of sites, the protocol's random parts drawn in a fixed order.

    A tilted axis shared by all, each bag's setup record (80 %), entry point, fast approach
    (35 %) and, with probability ``free_p``, free-space jogs (1-3 mm at 1.5 Hz to
    ``free_f_max``, 2 to ``free_n_max - 1`` of them, half with a pause); ``features`` records
    the protocol features drawn.
    """
    tilt = math.radians(rng.uniform(0.0, 12.0))
    az = rng.uniform(-math.pi, math.pi)
    axis = [math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az), -math.cos(tilt)]
    features['tilted_axis'] = tilt > math.radians(3.0)
    bags = []
    for g in groups:
        setup = bool(rng.random() > 0.2)
        features['no_setup'] |= not setup
        entry = [float(rng.uniform(-0.02, 0.02)), float(rng.uniform(-0.02, 0.02)),
                 float(rng.uniform(0.0, 0.06))]
        b = {'sites': g, 'setup': setup, 'axis': axis, 'entry': entry,
             'free': None, 'fast': bool(rng.random() < 0.35)}
        features['fast_approach'] |= b['fast']
        if rng.random() < free_p:
            b['free'] = {'A': rng.uniform(1.0e-3, 3.0e-3), 'f': rng.uniform(1.5, free_f_max),
                         'n': int(rng.integers(2, free_n_max)),
                         'pause': rng.uniform(0.3, 1.5) if rng.random() < 0.5 else 0.0}
            features['free_motion'] = True
            features['pause'] |= b['free']['pause'] > 0
        bags.append(b)
    return bags


def draw_protocol(rng, spec, spread, need_depth=None, quick=False):
    """
    Random protocol: sites (trials) grouped into bags, each site a plan of segments.

    Returns (bags, trials, features): bags = [{'rate_hz', 'plan': [...], 'sites': [...], 'setup':
    bool, 'axis', 'entry'}], trials = [{'fs_scale', 'g_scale', 'dh0', 'kind', ...}].
    """
    n_ins = int(rng.integers(3, 7))          # insertions to past rupture
    n_relax = int(rng.choice([0, 0, 1, 1, 2]))
    # stratified log speeds over 10-500 mm/min
    lo, hi = math.log(SPEED_RANGE[0]), math.log(SPEED_RANGE[1])
    if quick:                                # a cheap recording for tests: 3 fast insertions
        n_ins, n_relax, lo = 3, 0, math.log(150.0)
    edges = np.linspace(lo, hi, n_ins + 1)
    speeds = [math.exp(rng.uniform(edges[k], edges[k + 1])) for k in range(n_ins)]
    rng.shuffle(speeds)
    features = {'free_motion': False, 'pause': False, 'fast_approach': False,
                'hold_before_rupture': False, 'hold_after_rupture': False,
                'stress_relaxation': n_relax > 0, 'partial_retraction': False,
                'reentry_after_exit': False, 'multi_insertion_bag': False, 'no_setup': False,
                'high_rate': False, 'low_rate': False, 'tilted_axis': False}
    trials = []
    for k in range(n_ins + n_relax):
        tr = {'fs_scale': float(1.0 + rng.normal(0, spread)),
              'g_scale': float(1.0 + rng.normal(0, spread)),
              'dh0': float(rng.normal(0, 0.15e-3))}
        if k < n_ins:
            v = speeds[k]
            vs = v * MM_MIN
            xf = poly(spec['xf_coeffs'], vs) + tr['dh0']
            tr.update(kind='insert', value=round(v, 2), speed_mm_min=v, xf_expected=xf)
            past = rng.uniform(2.0e-3, 8.0e-3)
            depth = xf + past
            if need_depth is not None:
                depth = max(depth, need_depth + rng.uniform(0.5e-3, 2e-3))
            tr['depth'] = depth
            if rng.random() < 0.15:
                tr['hold_before'] = (rng.uniform(0.3, 0.8) * xf, rng.uniform(1.0, 4.0))
                features['hold_before_rupture'] = True
            if rng.random() < 0.5:
                tr['hold_after'] = rng.uniform(1.0, 5.0)
                features['hold_after_rupture'] = True
            if rng.random() < 0.2 and past > 3e-3:
                tr['partial'] = (xf + rng.uniform(1.0e-3, past - 1.5e-3),
                                 rng.uniform(0.5e-3, 3e-3), rng.uniform(1.0, 3.0))
                features['partial_retraction'] = True
        else:
            v = _loguniform(rng, 50.0, 400.0)
            vs = v * MM_MIN
            xf = poly(spec['xf_coeffs'], vs) + tr['dh0']
            depth = rng.uniform(0.3, 0.75) * xf
            tr.update(kind='relax', value=round(depth * 1e3, 2), speed_mm_min=v, depth=depth,
                      hold_after=rng.uniform(3.0, 8.0), xf_expected=xf)
        trials.append(tr)
    order = list(rng.permutation(len(trials)))
    if rng.random() < 0.12:
        # one insertion is entered again after it left the tissue
        cand = [i for i in order if trials[i]['kind'] == 'insert']
        trials[cand[0]]['reentry'] = rng.uniform(1.0e-3, 3.0e-3)
        features['reentry_after_exit'] = True
    # group sites into bags
    groups = []
    if rng.random() < 0.3:
        features['multi_insertion_bag'] = True
        i = 0
        while i < len(order):
            m = int(rng.integers(1, 4))
            groups.append(order[i:i + m])
            i += m
        if all(len(g) == 1 for g in groups):
            groups = [order[:2]] + [[j] for j in order[2:]]
    else:
        groups = [[j] for j in order]
    bags = draw_bags(rng, groups, features, free_p=0.6, free_f_max=5.0, free_n_max=8)
    return bags, trials, features


def build_motion(bag, trials, rng):
    """Return the Motion of one bag from its plan."""
    m = Motion(x0=-rng.uniform(4e-3, 8e-3))
    acc = rng.uniform(0.05, 0.5)
    m.hold(rng.uniform(0.3, 1.0), 'start')
    if bag['free']:
        fr = bag['free']
        m.jog(fr['A'], fr['f'], fr['n'])
        if fr['pause']:
            m.hold(fr['pause'], 'pause')
        m.jog(fr['A'] * 0.7, fr['f'] * 1.3, max(1, fr['n'] // 2))
        m.hold(rng.uniform(0.2, 0.8), 'pause')
    for j, ti in enumerate(bag['sites']):
        tr = trials[ti]
        if j:
            m.lateral(rng.uniform(4e-3, 7e-3), rng.uniform(0.5, 1.5), j)
            m.hold(0.3)
        v = tr['speed_mm_min'] * MM_MIN
        standoff = rng.uniform(1.0e-3, 2.0e-3)
        vapp = rng.uniform(10e-3, 30e-3) if bag['fast'] else rng.uniform(1e-3, 3e-3)
        m.move(-standoff, vapp, max(acc, 0.2) if bag['fast'] else acc, 'approach')
        m.hold(rng.uniform(0.2, 1.0))
        acc_i = max(acc, v * v / (2 * 0.5 * standoff))
        if 'hold_before' in tr:
            d1, th = tr['hold_before']
            m.move(d1, v, acc_i, 'insert')
            m.hold(th, 'hold')
        if 'partial' in tr:
            d1, back, vb = tr['partial']
            m.move(d1, v, acc_i, 'insert')
            m.move(d1 - back, vb * 1e-3, acc, 'retract')
            m.hold(rng.uniform(0.2, 1.0))
            m.move(tr['depth'], v, acc_i, 'insert')
        else:
            m.move(tr['depth'], v, acc_i, 'insert')
        if 'hold_after' in tr:
            m.hold(tr['hold_after'], 'hold')
        vr = rng.uniform(1e-3, 5e-3)
        m.move(-rng.uniform(3e-3, 6e-3), vr, acc, 'retract')
        if 'reentry' in tr:
            m.hold(rng.uniform(0.5, 1.5))
            m.move(-standoff, vapp, acc, 'approach')
            m.move(tr['depth'] + tr['reentry'], v, acc_i, 'insert')
            m.move(-rng.uniform(3e-3, 6e-3), vr, acc, 'retract')
        m.hold(rng.uniform(0.3, 1.0))
    return m


RATES = (100.0, 200.0, 250.0, 400.0, 500.0, 1000.0)
MAX_SAMPLES = 150000


def _case_rate(rng, motions):
    dur = sum(m.t for m in motions)
    rate = float(rng.choice(RATES))
    while rate > RATES[0] and dur * rate > MAX_SAMPLES:
        rate = max(r for r in RATES if r < rate)
    return rate


# amplitude parameter of each effect, the others drawn once
def effect_shape(name, rng, spec, trials):
    """Parameters of effect ``name`` at unit amplitude and the key(s) scaled by the amplitude."""
    if name == 'shaft_friction':
        v_s = _loguniform(rng, 2e-5, 3e-4)
        ratio = 0.0 if rng.random() < 0.4 else _loguniform(rng, 5.0, 100.0)  # b_f/c_f, s/m
        return {'c_f': 1.0, 'b_f': ratio, 'v_s': v_s}, ('c_f', 'b_f')
    if name == 'slow_relaxation':
        return {'K2': 1.0, 'tau2': max(10 * spec['tau_s'], _loguniform(rng, 0.3, 3.0))}, ('K2',)
    if name == 'secondary_fracture':
        w = rng.uniform(1.0e-3, 3.0e-3)
        xfm = max(t['xf_expected'] for t in trials if t['kind'] == 'insert')
        return {'dF': 1.0, 'w': w, 'x2': xfm + w + rng.uniform(1.5e-3, 3e-3)}, ('dF',)
    if name == 'sensor_bias_drift':
        return {'b0': float(rng.choice([-1, 1]) * rng.uniform(0.3, 1.0)),
                'b1': float(rng.choice([-1, 1]) * rng.uniform(0.003, 0.02))}, ('b0', 'b1')
    if name == 'sensor_delay':
        return {'delay': 1.0}, ('delay',)
    if name == 'tool_inertia':
        return {'m': 1.0}, ('m',)
    if name == 'contact_offset':
        return {'x0': float(rng.choice([-1, 1]))}, ('x0',)
    if name == 'tissue_motion':
        return {'A': 1.0, 'f': rng.uniform(0.2, 1.0)}, ('A',)
    if name == 'tool_compliance':
        return {'k_t': 1.0}, ('k_t',)   # amplitude 1/k_t
    if name == 'velocity_squared':
        return {'c': 1.0}, ('c',)
    if name == 'stick_slip':
        return {'A': 1.0, 'lam': rng.uniform(0.5e-3, 2.0e-3)}, ('A',)
    if name == 'depth_ripple':
        return {'A': 1.0, 'lam': rng.uniform(1.0e-3, 3.0e-3)}, ('A',)
    raise KeyError(name)


AMP_START = {'shaft_friction': 1000.0, 'slow_relaxation': 5000.0, 'secondary_fracture': 10.0,
             'sensor_bias_drift': 1.0, 'sensor_delay': 0.005, 'tool_inertia': 0.5,
             'contact_offset': 2e-4, 'tissue_motion': 2e-4, 'tool_compliance': 1 / 3e5,
             'velocity_squared': 1e5, 'stick_slip': 5.0, 'depth_ripple': 5.0}
AMP_MAX = {'sensor_delay': 0.1, 'contact_offset': 1.0e-3, 'tissue_motion': 1.0e-3,
           'tool_compliance': 1 / 2e4, 'tool_inertia': 50.0}


def _apply_amp(name, shape, keys, amp):
    p = dict(shape)
    for k in keys:
        p[k] = shape[k] * amp
    if name == 'tool_compliance':
        p['k_t'] = 1.0 / amp
    return p


def simulate_case(spec, bags, trials, effects):
    """Noise-free simulation of all bags of a case."""
    return [simulate_bag(b, spec, trials, effects) for b in bags]


def chi2_of(base_sims, sims, noise):
    return float(sum(np.sum(((s['y'] - b['y']) / noise) ** 2) for b, s in zip(base_sims, sims)))


def secant_amplitude(chi2_at, amp, hi, target):
    """
    Return ``(amp, chi2)``: the amplitude whose ``chi2_at(amp)`` is ``target`` within 15 %.

    A secant in log-log from ``amp``, at most six evaluations, capped at ``hi`` (an amplitude
    of no change is raised tenfold); ``chi2`` is the last one evaluated.
    """
    hist = []
    for _ in range(6):
        c2 = chi2_at(amp)
        hist.append((amp, c2))
        if c2 <= 0:
            amp *= 10
            continue
        if abs(math.log(c2 / target)) < math.log(1.15):
            break
        if len(hist) >= 2 and hist[-1][1] > 0 and hist[-2][1] > 0 and hist[-1][0] != hist[-2][0]:
            (a0, c0), (a1, c1) = hist[-2], hist[-1]
            slope = math.log(c1 / c0) / math.log(a1 / a0) if c1 != c0 else 2.0
            slope = min(max(slope, 0.5), 4.0)
        else:
            slope = 2.0
        new = amp * (target / c2) ** (1.0 / slope)
        if new >= hi and amp >= hi:
            break
        amp = min(new, hi)
    return amp, hist[-1][1]


def size_effect(name, shape, keys, target, spec, bags, trials, noise, base_sims):
    """Amplitude of ``name`` whose chi^2 over the recording is ``target`` (secant in log-log)."""
    def chi2_at(amp):
        p = _apply_amp(name, shape, keys, amp)
        return chi2_of(base_sims, simulate_case(spec, bags, trials, {name: p}), noise)
    amp, c2 = secant_amplitude(chi2_at, AMP_START[name], AMP_MAX.get(name, float('inf')),
                               target)
    return _apply_amp(name, shape, keys, amp), c2


def case_kind(index):
    """Deterministic case schedule: blocks of 20 with clean, single, unknown and pair cases."""
    block = ['clean', 'clean'] + list(EFFECTS) + list(UNKNOWN_EFFECTS) + \
        ['pair', 'pair', 'pair', 'pair', 'single', 'single']
    return block[index % len(block)], index // len(block)


CHI2_LEVELS = (500.0, 2000.0, 1.0e4, 1.0e5)
CHI2_UNKNOWN = (3000.0, 2.0e4, 1.0e5)


def make_case(index, out_dir, n_tuning=50, quick=False, kind=None, chi2_level=None):
    """
    Generate case ``index`` (seeded by it) into ``out_dir/<name>/``: bags and truth.json.

    Returns the truth dict. Deterministic for a given index. ``quick``, ``kind`` (an effect name,
    names joined by '+', 'clean', 'pair', 'single') and ``chi2_level`` (one for every effect,
    or ``{name: level}``) make the cheap cases of the tests.
    """
    rng = np.random.default_rng(20260522 + 7919 * index)
    if kind is None:
        kind, _ = case_kind(index)
    if kind in EFFECTS:
        effect_names = [kind]
    elif kind == 'single':
        effect_names = [EFFECTS[int(rng.integers(len(EFFECTS)))]]
    elif kind == 'pair':
        i, j = rng.choice(len(EFFECTS), 2, replace=False)
        effect_names = [EFFECTS[i], EFFECTS[j]]
    elif kind == 'clean':
        effect_names = []
    else:
        effect_names = kind.split('+')
    name = ('q' if quick else 'c') + f'{index:03d}_' + \
        ('clean' if not effect_names else '+'.join(effect_names))
    spec = draw_specimen(rng)
    spread = float(rng.uniform(0.01, 0.04))
    noise = float(rng.uniform(0.2, 2.0))
    bags, trials, features = draw_protocol(rng, spec, spread, quick=quick)
    shapes = {n: effect_shape(n, rng, spec, trials) for n in effect_names}
    if 'secondary_fracture' in shapes:
        # every insertion reaches past x2
        x2 = shapes['secondary_fracture'][0]['x2']
        for tr in trials:
            if tr['kind'] == 'insert' and tr['depth'] < x2 + 1e-3:
                tr['depth'] = x2 + rng.uniform(1e-3, 3e-3)
    if 'contact_offset' in shapes:
        for b in bags:
            b['setup'] = True
        features['no_setup'] = any(not b['setup'] for b in bags)
    motions = [build_motion(b, trials, rng) for b in bags]
    rate = _case_rate(rng, motions) if not quick else 200.0
    features['high_rate'] = rate >= 500
    features['low_rate'] = rate <= 200
    for b, m in zip(bags, motions):
        b['motion'] = m
        b['rate_hz'] = rate
        b['phi'] = float(rng.uniform(-math.pi, math.pi))
    base_sims = simulate_case(spec, bags, trials, {})
    effects = {}
    chi2 = {}
    for n in effect_names:
        target = float(rng.choice(CHI2_UNKNOWN if n in UNKNOWN_EFFECTS else CHI2_LEVELS))
        if chi2_level is not None:
            target = float(chi2_level[n] if isinstance(chi2_level, dict) else chi2_level)
        p, c2 = size_effect(n, *shapes[n], target, spec, bags, trials, noise, base_sims)
        effects[n] = {k: float(v) for k, v in p.items()}
        chi2[n] = {'target': target, 'achieved': c2}
    sims = simulate_case(spec, bags, trials, effects) if effects else base_sims
    chi2_total = chi2_of(base_sims, sims, noise)
    folder = os.path.join(out_dir, name)
    os.makedirs(folder, exist_ok=True)
    t0_ns = int(1.78e18) + index * 10**12
    bag_rows = []
    trial_rows = []
    # pose noise (the outside recordings carry ~2 um): its own stream, so that every other
    # draw of the case is the same with or without it
    prng = np.random.default_rng([20260522, index, 1])
    pose_noise = float(prng.uniform(0.0, 3.0e-6))
    features['pose_noise'] = pose_noise > 1.0e-6
    for k, (b, s) in enumerate(zip(bags, sims)):
        u = np.asarray(b['axis'], float)
        u /= np.linalg.norm(u)
        e = _perp(u)
        entry = np.asarray(b['entry'], float)
        pos = entry + s['x'][:, None] * u + s['lat'][:, None] * e + \
            prng.normal(0.0, pose_noise, (len(s['t']), 3))
        vel = s['v'][:, None] * u + s['dlat'][:, None] * e
        force = -s['y'][:, None] * u + rng.normal(0.0, noise, (len(s['t']), 3))
        kinds = '+'.join(trials[i]['kind'] for i in b['sites'])
        bag_name = f'{name.split("_")[0]}_{k:02d}_{kinds}.mcap'
        setup = None
        if b['setup']:
            setup = {'frame': 'tissue',
                     'entry_point': ' '.join(f'{c:.9f}' for c in entry),
                     'axis': ' '.join(f'{c:.9f}' for c in u)}
        write_bag(os.path.join(folder, bag_name), t0_ns + k * 200 * 10**9, s['t'], pos,
                  quat_z_to(u), vel, force, setup=setup)
        bag_rows.append({'bag': bag_name, 'setup': b['setup'], 'samples': int(len(s['t'])),
                         'duration_s': float(s['t'][-1]), 'axis': list(u), 'entry': list(entry),
                         'phi': b['phi']})
        for slot, ti in enumerate(b['sites']):
            tr = trials[ti]
            ev = s['events'][slot]
            row = {'bag': bag_name, 'kind': tr['kind'], 'value': tr['value'],
                   'speed_mm_min': tr['speed_mm_min'], 'depth_m': tr['depth'],
                   'fs_scale': tr['fs_scale'], 'g_scale': tr['g_scale'], 'dh0_m': tr['dh0'],
                   'features': [f for f in ('hold_before', 'hold_after', 'partial', 'reentry')
                                if f in tr]}
            if ev:
                row['fracture'] = {'t_s': ev[0][1], 'x_m': ev[0][2], 'v_m_s': ev[0][3],
                                   'F_n': ev[0][4]}
            trial_rows.append(row)
    # the noise-free axial force with and without the hidden effects, per bag, at the bags'
    # stamps (s from the bag's first sample): what bench/outside.py's chi^2 left after the
    # package's base refit is measured against
    np.savez_compressed(os.path.join(folder, 'noise_free.npz'), **{
        f'{key}_{k}': arr for k, (b, s) in enumerate(zip(base_sims, sims))
        for key, arr in (('t', s['t'] - s['t'][0]), ('y', s['y']), ('y_base', b['y']))})
    expect = [n for n in effect_names if n in EFFECTS]
    verdict = ('unexplained_mismatch' if any(n in UNKNOWN_EFFECTS for n in effect_names) else
               'missing_physics' if expect else 'no_significant_mismatch')
    truth = {
        'case': name, 'index': index, 'split': 'tuning' if index < n_tuning else 'unseen',
        'kind': kind, 'expect': expect, 'verdict': verdict, 'effects': effects,
        'unknown_effects': [n for n in effect_names if n in UNKNOWN_EFFECTS],
        'chi2': chi2, 'chi2_total': chi2_total,
        'trials': trial_rows, 'bags': bag_rows, 'noise_n': noise, 'rate_hz': rate,
        'pose_noise_m': pose_noise,
        'protocol': features,
        'specimen': dict(spec, units='SI: N, m, s; X_f = h0 + h1 v + h2 v^2 and G = g0 + g1 v + '
                         'g2 v^2 with v in m/s; a(v) = sum a_k v^k',
                         trial_spread=f'each trial: F_S scaled by 1 + N(0, {spread:.4f}), G '
                         f'scaled by its own independent 1 + N(0, {spread:.4f}), h0 shifted by '
                         'N(0, 0.15 mm)', spread=spread),
        'generator': 'bench/refsim.py',
    }
    with open(os.path.join(folder, 'truth.json.part'), 'w') as fh:
        json.dump(truth, fh, indent=1)
    os.replace(os.path.join(folder, 'truth.json.part'), os.path.join(folder, 'truth.json'))
    return truth
