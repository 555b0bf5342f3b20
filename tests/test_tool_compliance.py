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
Tool compliance, SPEC section 4: the tip lags the pose by its own sample's force.

``x_tip = x - F/k_t`` with ``F`` the tissue force at the same sample is an implicit equation;
the kernels solve it per sample (``kernels.compliant_core``). Checked here: no chatter where
the tissue is stiffer than the tool, the equilibrium (or the tip resting on an upward step
of the force) at every sample, a stiff tool giving the rigid model, the layered surface
loaded through the tool's spring up to the cutting force, the fracture taken only where the
tip cannot stop short of it, the analysis remap (``effects.seen_kinematics``) giving the
kernels' tip, and agreement with the two independent plain-numpy simulators of the bench
(``bench/refsim.py``, ``bench/refsim_layered.py``), which solve the same equation.
"""

import os
import sys

import numpy as np
import pytest

from tissue_force_ros.model import Effects, kernels as k, phases as ph, ThreePhaseModel
from tissue_force_ros.model import layered_kernels as lk
from tissue_force_ros.model.effects import seen_kinematics
from tissue_force_ros.model.layered import layered_preset, LayeredModel
from tissue_force_ros.model.presets import sheep_cof_2019
from tissue_force_ros.model.three_phase import ThreePhaseParams

BENCH = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'bench')
sys.path.insert(0, BENCH)

import refsim  # noqa: E402, I100 - after the sys.path line that finds bench/
import refsim_layered  # noqa: E402

MM_MIN = 1e-3 / 60.0
#: the sheep set with its forces scaled to 5 % (rupture near 30 N): a 5e3 N/m tool then lags
#: by millimetres, not by the 0.1 m the published 600 N would need
SHEEP_5 = sheep_cof_2019().scaled(0.05)


def compliant(k_t):
    """Return the effect set of a tool compliance ``k_t`` (N/m)."""
    return Effects({'tool_compliance': {'k_t': k_t}})


def constant_laws(x_f, g):
    """Return ``SHEEP_5`` with a fracture depth ``x_f`` (m) and force ``g`` (N) at any speed."""
    p = SHEEP_5
    return ThreePhaseParams(p.fs_coeffs, p.K1, p.tau_s, [x_f, 0.0, 0.0], [g, 0.0, 0.0],
                            p.cut_slope_coeffs, p.f_floor, p.delta_back)


def insert_hold_retract(v_in, depth, hold, v_out, rate, start=-1e-3, end=-2e-3):
    """Return ``(t, x, v)``: in at ``v_in`` to ``depth``, a hold, out at ``v_out`` to ``end``."""
    t1 = (depth - start) / v_in
    t2 = t1 + hold
    t = np.arange(int((t2 + (depth - end) / v_out) * rate) + 1) / rate
    x = np.where(t <= t1, start + v_in * t, np.where(t <= t2, depth, depth - v_out * (t - t2)))
    return t, x, np.concatenate([[v_in], np.diff(x) * rate])   # the step's speed


def stream(model, t, x, v):
    """Run the stepper; return the force, the state before each step and the state after."""
    st = model.stepper()
    before, after, f = [], [], []
    for i in range(len(t)):
        before.append(st.state.copy())
        f.append(st.step(x[i], v[i], t[i] - t[i - 1] if i else 0.0, t[i])[0])
        after.append(st.state.copy())
    return np.array(f), np.array(before), np.array(after)


# --- no chatter -------------------------------------------------------------------------------
def test_a_tool_softer_than_the_tissue_loads_it_monotonically_three_phase():
    # sheep at 250 mm/min: the tissue is stiffer than the 2e4 N/m tool from a few mm on; the
    # explicit lag (the previous step's force) alternated by up to tens of N per sample
    v = 250.0 * MM_MIN
    t = np.arange(0.0, 4.0, 1e-3)
    x = -0.001 + v * t
    sim = ThreePhaseModel(sheep_cof_2019(), compliant(2e4)).simulate(t, x, np.full_like(t, v))
    assert np.all(np.diff(sim.force) >= 0.0)
    assert sim.event_indices(ph.EV_FRACTURE).size == 0       # the lag: short of X_f yet
    assert sim.force[-1] > 150.0 and np.all(sim.phase[x > 0.002] == ph.DEFORMATION)


def test_a_tool_softer_than_the_tissue_loads_it_monotonically_layered():
    t = np.arange(0.0, 40.0, 1e-3)
    x = -0.001 + 0.5e-3 * t
    sim = LayeredModel(layered_preset('L1-L2-L'), compliant(2e4)).simulate(
        t, x, np.full_like(t, 0.5e-3))
    first = sim.event_indices(ph.EV_PUNCTURE)[0]      # the first interface's peak
    assert np.all(np.diff(sim.force[:first]) >= 0.0)
    assert sim.force[first] > 10.0
    contact = sim.event_indices(ph.EV_CONTACT)
    assert contact.size == 1 and np.all(sim.phase[contact[0]:first] != ph.EXITED)


# --- the equilibrium at every sample -----------------------------------------------------------
def _equilibrium_cases():
    p3, kt = constant_laws(0.015, 25.0), 5e3
    yield 'three_phase_published', ThreePhaseModel(SHEEP_5, compliant(2e4)), k.tp_core, \
        insert_hold_retract(250 * MM_MIN, 0.02, 0.5, 400 * MM_MIN, 1000.0)
    yield 'three_phase_drop', ThreePhaseModel(p3, compliant(kt)), k.tp_core, \
        insert_hold_retract(100 * MM_MIN, 0.025, 0.5, 200 * MM_MIN, 500.0)
    yield 'three_phase_rest', ThreePhaseModel(constant_laws(0.012, 40.0), compliant(3e5)), \
        k.tp_core, insert_hold_retract(100 * MM_MIN, 0.02, 0.5, 200 * MM_MIN, 500.0)
    for kt in (5e3, 3e5):
        yield f'layered_{kt:g}', LayeredModel(layered_preset('L1-L2-L'), compliant(kt)), \
            lk.ly_core, insert_hold_retract(1e-3, 0.02, 0.5, 2e-3, 250.0)


@pytest.mark.parametrize('name, model, core, motion', list(_equilibrium_cases()),
                         ids=[c[0] for c in _equilibrium_cases()])
def test_the_tip_is_in_equilibrium_or_rests_on_a_step_at_every_sample(name, model, core, motion):
    t, x, v = motion
    kt = model.effects['tool_compliance']['k_t']
    f, before, after = stream(model, t, x, v)
    y, vt = after[:, k.S_XM], after[:, k.S_VM]
    # the spring: y + F/k_t = x at every sample (the rest's force is the spring's)
    np.testing.assert_allclose(y + f / kt, x, rtol=0, atol=1e-9)
    p = model.kernel_params()
    on, ep = model.effects.arrays()
    rests = 0
    for i in range(len(t)):
        dt = t[i] - t[i - 1] if i else 0.0
        # the fracture laws' speed: the intact tip's, kept while it rests on the fracture depth
        vf = after[i, k.S_REST_VF] if before[i, k.S_FRACT] == 0.0 else vt[i]
        st = before[i].copy()
        st[k.S_EVENTS] = 0.0
        tissue = core(st, p, on, ep, y[i], vt[i], vf, dt)
        assert st[k.S_PHASE] == after[i, k.S_PHASE] and st[k.S_FRACT] == after[i, k.S_FRACT]
        if abs(tissue - f[i]) <= 1e-7 * max(1.0, abs(f[i])):
            continue                          # the tissue's force at the tip: a root
        # otherwise the tip rests on an upward step of the force: below it, the spring's
        # force is more than the tissue's; just past it, less
        st = before[i].copy()
        past = core(st, p, on, ep, y[i] + 1e-12, vt[i] + 1e-12 / dt, vf, dt)
        assert tissue < f[i] < past, (name, i, tissue, f[i], past)
        rests += 1
    if name.startswith('layered') or name == 'three_phase_rest':
        assert rests > 0                      # the surface, the fracture force above the spring


# --- a stiff tool is the rigid model ----------------------------------------------------------
@pytest.mark.parametrize('which', ['three_phase', 'layered'])
def test_a_stiff_tool_gives_the_rigid_model(which):
    # the tip's lag F/k_t and the rate of it, the speed it takes off the tool's, vanish as
    # 1/k_t: so does the force's departure from the rigid model (the Maxwell branch, the
    # cutting law and the friction see the tip's speed). The start is off the sample grid's
    # millimetres: a pose exactly on a layer's top (a step of the force at a depth) would
    # fall on the other side of it with the tip 1e-11 m short of the pose
    if which == 'three_phase':
        motion = insert_hold_retract(250 * MM_MIN, 0.018, 0.5, 400 * MM_MIN, 1000.0)
        make = lambda e: ThreePhaseModel(sheep_cof_2019(), e, check=False)  # noqa: E731
        event = ph.EV_FRACTURE
    else:
        motion = insert_hold_retract(1e-3, 0.035, 0.5, 2e-3, 500.0, start=-1.0003e-3)
        make = lambda e: LayeredModel(layered_preset('L3-L4-L'), e, check=False)  # noqa: E731
        event = ph.EV_PUNCTURE
    rigid = make(Effects()).simulate(*motion)
    peak = np.max(np.abs(rigid.force))
    assert rigid.event_indices(event).size > 0
    for kt, rel in ((1e12, 1e-5), (1e14, 1e-7)):
        stiff = make(compliant(kt)).simulate(*motion)
        assert np.max(np.abs(stiff.force - rigid.force)) <= rel * peak
        assert np.array_equal(stiff.phase, rigid.phase)
        assert np.array_equal(stiff.events, rigid.events)


# --- the layered surface ----------------------------------------------------------------------
@pytest.mark.parametrize('kt', [5e3, 2e4, 3e5])
def test_the_layered_surface_is_loaded_through_the_spring_up_to_the_cutting_force(kt):
    model = LayeredModel(layered_preset('L1-L2-L'), compliant(kt))
    f_cut = model.params.cutting_force
    t = np.arange(0.0, 10.0, 1e-3)
    x = -0.001 + 0.5e-3 * t
    sim = model.simulate(t, x, np.full_like(t, 0.5e-3))
    # (a sample where the spring's force and f_cut are equal to rounding may go either way:
    # left out)
    resting = (x > 0) & (kt * x < f_cut * (1 - 1e-9))
    # the tip rests on the surface: the spring's force, nothing cut, no contact event yet
    np.testing.assert_allclose(sim.force[resting], kt * x[resting], rtol=1e-9)
    assert np.all(sim.phase[resting] == ph.FREE) and not np.any(sim.events[resting])
    assert np.all(sim.force[x <= 0] == 0.0)
    # then the cut: at the first sample the spring reaches f_cut, and on from it
    enter = int(np.argmax(x * kt >= f_cut * (1 - 1e-9)))
    assert sim.event_indices(ph.EV_CONTACT).tolist() == [enter]
    assert sim.force[enter] >= f_cut * (1 - 1e-9)
    assert np.all(np.diff(sim.force[enter - 5:enter + 200]) >= 0.0)
    assert np.all(sim.phase[enter:enter + 200] != ph.FREE)


# --- the three-phase fracture -----------------------------------------------------------------
def test_the_fracture_waits_for_the_tip_where_it_can_stop_short_of_the_fracture_depth():
    # X_f = 14.5 mm with a 5e3 N/m tool: at one sample the tool has moved past X_f at the
    # previous lag, but the intact tissue holds the tip short of it; the fracture is the next
    p = constant_laws(0.0145, 25.0)
    t, x, v = insert_hold_retract(100 * MM_MIN, 0.025, 0.0, 200 * MM_MIN, 500.0)
    f, before, after = stream(ThreePhaseModel(p, compliant(5e3)), t, x, v)
    j = int(np.argmax(after[:, k.S_FRACT]))
    y = after[:, k.S_XM]
    assert j > 0 and y[j - 1] < 0.0145 <= y[j]
    assert (x[j - 1] - f[j - 2] / 5e3) >= 0.0145      # carried at the old lag it was past
    assert f[j] == pytest.approx(25.0, abs=1e-9) and f[j - 1] > 25.0


def test_a_fracture_force_above_the_spring_keeps_the_tip_on_the_fracture_depth():
    # G = 40 N above the deformation force at X_f = 12 mm: the tip stays at X_f, the spring
    # loading it, until the spring carries G; then the fracture, at G
    p = constant_laws(0.012, 40.0)
    kt = 3e5
    t, x, v = insert_hold_retract(100 * MM_MIN, 0.02, 0.0, 200 * MM_MIN, 500.0)
    sim = ThreePhaseModel(p, compliant(kt)).simulate(t, x, v)
    j = int(sim.event_indices(ph.EV_FRACTURE)[0])
    y = x - sim.force / kt
    arrive = int(np.argmax(y >= 0.012 - 1e-12))
    assert arrive < j - 10
    resting = slice(arrive + 1, j)
    np.testing.assert_allclose(y[resting], 0.012, atol=1e-12)
    np.testing.assert_allclose(sim.force[resting], kt * (x[resting] - 0.012), rtol=1e-9)
    assert np.all(np.diff(sim.force[arrive:j]) > 0) and sim.force[j - 1] < 40.0
    assert np.all(sim.phase[:j][x[:j] > 0.001] == ph.DEFORMATION)
    assert sim.force[j] == pytest.approx(40.0, abs=1e-9)


def test_the_fracture_laws_take_the_speed_of_the_tip():
    # a soft tool slows the tip while it loads the tissue: X_f(v) and G(v) at its speed, so
    # the published set fractures deeper and higher than at the tool's 100 mm/min
    v = 100 * MM_MIN
    t, x, vv = insert_hold_retract(v, 0.03, 0.0, 2 * v, 1000.0)
    f, before, after = stream(ThreePhaseModel(SHEEP_5, compliant(5e3)), t, x, vv)
    j = int(np.argmax(after[:, k.S_FRACT]))
    v_f = after[j, k.S_VF]
    assert 0.4 * v < v_f < 0.7 * v
    assert after[j, k.S_XF] >= SHEEP_5.x_fracture(v_f) > SHEEP_5.x_fracture(v)
    assert f[j] == pytest.approx(np.polyval(SHEEP_5.ff_coeffs[::-1], v_f), rel=1e-12)


# --- the analysis remap -----------------------------------------------------------------------
@pytest.mark.parametrize('which', ['three_phase', 'layered'])
def test_seen_kinematics_is_the_tip_the_kernels_solve(which):
    effects = Effects({'tool_compliance': {'k_t': 2e4}, 'contact_offset': {'x0': 3e-4},
                       'tissue_motion': {'A': 2e-4, 'f': 0.5, 'phi': 0.3}})
    if which == 'three_phase':
        model = ThreePhaseModel(SHEEP_5, effects)
        motion = insert_hold_retract(100 * MM_MIN, 0.02, 0.5, 200 * MM_MIN, 500.0)
    else:
        model = LayeredModel(layered_preset('L1-L2-L'), effects)
        motion = insert_hold_retract(1e-3, 0.02, 0.5, 2e-3, 250.0)
    t, x, v = motion
    f, _, after = stream(model, t, x, v)
    x_m, v_m = seen_kinematics(effects, t, x, v, after[:, k.S_FT])
    np.testing.assert_allclose(x_m, after[:, k.S_XM], rtol=0, atol=1e-12)
    np.testing.assert_allclose(v_m, after[:, k.S_VM], rtol=0, atol=1e-9)
    assert np.ptp(x - x_m) > 5e-4      # the lag is there


# --- the independent simulators of the bench ---------------------------------------------------
KTS = [5e3, 2e4, 3e5]


@pytest.mark.parametrize('kt', KTS)
def test_refsim_agrees_through_a_fracture_and_a_retraction(kt):
    """
    ``bench/refsim.py`` and the package on one three-phase trajectory, to 1e-7 N.

    In to 25 mm at 100 mm/min through a fracture (X_f = 15 mm, G = 25 N below the
    deformation force: the tip springs forward), a hold, out at 200 mm/min to -2 mm. The
    fracture laws do not depend on the speed here: refsim evaluates them at the speed of the
    tip depth it is solving, which makes the equation many-rooted at the fracture (its secant
    then takes any root: at 10 and 30 mm/min with the published laws its tip stays short of
    the speed-dependent fracture depth and never fractures). Where the intact tip stops short
    of X_f its secant can also take the root past it one sample early (X_f = 14.5 mm with
    5e3 N/m: the fracture test above); 15 mm has no such sample.
    """
    p = constant_laws(0.015, 25.0)
    t, x, v = insert_hold_retract(100 * MM_MIN, 0.025, 1.0, 200 * MM_MIN, 500.0)
    eff = {'tool_compliance': {'k_t': kt}}
    site = refsim.Site(p.to_dict(), {}, eff)
    ref = refsim.physical_force(t, x, np.zeros(t.size, int), {0: site}, eff, 0.0, v)
    sim = ThreePhaseModel(p, compliant(kt)).simulate(t, x, v)
    j = sim.event_indices(ph.EV_FRACTURE)
    assert j.size == 1 and [e[0] for e in site.events] == ['fracture']
    assert t[j[0]] == site.events[0][1]
    np.testing.assert_allclose(sim.force, ref, rtol=0, atol=1e-7)
    assert np.any((v < 0) & (ref > 1.0))                      # the retraction in contact
    assert np.any(sim.phase == ph.BEHIND_FRONT) and sim.phase[-1] == ph.EXITED


@pytest.mark.parametrize('kt', KTS)
def test_refsim_agrees_with_the_published_speed_laws_before_the_fracture(kt):
    # loading to 12 mm (short of every X_f(v)), a hold and the retraction out of the tissue
    t, x, v = insert_hold_retract(100 * MM_MIN, 0.012, 1.0, 200 * MM_MIN, 500.0)
    eff = {'tool_compliance': {'k_t': kt}}
    site = refsim.Site(SHEEP_5.to_dict(), {}, eff)
    ref = refsim.physical_force(t, x, np.zeros(t.size, int), {0: site}, eff, 0.0, v)
    sim = ThreePhaseModel(SHEEP_5, compliant(kt)).simulate(t, x, v)
    assert not site.events and sim.event_indices(ph.EV_FRACTURE).size == 0
    np.testing.assert_allclose(sim.force, ref, rtol=0, atol=1e-7)
    assert ref.max() > 10.0


@pytest.mark.parametrize('kt', KTS)
def test_refsim_layered_agrees_through_a_puncture_and_a_retraction(kt):
    """
    ``bench/refsim_layered.py`` and the package on L1-L2-L, to 2e-5 N.

    In at 1 mm/s to 20 mm (the surface with the tip resting on it, the first interface's
    puncture), a 1 s hold, out at 2 mm/s to -1 mm, at 250 Hz. The reference's cavity terms
    are quadratures (to 5e-10 N) and its solve stops at a bracket of 1e-13 m, returning the
    force at the bracket's upper end: at the hold the tip creeps against a friction law as
    steep as ``mu_f N / v_eps``, where those differences grow to ~1e-5 N (refsim_layered
    against itself at 1e-15 m: 1.5e-3 N apart over a 2 s hold at 1 kHz).
    """
    t, x, v = insert_hold_retract(1e-3, 0.02, 1.0, 2e-3, 250.0)
    eff = {'tool_compliance': {'k_t': kt}}
    ref, _, site = refsim_layered.simulate(refsim_layered.preset('L1-L2-L'), t, x, v, eff)
    sim = LayeredModel(layered_preset('L1-L2-L'), compliant(kt)).simulate(t, x, v)
    assert sim.event_indices(ph.EV_PUNCTURE).size >= 1
    assert [e[0] for e in site.events].count('puncture') == sim.event_indices(
        ph.EV_PUNCTURE).size
    np.testing.assert_allclose(sim.force, ref, rtol=0, atol=2e-5)
    assert ref.min() < 0.0                     # the retraction's friction
