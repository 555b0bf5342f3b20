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

"""Layered cohesive-derived model (paper 001, SPEC section 3): physics, presets, rules, speed."""

import math
import time

from hypothesis import example, given, HealthCheck, settings, strategies as st
import numpy as np
import pytest
from scipy import integrate

from tissue_force_ros.model import phases as ph
from tissue_force_ros.model import presets_layered as pl
from tissue_force_ros.model.effects import EFFECT_NAMES, Effects
from tissue_force_ros.model.layered import (
    layered_preset, LAYERED_PRESETS, LayeredModel, LayeredParams)
from tissue_force_ros.model.units import to_si

V_PROBE = to_si(0.5, 'mm/s')        # paper 001, Experimental Case-Studies
CUTOFF = 70.0                       # N, same source
DT = 1.0e-3                         # s: 1 kHz, the node's rate
MU = 2.0e4                          # Pa, a muscle-like shear modulus for the closed-form tests


def constant_speed(depth=50e-3, v=V_PROBE, dt=DT):
    """Return ``t, x`` of an insertion from the surface at constant speed."""
    t = np.arange(0.0, depth / v + 0.5 * dt, dt)
    return t, v * t


def without_interface(p, j):
    """Return ``p`` with interface ``j`` removed (layers and tool unchanged)."""
    d = p.to_dict()
    for key in d:
        if key.startswith('interface_'):
            d[key] = [val for i, val in enumerate(d[key]) if i != j]
    return LayeredParams(**d)


@pytest.fixture(scope='module')
def runs():
    """Simulate every case at 0.5 mm/s to 50 mm (paper 001's model depth) once."""
    out = {}
    for name in LAYERED_PRESETS:
        p = layered_preset(name)
        t, x = constant_speed()
        sim, terms = LayeredModel(p).simulate_terms(t, x)
        out[name] = (p, sim, terms)
    return out


# --- Table 2 and the presets ------------------------------------------------------------------
@pytest.mark.parametrize('case', LAYERED_PRESETS)
def test_table2_obeys_the_bilinear_law_to_rounding(case):
    law = pl.table2_si(case)
    sig, gc, kk, d0, df = (law[c] for c in ('sigma_mn', 'G_c', 'K', 'delta0', 'delta_f'))
    assert abs(sig - kk * d0) / sig < 0.03
    assert abs(gc - 0.5 * sig * df) / gc < 0.03
    assert not layered_preset(case).validate()


def test_presets_keep_published_numbers_and_convert_through_to_si():
    p = layered_preset('L1-L2-L')
    assert p.layer_mu == pytest.approx([9.3e3, 45.3e3, 52.3e3, 0.1e3])
    assert p.interface_K == pytest.approx([11.1e9] * 3)          # 11.1 MPa/mm
    assert p.interface_sigma_mn == pytest.approx([2.3e6] * 3)
    assert p.interface_G_c == pytest.approx([2.71e3] * 3)        # 2.71 kJ/m^2
    assert p.interface_delta_f == pytest.approx([2.36e-3] * 3)
    assert p.layer_tops == pytest.approx([0.0, 17e-3, 23e-3, 31e-3])
    assert p.layer_bottoms == pytest.approx([16e-3, 22e-3, 30e-3, 50e-3])
    assert p.interface_depths == pytest.approx([16e-3, 22e-3, 30e-3])
    assert (p.tool_minor_diameter, p.tool_major_diameter) == pytest.approx((1e-3, 4e-3))
    assert p.friction_coefficient == 0.3
    assert pl.TABLE1['L3-L4-R'][0] == (7.0, 8.0, 8.5, 0.08)      # published, paper units
    for case in LAYERED_PRESETS:
        rows = pl.sources(case)
        assert all(src for *_, src in rows) and any('Table 1' in r[3] for r in rows)
        assert any('Table 2' in r[3] for r in rows)
    with pytest.raises(ValueError, match='unknown layered preset'):
        layered_preset('L9-L9-X')


def test_presets_are_reachable_through_the_shared_preset_loader():
    from tissue_force_ros.model.presets import load_preset, preset_names
    assert set(LAYERED_PRESETS) <= set(preset_names())
    name, p = load_preset('L3-L4-R')
    assert name == 'layered' and p == layered_preset('L3-L4-R')


def test_parameter_file_round_trip(tmp_path):
    from tissue_force_ros.model.paramfile import load_params, write_params
    p = layered_preset('L2-L3-R')
    assert LayeredParams.from_dict(p.to_dict()) == p
    path = tmp_path / 'layered.yaml'
    write_params(path, 'layered', p, {'tissue_motion': {'A': 1e-3}})
    name, q, eff, _ = load_params(str(path))
    assert name == 'layered' and q == p and eff['tissue_motion']['A'] == 1e-3
    flat = p.to_dict()
    for key, val in flat.items():   # ROS 2 parameter types: float, [float], [str]
        assert isinstance(val, (float, list)), key
        if isinstance(val, list):
            assert all(isinstance(v, float) for v in val) or all(isinstance(v, str) for v in val)
    with pytest.raises(ValueError, match='unknown layered parameter'):
        LayeredParams.from_dict({**flat, 'layers': []})


def test_consistency_facts_state_the_law_errors_peaks_and_drop_work():
    facts = ' '.join(layered_preset('L1-L2-L').consistency_facts())
    assert 'sigma_mn = K delta0 holds to 1.35 %' in facts
    assert 'sigma_mn delta_f / 2 to 0.15 %' in facts
    assert 'A_c sigma_mn = 7.226 N' in facts
    assert 'A_c G_c = 8.514 mJ' in facts
    assert 'consistent within 5 %' in facts


def test_check_params_cli_reports_a_layered_preset(capsys):
    from tissue_force_ros.cli.main import main
    assert main(['check-params', 'L2-L3-R']) == 0
    out = capsys.readouterr().out
    assert 'A_c G_c = 1.319 mJ' in out


# --- validate() -----------------------------------------------------------------------------
def _broken(**changes):
    d = layered_preset('L1-L2-L').to_dict()
    for key, (idx, val) in changes.items():
        if idx is None:
            d[key] = val
        else:
            d[key] = list(d[key])
            d[key][idx] = val
    return LayeredParams(**d)


@pytest.mark.parametrize('changes, rule', [
    ({'layer_mu': (1, -45.3e3)}, 'negative shear modulus: layer_mu[1] (iliocostalis) = -45300 Pa'),
    ({'interface_K': (0, -11.1e9)}, 'negative interface_K[0] = -1.11e+10 Pa/m'),
    ({'interface_delta0': (2, 2.5e-3)}, 'delta0 = 2.5 mm > delta_f = 2.36 mm'),
    ({'interface_delta0': (0, 1.2e-3), 'interface_K': (0, 2.3e6 / 1.2e-3)},
     'delta0 = 1.2 mm exceeds the minor diameter 1 mm'),
    ({'interface_delta_f': (1, 4.6e-3), 'interface_G_c': (1, 0.5 * 2.3e6 * 4.6e-3)},
     'delta_f = 4.6 mm exceeds the major diameter 4 mm'),
    ({'interface_K': (0, 13.0e9)}, 'sigma_mn = K delta0 is off by 18.7 %'),
    ({'interface_G_c': (2, 3.2e3)}, 'G_c = sigma_mn delta_f / 2 is off by 15.2 %'),
    ({'layer_tops': (0, 1e-3)}, 'layer_tops[0] = 0.001 m must be 0'),
    ({'v_eps': (None, 0.0)}, 'v_eps = 0 m/s must be > 0'),
])
def test_validate_rejects_each_broken_rule_with_rule_and_value(changes, rule):
    p = _broken(**changes)
    problems = p.validate()
    assert any(rule in msg for msg in problems), problems
    with pytest.raises(ValueError, match='unphysical parameters'):
        LayeredModel(p)


# --- the terms against closed forms and quadrature ------------------------------------------
def test_cavity_pressure_matches_the_integrated_equilibrium_equation():
    """Integrate d(sigma_r)/dr = (sigma_theta - sigma_r)/r from the cavity wall to infinity."""
    a0 = 0.5e-3
    for lam in (1.05, 1.5, 2.0, 3.0, 4.0, 8.0):
        a = lam * a0
        c = a * a - a0 * a0          # incompressible plane strain: r^2 - R^2 = a^2 - a0^2

        def hoop_minus_radial(r):
            lt = r / math.sqrt(r * r - c)          # hoop stretch r/R; radial 1/lt, axial 1
            return MU * (lt * lt - 1.0 / (lt * lt)) / r

        p_num, _ = integrate.quad(hoop_minus_radial, a, np.inf, epsabs=0, epsrel=1e-11,
                                  limit=200)
        assert LayeredParams.cavity_pressure(MU, lam) == pytest.approx(p_num, rel=1e-8)
    assert LayeredParams.cavity_pressure(MU, 0.8) == 0.0   # narrower than the slit: no contact


def test_wedge_kernel_is_the_work_of_opening_the_cavity_and_its_strain_energy():
    p = layered_preset('L1-L2-L')
    r1 = 0.5 * p.tool_minor_diameter
    for lam in (1.5, 2.5, 4.0):
        a = lam * r1
        work, _ = integrate.quad(lambda s: LayeredParams.cavity_pressure(1.0, s / r1)
                                 * 2 * math.pi * s, r1, a, epsrel=1e-11)
        c = a * a - r1 * r1
        energy, _ = integrate.quad(   # neo-Hookean U = mu/2 (lt^2 + lt^-2 - 2), per unit length
            lambda rr: 0.5 * ((rr * rr / (rr * rr - c)) + (rr * rr - c) / (rr * rr) - 2)
            * 2 * math.pi * rr, a, np.inf, epsrel=1e-10, limit=200)
        closed = math.pi * r1 * r1 * (lam * lam - 1) * math.log(lam)
        assert work == pytest.approx(closed, rel=1e-9)
        assert energy == pytest.approx(closed, rel=1e-7)


def _cavity_by_quadrature(p, x, wedge):
    """Return N(x) or W(x) by direct quadrature over the tissue depth z."""
    r1 = 0.5 * p.tool_minor_diameter
    tops = p.layer_tops + [np.inf]
    total = 0.0
    for i, mu in enumerate(p.layer_mu):
        lo, hi = tops[i], min(tops[i + 1], x)
        if lo >= x:
            break

        def integrand(z):
            s = x - z
            r = float(p.tool_radius(s))
            pr = LayeredParams.cavity_pressure(mu, r / r1)
            if wedge:
                h = 1e-9
                slope = (float(p.tool_radius(s + h)) - float(p.tool_radius(s - h))) / (2 * h)
                return pr * 2 * math.pi * r * slope
            return pr * 2 * math.pi * r

        brk = [x - b for b in (p.tool_tip_radius, p.tool_tip_radius + p.tool_taper_length)
               if lo < x - b < hi]
        val, _ = integrate.quad(integrand, lo, hi, points=brk or None, epsrel=1e-10, limit=200)
        total += val
    return total


@pytest.mark.parametrize('x_mm', [0.4, 3.0, 7.5, 16.3, 20.0, 29.0, 33.0, 45.0])
def test_cavity_normal_and_wedge_forces_match_quadrature(x_mm):
    p = layered_preset('L1-L2-L')
    x = x_mm * 1e-3
    assert p.cavity_normal_force(x) == pytest.approx(_cavity_by_quadrature(p, x, False),
                                                     rel=1e-6, abs=1e-12)
    assert p.cavity_wedge_force(x) == pytest.approx(_cavity_by_quadrature(p, x, True),
                                                    rel=1e-5, abs=1e-12)


def test_stiffness_matches_the_closed_form_of_the_spherical_nose():
    p = layered_preset('L2-L3-L')
    rt = p.tool_tip_radius
    d = np.linspace(1e-6, rt, 50)
    closed = 0.5 * (d - rt) * np.sqrt(d * (2 * rt - d)) + 0.5 * rt * rt * (
        np.arcsin((d - rt) / rt) + 0.5 * math.pi)           # int_0^d sqrt(s (2 R - s)) ds
    mu0 = p.layer_mu[0]
    np.testing.assert_allclose(p.stiffness_force(0, d), 8 * mu0 * closed, rtol=1e-12)
    assert closed[-1] == pytest.approx(math.pi * rt * rt / 4)  # quarter disc at d = R_t
    # small d: 8 mu int sqrt(2 R s) ds = sqrt(2) x Hertz (16/3) mu sqrt(R) d^1.5 (a = r(d))
    hertz = 16.0 / 3.0 * mu0 * math.sqrt(rt) * d[0] ** 1.5
    assert p.stiffness_force(0, d[0]) / hertz == pytest.approx(math.sqrt(2), rel=1e-3)
    # and the simulated force over the nose is cutting + this term (no cavity term yet)
    t, x = constant_speed(depth=rt, v=1e-4, dt=1e-3)
    sim = LayeredModel(p).simulate(t, x)
    ref = p.cutting_force + p.stiffness_force(0, x)
    np.testing.assert_allclose(sim.force[1:], ref[1:], rtol=1e-12, atol=1e-12)


def test_indentation_integral_over_the_whole_tool_matches_quadrature():
    p = layered_preset('L1-L2-L')
    for d in (0.2e-3, 0.5e-3, 1.0e-3, 4.0e-3, 7.5e-3, 12e-3):
        brk = [b for b in (p.tool_tip_radius, p.tool_tip_radius + p.tool_taper_length) if b < d]
        num, _ = integrate.quad(lambda s: float(p.tool_radius(s)), 0, d, points=brk or None,
                                epsabs=0, epsrel=1e-12, limit=400)
        assert float(p.indentation_area(d)) == pytest.approx(num, rel=1e-9)


# --- whole insertions ---------------------------------------------------------------------
@pytest.mark.parametrize('case', LAYERED_PRESETS)
def test_each_case_drops_at_every_interface_and_stays_below_the_cutoff(runs, case,
                                                                       record_property):
    p, sim, _ = runs[case]
    x, f = sim.x, sim.force
    peak = f.max()
    record_property('peak_force_N', round(float(peak), 3))
    print(f'{case}: peak {peak:.2f} N at {x[f.argmax()] * 1e3:.2f} mm')
    assert 0 < peak < CUTOFF
    punct = sim.event_indices(ph.EV_PUNCTURE)
    assert len(punct) == p.n_interfaces
    for j, z in enumerate(p.interface_depths):
        d0 = p.kernel_delta0(j)
        # the event is the first sample past the cohesive peak z + sigma/K
        assert 0 <= x[punct[j]] - (z + d0) <= V_PROBE * DT + 1e-12
        before = (x > z - 1e-3) & (x <= z + d0 + 1e-6)
        after = (x > z + d0) & (x <= z + p.kernel_delta_f(j) + 0.5e-3)
        drop = f[before].max() - f[after].min()
        print(f'    interface {j}: {f[before].max():.2f} N -> {f[after].min():.2f} N, '
              f'drop {drop:.2f} N')
        assert drop > 0.5 * p.puncture_peak_force(j)


@pytest.mark.parametrize('case', LAYERED_PRESETS)
def test_work_released_by_each_puncture_is_Gc_times_the_crack_area(runs, case):
    p, sim, _ = runs[case]
    for j in range(p.n_interfaces):
        ref = LayeredModel(without_interface(p, j)).simulate(sim.t, sim.x)
        work = np.trapezoid(sim.force - ref.force, sim.x)
        assert work == pytest.approx(p.crack_area(j) * p.interface_G_c[j], rel=1e-2)
        assert work == pytest.approx(p.puncture_work(j), rel=1e-4)   # what we actually get


def test_the_drop_also_shows_in_the_force_minus_its_smooth_part(runs):
    p, sim, terms = runs['L1-L2-L']
    smooth = terms['front'] + terms['wedge'] + terms['friction']
    spikes = sim.force - smooth
    for j, z in enumerate(p.interface_depths):
        w = (sim.x > z - 0.5e-3) & (sim.x < z + 3e-3)
        work = np.trapezoid(spikes[w], sim.x[w])
        assert work == pytest.approx(p.puncture_work(j), rel=1e-4)


def test_scaling_both_scales_scales_the_whole_force(runs):
    p, sim, _ = runs['L3-L4-L']
    sc = LayeredModel(p.scaled(1.7, 1.7)).simulate(sim.t, sim.x)
    np.testing.assert_allclose(sc.force, 1.7 * sim.force, rtol=1e-12, atol=1e-12)
    soft = p.scaled(stiffness_scale=0.5)
    assert soft.layer_mu == pytest.approx([m * 0.5 for m in p.layer_mu])
    assert soft.interface_G_c == p.interface_G_c and not soft.validate()


# --- motion: phases, events, friction, re-insertion ------------------------------------------
def _profile(segments, dt=DT):
    """Return ``t, x, v`` of piecewise-constant speeds ``[(v, duration), ...]`` from x = 0."""
    vs = np.concatenate([np.full(int(round(d / dt)), v) for v, d in segments])
    x = np.concatenate([[0.0], np.cumsum(vs * dt)])
    v = np.concatenate([[0.0], vs])
    t = dt * np.arange(len(x))
    return t, x, v


def _collapse(seq):
    out = []
    for s in seq:
        if not out or out[-1] != s:
            out.append(s)
    return out


def test_insert_hold_retract_reinsert_phases_and_events():
    p = layered_preset('L1-L2-L')
    v = V_PROBE
    t, x, vv = _profile([(v, 40.0), (0.0, 2.0), (-v, 44.0), (0.0, 1.0), (v, 60.0)])
    sim, terms = LayeredModel(p).simulate_terms(t, x, vv)
    names = _collapse([ph.PHASE_NAMES[c] for c in sim.phase])
    assert names == ['free', 'deformation', 'cutting', 'puncturing', 'cutting', 'behind_front',
                     'exited', 'behind_front', 'cutting', 'puncturing', 'cutting']
    events = [(i, ph.event_list(sim.events[i])) for i in np.flatnonzero(sim.events)]
    kinds = [e for _, evs in events for e in evs]
    assert kinds == ['contact', 'puncture', 'exit', 'contact', 'puncture']
    layers = [int(terms['puncture_layer'][i]) for i in sim.event_indices(ph.EV_PUNCTURE)]
    assert layers == [0, 1]                     # interface 0 is punctured once, not again
    i_exit = sim.event_indices(ph.EV_EXIT)[0]
    assert sim.x[i_exit] <= 0 < sim.x[i_exit - 1] and sim.force[i_exit] == 0.0
    hold = (t > 40.5) & (t < 42.0)
    assert np.all(sim.phase[hold] == ph.CUTTING)
    assert np.allclose(sim.force[hold], sim.force[hold][0])   # no rate terms without effects


def test_friction_resists_retraction_and_reinsertion_follows_the_cavity():
    p = layered_preset('L1-L2-L')
    v = V_PROBE
    t, x, vv = _profile([(v, 80.0), (-v, 40.0), (v, 40.0)])   # 40 mm, back to 20, to 40 mm
    sim, terms = LayeredModel(p).simulate_terms(t, x, vv)
    back = (vv < 0) & (x < 40e-3 - 2 * p.delta_back)
    assert np.all(sim.force[back] < 0)          # friction pulls back on the tool while retracting
    np.testing.assert_allclose(sim.force[back], terms['wedge'][back] - 0.3 * np.tanh(5.0)
                               * terms['normal'][back], rtol=1e-12)
    again = (vv > 0) & (t > 120.0) & (x < 40e-3 - 2 * p.delta_back)
    np.testing.assert_allclose(sim.force[again], terms['wedge'][again] + 0.3 * np.tanh(5.0)
                               * terms['normal'][again], rtol=1e-12)
    assert np.all(sim.phase[again] == ph.BEHIND_FRONT)


# --- streaming == batch, passivity, speed --------------------------------------------------
ALL_EFFECTS = {
    'shaft_friction': {'c_f': 800.0, 'b_f': 1e4, 'v_s': 5e-4},
    'slow_relaxation': {'K2': 2e3, 'tau2': 2.0},
    'secondary_fracture': {'dF': 3.0, 'w': 1e-3, 'x2': 12e-3},
    'sensor_bias_drift': {'b0': 0.2, 'b1': -0.01},
    'sensor_delay': {'delay': 0.02},
    'tool_inertia': {'m': 0.3},
    'contact_offset': {'x0': 1e-3},
    'tissue_motion': {'A': 4e-4, 'f': 0.3, 'phi': 0.7},
    'tool_compliance': {'k_t': 2e4},
}


@pytest.mark.parametrize('seed', range(4))
def test_streaming_stepper_equals_batch_with_all_nine_effects(seed):
    assert set(ALL_EFFECTS) == set(EFFECT_NAMES)
    rng = np.random.default_rng(seed)
    case = LAYERED_PRESETS[seed % len(LAYERED_PRESETS)]
    model = LayeredModel(layered_preset(case), Effects(ALL_EFFECTS))
    n = 30000
    dt = rng.uniform(0.5e-3, 2e-3, n)
    t = np.cumsum(dt) - dt[0]
    seg = np.repeat(rng.uniform(-0.5e-3, 2.0e-3, n // 300 + 1), 300)[:n]
    x = np.cumsum(seg * dt) - 2e-3
    v = np.gradient(x, t)
    sim = model.simulate(t, x, v, dt0=1e-3)
    stepper = model.stepper()
    for i in range(n):
        f, phase, ev = stepper.step(x[i], v[i], 1e-3 if i == 0 else t[i] - t[i - 1], t=t[i])
        assert abs(f - sim.force[i]) <= 1e-9
        assert (phase, ev) == (sim.phase[i], sim.events[i])
    assert x.max() > 17e-3 and np.any(sim.phase == ph.PUNCTURING)


H = 25e-6       # grid of the passivity walks, m
DT_WALK = 0.05  # s: |v| = 0.5 mm/s on every move


@st.composite
def closed_walks(draw):
    """Return (start index, moves): a walk on the grid H that ends where it starts."""
    near_top = st.sampled_from([0, 640, 680, 880, 920, 1200, 1240]).flatmap(
        lambda i: st.integers(i, i + 80))   # fascia and layer tops, 16-31 mm on the grid H
    start = draw(st.integers(0, 1700) | near_top)
    pos = start
    moves = []
    for _ in range(draw(st.integers(1, 12))):
        direction = draw(st.sampled_from([-1, 0, 1, 1]))
        n = draw(st.integers(1, 40) | st.integers(1, 500))   # short moves probe the front
        for _ in range(n):
            if -20 <= pos + direction <= 1800:
                pos += direction
                moves.append(direction)
    moves += [1 if pos < start else -1] * abs(pos - start)
    return start, moves


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=st.sampled_from(LAYERED_PRESETS), walk=closed_walks(),
       s_scale=st.floats(0.2, 10.0), f_scale=st.floats(0.02, 3.0),
       mu_f=st.sampled_from([0.0, 0.0, 0.3]))
@example(case='L2-L3-R', walk=(925, [-1] * 10 + [1] * 30 + [-1] * 20), s_scale=5.0,
         f_scale=0.1, mu_f=0.0)   # front unloading S(x_c)(1 - u/delta_back) is active here
def test_passivity_of_random_closed_motions(case, walk, s_scale, f_scale, mu_f):
    """With effects off the tissue never returns more work than it received: oint F dx >= 0."""
    start, moves = walk
    d = layered_preset(case).scaled(s_scale, f_scale).to_dict()
    d['friction_coefficient'] = mu_f            # friction would hide an active elastic part
    model = LayeredModel(LayeredParams(**d), check=False)
    pre = np.arange(0, start + 1)               # history: insert to the start of the loop
    idx = np.concatenate([pre, start + np.cumsum(moves)]) if moves else pre
    x = idx * H
    t = DT_WALK * np.arange(len(x))
    sim = model.simulate(t, x)
    loop = slice(start, None)
    work = np.sum(0.5 * (sim.force[loop][1:] + sim.force[loop][:-1]) * np.diff(x[loop]))
    assert work >= -1e-9


def test_step_time_is_measured_and_reported(record_property):
    model = LayeredModel(layered_preset('L1-L2-L'), Effects(ALL_EFFECTS))
    stepper = model.stepper()
    t, x = constant_speed(depth=40e-3, dt=DT)
    v = np.full_like(x, V_PROBE)
    stepper.step(0.0, 0.0, DT)
    t0 = time.perf_counter()
    for xi, vi in zip(x, v):
        stepper.step(xi, vi, DT)
    us = (time.perf_counter() - t0) / len(x) * 1e6
    model.simulate(t[:10], x[:10])
    t0 = time.perf_counter()
    model.simulate(t, x, v)
    sps = len(x) / (time.perf_counter() - t0)
    record_property('stream_us_per_step', round(us, 3))
    record_property('batch_samples_per_s', round(sps))
    print(f'layered, all 9 effects: {us:.2f} us per streaming step, {sps / 1e6:.2f} M samples/s '
          'in batch')
    assert us > 0 and sps > 0
