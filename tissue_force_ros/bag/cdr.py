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
Vectorised CDR encoding and decoding of the stamped geometry messages.

``PoseStamped``, ``TwistStamped`` and ``WrenchStamped`` have a fixed layout once the length of
``header.frame_id`` is known::

    payload offset  field
    0               encapsulation 0x00 0x01 (CDR little endian) or 0x00 0x00 (big endian)
    2               encapsulation options (2 bytes)
    4               header.stamp.sec        int32
    8               header.stamp.nanosec    uint32
    12              header.frame_id length  uint32, counts the terminating NUL
    16              header.frame_id bytes   (length bytes)
    4 + align(12 + length)                  k float64 (7 for a pose, 6 for twist and wrench)

CDR aligns a primitive to its own size, counted from the first byte after the 4-byte
encapsulation header; float64 aligns to 8 in XCDR1 (what ROS 2 writes) and to 4 in XCDR2.
Messages are therefore grouped by (encapsulation, frame_id length) and each group is encoded or
decoded in one go through a numpy structured dtype.
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike

from .msgdefs import POSE_STAMPED, TWIST_STAMPED, WRENCH_STAMPED

#: per type: ordered (field name, number of float64) after the header
LAYOUTS = {
    POSE_STAMPED: (('position', 3), ('orientation', 4)),
    TWIST_STAMPED: (('linear', 3), ('angular', 3)),
    WRENCH_STAMPED: (('force', 3), ('torque', 3)),
}

#: encapsulation kind (second header byte) -> (byte order, float64 alignment)
ENCAPSULATIONS = {
    0x00: ('>', 8),  # CDR_BE
    0x01: ('<', 8),  # CDR_LE
    0x06: ('>', 4),  # CDR2_BE (plain, final types)
    0x07: ('<', 4),  # CDR2_LE
}

#: bytes of a message record before its payload: opcode, length, channel, sequence, 2 times
RECORD_HEAD = 1 + 8 + 2 + 4 + 8 + 8


def _align(n, a):
    return (n + a - 1) // a * a


def payload_size(type_name, frame_len, alignment=8):
    """Return the payload size in bytes for a frame_id of ``frame_len`` bytes (without NUL)."""
    k = sum(n for _, n in LAYOUTS[type_name])
    return 4 + _align(12 + frame_len + 1, alignment) + 8 * k


@lru_cache(maxsize=512)
def message_dtype(type_name, frame_len, order='<', alignment=8, record=False):
    """
    Return the structured dtype of one payload (``record=False``) or one MCAP message record.

    :param type_name: one of the keys of :data:`LAYOUTS`
    :param frame_len: length of ``header.frame_id`` in bytes, without the terminating NUL
    :param order: ``'<'`` or ``'>'``, the CDR byte order
    :param alignment: float64 alignment (8 for XCDR1, 4 for XCDR2)
    :param record: include the MCAP message record head (opcode ... publish_time)
    """
    names, formats, offsets = [], [], []
    base = 0
    if record:
        names += ['opcode', 'record_length', 'channel_id', 'sequence', 'log_time',
                  'publish_time']
        formats += ['u1', '<u8', '<u2', '<u4', '<u8', '<u8']
        offsets += [0, 1, 9, 11, 15, 23]
        base = RECORD_HEAD
    names += ['encapsulation', 'sec', 'nanosec', 'frame_len']
    formats += ['u1', order + 'i4', order + 'u4', order + 'u4']
    offsets += [base + 1, base + 4, base + 8, base + 12]
    if frame_len:
        names.append('frame_id')
        formats.append(f'S{frame_len}')
        offsets.append(base + 16)
    pos = base + 4 + _align(12 + frame_len + 1, alignment)
    for name, n in LAYOUTS[type_name]:
        names.append(name)
        formats.append((order + 'f8', (n,)))
        offsets.append(pos)
        pos += 8 * n
    return np.dtype({'names': names, 'formats': formats, 'offsets': offsets, 'itemsize': pos})


def split_stamp(t_ns: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """
    Split int64 nanoseconds into (sec int32, nanosec uint32) as builtin_interfaces/Time.

    Parameters
    ----------
    t_ns : array_like
        Times, int64 ns.

    Returns
    -------
    sec : numpy.ndarray
        Whole seconds, int32.
    nanosec : numpy.ndarray
        Nanoseconds within the second, uint32.

    Raises
    ------
    ValueError
        If a stamp is outside the int32 seconds range.

    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    sec = np.floor_divide(t_ns, 1_000_000_000)
    if sec.size and (sec.min() < -2**31 or sec.max() >= 2**31):
        raise ValueError('header stamp outside the int32 seconds range of builtin_interfaces/Time')
    return sec.astype(np.int32), (t_ns - sec * 1_000_000_000).astype(np.uint32)


def encode_records(type_name, frame_id, t_ns, values, channel_id, sequence, log_time,
                   publish_time):
    """
    Encode n messages of one type and one frame_id as MCAP message records.

    :param type_name: a key of :data:`LAYOUTS`
    :param frame_id: ``header.frame_id`` (str)
    :param t_ns: (n,) int64 header stamps in ns
    :param values: dict field name -> (n, k) float64 array (e.g. ``force``, ``torque``)
    :param channel_id: MCAP channel id
    :param sequence: (n,) uint32 sequence numbers
    :param log_time: (n,) int64 log times in ns
    :param publish_time: (n,) int64 publish times in ns
    :return: (n, record size) uint8 array, rows ready to be written one after the other
    """
    fid = frame_id.encode('utf-8')
    if b'\x00' in fid:
        raise ValueError('frame_id must not contain NUL characters')
    dt = message_dtype(type_name, len(fid), '<', 8, record=True)
    n = len(t_ns)
    rec = np.zeros(n, dtype=dt)
    rec['opcode'] = 0x05
    rec['record_length'] = dt.itemsize - 9
    rec['channel_id'] = channel_id
    rec['sequence'] = sequence
    rec['log_time'] = log_time
    rec['publish_time'] = publish_time
    rec['encapsulation'] = 0x01
    rec['sec'], rec['nanosec'] = split_stamp(t_ns)
    rec['frame_len'] = len(fid) + 1
    if fid:
        rec['frame_id'] = fid
    for name, _ in LAYOUTS[type_name]:
        rec[name] = values[name]
    return rec.view(np.uint8).reshape(n, dt.itemsize)


def encode_payloads(type_name: str, frame_id: str, t_ns: ArrayLike,
                    values: Mapping[str, ArrayLike]) -> np.ndarray:
    """
    Encode n messages as CDR payloads (with encapsulation header): (n, size) uint8.

    Parameters
    ----------
    type_name : str
        A key of :data:`LAYOUTS`.
    frame_id : str
        ``header.frame_id`` of every message.
    t_ns : array_like
        (n,) ``header.stamp``, int64 ns.
    values : mapping
        Dict field -> (n, k) array, fields as in :data:`LAYOUTS`.

    Returns
    -------
    numpy.ndarray
        (n, size) uint8, one payload per row.

    """
    fid = frame_id.encode('utf-8')
    dt = message_dtype(type_name, len(fid), '<', 8)
    n = len(t_ns)
    rec = np.zeros(n, dtype=dt)
    rec['encapsulation'] = 0x01
    rec['sec'], rec['nanosec'] = split_stamp(t_ns)
    rec['frame_len'] = len(fid) + 1
    if fid:
        rec['frame_id'] = fid
    for name, _ in LAYOUTS[type_name]:
        rec[name] = values[name]
    return rec.view(np.uint8).reshape(n, dt.itemsize)
