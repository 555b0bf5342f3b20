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
Reference simulator of the layered cohesive model (paper 001) for bench/outside.py (issue 22).

Written from the documented equations of ``docs/layered_model.md`` (sections 1-5, 7, 8) and
SPEC section 4 in plain numpy/python, without reading the package's ``model/layered.py`` or
``layered_kernels.py``: a second, independent reading. The package is used only (a) for the
preset values (``layered_preset(name).to_dict()``, the ``layered:`` namespace of a parameter
file) and (b) in ``--check``, to compare with ``LayeredModel.simulate``. Motions, the sensor
chain, tool-compliance solving and the MCAP writer are ``bench/refsim.py``'s (imported).

Model at one insertion site, ``x`` the depth the tissue sees, ``x_c`` the deepest depth
reached (the crack front; the probe cuts from the entry on, the site stays cut after an exit):

- tool: r(s) nose sqrt(s (2 R_t - s)) to s_n = R_t - sqrt(R_t^2 - r_1^2), taper
  r_1 + (s - s_n) tan(theta) to s_e = s_n + L_t, shaft r_2.
- stiffness at the front: 8 mu_i I(d), d = x_c - a_i, i the layer of x_c (a fascia band
  counts with the layer above), I(d) = int_0^d r ds by its closed forms (checked against
  quadrature in ``--check``), held at 8 mu_i I(h_i) across the fascia below layer i; the
  last layer is not capped (it continues below its bottom).
- cutting: f_cut = cutting_G_c d_minor, from the first contact.
- behind the front (u = (x_c - x)/delta_back): f_front = f_cut (1 - u)^+ +
  (S(x) - S(x_c) u)^+, S(y) = 8 mu_{i(x_c)} I(clip(y - a_i, 0, h_i)).
- cohesive, per interface j: delta = max(0, x - z_j), delta_max = max(0, x_c - z_j),
  bilinear envelope from (K, sigma_mn, G_c): delta0 = sigma/K, delta' = 2 G_c/sigma; below
  delta_max the damaged secant T_env(delta_max)/delta_max * delta; zero once delta_max >=
  delta'. Force A_c T, A_c = pi d_minor h_f (h_f of the interface).
- cavity: P(lambda) = ln lambda + (1 - lambda^-2)/2 for lambda = r/r_1 > 1, else 0;
  N(x) = int_0^x mu(z) P 2 pi r(x - z) dz, W(x) = int_0^x mu(z) P 2 pi r r'(x - z) dz.
  Evaluated by numerical quadrature: the tool kernels g_N(s) = 2 pi r P, g_W = 2 pi r r' P are
  integrated cumulatively (trapezoid, 0.2 um steps) into Q_N(s), Q_W(s) on the nose and taper
  (constant integrand on the shaft), and the piecewise-constant mu(z) splits the z integral
  into N = sum_i mu_i [Q_N(x - a_i) - Q_N(x - a_{i+1})] (the fascia takes the modulus of the
  layer above, the last layer continues). ``--check`` also integrates over z directly.
  f_fric = mu_f N(x) tanh(v / v_eps) (v the speed at the sample), f_wedge = W(x); both stay
  behind the front (functions of the current x).
- x <= 0: F = 0 (free, or exited: the site stays cut; a re-entry follows the cavity).

Effects (SPEC section 4, docs/layered_model.md section 7):

- shaft_friction: tanh(v/v_s)(c_f + b_f |v|) max(0, x - x_f*) with x_f* = 0 (it acts from the
  entry: the layered model cuts from the first contact).
- slow_relaxation: a second Maxwell branch (K2, tau2) driven by the step's mean speed while
  x > 0, exact integration, reset to 0 out of contact; added unclipped.
- secondary_fracture: at the front dF clip((x_c - (x_2 - w))/w, 0, 1) while x_c < x_2, behind
  the front that value times (1 - u)^+ (``unload``); gone once x_c >= x_2.
- sensor_bias_drift, sensor_delay, tool_inertia (m a with the motion's analytic acceleration):
  ``refsim.sensor``.
- contact_offset, tissue_motion: ``refsim.physical_force`` (the model sees x - x0,
  x - A sin(2 pi f t + phi), and the speed minus the surface's).
- tool_compliance: the SPEC's x_tip = x - F/k_t solved per sample (implicit), the tip's speed
  the measured one minus the rate of the lag; where the force steps up (the surface: f_cut)
  and no root exists, the tip rests on the step with the spring's force k_t (x - x_step).
- unknown (not in the library): velocity_squared c v|v| in contact; depth_ripple
  A sin(2 pi x / lam) at the front.

Run ``python bench/refsim_layered.py --check`` for the cross-check with the package.
"""

import argparse
import json
import math
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import refsim  # noqa: E402  (motions, sensor chain, compliance solver, MCAP writer)

PRESETS = ('L1-L2-L', 'L1-L2-R', 'L2-L3-L', 'L2-L3-R', 'L3-L4-L', 'L3-L4-R')
EFFECTS = refsim.EFFECTS
UNKNOWN_EFFECTS = ('velocity_squared', 'depth_ripple')


def preset(name):
    """Return the ``layered:`` namespace of preset ``name`` (values from the package, SI)."""
    from tissue_force_ros.model.layered import layered_preset
    return layered_preset(name).to_dict()


# ---------------------------------------------------------------------------------------------
# Tool geometry and its integrals (docs/layered_model.md, Geometry, sections 1 and 4)

class Tool:
    """r(s), I(d) (closed forms) and the cavity kernels Q_N, Q_W (quadrature)."""

    def __init__(self, R_t, d_minor, d_major, L_t, ds=0.2e-6):
        self.R = R_t
        self.r1 = 0.5 * d_minor
        self.r2 = 0.5 * d_major
        self.L = L_t
        self.sn = R_t - math.sqrt(R_t * R_t - self.r1 * self.r1)
        self.se = self.sn + L_t
        self.tan = (self.r2 - self.r1) / L_t
        self.In = self._I_nose(self.sn)
        self.Ie = self.In + (self.se - self.sn) * (self.r1 + 0.5 * (self.se - self.sn) * self.tan)
        # cavity kernels by quadrature over s, nose and taper; the shaft's integrand is constant
        n = int(math.ceil(self.se / ds)) + 1
        s = np.linspace(0.0, self.se, n)
        r = self.r_of(s)
        rp = np.where(s <= self.sn, 0.0, self.tan)   # r' on the taper (P = 0 on the nose)
        P = self.P(r / self.r1)
        gN = 2.0 * math.pi * r * P
        gW = gN * rp
        self.s_grid = s
        self.QN = np.concatenate([[0.0], np.cumsum(0.5 * (gN[1:] + gN[:-1]) * np.diff(s))])
        self.QW = np.concatenate([[0.0], np.cumsum(0.5 * (gW[1:] + gW[:-1]) * np.diff(s))])
        self.gN_shaft = 2.0 * math.pi * self.r2 * float(self.P(self.r2 / self.r1))

    @staticmethod
    def P(lam):
        """Cavity pressure / mu: ln(lam) + (1 - lam^-2)/2 for lam > 1, else 0."""
        lam = np.asarray(lam, float)
        lp = np.maximum(lam, 1.0)
        return np.where(lam > 1.0, np.log(lp) + 0.5 * (1.0 - lp ** -2), 0.0)

    def r_of(self, s):
        s = np.asarray(s, float)
        nose = np.sqrt(np.clip(s * (2.0 * self.R - s), 0.0, None))
        taper = self.r1 + (s - self.sn) * self.tan
        return np.where(s < 0.0, 0.0, np.where(s <= self.sn, nose,
                                               np.where(s <= self.se, taper, self.r2)))

    def _I_nose(self, d):
        R = self.R
        return 0.5 * (d - R) * math.sqrt(max(0.0, d * (2 * R - d))) + \
            0.5 * R * R * (math.asin(max(-1.0, min(1.0, (d - R) / R))) + 0.5 * math.pi)

    def I(self, d):  # noqa: E743
        """int_0^d r(s) ds, the closed forms of section 1."""
        if d <= 0.0:
            return 0.0
        if d <= self.sn:
            return self._I_nose(d)
        if d <= self.se:
            e = d - self.sn
            return self.In + e * (self.r1 + 0.5 * e * self.tan)
        return self.Ie + self.r2 * (d - self.se)

    def Q(self, s):
        """(Q_N(s), Q_W(s)); zero for s <= 0."""
        if s <= 0.0:
            return 0.0, 0.0
        if s >= self.se:
            return self.QN[-1] + self.gN_shaft * (s - self.se), self.QW[-1]
        return (float(np.interp(s, self.s_grid, self.QN)),
                float(np.interp(s, self.s_grid, self.QW)))


class Spec:
    """The ``layered:`` namespace (a dict, SI) prepared for simulation, scaled as documented."""

    def __init__(self, d, stiffness_scale=1.0, fracture_scale=1.0, tool=None):
        self.d = d
        s, f = float(stiffness_scale), float(fracture_scale)
        self.tops = np.asarray(d['layer_tops'], float)
        self.h = np.asarray(d['layer_thicknesses'], float)
        self.mu = np.asarray(d['layer_mu'], float) * s
        self.z = np.asarray(d['interface_depths'], float)
        hf = np.broadcast_to(np.asarray(d['interface_thickness'], float), self.z.shape)
        self.hf = np.array(hf)
        self.K = np.broadcast_to(np.asarray(d['interface_K'], float), self.z.shape) * f
        self.sig = np.broadcast_to(np.asarray(d['interface_sigma_mn'], float), self.z.shape) * f
        self.Gc = np.broadcast_to(np.asarray(d['interface_G_c'], float), self.z.shape) * f
        self.d0 = self.sig / self.K
        self.df = 2.0 * self.Gc / self.sig
        self.dminor = float(d['tool_minor_diameter'])
        self.Ac = math.pi * self.dminor * self.hf
        self.fcut = float(d['cutting_G_c']) * f * self.dminor
        self.muf = float(d['friction_coefficient'])
        self.veps = float(d['v_eps'])
        self.dback = float(d['delta_back'])
        self.tool = tool or Tool(float(d['tool_tip_radius']), self.dminor,
                                 float(d['tool_major_diameter']), float(d['tool_taper_length']))
        self.n = len(self.tops)
        # layer bounds for mu(z): [a_i, a_{i+1}), the last one open
        self.bounds = list(self.tops[1:]) + [math.inf]

    def layer_of(self, y):
        """Index of the layer holding depth y (fascia with the layer above), -1 above 0."""
        if y < self.tops[0]:
            return -1
        return int(np.searchsorted(self.tops, y, side='right') - 1)

    def S(self, y, i):
        """Indentation force 8 mu_i I(clip(y - a_i, 0, h_i)); the last layer uncapped."""
        dd = y - self.tops[i]
        if dd <= 0.0:
            return 0.0
        if i < self.n - 1:
            dd = min(dd, self.h[i])
        return 8.0 * self.mu[i] * self.tool.I(dd)

    def cavity(self, x):
        """(N(x), W(x)) with the piecewise-constant mu(z)."""
        N = W = 0.0
        for i in range(self.n):
            a, b = self.tops[i], self.bounds[i]
            if x <= a:
                break
            qn1, qw1 = self.tool.Q(x - a)
            qn2, qw2 = self.tool.Q(x - b) if b < math.inf else (0.0, 0.0)
            N += self.mu[i] * (qn1 - qn2)
            W += self.mu[i] * (qw1 - qw2)
        return N, W

    def cohesive(self, x, xc):
        """Sum over interfaces of A_c T_j(delta_j, delta_max_j)."""
        F = 0.0
        for j in range(len(self.z)):
            dmax = xc - self.z[j]
            if dmax <= 0.0:
                continue
            if dmax >= self.df[j]:
                continue            # failed: zero forever
            dl = max(0.0, x - self.z[j])
            if dl >= dmax:
                T = self._env(j, dl)
            else:
                T = self._env(j, dmax) / dmax * dl
            F += self.Ac[j] * T
        return F

    def _env(self, j, dl):
        if dl <= self.d0[j]:
            return self.K[j] * dl
        if dl < self.df[j]:
            return self.sig[j] * (self.df[j] - dl) / (self.df[j] - self.d0[j])
        return 0.0


# ---------------------------------------------------------------------------------------------
# One insertion site (the interface refsim.physical_force expects: step, state, restore)

class LayeredSite:
    """State of one insertion site of the layered model plus the tissue-side effects."""

    def __init__(self, spec, trial, effects, tool=None):
        if not isinstance(spec, Spec):
            spec = Spec(spec, trial.get('stiffness_scale', 1.0), trial.get('fracture_scale', 1.0),
                        tool)
        self.sp = spec
        self.eff = effects
        self.x_prev = None
        self.xc = 0.0
        self.F_2 = 0.0
        self.entered = False
        self.sec_passed = False
        self.events = []
        self.terms = None        # last sample's terms (for the check)
        self._last_F = 0.0

    def state(self):
        return (self.x_prev, self.xc, self.F_2, self.entered, self.sec_passed, len(self.events))

    def restore(self, st):
        self.x_prev, self.xc, self.F_2, self.entered, self.sec_passed, n = st
        del self.events[n:]

    def step(self, x, dt, t=0.0, v_now=None):
        f = self._step(x, dt, t, v_now)
        self._last_F = f
        return f

    def _step(self, x, dt, t, v_now):
        sp, eff = self.sp, self.eff
        x_prev = x if self.x_prev is None else self.x_prev
        v = (x - x_prev) / dt if dt > 0 else 0.0          # step's mean speed
        vi = v if v_now is None else float(v_now)          # speed at the sample
        self.x_prev = x
        if x <= 0.0:
            self.F_2 = 0.0
            if self.entered:
                self.entered = False
                self.events.append(('exit', t, x))
            self.terms = (0.0,) * 6
            return 0.0
        if not self.entered:
            self.entered = True
            self.events.append(('contact', t, x))
        dtc = dt if (x_prev > 0.0 or v <= 0.0) else min(dt, x / v)
        if x > self.xc:
            for j, zj in enumerate(sp.z):    # puncture event: the opening passes delta0
                if self.xc - zj <= sp.d0[j] < x - zj:
                    self.events.append(('puncture', t, x, j))
            self.xc = x
        xc = self.xc
        i = sp.layer_of(xc)
        u = (xc - x) / sp.dback
        if u <= 0.0:
            f_front = sp.fcut + sp.S(xc, i)
        else:
            f_front = sp.fcut * max(0.0, 1.0 - u) + max(0.0, sp.S(x, i) - sp.S(xc, i) * u)
        f_coh = sp.cohesive(x, xc)
        N, W = sp.cavity(x)
        f_fric = sp.muf * N * math.tanh(vi / sp.veps)
        F = f_front + f_coh + W + f_fric
        self.terms = (f_front, f_coh, W, f_fric, N, 0.0)
        extra = 0.0
        if 'slow_relaxation' in eff:
            p = eff['slow_relaxation']
            e = math.exp(-dtc / p['tau2'])
            self.F_2 = self.F_2 * e + p['K2'] * p['tau2'] * v * (1.0 - e)
            extra += self.F_2
        if 'shaft_friction' in eff:
            p = eff['shaft_friction']
            extra += math.tanh(vi / p['v_s']) * (p['c_f'] + p['b_f'] * abs(vi)) * x
        if 'secondary_fracture' in eff and not self.sec_passed:
            p = eff['secondary_fracture']
            if xc > p['x2']:           # "gone once the front passes x_2"
                self.sec_passed = True
            else:
                ramp = min(1.0, max(0.0, (xc - (p['x2'] - p['w'])) / p['w']))
                extra += p['dF'] * ramp * max(0.0, 1.0 - max(u, 0.0))
        if 'velocity_squared' in eff:
            extra += eff['velocity_squared']['c'] * vi * abs(vi)
        if 'depth_ripple' in eff and u <= 0.0:
            p = eff['depth_ripple']
            extra += p['A'] * math.sin(2.0 * math.pi * x / p['lam'])
        self.terms = (f_front, f_coh, W, f_fric, N, extra)
        return F + extra


def _solve_compliant(site, x_meas, off, dt, t, k_t, F_prev, v_meas):
    """
    Solve the SPEC's x_tip = x - F(x_tip)/k_t for the tip depth (implicit, at the sample).

    The tip's speed is the measured one minus the rate of its lag, v_meas - (lag - lag_prev)/dt
    (the speed the tissue sees). Bisection in a bracket wide enough for |F| < 200 N. The
    layered force steps up by f_cut at the tissue surface, where the equation has no root for
    0 < x - off < f_cut/k_t: the tip then rests on the surface (or on any upward force step)
    with the spring's force k_t (x - x_step) and the site stays on the lower side of the step
    (not yet cut). Returns the force.
    """
    st = site.state()
    lag_prev = F_prev / k_t

    def g(y):
        site.restore(st)
        v_tip = v_meas - ((x_meas - y) - lag_prev) / dt if dt > 0 else v_meas
        f = site.step(y - off, dt, t, v_tip)
        return y - x_meas + f / k_t, f

    y0 = x_meas - lag_prev
    g0, f0 = g(y0)
    if abs(g0) < 1e-13:
        return f0
    y1 = y0 - g0
    g1, f1 = g(y1)
    for _ in range(12):
        if abs(g1) < 1e-13 or g1 == g0:
            break
        y2 = y1 - g1 * (y1 - y0) / (g1 - g0)
        y0, g0 = y1, g1
        y1 = y2
        g1, f1 = g(y1)
    if abs(g1) < 1e-13:
        return f1
    # bracket around the last iterate, then bisection
    lo = hi = y1
    glo = ghi = g1
    step = 1e-9
    while glo >= 0.0 and step < 1.0:
        lo -= step
        glo, flo = g(lo)
        step *= 2.0
    step = 1e-9
    while ghi <= 0.0 and step < 1.0:
        hi += step
        ghi, fhi = g(hi)
        step *= 2.0
    glo, flo = g(lo)
    ghi, fhi = g(hi)
    for _ in range(200):
        if hi - lo < 1e-13:
            break
        mid = 0.5 * (lo + hi)
        gm, fm = g(mid)
        if gm < 0.0:
            lo, glo, flo = mid, gm, fm
        else:
            hi, ghi, fhi = mid, gm, fm
    if fhi - flo > 1e-6 * max(1.0, abs(fhi)) and glo < 0.0 < ghi:
        # no root: an upward step of F at the tip; the tip rests on it
        g(lo)
        return k_t * (x_meas - 0.5 * (lo + hi))
    g(hi)
    return fhi


def physical_force(t, x, site_idx, sites, effects, phi, v):
    """refsim.physical_force with this module's compliance solver (tool_compliance)."""
    kt = effects.get('tool_compliance', {}).get('k_t')
    if not kt:
        return refsim.physical_force(t, x, site_idx, sites, effects, phi, v)
    n = len(t)
    F = np.zeros(n)
    co = effects.get('contact_offset', {}).get('x0', 0.0)
    tm = effects.get('tissue_motion')
    Fprev = 0.0
    for i in range(n):
        dt = t[i] - t[i - 1] if i else 0.0
        off = co
        v_now = v[i]
        if tm:
            w = 2 * math.pi * tm['f']
            off += tm['A'] * math.sin(w * t[i] + phi)
            v_now = v_now - tm['A'] * w * math.cos(w * t[i] + phi)
        site = sites[site_idx[i]]
        if x[i] - off > -1e-3:
            F[i] = _solve_compliant(site, x[i], off, dt, t[i], kt, Fprev, v_now)
        else:
            F[i] = site.step(x[i] - off, dt, t[i], v_now)
        Fprev = F[i]
    return F


def simulate(spec, t, x, v=None, effects=None, trial=None, a=None):
    """
    Force of one site driven through (t, x, v) (batch, like ``LayeredModel.simulate``).

    Returns (measured force without noise, terms dict, site). ``a``: the acceleration for
    tool_inertia (default: backward difference of v).
    """
    effects = effects or {}
    site = LayeredSite(spec, trial or {}, effects)
    t = np.asarray(t, float)
    x = np.asarray(x, float)
    v = np.gradient(x, t) if v is None else np.asarray(v, float)
    n = len(t)
    sites = {0: site}
    F = physical_force(t, x, np.zeros(n, int), sites, effects, 0.0, v) \
        if any(k in effects for k in ('contact_offset', 'tissue_motion', 'tool_compliance')) \
        else None
    terms = np.zeros((n, 6))
    if F is None:
        F = np.empty(n)
        for k in range(n):
            F[k] = site.step(x[k], t[k] - t[k - 1] if k else 0.0, t[k], v[k])
            terms[k] = site.terms
    if a is None:
        a = np.concatenate([[0.0], np.diff(v) / np.where(np.diff(t) > 0, np.diff(t), np.inf)])
    y = refsim.sensor(t, F, a, effects)
    names = ('front', 'cohesive', 'wedge', 'friction', 'normal', 'effects')
    return y, {k: terms[:, j] for j, k in enumerate(names)}, site


# ---------------------------------------------------------------------------------------------
# Bags and cases

def simulate_bag(bag, spec_d, trials, effects, tool=None):
    """Noise-free simulation of one bag (as refsim.simulate_bag, with layered sites)."""
    t, x, v, a, lat, dlat, slot = bag['motion'].sample(bag['rate_hz'])
    sites = {k: LayeredSite(spec_d, trials[ti], effects, tool)
             for k, ti in enumerate(bag['sites'])}
    F = physical_force(t, x, slot, sites, effects, bag.get('phi', 0.0), v)
    y = refsim.sensor(t, F, a, effects)
    return {'t': t, 'x': x, 'v': v, 'a': a, 'lat': lat, 'dlat': dlat, 'slot': slot,
            'F': F, 'y': y, 'events': {k: s.events for k, s in sites.items()}}


def _u(rng, rel):
    return float(1.0 + rng.uniform(-rel, rel))


def draw_specimen(rng, base_name, rel=0.35):
    """
    Return a specimen around preset ``base_name``.

    Each modulus, each interface's K, sigma_mn, G_c, the cutting toughness, mu_f and
    delta_back scaled by its own U(1 - rel, 1 + rel) (v_eps kept);
    muscle thicknesses of the first layers by U(0.8, 1.2) and the fascia by U(0.7, 1.3) (the
    geometry stays inside 50 mm); the tool kept (it is the lab's). Redrawn until the law has a
    softening branch, delta0 < d_minor, delta' < d_major and every drop is below 70 N.
    """
    base = preset(base_name)
    for _ in range(1000):
        d = json.loads(json.dumps(base))
        nl = len(d['layer_tops'])
        nj = len(d['interface_depths'])
        hf = [base['interface_thickness'][j] * rng.uniform(0.7, 1.3) for j in range(nj)]
        h = [base['layer_thicknesses'][i] * rng.uniform(0.8, 1.2) for i in range(nl - 1)]
        tops = [0.0]
        for i in range(nl - 1):
            tops.append(tops[-1] + h[i] + hf[i])
        h.append(max(0.005, 0.050 - tops[-1]))
        d['layer_tops'] = tops
        d['layer_thicknesses'] = h
        d['interface_depths'] = [tops[i] + h[i] for i in range(nl - 1)]
        d['interface_thickness'] = hf
        d['layer_mu'] = [m * _u(rng, rel) for m in base['layer_mu']]
        K = [k * _u(rng, rel) for k in base['interface_K']]
        sig = [s * _u(rng, rel) for s in base['interface_sigma_mn']]
        gc = [g * _u(rng, rel) for g in base['interface_G_c']]
        d['interface_K'], d['interface_sigma_mn'], d['interface_G_c'] = K, sig, gc
        d['interface_delta0'] = [s / k for s, k in zip(sig, K)]
        d['interface_delta_f'] = [2 * g / s for g, s in zip(gc, sig)]
        d['cutting_G_c'] = base['cutting_G_c'] * _u(rng, rel)
        d['friction_coefficient'] = base['friction_coefficient'] * _u(rng, rel)
        d['delta_back'] = base['delta_back'] * _u(rng, rel)
        ok = all(d0 < df and d0 < d['tool_minor_diameter'] and df < d['tool_major_diameter']
                 for d0, df in zip(d['interface_delta0'], d['interface_delta_f']))
        ok = ok and max(math.pi * d['tool_minor_diameter'] * hf[j] * sig[j]
                        for j in range(nj)) < 30.0
        if ok:
            return d
    raise RuntimeError('no plausible layered specimen')


MM_S = 1e-3
SPEEDS = (0.2, 2.0)            # mm/s
RATES = refsim.RATES
MAX_SAMPLES = 60000


def draw_protocol(rng, spec, spread):
    """
    Return a random probe protocol (bags, trials, features).

    Probe protocols of paper 001 and lab variants: 2-4 insertions at stratified speeds over
    0.2-2 mm/s past the last interface (to 50 mm at most), at random a hold at a mid depth, a
    hold at the deepest point, a partial retraction and re-insertion, a re-entry into the cut
    site; each insertion ends with a retraction out of the tissue at 1-4 mm/s. Free-space jogs,
    multi-insertion bags, bags without the setup record and a tilted axis as refsim's.
    """
    n_ins = int(rng.integers(2, 5))
    lo, hi = math.log(SPEEDS[0]), math.log(SPEEDS[1])
    edges = np.linspace(lo, hi, n_ins + 1)
    speeds = [math.exp(rng.uniform(edges[k], edges[k + 1])) for k in range(n_ins)]
    rng.shuffle(speeds)
    z = spec['interface_depths']
    features = {'free_motion': False, 'pause': False, 'fast_approach': False,
                'hold_mid': False, 'hold_after': False, 'partial_retraction': False,
                'reentry_after_exit': False, 'multi_insertion_bag': False, 'no_setup': False,
                'high_rate': False, 'low_rate': False, 'tilted_axis': False}
    trials = []
    for k in range(n_ins):
        tr = {'stiffness_scale': float(1.0 + rng.normal(0, spread)),
              'fracture_scale': float(1.0 + rng.normal(0, spread)),
              'kind': 'insert', 'speed_mm_s': speeds[k], 'value': round(speeds[k], 3)}
        tr['depth'] = float(min(0.048, z[-1] + rng.uniform(4e-3, 12e-3)))
        if rng.random() < 0.3:
            j = int(rng.integers(0, len(z)))
            lo_d = (z[j - 1] + 4e-3) if j else 5e-3
            hi_d = z[j] - 2e-3
            if hi_d <= lo_d:        # a thin layer: hold half-way through it
                lo_d = hi_d = 0.5 * ((z[j - 1] + 1e-3 if j else 0.0) + z[j])
            tr['hold_before'] = (float(rng.uniform(lo_d, hi_d)), float(rng.uniform(2, 6)))
            features['hold_mid'] = True
        if rng.random() < 0.5:
            tr['hold_after'] = float(rng.uniform(2.0, 8.0))
            features['hold_after'] = True
        if rng.random() < 0.2:
            d1 = float(rng.uniform(z[0] + 4e-3, z[-1] - 2e-3))
            tr['partial'] = (d1, float(rng.uniform(1e-3, 3e-3)), float(rng.uniform(1.0, 3.0)))
            features['partial_retraction'] = True
        trials.append(tr)
    if rng.random() < 0.15:
        trials[int(rng.integers(0, n_ins))]['reentry'] = float(rng.uniform(0.0, 2e-3))
        features['reentry_after_exit'] = True
    order = list(range(n_ins))
    groups = []
    if rng.random() < 0.3:
        features['multi_insertion_bag'] = True
        groups = [order[:2]] + [[j] for j in order[2:]]
    else:
        groups = [[j] for j in order]
    bags = refsim.draw_bags(rng, groups, features, free_p=0.5, free_f_max=4.0, free_n_max=6)
    return bags, trials, features


def build_motion(bag, trials, rng):
    """Return the Motion of one bag (refsim.Motion segments)."""
    m = refsim.Motion(x0=-rng.uniform(3e-3, 6e-3))
    acc = rng.uniform(0.02, 0.2)
    m.hold(rng.uniform(0.3, 1.0), 'start')
    if bag['free']:
        fr = bag['free']
        m.jog(fr['A'], fr['f'], fr['n'])
        if fr['pause']:
            m.hold(fr['pause'], 'pause')
        m.hold(rng.uniform(0.2, 0.8), 'pause')
    for j, ti in enumerate(bag['sites']):
        tr = trials[ti]
        if j:
            m.lateral(rng.uniform(5e-3, 8e-3), rng.uniform(0.5, 1.5), j)
            m.hold(0.3)
        v = tr['speed_mm_s'] * MM_S
        standoff = rng.uniform(1.0e-3, 2.0e-3)
        vapp = rng.uniform(5e-3, 15e-3) if bag['fast'] else rng.uniform(1e-3, 3e-3)
        m.move(-standoff, vapp, acc, 'approach')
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
            m.hold(rng.uniform(0.5, 2.0))
        m.move(tr['depth'], v, acc_i, 'insert')
        if 'hold_after' in tr:
            m.hold(tr['hold_after'], 'hold')
        vr = rng.uniform(1e-3, 4e-3)
        m.move(-rng.uniform(2e-3, 4e-3), vr, acc, 'retract')
        if 'reentry' in tr:
            m.hold(rng.uniform(0.5, 1.5))
            m.move(-standoff, vapp, acc, 'approach')
            m.move(min(0.049, tr['depth'] + tr['reentry']), v, acc_i, 'insert')
            m.move(-rng.uniform(2e-3, 4e-3), vr, acc, 'retract')
        m.hold(rng.uniform(0.3, 1.0))
    return m


def effect_shape(name, rng, spec, trials):
    """Parameters of ``name`` at unit amplitude and the key(s) the amplitude scales."""
    if name == 'shaft_friction':
        vmin = min(t['speed_mm_s'] for t in trials) * MM_S
        v_s = _loguniform(rng, 0.05 * vmin, 0.5 * vmin)
        ratio = 0.0 if rng.random() < 0.5 else _loguniform(rng, 100.0, 1000.0)
        return {'c_f': 1.0, 'b_f': ratio, 'v_s': v_s}, ('c_f', 'b_f')
    if name == 'slow_relaxation':
        return {'K2': 1.0, 'tau2': _loguniform(rng, 0.5, 5.0)}, ('K2',)
    if name == 'secondary_fracture':
        z = spec['interface_depths']
        w = rng.uniform(1.0e-3, 2.5e-3)
        x2 = rng.uniform(5e-3 + w, z[0] - 1.5e-3)        # inside the first muscle
        return {'dF': 1.0, 'w': w, 'x2': x2}, ('dF',)
    if name == 'sensor_bias_drift':
        return {'b0': float(rng.choice([-1, 1]) * rng.uniform(0.3, 1.0)),
                'b1': float(rng.choice([-1, 1]) * rng.uniform(0.002, 0.01))}, ('b0', 'b1')
    if name == 'sensor_delay':
        return {'delay': 1.0}, ('delay',)
    if name == 'tool_inertia':
        return {'m': 1.0}, ('m',)
    if name == 'contact_offset':
        return {'x0': float(rng.choice([-1, 1]))}, ('x0',)
    if name == 'tissue_motion':
        return {'A': 1.0, 'f': rng.uniform(0.2, 1.0)}, ('A',)
    if name == 'tool_compliance':
        return {'k_t': 1.0}, ('k_t',)
    if name == 'velocity_squared':
        return {'c': 1.0}, ('c',)
    if name == 'depth_ripple':
        return {'A': 1.0, 'lam': rng.uniform(1.0e-3, 3.0e-3)}, ('A',)
    raise KeyError(name)


def _loguniform(rng, lo, hi):
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


AMP_START = {'shaft_friction': 50.0, 'slow_relaxation': 500.0, 'secondary_fracture': 0.5,
             'sensor_bias_drift': 0.1, 'sensor_delay': 0.02, 'tool_inertia': 1.0,
             'contact_offset': 2e-4, 'tissue_motion': 2e-4, 'tool_compliance': 1 / 2e4,
             'velocity_squared': 1e5, 'depth_ripple': 0.2}
AMP_MAX = {'sensor_delay': 0.3, 'contact_offset': 2.0e-3, 'tissue_motion': 1.0e-3,
           'tool_compliance': 1 / 1e3, 'tool_inertia': 50.0}


def simulate_case(spec, bags, trials, effects, tool=None):
    return [simulate_bag(b, spec, trials, effects, tool) for b in bags]


def size_effect(name, shape, keys, target, spec, bags, trials, noise, base_sims, tool=None):
    """Amplitude of ``name`` whose chi^2 over the recording is ``target`` (refsim's secant)."""
    def chi2_at(amp):
        p = refsim._apply_amp(name, shape, keys, amp)
        return refsim.chi2_of(base_sims, simulate_case(spec, bags, trials, {name: p}, tool),
                              noise)
    amp, c2 = refsim.secant_amplitude(chi2_at, AMP_START[name], AMP_MAX.get(name, float('inf')),
                                      target)
    return refsim._apply_amp(name, shape, keys, amp), c2


def case_kind(index):
    """Blocks of 12: two clean, the nine library effects, one unknown (alternating)."""
    block = ['clean', 'clean'] + list(EFFECTS) + ['unknown']
    k = block[index % len(block)]
    if k == 'unknown':
        k = UNKNOWN_EFFECTS[(index // len(block)) % len(UNKNOWN_EFFECTS)]
    return k, index // len(block)


CHI2_LEVELS = (500.0, 2000.0, 1.0e4, 1.0e5)
CHI2_UNKNOWN = (3000.0, 2.0e4, 1.0e5)
SEED0 = 20261225


def paper_fascia(spec, base_name):
    """
    Return ``spec`` with the fascia at paper 001's 1 mm and K at preset ``base_name``'s.

    For experiments: the package's fit holds both at its prior. The cohesive products
    A_c sigma_mn and A_c G_c are kept (sigma_mn and G_c scaled by h_f / 1 mm) and each
    interface stays where it was, the next layer starting 1 mm below it.
    """
    d = json.loads(json.dumps(spec))
    K0 = preset(base_name)['interface_K']
    r = [h / 1e-3 for h in spec['interface_thickness']]
    d['interface_thickness'] = [1e-3] * len(r)
    d['interface_sigma_mn'] = [s * k for s, k in zip(spec['interface_sigma_mn'], r)]
    d['interface_G_c'] = [g * k for g, k in zip(spec['interface_G_c'], r)]
    d['interface_K'] = list(K0)
    tops = [0.0] + [z + 1e-3 for z in spec['interface_depths']]
    d['layer_tops'] = tops
    d['layer_thicknesses'] = [z - a for z, a in zip(spec['interface_depths'], tops[:-1])] + \
        [max(0.005, 0.050 - tops[-1])]
    d['interface_delta0'] = [s / k for s, k in zip(d['interface_sigma_mn'], d['interface_K'])]
    sig = d['interface_sigma_mn']
    d['interface_delta_f'] = [2 * g / s for g, s in zip(d['interface_G_c'], sig)]
    return d


def make_case(index, out_dir, n_tuning=20, kind=None, chi2_level=None, fascia='drawn'):
    """
    Generate layered case ``index`` (seeded by it) into ``out_dir/l<index>_<effects>/``.

    Returns the truth dict (``specimen`` in the parameter file's ``layered:`` names).
    ``fascia='paper'`` (experiments, not the bench's cases): the same draws, then the fascia
    thickness at 1 mm and K at the preset's (:func:`paper_fascia`).
    """
    rng = np.random.default_rng(SEED0 + 7919 * index)
    if kind is None:
        kind, _ = case_kind(index)
    effect_names = [] if kind == 'clean' else kind.split('+')
    name = f'l{index:03d}_' + ('clean' if not effect_names else '+'.join(effect_names))
    base_name = PRESETS[index % len(PRESETS)]
    spec = draw_specimen(rng, base_name)
    if fascia == 'paper':
        spec = paper_fascia(spec, base_name)
    tool = Tool(spec['tool_tip_radius'], spec['tool_minor_diameter'],
                spec['tool_major_diameter'], spec['tool_taper_length'])
    spread = float(rng.uniform(0.01, 0.04))
    noise = float(rng.uniform(0.05, 0.5))
    bags, trials, features = draw_protocol(rng, spec, spread)
    shapes = {n: effect_shape(n, rng, spec, trials) for n in effect_names}
    if 'contact_offset' in shapes:
        for b in bags:
            b['setup'] = True
        features['no_setup'] = False
    motions = [build_motion(b, trials, rng) for b in bags]
    dur = sum(m.t for m in motions)
    rate = float(rng.choice(RATES))
    while rate > RATES[0] and dur * rate > MAX_SAMPLES:
        rate = max(r for r in RATES if r < rate)
    features['high_rate'] = rate >= 500
    features['low_rate'] = rate <= 200
    for b, m in zip(bags, motions):
        b['motion'] = m
        b['rate_hz'] = rate
        b['phi'] = float(rng.uniform(-math.pi, math.pi))
    base_sims = simulate_case(spec, bags, trials, {}, tool)
    effects, chi2 = {}, {}
    for n in effect_names:
        target = float(rng.choice(CHI2_UNKNOWN if n in UNKNOWN_EFFECTS else CHI2_LEVELS))
        if chi2_level is not None:
            target = float(chi2_level[n] if isinstance(chi2_level, dict) else chi2_level)
        p, c2 = size_effect(n, *shapes[n], target, spec, bags, trials, noise, base_sims, tool)
        effects[n] = {k: float(v) for k, v in p.items()}
        chi2[n] = {'target': target, 'achieved': c2}
    sims = simulate_case(spec, bags, trials, effects, tool) if effects else base_sims
    folder = os.path.join(out_dir, name)
    os.makedirs(folder, exist_ok=True)
    t0_ns = int(1.79e18) + index * 10**12
    prng = np.random.default_rng([SEED0, index, 1])
    pose_noise = float(prng.uniform(0.0, 2.0e-6))
    features['pose_noise'] = pose_noise > 1.0e-6
    bag_rows, trial_rows = [], []
    for k, (b, s) in enumerate(zip(bags, sims)):
        u = np.asarray(b['axis'], float)
        u /= np.linalg.norm(u)
        e = refsim._perp(u)
        entry = np.asarray(b['entry'], float)
        pos = entry + s['x'][:, None] * u + s['lat'][:, None] * e + \
            prng.normal(0.0, pose_noise, (len(s['t']), 3))
        vel = s['v'][:, None] * u + s['dlat'][:, None] * e
        force = -s['y'][:, None] * u + rng.normal(0.0, noise, (len(s['t']), 3))
        bag_name = f'{name.split("_")[0]}_{k:02d}_insert.mcap'
        setup = None
        if b['setup']:
            setup = {'frame': 'tissue', 'entry_point': ' '.join(f'{c:.9f}' for c in entry),
                     'axis': ' '.join(f'{c:.9f}' for c in u)}
        refsim.write_bag(os.path.join(folder, bag_name), t0_ns + k * 1000 * 10**9, s['t'], pos,
                         refsim.quat_z_to(u), vel, force, setup=setup)
        bag_rows.append({'bag': bag_name, 'setup': b['setup'], 'samples': int(len(s['t'])),
                         'duration_s': float(s['t'][-1]), 'axis': list(u), 'entry': list(entry),
                         'phi': b['phi']})
        for slot, ti in enumerate(b['sites']):
            tr = trials[ti]
            trial_rows.append({
                'bag': bag_name, 'kind': tr['kind'], 'value': tr['value'],
                'speed_mm_s': tr['speed_mm_s'], 'speed_mm_min': tr['speed_mm_s'] * 60.0,
                'depth_m': tr['depth'], 'stiffness_scale': tr['stiffness_scale'],
                'fracture_scale': tr['fracture_scale'],
                'features': [f for f in ('hold_before', 'hold_after', 'partial', 'reentry')
                             if f in tr],
                'punctures': [{'t_s': ev[1], 'x_m': ev[2], 'interface': ev[3]}
                              for ev in s['events'][slot] if ev[0] == 'puncture']})
    np.savez_compressed(os.path.join(folder, 'noise_free.npz'), **{
        f'{key}_{k}': arr for k, (b, s) in enumerate(zip(base_sims, sims))
        for key, arr in (('t', s['t'] - s['t'][0]), ('y', s['y']), ('y_base', b['y']))})
    expect = [n for n in effect_names if n in EFFECTS]
    verdict = ('unexplained_mismatch' if any(n in UNKNOWN_EFFECTS for n in effect_names) else
               'missing_physics' if expect else 'no_significant_mismatch')
    truth = {
        'case': name, 'index': index, 'family': 'layered',
        'split': 'tuning' if index < n_tuning else 'unseen', 'kind': kind, 'expect': expect,
        'verdict': verdict, 'effects': effects,
        'unknown_effects': [n for n in effect_names if n in UNKNOWN_EFFECTS], 'chi2': chi2,
        'chi2_total': refsim.chi2_of(base_sims, sims, noise), 'trials': trial_rows,
        'bags': bag_rows, 'noise_n': noise, 'rate_hz': rate, 'pose_noise_m': pose_noise,
        'protocol': features, 'preset': base_name,
        'specimen': dict(spec, units='SI, the layered: namespace of a parameter file',
                         trial_spread=f'each trial: stiffness_scale and fracture_scale '
                         f'1 + N(0, {spread:.4f}) each, independent', spread=spread),
        'generator': 'bench/refsim_layered.py'}
    with open(os.path.join(folder, 'truth.json.part'), 'w') as fh:
        json.dump(truth, fh, indent=1)
    os.replace(os.path.join(folder, 'truth.json.part'), os.path.join(folder, 'truth.json'))
    return truth


# ---------------------------------------------------------------------------------------------
# Cross-check with the package

def check_motion(rate=1000.0, v=0.5e-3, depth=0.050):
    """0.5 mm/s from the surface to ``depth``, a 2 s hold, retraction at 1 mm/s to -2 mm."""
    t_in = depth / v
    t_h = 2.0
    t_out = (depth + 2e-3) / 1e-3
    t = np.arange(0.0, t_in + t_h + t_out, 1.0 / rate)
    x = np.where(t <= t_in, v * t, np.where(t <= t_in + t_h, depth,
                                            depth - 1e-3 * (t - t_in - t_h)))
    vv = np.where(t < t_in, v, np.where(t < t_in + t_h, 0.0, -1e-3))
    return t, x, vv


def check_motion_reentry(rate=1000.0):
    """
    Return (t, x, v) of an insertion with partial retractions and re-entries.

    1 mm/s to 25 mm, back 3 mm at 2 mm/s, a 1 s hold, on to 40 mm, out to -2 mm at 2 mm/s,
    in again at 1 mm/s to 45 mm (following the cavity to 40 mm, then cutting), out to -2 mm.
    """
    pts = [(0.0, 0.0), (25e-3, 1e-3), (22e-3, 2e-3), (22e-3, 1.0), (40e-3, 1e-3), (-2e-3, 2e-3),
           (45e-3, 1e-3), (-2e-3, 2e-3)]
    knots_t, knots_x = [0.0], [pts[0][0]]
    for xe, sp in pts[1:]:
        if xe == knots_x[-1]:
            knots_t.append(knots_t[-1] + sp)      # a hold of sp seconds
        else:
            knots_t.append(knots_t[-1] + abs(xe - knots_x[-1]) / sp)
        knots_x.append(xe)
    t = np.arange(0.0, knots_t[-1], 1.0 / rate)
    x = np.interp(t, knots_t, knots_x)
    seg = np.clip(np.searchsorted(knots_t, t, side='right') - 1, 0, len(knots_t) - 2)
    v = (np.diff(knots_x) / np.diff(knots_t))[seg]
    return t, x, v


def quadrature_checks(spec_d):
    """I(d) and N, W against direct quadrature (over s, and over z)."""
    sp = Spec(spec_d)
    tl = sp.tool
    out = {}
    s = np.linspace(0.0, 0.012, 240001)
    r = tl.r_of(s)
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (r[1:] + r[:-1]) * np.diff(s))])
    ds = [0.1e-3, 0.3e-3, 0.5e-3, 1e-3, 4e-3, 7.5e-3, 10e-3]
    out['I_max_rel_err'] = max(abs(tl.I(d) / np.interp(d, s, cum) - 1.0) for d in ds)
    errs = []
    for x in (2e-3, 8e-3, 16.5e-3, 20e-3, 29e-3, 33e-3, 40e-3, 48e-3):
        z = np.linspace(0.0, x, 400001)
        mu = sp.mu[np.clip(np.searchsorted(sp.tops, z, side='right') - 1, 0, sp.n - 1)]
        rr = tl.r_of(x - z)
        P = tl.P(rr / tl.r1)
        rp = np.where((x - z > tl.sn) & (x - z <= tl.se), tl.tan, 0.0)
        N = np.trapezoid(mu * P * 2 * np.pi * rr, z)
        W = np.trapezoid(mu * P * 2 * np.pi * rr * rp, z)
        n1, w1 = sp.cavity(x)
        errs.append((x, n1 / N - 1.0, w1 / W - 1.0 if W else 0.0))
    out['cavity_rel_err'] = errs
    return out


def check(out_path=None, rate=1000.0):
    """Run the six presets through refsim_layered and the package; force differences per term."""
    from tissue_force_ros.model.layered import LayeredModel, layered_preset
    rows = {}
    for name in PRESETS:
        d = preset(name)
        t, x, v = check_motion_reentry(rate)
        y, _, _ = simulate(d, t, x, v)
        dd = y - LayeredModel(layered_preset(name)).simulate(t, x, v).force
        re_row = {'max_abs_diff_n': float(np.max(np.abs(dd))),
                  'rms_diff_n': float(np.sqrt(np.mean(dd ** 2))),
                  'at_t_s': float(t[np.argmax(np.abs(dd))])}
        t, x, v = check_motion(rate)
        y, terms, site = simulate(d, t, x, v)
        m = LayeredModel(layered_preset(name))
        sim, pk = m.simulate_terms(t, x, v)
        diff = y - sim.force
        peak = float(np.max(np.abs(sim.force)))
        row = {'peak_n': peak, 'max_abs_diff_n': float(np.max(np.abs(diff))),
               'rms_diff_n': float(np.sqrt(np.mean(diff ** 2))),
               'argmax_x_mm': float(x[np.argmax(np.abs(diff))] * 1e3),
               'argmax_t_s': float(t[np.argmax(np.abs(diff))]), 'terms': {}}
        for mine, theirs in (('front', 'front'), ('cohesive', 'cohesive'), ('wedge', 'wedge'),
                             ('friction', 'friction'), ('normal', 'normal')):
            if theirs in pk:
                dd = terms[mine] - np.asarray(pk[theirs])
                row['terms'][mine] = {'max_abs': float(np.max(np.abs(dd))),
                                      'rms': float(np.sqrt(np.mean(dd ** 2))),
                                      'at_x_mm': float(x[np.argmax(np.abs(dd))] * 1e3)}
        row['package_terms'] = sorted(pk)
        row['reentry_motion'] = re_row
        rows[name] = row
        print(f'{name}: peak {peak:6.2f} N, max |diff| {row["max_abs_diff_n"]:.3g} N at '
              f'{row["argmax_x_mm"]:.3f} mm (t {row["argmax_t_s"]:.2f} s), rms '
              f'{row["rms_diff_n"]:.3g} N; ' +
              ', '.join(f'{k} {r["max_abs"]:.2g}/{r["rms"]:.2g}' for k, r in row['terms'].items())
              + f'; re-entry motion max |diff| {re_row["max_abs_diff_n"]:.3g} N, rms '
              f'{re_row["rms_diff_n"]:.3g} N', flush=True)
    t, x, v = check_motion(rate)
    eff_rows = check_effects(t, x, v)
    doc = {'what': 'refsim_layered vs LayeredModel.simulate_terms, 0.5 mm/s to 50 mm, 2 s hold, '
           'retraction at 1 mm/s to -2 mm, %g Hz; reentry_motion: check_motion_reentry' % rate,
           'presets': rows,
           'effects_L1-L2-L': eff_rows, 'quadrature': quadrature_checks(preset('L1-L2-L'))}
    print('quadrature:', json.dumps(doc['quadrature']))
    if out_path:
        with open(out_path, 'w') as fh:
            json.dump(doc, fh, indent=1)
        print(f'wrote {out_path}')
    return doc


CHECK_EFFECTS = {
    'shaft_friction': {'c_f': 100.0, 'b_f': 2e4, 'v_s': 2e-4},
    'slow_relaxation': {'K2': 2000.0, 'tau2': 2.0},
    'secondary_fracture': {'dF': 2.0, 'w': 2e-3, 'x2': 0.010},
    'sensor_bias_drift': {'b0': 0.3, 'b1': -0.004},
    'sensor_delay': {'delay': 0.05},
    'tool_inertia': {'m': 5.0},
    'contact_offset': {'x0': 5e-4},
    'tissue_motion': {'A': 2e-4, 'f': 0.5, 'phi': 0.3},
    'tool_compliance': {'k_t': 2e4},
}


def check_effects(t, x, v, name='L1-L2-L'):
    """Each effect alone on one preset: refsim_layered vs the package."""
    from tissue_force_ros.model.layered import LayeredModel, layered_preset
    from tissue_force_ros.model.effects import Effects
    d = preset(name)
    y0, _, _ = simulate(d, t, x, v)
    rows = {}
    for e, p in CHECK_EFFECTS.items():
        mine = dict(p)
        phi = mine.pop('phi', 0.0)
        if e == 'tissue_motion':
            site = LayeredSite(d, {}, {e: mine})
            F = refsim.physical_force(t, x, np.zeros(len(t), int), {0: site}, {e: mine}, phi, v)
            y = F
        else:
            y, _, _ = simulate(d, t, x, v, {e: mine})
        sim = LayeredModel(layered_preset(name), Effects({e: p})).simulate(t, x, v)
        base = LayeredModel(layered_preset(name)).simulate(t, x, v).force
        dd = y - sim.force
        rows[e] = {'max_abs_diff_n': float(np.max(np.abs(dd))),
                   'rms_diff_n': float(np.sqrt(np.mean(dd ** 2))),
                   'effect_size_max_n': float(np.max(np.abs(sim.force - base))),
                   'at_t_s': float(t[np.argmax(np.abs(dd))])}
        print(f'  {name} + {e}: max |diff| {rows[e]["max_abs_diff_n"]:.3g} N, rms '
              f'{rows[e]["rms_diff_n"]:.3g} N (effect up to {rows[e]["effect_size_max_n"]:.3g} N)'
              f' at t {rows[e]["at_t_s"]:.2f} s', flush=True)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--check', action='store_true', help='cross-check with the package')
    ap.add_argument('--rate', type=float, default=1000.0)
    ap.add_argument('--out', default=os.path.join(HERE, 'results',
                                                  'refsim_layered_check.json'))
    args = ap.parse_args(argv)
    if args.check:
        check(args.out, args.rate)
    return 0


if __name__ == '__main__':
    sys.exit(main())
