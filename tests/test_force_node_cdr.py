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
The force node's plain-CDR fast paths against rclpy's own serialization (no graph needed).

The node reads its PoseStamped/TwistStamped inputs from the serialized bytes and publishes its
WrenchStamped from a pre-serialized buffer (``force_node.read_stamped_cdr``,
``force_node.wrench_template``): every frame length (the padding before the first float64
depends on it), both byte orders, non-finite values and malformed data are checked here.
"""

import math
import struct

from geometry_msgs.msg import PoseStamped, TwistStamped, WrenchStamped
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from tissue_force_ros.nodes import force_node as fn

FRAMES = ['', 't', 'ti', 'tis', 'tiss', 'tissu', 'tissue', 'tissue_', 'tissue_f', 'base_link',
          'Gewebe_\u00e4\u00f6\u00fc', 'x' * 40]


def pose_msg(sec, nanosec, frame, vals):
    m = PoseStamped()
    m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id = sec, nanosec, frame
    p, q = m.pose.position, m.pose.orientation
    p.x, p.y, p.z, q.x, q.y, q.z, q.w = vals
    return m


@pytest.mark.parametrize('frame', FRAMES)
def test_pose_read_equals_rclpy(frame):
    rng = np.random.default_rng(len(frame))
    cache = [None, None]
    for k in range(3):      # the second and third read use the cached frame
        vals = tuple(float(v) for v in rng.normal(size=7) * 10.0 ** rng.integers(-6, 6, 7))
        sec, nanosec = int(rng.integers(0, 2**31)), int(rng.integers(0, 2**32))
        data = bytes(serialize_message(pose_msg(sec, nanosec, frame, vals)))
        assert fn.read_stamped_cdr(data, fn._POSE_BODY, cache) == (sec, nanosec, frame, vals)
    assert cache[1] == frame or frame == ''


def test_pose_non_finite_values_and_changing_frames():
    cache = [None, None]
    vals = (math.nan, math.inf, -math.inf, -0.0, 1e300, -1e-300, 1.0)
    for frame in ['tissue', 'world', 'tissue', '', 'tissue']:
        data = bytes(serialize_message(pose_msg(5, 999_999_999, frame, vals)))
        sec, nanosec, got_frame, got = fn.read_stamped_cdr(data, fn._POSE_BODY, cache)
        assert (sec, nanosec, got_frame) == (5, 999_999_999, frame)
        np.testing.assert_array_equal(got, vals)            # NaN == NaN here
        assert math.copysign(1.0, got[3]) == -1.0           # -0.0 kept


@pytest.mark.parametrize('frame', ['', 'tissue', 'tissue_f'])
def test_twist_read_equals_rclpy(frame):
    m = TwistStamped()
    m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id = 7, 8, frame
    m.twist.linear.x, m.twist.linear.y, m.twist.linear.z = 0.25, -1e-3, math.nan
    m.twist.angular.z = 3.0
    got = fn.read_stamped_cdr(bytes(serialize_message(m)), fn._TWIST_BODY, [None, None])
    assert got[:3] == (7, 8, frame)
    np.testing.assert_array_equal(got[3], (0.25, -1e-3, math.nan))


def big_endian_pose(sec, nanosec, frame, vals):
    """Serialize a PoseStamped as big-endian plain CDR (what a big-endian host sends)."""
    raw = frame.encode() + b'\0'
    head = b'\x00\x00\x00\x00' + struct.pack('>iII', sec, nanosec, len(raw)) + raw
    pad = b'\0' * ((-(len(head) - 4)) % 8)
    return head + pad + struct.pack('>7d', *vals)


@pytest.mark.parametrize('frame', ['', 'tissue', 'tissue_f'])
def test_big_endian_pose(frame):
    vals = (1.0, -2.0, 3e-3, 0.0, 0.0, 0.5, 0.5)
    data = big_endian_pose(12, 34, frame, vals)
    assert fn.read_stamped_cdr(data, fn._POSE_BODY, [None, None]) == (12, 34, frame, vals)


def test_not_plain_cdr_or_malformed_gives_none():
    good = bytes(serialize_message(pose_msg(1, 2, 'tissue', (0.0,) * 7)))
    cache = [None, None]
    body = fn._POSE_BODY
    assert fn.read_stamped_cdr(good, body, cache) is not None
    assert fn.read_stamped_cdr(b'\x00\x07' + good[2:], body, cache) is None     # XCDR2
    assert fn.read_stamped_cdr(b'\x01\x01' + good[2:], body, cache) is None
    assert fn.read_stamped_cdr(good[:40], body, cache) is None                 # truncated
    assert fn.read_stamped_cdr(good[:12], body, cache) is None
    no_nul = good[:22] + b'x' + good[23:]                  # frame 'tissue' not terminated
    assert fn.read_stamped_cdr(no_nul, body, [None, None]) is None
    huge = good[:12] + struct.pack('<I', 2**31) + good[16:]   # string length past the end
    assert fn.read_stamped_cdr(huge, body, cache) is None


@pytest.mark.parametrize('frame', FRAMES)
def test_wrench_template_round_trip(frame):
    buf, off = fn.wrench_template(frame)
    for stamp_ns, force in [(1_700_000_000_123_456_789, (0.0, -0.0, -465.5)),
                            (5, (1e-9, 2.0, -3.0))]:
        fn._STAMP_LE.pack_into(buf, 4, stamp_ns // 10**9, stamp_ns % 10**9)
        fn._VEC3_LE.pack_into(buf, off, *force)
        m = deserialize_message(bytes(buf), WrenchStamped)
        assert m.header.frame_id == frame
        assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == stamp_ns
        f, t = m.wrench.force, m.wrench.torque
        assert (f.x, f.y, f.z) == force and (t.x, t.y, t.z) == (0.0, 0.0, 0.0)
        ref = WrenchStamped()
        ref.header = m.header
        ref.wrench.force.x, ref.wrench.force.y, ref.wrench.force.z = force
        # byte for byte rclpy's own, except the alignment padding between the frame string
        # and the force: CDR leaves padding unspecified and rclpy's serializer does not clear
        # it (stray bytes there made this comparison flaky); the template clears it
        mine, theirs = bytearray(buf), bytearray(serialize_message(ref))
        pad = slice(16 + len(frame.encode()) + 1, off)
        assert all(b == 0 for b in mine[pad])
        mine[pad] = theirs[pad] = bytes(len(mine[pad]))
        assert mine == theirs


def test_node_reads_raw_input_and_survives_malformed_bytes():
    """Raw bytes, messages and garbage through the node's pose/twist callbacks (not spun)."""
    import uuid

    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    ns = '/c' + uuid.uuid4().hex[:10]
    node = fn.ForceNode(context=ctx, cli_args=['--ros-args', '-r', f'__ns:={ns}'])
    try:
        now = node.get_clock().now().nanoseconds - 10**9
        stamp = divmod(now, 10**9)
        raw = bytes(serialize_message(pose_msg(*stamp, 'tissue', (0.0, 0.0, 2e-3, 0, 0, 0, 1))))
        node.pose_callback(raw)
        assert node._pose_ns == now and node._pose_x == pytest.approx(2e-3)
        stamp = divmod(now + 10**6, 10**9)
        node.pose_callback(pose_msg(*stamp, 'tissue', (0.0, 0.0, 2.001e-3, 0, 0, 0, 1)))
        assert node._pose_ns == now + 10**6                 # a message object works too
        tw = TwistStamped()
        tw.header.stamp.sec, tw.header.stamp.nanosec = stamp
        tw.header.frame_id = 'tissue'
        tw.twist.linear.z = 1e-3
        node.twist_callback(bytes(serialize_message(tw)))
        assert node._gate.velocity == (0.0, 0.0, 1e-3)
        faults = node._faults
        for junk in (b'', raw[:30], b'\x00\x01\x00\x00' + b'\xff' * 8):
            node.pose_callback(junk)                        # never raises: a counted fault
            node.twist_callback(junk)
        assert node._faults == faults + 6
        counter = node._gate.counter
        assert counter.accepted == {'pose': 2, 'twist': 1} and counter.total_rejected == 0
        # another encapsulation (here XCDR2) goes through the middleware's deserialization:
        # this one reads as a zero pose in frame '' (rejected by the gate, not a fault)
        node.pose_callback(b'\x00\x07' + raw[2:])
        assert node._faults == faults + 6 and counter.received['pose'] == 3
        assert counter.nonzero() == {('pose', 'out_of_order'): 1}
        node._tick(now + 2 * 10**6)
        assert node._wrench_frame == 'tissue' and node._wrench_buf is not None
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
