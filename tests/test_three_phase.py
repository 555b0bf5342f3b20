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

"""Three-phase model physics (SPEC section 2): closed forms, phases, events, published facts."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from tissue_force_ros.model import phases as ph
from tissue_force_ros.model import ThreePhaseModel, ThreePhaseParams
from tissue_force_ros.model.presets import sheep_cof_2019, TABLE3_PEAK_FORCES

MM_MIN = 1e-3 / 60.0


@pytest.fixture(scope='module')
def preset():
    return sheep_cof_2019()


@pytest.mark.parametrize('v_mm_min', [10, 70, 100, 250, 500])
def test_constant_speed_from_rest_equals_eq11(preset, v_mm_min):
    v = v_mm_min * MM_MIN
    model = ThreePhaseModel(preset)
    xf = preset.x_fracture(v)
    t = np.arange(0.0, 0.98 * xf / v, 1e-3)
    x = v * t
    sim = model.simulate(t, x, np.full_like(t, v))
    assert np.all(sim.phase[1:] == ph.DEFORMATION)
    closed = preset.f_deformation_constant_speed(x[1:], v)
    np.testing.assert_allclose(sim.force[1:], closed, rtol=1e-12, atol=1e-9)


def test_exact_maxwell_update_matches_a_fine_ode_integration(preset):
    # piecewise-constant speed (insert, slow down, stop, speed up) before fracture
    dt = 2e-3
    v_of_step = np.concatenate([np.full(400, 5e-3), np.full(300, 1e-3), np.zeros(200),
                                np.full(200, 2e-3)])
    t = np.arange(v_of_step.size + 1) * dt
    v = np.concatenate([[0.0], v_of_step])           # v[i]: speed over the step ending at t[i]
    x = np.concatenate([[0.0], np.cumsum(v_of_step * dt)])
    assert x.max() < preset.x_fracture(5e-3)
    sim = ThreePhaseModel(preset).simulate(t, x, v)

    def rhs(tt, y):
        i = min(int(tt / dt), v_of_step.size - 1)
        return [preset.K1 * v_of_step[i] - y[0] / preset.tau_s]

    sol = solve_ivp(rhs, (0, t[-1]), [0.0], t_eval=t, rtol=1e-11, atol=1e-11, max_step=dt / 50)
    expected = preset.f_static(x) + sol.y[0]
    np.testing.assert_allclose(sim.force[1:], expected[1:], rtol=0, atol=1e-6)


def _insert_hold_retract_reinsert(v):
    """Insert to 1.3 X_f, hold, retract out of the tissue, re-insert past the old front."""
    rate = 1000.0
    p = sheep_cof_2019()
    d = 1.3 * p.x_fracture(v)
    legs = [(d + 1e-3, v), (0.5, 0.0), (d + 2e-3, -v), (d + 3e-3, v)]
    x = [-1e-3]
    vv = [0.0]
    for length, speed in legs:
        n = int(round((length / abs(speed) if speed else length) * rate))
        for _ in range(n):
            x.append(x[-1] + speed / rate)
            vv.append(speed)
    t = np.arange(len(x)) / rate
    return t, np.array(x), np.array(vv)


def test_phase_and_event_sequence_insert_hold_retract_reinsert(preset):
    v = 100 * MM_MIN
    t, x, v_arr = _insert_hold_retract_reinsert(v)
    sim = ThreePhaseModel(preset).simulate(t, x, v_arr)
    # phase sequence without repeats
    seq = [int(sim.phase[0])]
    for p_ in sim.phase[1:]:
        if p_ != seq[-1]:
            seq.append(int(p_))
    assert seq == [ph.FREE, ph.DEFORMATION, ph.CUTTING, ph.BEHIND_FRONT, ph.EXITED,
                   ph.BEHIND_FRONT, ph.CUTTING]
    fr = sim.event_indices(ph.EV_FRACTURE)
    ex = sim.event_indices(ph.EV_EXIT)
    assert fr.size == 1 and ex.size == 1
    assert x[fr[0]] == pytest.approx(preset.x_fracture(v), abs=v / 1000 + 1e-12)
    assert sim.force[fr[0]] == pytest.approx(preset.f_fracture(v))
    # hold: the front force is held exactly (no jump from re-evaluating a(v) at v = 0)
    hold = (v_arr == 0) & (x > 0)
    assert np.ptp(sim.force[hold]) == 0.0
    # out of the tissue after exit: no force
    assert np.all(sim.force[sim.phase == ph.EXITED] == 0.0)
    # back at the front on re-insertion the force resumes from the held front force
    i_front = np.flatnonzero((sim.phase == ph.CUTTING) & (np.arange(t.size) > ex[0]))[0]
    f_hold = sim.force[hold][0]
    assert sim.force[i_front] == pytest.approx(f_hold, rel=1e-9, abs=1e-9)


def test_cutting_at_constant_speed_is_eq29(preset):
    v = 70 * MM_MIN
    p = ThreePhaseParams(**{**preset.to_dict(), 'f_floor': 0.0})
    t = np.arange(0, 1.2 * p.x_fracture(v) / v, 1e-3)
    sim = ThreePhaseModel(p).simulate(t, v * t, np.full_like(t, v))
    i0 = sim.event_indices(ph.EV_FRACTURE)[0]
    xf = sim.x[i0]
    expected = np.maximum(0.0, p.f_fracture(v) + p.cut_slope(v) * (sim.x[i0:] - xf))
    np.testing.assert_allclose(sim.force[i0:], expected, rtol=1e-12, atol=1e-9)


def test_fracture_force_within_table3_spread(preset):
    for v_mm_min, (_, mean, sd) in TABLE3_PEAK_FORCES.items():
        v = v_mm_min * MM_MIN
        assert abs(preset.f_fracture(v) - mean) <= 1.2 * sd, v_mm_min
        # and the simulated insertion reaches that fracture force at X_f(v)
        t = np.arange(0, 1.05 * preset.x_fracture(v) / v, 2e-3)
        sim = ThreePhaseModel(preset).simulate(t, v * t, np.full_like(t, v))
        i = sim.event_indices(ph.EV_FRACTURE)
        assert i.size == 1
        assert abs(sim.force[i[0]] - mean) <= 1.2 * sd


def test_fracture_depth_minimum_near_290_mm_min(preset):
    v = np.linspace(10, 500, 4901) * MM_MIN
    vmin = v[np.argmin(preset.x_fracture(v))] / MM_MIN
    assert 280 <= vmin <= 295
    assert vmin == pytest.approx(287.5, abs=0.2)


@pytest.mark.parametrize('v_mm_min, rel', [(10, 0.37), (250, -0.22)])
def test_published_set_is_not_self_consistent(preset, v_mm_min, rel):
    v = v_mm_min * MM_MIN
    ratio = preset.f_static(preset.x_fracture(v)) / preset.f_fracture(v) - 1.0
    assert ratio == pytest.approx(rel, abs=0.005)


def test_specimen_scaling_scales_forces_and_fracture_depth(preset):
    v = 100 * MM_MIN
    t = np.arange(0, 30.0, 1e-3)
    x = np.minimum(v * t, 0.02)
    base = ThreePhaseModel(preset).simulate(t, x)
    scaled = ThreePhaseModel(preset.scaled(1.2, 1.1)).simulate(t, x)
    i0 = base.event_indices(ph.EV_FRACTURE)[0]
    i1 = scaled.event_indices(ph.EV_FRACTURE)[0]
    assert x[i1] == pytest.approx(1.1 * preset.x_fracture(v), abs=2e-6)
    assert scaled.force[i1] == pytest.approx(1.2 * base.force[i0], rel=1e-6)
    pre = slice(1, i0 - 1)
    np.testing.assert_allclose(scaled.force[pre], 1.2 * base.force[pre], rtol=1e-12)


def test_unphysical_parameters_are_rejected(preset):
    d = preset.to_dict()
    with pytest.raises(ValueError, match='K1'):
        ThreePhaseModel(ThreePhaseParams(**{**d, 'K1': -1.0}))
    with pytest.raises(ValueError, match='tau_s'):
        ThreePhaseModel(ThreePhaseParams(**{**d, 'tau_s': 0.0}))
    with pytest.raises(ValueError, match='3 coefficients'):
        ThreePhaseParams(**{**d, 'fs_coeffs': [1.0, 2.0]})
