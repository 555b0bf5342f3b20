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

"""Unit tests of the force node's safety layer (no ROS graph)."""

import math

import pytest

from tissue_force_ros.nodes import safety

NS = safety.NS
T0 = 1_700_000_000 * NS
ENTRY = (0.0, 0.0, 0.0)
Q = (0.0, 0.0, 0.0, 1.0)


def sec_nsec(t_ns):
    """Split integer nanoseconds into a header stamp."""
    return t_ns // NS, t_ns % NS


def pose(gate, t_ns, pos=(0.0, 0.0, 0.0), frame='tissue', q=Q, now_ns=None):
    """Offer one pose to ``gate``; return the reason or None."""
    sec, nsec = sec_nsec(t_ns)
    return gate.check_pose(sec, nsec, frame, pos, q, ENTRY, now_ns)


def test_stamp_ns_valid_and_invalid():
    assert safety.stamp_ns(2, 5) == 2 * NS + 5
    assert safety.stamp_ns(0, 0) == 0
    assert safety.stamp_ns(1, NS) is None
    assert safety.stamp_ns(-1, 0) is None


def test_depth_along_axis():
    assert safety.depth_along((1.0, 2.0, 3.5), (1.0, 2.0, 3.0), (0.0, 0.0, 1.0)) == 0.5
    u = safety.unit_axis((0.0, 3.0, 4.0))
    assert u == pytest.approx((0.0, 0.6, 0.8))
    assert safety.depth_along((0.0, 0.6, 0.8), ENTRY, u) == pytest.approx(1.0)


@pytest.mark.parametrize('axis', [(0.0, 0.0, 0.0), (1.0, math.nan, 0.0), (1.0, 0.0)],
                         ids=['zero', 'nan', 'short'])
def test_unit_axis_rejects(axis):
    with pytest.raises(ValueError):
        safety.unit_axis(axis)


@pytest.mark.parametrize('offer, reason', [
    ({'pos': (math.nan, 0.0, 0.0)}, safety.NON_FINITE),
    ({'pos': (0.0, math.inf, 0.0)}, safety.NON_FINITE),
    ({'q': (0.0, 0.0, math.nan, 1.0)}, safety.NON_FINITE),
    ({'frame': 'world'}, safety.WRONG_FRAME),
    ({'pos': (0.0, 0.0, 5.0)}, safety.OUT_OF_WORKSPACE),
    ({'pos': (0.0, 0.0, 1e300)}, safety.OUT_OF_WORKSPACE),
], ids=['nan', 'inf', 'quaternion', 'frame', 'workspace', 'huge'])
def test_first_pose_rejections(offer, reason):
    gate = safety.InputGate('tissue', max_speed=1.0, workspace_radius=2.0)
    assert pose(gate, T0, **offer) == reason
    assert gate.counter.rejected[('pose', reason)] == 1
    assert gate.position is None and gate.last_ns['pose'] is None


def test_stamp_order_duplicate_future_and_bad():
    gate = safety.InputGate('tissue', future_tolerance=0.02)
    assert pose(gate, T0, now_ns=T0) is None
    assert pose(gate, T0, now_ns=T0) == safety.DUPLICATE
    assert pose(gate, T0 - 1, now_ns=T0) == safety.OUT_OF_ORDER
    assert pose(gate, T0 + 30_000_000, now_ns=T0) == safety.FUTURE_STAMP
    assert pose(gate, T0 + 10_000_000, now_ns=T0) is None    # within the clock-skew tolerance
    assert gate.check_pose(1, NS + 1, 'tissue', (0.0, 0.0, 0.0), Q, ENTRY) == safety.BAD_STAMP
    counts = gate.counter.nonzero()
    assert counts == {('pose', safety.DUPLICATE): 1, ('pose', safety.OUT_OF_ORDER): 1,
                      ('pose', safety.FUTURE_STAMP): 1, ('pose', safety.BAD_STAMP): 1}
    assert gate.counter.received['pose'] == 6 and gate.counter.accepted['pose'] == 2


def test_jump_rejected_then_accepted_when_time_makes_it_plausible():
    gate = safety.InputGate('tissue', max_speed=1.0)
    assert pose(gate, T0) is None
    # 10 mm in 1 ms is 10 m/s: a jump
    assert pose(gate, T0 + 1_000_000, pos=(0.0, 0.0, 0.01)) == safety.JUMP
    # the reference stays the last accepted pose: after 20 ms the same 10 mm is 0.5 m/s
    assert pose(gate, T0 + 20_000_000, pos=(0.0, 0.0, 0.01)) is None
    assert gate.position == (0.0, 0.0, 0.01)


def test_empty_frame_locks_onto_first_pose():
    gate = safety.InputGate('')
    assert pose(gate, T0, frame='map') is None
    assert pose(gate, T0 + 1_000_000, frame='tissue') == safety.WRONG_FRAME
    gate.reset()
    assert pose(gate, T0 + 2_000_000, frame='tissue') is None


def test_twist_checks_are_independent_of_poses():
    gate = safety.InputGate('tissue', max_speed=0.5)
    sec, nsec = sec_nsec(T0)
    assert gate.check_twist(sec, nsec, 'tissue', (0.0, 0.0, 0.1)) is None
    assert gate.check_twist(sec, nsec, 'tissue', (0.0, 0.0, 0.1)) == safety.DUPLICATE
    sec, nsec = sec_nsec(T0 + 1000)
    assert gate.check_twist(sec, nsec, 'tissue', (0.0, 0.6, 0.0)) == safety.OVERSPEED
    assert gate.check_twist(sec, nsec, 'tissue', (math.nan, 0.0, 0.0)) == safety.NON_FINITE
    assert gate.check_twist(sec, nsec, 'base', (0.0, 0.0, 0.0)) == safety.WRONG_FRAME
    assert pose(gate, T0) is None          # the pose stream has its own last stamp
    assert gate.velocity == (0.0, 0.0, 0.1)
    assert set(gate.counter.rejected) >= {('twist', r) for r in safety.STREAM_REASONS['twist']}


def test_velocity_filter_converges_with_documented_lag():
    f = safety.VelocityFilter(cutoff_hz=20.0)
    tau = f.time_constant
    assert tau == pytest.approx(1.0 / (2 * math.pi * 20.0))
    v_true = 0.004
    dt_ns = 1_000_000
    out = []
    for k in range(200):
        out.append(f.update(T0 + k * dt_ns, v_true * k * 1e-3))
    assert out[0] == 0.0
    # step response of the low-pass: 1 - exp(-t/tau) after the first difference
    k = 25
    expected = v_true * (1.0 - math.exp(-2 * math.pi * 20.0 * 1e-3 * k))
    assert out[k] == pytest.approx(expected, rel=1e-9)
    assert out[-1] == pytest.approx(v_true, rel=1e-4)
    # a speed ramp is followed with a lag of tau (dt/2 of the backward difference and -dt/2
    # of the discrete low-pass cancel)
    f2 = safety.VelocityFilter(cutoff_hz=20.0)
    a = 0.1  # m/s^2
    for k in range(400):
        t = k * 1e-3
        v = f2.update(T0 + k * dt_ns, 0.5 * a * t * t)
    assert (a * 0.399 - v) / a == pytest.approx(tau, rel=0.01)


def test_velocity_filter_without_lowpass_is_backward_difference():
    f = safety.VelocityFilter(cutoff_hz=0.0)
    f.update(T0, 0.0)
    assert f.update(T0 + 2_000_000, 0.001) == pytest.approx(0.5)
    assert f.update(T0 + 2_000_000, 0.5) == pytest.approx(0.5)   # same stamp: unchanged


def test_stale_ramp_transitions_and_shape():
    ramp = safety.StaleRamp(timeout=0.02, ramp_time=0.05)
    assert ramp.update(T0, None) == (0.0, None) and ramp.state == safety.WAITING
    assert ramp.update(T0, T0) == (1.0, 'started')
    ms = 1_000_000
    assert ramp.update(T0 + 20 * ms, T0) == (1.0, None)
    scale, transition = ramp.update(T0 + 21 * ms, T0)
    assert transition == 'stale' and scale == pytest.approx(1.0 - 1.0 / 50.0)
    assert ramp.update(T0 + 45 * ms, T0) == (pytest.approx(0.5), None)
    assert ramp.update(T0 + 70 * ms, T0) == (0.0, None)
    assert ramp.update(T0 + 500 * ms, T0) == (0.0, None)
    assert ramp.update(T0 + 501 * ms, T0 + 500 * ms) == (1.0, 'recovered')
    assert ramp.episodes == 1


def test_stale_ramp_zero_time_cuts_at_once():
    ramp = safety.StaleRamp(timeout=0.01, ramp_time=0.0)
    ramp.update(T0, T0)
    assert ramp.update(T0 + 11_000_000, T0) == (0.0, 'stale')


def test_extrapolation_is_clipped():
    assert safety.extrapolate(1.0, 2.0, T0, T0 + 1_000_000, 0.005) == pytest.approx(1.002)
    assert safety.extrapolate(1.0, 2.0, T0, T0 + 9_000_000, 0.005) == pytest.approx(1.010)
    assert safety.extrapolate(1.0, 2.0, T0, T0 - 1_000_000, 0.005) == 1.0   # stamp ahead
    assert safety.extrapolate(1.0, 2.0, T0, T0 + 1_000_000, 0.0) == 1.0     # zero-order hold


@pytest.mark.parametrize('force, limit, expected', [
    (10.0, 100.0, (10.0, False)), (150.0, 100.0, (100.0, True)),
    (-150.0, 100.0, (-100.0, True)), (math.inf, 100.0, (100.0, True)),
])
def test_clamp_force(force, limit, expected):
    assert safety.clamp_force(force, limit) == expected


def test_finite_or_zero():
    assert safety.finite_or_zero(3.0) == (3.0, False)
    assert safety.finite_or_zero(math.nan) == (0.0, True)
    assert safety.finite_or_zero(-math.inf) == (0.0, True)
