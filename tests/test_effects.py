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

"""Streaming == batch, passivity, and each effect acting only where SPEC section 4 says."""

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

from tissue_force_ros.model import EFFECT_NAMES, Effects, phases as ph, ThreePhaseModel
from tissue_force_ros.model.motion import build_motion
from tissue_force_ros.model.presets import sheep_cof_2019

MM_MIN = 1e-3 / 60.0

ALL_EFFECTS = {
    'shaft_friction': {'c_f': 3000.0, 'b_f': 1e4, 'v_s': 2e-4},
    'slow_relaxation': {'K2': 2e4, 'tau2': 0.8},
    'secondary_fracture': {'dF': 40.0, 'w': 1.5e-3, 'x2': 0.019},
    'sensor_bias_drift': {'b0': 1.5, 'b1': 0.05},
    'sensor_delay': {'delay': 0.012},
    'tool_inertia': {'m': 0.4},
    'contact_offset': {'x0': 4e-4},
    'tissue_motion': {'A': 3e-4, 'f': 0.3, 'phi': 0.7},
    'tool_compliance': {'k_t': 2e5},
}


def random_trajectory(rng, n=6000):
    """Random piecewise-constant speeds and jittered time steps, in and out of the tissue."""
    dt = rng.uniform(0.5e-3, 1.5e-3, n)
    v = np.repeat(rng.uniform(-4e-3, 11e-3, n // 100 + 1), 100)[:n]
    x = -1e-3 + np.cumsum(v * dt)
    t = np.cumsum(dt)
    return t, x, v


@pytest.mark.parametrize('effects', [{}, ALL_EFFECTS], ids=['bare', 'all_effects'])
def test_streaming_equals_batch(effects):
    rng = np.random.default_rng(7)
    model = ThreePhaseModel(sheep_cof_2019(), Effects(effects))
    for _ in range(3):
        t, x, v = random_trajectory(rng)
        sim = model.simulate(t, x, v, dt0=1e-3)
        stepper = model.stepper()
        f = np.empty_like(t)
        phase = np.empty_like(t)
        for i in range(t.size):
            dt = 1e-3 if i == 0 else t[i] - t[i - 1]
            f[i], phase[i], _ = stepper.step(x[i], v[i], dt, t=t[i])
        np.testing.assert_allclose(f, sim.force, rtol=0, atol=1e-9)
        assert np.array_equal(phase, sim.phase)
        assert sim.phase.max() >= ph.CUTTING   # the trajectories reach fracture


@st.composite
def closed_motions(draw):
    """
    Random piecewise-constant speeds that start and end out of the tissue (x = -1 mm).

    The speeds stay inside paper 000's experiments (10-500 mm/min), where its speed
    polynomials hold. Past them the quartic cut slope a(v) grows fast (1.4e6 N/m at
    600 mm/min, 9.7e7 at 1190): a short advance at 1190 mm/min after a fracture then gives a
    front force of 12.8 kN, whose elastic unloading returns more work than went in (found by
    this test with speeds up to 1200 mm/min; README, Limits: open).
    """
    n_legs = draw(st.integers(2, 8))
    depths = draw(st.lists(st.floats(0.0, 0.03), min_size=n_legs - 1, max_size=n_legs - 1))
    speeds = draw(st.lists(st.floats(10 * MM_MIN, 500 * MM_MIN), min_size=n_legs,
                           max_size=n_legs))
    holds = draw(st.lists(st.floats(0.0, 0.3), min_size=n_legs, max_size=n_legs))
    waypoints = [-1e-3] + depths + [-1e-3]
    rate = 2000.0
    x = [waypoints[0]]
    for a, b, s, h in zip(waypoints[:-1], waypoints[1:], speeds, holds):
        n = max(1, int(abs(b - a) / s * rate))
        x.extend(np.linspace(a, b, n + 1)[1:])
        x.extend([b] * int(h * rate))
    x = np.array(x)
    t = np.arange(x.size) / rate
    return t, x


@settings(max_examples=60, deadline=None)
@given(closed_motions())
def test_passivity_over_closed_motions(motion):
    t, x = motion
    sim = ThreePhaseModel(sheep_cof_2019()).simulate(t, x)
    work = np.sum(sim.force[1:] * np.diff(x))   # work done on the tissue, J
    assert work >= -1e-9


def _legs(*legs, rate=2000.0):
    """Positions of straight legs ``(to_depth_m, speed_m_s)`` from x = -1 mm, at ``rate``."""
    x = [-1e-3]
    for b, speed in legs:
        n = max(1, int(abs(b - x[-1]) / speed * rate))
        x.extend(np.linspace(x[-1], b, n + 1)[1:])
    return np.arange(len(x)) / rate, np.array(x)


def test_passivity_fails_past_the_speed_range_where_check_params_says():
    from tissue_force_ros.model.consistency import three_phase_facts
    p = sheep_cof_2019()
    fact = next(f for f in three_phase_facts(p).facts if 'extrapolated' in f)
    v_bad = float(fact.split('from ')[1].split(' mm/min')[0]) * MM_MIN
    assert 500 * MM_MIN < v_bad < 520 * MM_MIN        # where a(v) turns positive (floor 0)
    assert p.cut_slope(v_bad) > 0 > p.cut_slope(0.99 * v_bad)
    work = {}
    for v in (450 * MM_MIN, 700 * MM_MIN):
        # fracture at 400 mm/min, cut until the front force sits on the floor (22 mm), then
        # a 0.3 mm advance (shorter than delta_back = 1 mm) at v, and out: the work from 22 mm
        t, x = _legs((0.022, 400 * MM_MIN), (0.0223, v), (-1e-3, 400 * MM_MIN))
        sim = ThreePhaseModel(p).simulate(t, x)
        assert sim.event_indices(ph.EV_FRACTURE).size == 1
        start = int(np.argmax(x >= 0.022))
        assert sim.force[start] == p.f_floor
        work[v] = float(np.sum(sim.force[start + 1:] * np.diff(x[start:])))
    assert work[450 * MM_MIN] >= 0.0
    assert work[700 * MM_MIN] < -1e-3, work     # the unloading returns more than went in


def _run(effects, motion):
    model = ThreePhaseModel(sheep_cof_2019(), Effects(effects))
    return model.simulate(motion.t, motion.x, motion.v)


@pytest.fixture(scope='module')
def motion():
    return build_motion({'rate_hz': 1000, 'accel': 0.02, 'approach': 0.003, 'insertions': [
        {'speed': '250 mm/min', 'depth': '22 mm', 'hold': 1.0, 'pause': 1.0}]})


@pytest.fixture(scope='module')
def base(motion):
    return _run({}, motion)


def test_every_canonical_effect_is_known():
    assert set(ALL_EFFECTS) == set(EFFECT_NAMES) and len(EFFECT_NAMES) == 9


def _diff(name, motion, base):
    sim = _run({name: ALL_EFFECTS[name]}, motion)
    return sim, np.abs(sim.force - base.force) > 1e-9


def test_shaft_friction_only_after_fracture(motion, base):
    sim, changed = _diff('shaft_friction', motion, base)
    i_f = base.event_indices(ph.EV_FRACTURE)[0]
    assert not changed[:i_f + 1].any()
    post = np.arange(motion.t.size) > i_f
    assert changed[post & (motion.v > 0)].all()      # cutting
    assert changed[post & (motion.v < 0) & (motion.x > sim.x[i_f])].all()   # retraction
    assert not changed[(motion.v == 0)].any()        # tanh(0) = 0 in holds
    assert (sim.force - base.force)[post & (motion.v < 0)].max() <= 0   # pulls on retraction


def test_slow_relaxation_only_in_contact(motion, base):
    sim, changed = _diff('slow_relaxation', motion, base)
    assert not changed[motion.x <= 0].any()
    assert changed[(motion.x > 0) & (base.phase == ph.DEFORMATION)][5:].all()
    hold = (motion.v == 0) & (motion.x > 0)
    f2 = (sim.force - base.force)[hold]
    assert f2[0] > f2[-1] > 0    # relaxes during the hold


def test_secondary_fracture_only_just_before_x2(motion, base):
    sim, changed = _diff('secondary_fracture', motion, base)
    p = ALL_EFFECTS['secondary_fracture']
    front = np.maximum.accumulate(motion.x)
    inside = (front > p['x2'] - p['w']) & (front <= p['x2'])
    assert changed[inside & (base.phase == ph.CUTTING)].all()
    assert not changed[~inside].any()
    assert (sim.force - base.force).max() == pytest.approx(p['dF'], rel=0.02)


def test_bias_drift_everywhere_even_out_of_contact(motion, base):
    sim, changed = _diff('sensor_bias_drift', motion, base)
    p = ALL_EFFECTS['sensor_bias_drift']
    assert changed.all()
    np.testing.assert_allclose(sim.force - base.force, p['b0'] + p['b1'] * motion.t,
                               atol=1e-9)


def test_delay_is_a_time_shift(motion, base):
    sim, changed = _diff('sensor_delay', motion, base)
    d = ALL_EFFECTS['sensor_delay']['delay']
    shifted = np.interp(motion.t - d, motion.t, base.force)
    np.testing.assert_allclose(sim.force, shifted, atol=1e-9)
    # unchanged wherever the force was constant over the last `delay` seconds
    lag = int(round(d * 1000))
    steady = np.zeros_like(changed)
    steady[lag:] = [np.ptp(base.force[i - lag:i + 1]) == 0 for i in range(lag, base.force.size)]
    assert not changed[steady].any()
    assert changed[~steady].mean() > 0.9


def test_inertia_only_where_the_tool_accelerates(motion, base):
    sim, changed = _diff('tool_inertia', motion, base)
    a = np.zeros_like(motion.v)
    a[1:] = np.diff(motion.v) / np.diff(motion.t)
    np.testing.assert_allclose(sim.force - base.force, ALL_EFFECTS['tool_inertia']['m'] * a,
                               atol=1e-9)
    assert changed[np.abs(a) > 1e-6].all()
    assert not changed[np.abs(a) < 1e-12].any()


def test_contact_offset_moves_the_contact_onset(motion, base):
    sim, changed = _diff('contact_offset', motion, base)
    x0 = ALL_EFFECTS['contact_offset']['x0']
    first = np.flatnonzero(base.force > 0)[0]
    first_off = np.flatnonzero(sim.force > 0)[0]
    assert motion.x[first_off] == pytest.approx(motion.x[first] + x0, abs=1e-5)
    assert not changed[motion.x <= 0].any()


def test_tissue_motion_only_in_contact(motion, base):
    sim, changed = _diff('tissue_motion', motion, base)
    a = ALL_EFFECTS['tissue_motion']['A']
    assert not changed[motion.x < -a].any()
    assert changed[(motion.x > a) & (base.phase == ph.DEFORMATION)].mean() > 0.99


def test_tool_compliance_only_under_load(motion, base):
    sim, changed = _diff('tool_compliance', motion, base)
    assert not changed[base.force == 0][:10].any()
    pre = (base.phase == ph.DEFORMATION) & (motion.x > 0.002)
    assert (sim.force[pre] < base.force[pre]).all()    # the tip lags: less indentation
    i_f = base.event_indices(ph.EV_FRACTURE)[0]
    i_fc = sim.event_indices(ph.EV_FRACTURE)[0]
    assert motion.x[i_fc] > motion.x[i_f]             # fracture at a deeper measured pose


def test_effect_parameters_have_bounds_and_aliases():
    e = Effects.parse(['slow_relaxation=K2=1e4,tau_2=0.5', 'sensor_delay=Delta=0.01'])
    assert e['slow_relaxation']['tau2'] == 0.5
    assert e['sensor_delay']['delay'] == 0.01
    with pytest.raises(ValueError, match='no parameter'):
        Effects.parse(['sensor_delay=foo=1'])
    with pytest.raises(ValueError, match='unknown effect'):
        Effects.parse(['gravity=g=9.8'])
    assert Effects({'slow_relaxation': {'tau2': 0.1}}).validate(tau_s=0.021)
    assert Effects({'sensor_delay': {'delay': -1.0}}).validate()
