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
Plain CDR of the stamped geometry messages, the force node's hot path.

rclpy turns a received PoseStamped into six Python objects (measured: 30 us a take against
2.4 us for the serialized bytes) and a WrenchStamped to publish back into C (9.5 us against
2.5 us). The node therefore subscribes to its inputs raw and publishes its wrench from a
pre-serialized buffer, reading and writing the few fields at their fixed offsets. Layout
(XCDR1, what rmw_fastrtps and rmw_cyclonedds write for these types): 4 bytes of encapsulation
(0x00 0x01 little endian, 0x00 0x00 big endian), header.stamp (int32 sec, uint32 nanosec),
header.frame_id (uint32 length with the NUL, the bytes, NUL), padding to 8 bytes relative to
the body (offset 4), then the float64 fields. Other encapsulations (XCDR2) and short data read
as None: the node then deserializes the message the slow way and takes the same floats from
it (:func:`pose_floats`, :func:`twist_floats`, :func:`wrench_floats`).
"""

import struct

from geometry_msgs.msg import WrenchStamped
from rclpy.serialization import serialize_message

_HEADER = (struct.Struct('>iII'), struct.Struct('<iII'))     # by the encapsulation byte 1
_POSE_BODY = (struct.Struct('>7d'), struct.Struct('<7d'))     # position xyz, orientation xyzw
_TWIST_BODY = (struct.Struct('>3d'), struct.Struct('<3d'))    # linear xyz (angular not read)
_WRENCH_BODY = (struct.Struct('>6d'), struct.Struct('<6d'))  # force xyz, torque xyz
_STAMP_LE = struct.Struct('<iI')
_VEC3_LE = struct.Struct('<3d')
_VEC6_LE = struct.Struct('<6d')


def cdr_body_offset(frame_bytes_with_nul: int) -> int:
    """Return the offset of the first float64 after a header whose frame_id has this length."""
    end = 16 + frame_bytes_with_nul
    return end + (-(end - 4)) % 8


def read_stamped_cdr(data: bytes, body: tuple[struct.Struct, struct.Struct],
                     cache: list) -> tuple[int, int, str, tuple[float, ...]] | None:
    """
    Read a serialized stamped message: ``(sec, nanosec, frame_id, floats)``, or None.

    :param data: the CDR bytes of a message that starts with a std_msgs/Header.
    :param body: ``(big endian, little endian)`` :class:`struct.Struct` of the float64 fields
        read after the header (:data:`_POSE_BODY`, :data:`_TWIST_BODY`).
    :param cache: a two-item list ``[frame bytes, frame str]`` of the last frame read (filled
        here), so that the usual, unchanged frame is compared, not decoded.
    :return: None when the data is not plain CDR (another encapsulation, e.g. XCDR2) or too
        short: the caller deserializes it the slow way.
    """
    size = len(data)
    if size < 16 or data[0] != 0 or data[1] > 1:
        return None
    little = data[1]
    sec, nanosec, n = _HEADER[little].unpack_from(data, 4)
    end = 16 + n
    if n == 0:
        frame = ''
    elif end > size or data[end - 1] != 0:
        return None
    elif cache[0] is not None and len(cache[0]) == n + 4 and data.startswith(cache[0], 12):
        frame = cache[1]
    else:
        frame = data[16:end - 1].decode('utf-8', errors='replace')
        cache[0], cache[1] = data[12:end], frame
    off = end + (-(end - 4)) % 8
    fmt = body[little]
    if off + fmt.size > size:
        return None
    return sec, nanosec, frame, fmt.unpack_from(data, off)


def wrench_template(frame: str) -> tuple[bytearray, int] | None:
    """
    Return ``(bytearray, force offset)`` of a serialized WrenchStamped in ``frame``, or None.

    The buffer is what ``serialize_message`` writes for a zero wrench (stamp 0); the stamp sits
    at offset 4 (int32, uint32) and the force at the returned offset (3 float64), little
    endian. The offsets are checked against a serialized message with known values; None
    (publish messages instead) when the middleware writes another layout.
    """
    msg = WrenchStamped()
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = 0x12345678, 0x0ABCDEF0
    msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z = 1.25, -2.5, 3.75
    ref = bytes(serialize_message(msg))
    off = cdr_body_offset(len(frame.encode('utf-8')) + 1)
    if len(ref) < off + 48 or ref[:2] != b'\x00\x01' or \
            _STAMP_LE.unpack_from(ref, 4) != (0x12345678, 0x0ABCDEF0) or \
            _VEC3_LE.unpack_from(ref, off) != (1.25, -2.5, 3.75):
        return None
    buf = bytearray(ref)
    _STAMP_LE.pack_into(buf, 4, 0, 0)
    _VEC3_LE.pack_into(buf, off, 0.0, 0.0, 0.0)
    # the alignment padding after the frame string is unspecified in CDR and rclpy's
    # serializer leaves whatever was in memory there: clear it so the output is deterministic
    end = 16 + len(frame.encode('utf-8')) + 1
    buf[end:off] = bytes(off - end)
    return buf, off


def pose_floats(msg) -> tuple[float, ...]:
    """Return the floats :data:`_POSE_BODY` reads from a PoseStamped: position m, quaternion."""
    p, q = msg.pose.position, msg.pose.orientation
    return p.x, p.y, p.z, q.x, q.y, q.z, q.w


def twist_floats(msg) -> tuple[float, ...]:
    """Return the floats :data:`_TWIST_BODY` reads from a TwistStamped: linear xyz, m/s."""
    lin = msg.twist.linear
    return lin.x, lin.y, lin.z


def wrench_floats(msg) -> tuple[float, ...]:
    """Return the floats :data:`_WRENCH_BODY` reads from a WrenchStamped: force N, torque N m."""
    f, tq = msg.wrench.force, msg.wrench.torque
    return f.x, f.y, f.z, tq.x, tq.y, tq.z
