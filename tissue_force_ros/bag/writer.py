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
MCAP bag writer (profile ``ros2``, ``ros2msg`` schemas, ``cdr`` messages), numpy in, no rclpy.

Messages are encoded in batches (one call writes n messages through a structured dtype), kept in
memory until :meth:`BagWriter.flush` or :meth:`BagWriter.close`, then merged in log-time order
and written as compressed chunks, each followed by its message indexes, as
``ros2 bag record -s mcap`` does. The summary repeats schemas and channels and holds statistics,
chunk indexes and metadata indexes; footer and data-end records carry CRCs.

The bag is written to a hidden temporary file beside ``path`` and renamed to ``path`` by
:meth:`BagWriter.close`: an existing file at ``path`` is replaced only by a complete bag, and an
exception inside ``with BagWriter(...)`` leaves no file behind (and an existing one untouched).
Non-finite values (NaN, inf) are refused unless ``allow_nonfinite=True``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
import os
import zlib

import numpy as np
from numpy.typing import ArrayLike

from . import cdr, mcapfmt
from .compression import compressor, mcap_name
from .msgdefs import (DEFAULT_QOS, DEFINITIONS, POSE_STAMPED, TWIST_STAMPED, TYPE_HASHES,
                      WRENCH_STAMPED)
from ..atomic import commit, discard, temp_path_for

#: name of the MCAP metadata record holding the insertion setup (SPEC section 5)
SETUP_RECORD = 'tissue_force_setup'

#: rosbag2's default MCAP chunk size
DEFAULT_CHUNK_SIZE = 768 * 1024


def _library():
    from tissue_force_ros import __version__
    return f'tissue_force_ros {__version__} (numpy MCAP writer)'


def _vectors(value, n, k, name, default=None):
    if value is None:
        if default is None:
            raise ValueError(f'{name} is required')
        value = np.broadcast_to(np.asarray(default, dtype=np.float64), (n, k))
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape == (k,):
        arr = np.broadcast_to(arr, (n, k))
    if arr.shape != (n, k):
        raise ValueError(f'{name} must have shape ({n}, {k}), not {arr.shape}')
    return arr


def _times(value, n, name):
    arr = np.asarray(value)
    if arr.ndim == 0:
        arr = np.full(n, arr)
    if arr.shape != (n,):
        raise ValueError(f'{name} must have shape ({n},), not {arr.shape}')
    if arr.dtype.kind == 'f':
        if not np.all(np.isfinite(arr)):
            raise ValueError(f'{name} holds NaN or inf')
        arr = np.rint(arr)
    elif arr.dtype.kind not in 'iu':
        raise ValueError(f'{name} must be integer nanoseconds')
    return arr.astype(np.int64)


def format_vector(values: Iterable[float]) -> str:
    """
    Format a 3-vector the way the setup record stores it: ``"x y z"``, full precision.

    Parameters
    ----------
    values : iterable of float
        The vector.

    Returns
    -------
    str
        The numbers' ``repr``, separated by spaces.

    """
    return ' '.join(repr(float(v)) for v in values)


class BagWriter:
    """
    Write an MCAP bag that ``ros2 bag``, ``rosbags`` and ``mcap-ros2-support`` read.

    Use as a context manager; the file is complete only after :meth:`close`::

        with BagWriter('out.mcap') as bag:
            bag.write_setup('tissue', entry_point=[0, 0, 0], axis=[0, 0, 1])
            bag.write_pose('/tool/pose', t_ns, position, orientation, 'tissue')
            bag.write_wrench('/tool/wrench', t_ns, force, torque, 'tissue')

    Times are int64 nanoseconds (float arrays are rounded). ``t_ns`` is ``header.stamp``; the
    MCAP log and publish times default to it.

    Parameters
    ----------
    path : str or os.PathLike
        Output file (``.mcap``); written to a temporary file beside it until :meth:`close`.
    compression : str, default 'zstd'
        ``'zstd'`` (default), ``'lz4'`` or ``'none'``.
    chunk_size : int, default 768 KiB
        Uncompressed bytes per chunk (rosbag2's default 768 KiB).
    flush_bytes : int, default 256 MiB
        Encoded bytes kept in memory before an automatic :meth:`flush`.
    library : str, optional
        The MCAP header's library text (default: this package, its version and "numpy MCAP
        writer").
    allow_nonfinite : bool, default False
        Write NaN and inf values (refused by default: a recording with them is damaged, and a
        reader would have to leave those samples out).

    Raises
    ------
    ValueError
        If ``chunk_size`` is not positive (or the compression is unknown).
    IsADirectoryError
        If ``path`` is a folder.

    """

    def __init__(self, path: str | os.PathLike[str], compression: str = 'zstd',
                 chunk_size: int = DEFAULT_CHUNK_SIZE, flush_bytes: int = 256 << 20,
                 library: str | None = None, allow_nonfinite: bool = False) -> None:
        self.path = os.fspath(path)
        self.compression = mcap_name(compression)
        self._compress = compressor(self.compression)
        if chunk_size <= 0:
            raise ValueError('chunk_size must be positive')
        self.chunk_size = int(chunk_size)
        self.flush_bytes = int(flush_bytes)
        self.allow_nonfinite = bool(allow_nonfinite)
        if os.path.isdir(self.path):
            raise IsADirectoryError(21, 'Is a directory', self.path)
        self._tmp = temp_path_for(self.path)
        self._file = open(self._tmp, 'wb')
        self._pos = 0
        self._crc = 0
        self._schemas = {}
        self._channels = {}
        self._sequence = {}
        self._pending = []
        self._pending_bytes = 0
        self._chunk_indexes = []
        self._metadata_indexes = []
        self._counts = {}
        self._t0 = None
        self._t1 = None
        self._closed = False
        self._write(mcapfmt.MAGIC + mcapfmt.build_header('ros2', library or _library()))

    # -- context manager -----------------------------------------------------------------------

    def __enter__(self):
        """Return the writer."""
        return self

    def __exit__(self, exc_type, exc, tb):
        """Finish and rename the file; after an exception, discard it (``path`` untouched)."""
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False

    def abort(self) -> None:
        """Drop what was written: remove the temporary file, leave ``path`` as it was."""
        if not self._closed:
            self._closed = True
            self._file.close()
            discard(self._tmp)

    # -- low level -----------------------------------------------------------------------------

    def _write(self, data):
        self._file.write(data)
        self._crc = zlib.crc32(data, self._crc)
        self._pos += len(data)

    def _check_open(self):
        if self._closed:
            raise ValueError(f'{self.path}: the bag writer is closed')

    def channel(self, topic: str, type_name: str, definition: str | None = None,
                schema_encoding: str = 'ros2msg',
                metadata: Mapping[str, str] | None = None) -> int:
        """
        Register ``topic`` (once) and return its channel id.

        Parameters
        ----------
        topic : str
            Topic name.
        type_name : str
            ``pkg/msg/Type``.
        definition : str, optional
            Schema text; known for the stamped geometry types.
        schema_encoding : str, default 'ros2msg'
            The schema's encoding.
        metadata : mapping of str to str, optional
            Channel metadata added to (or replacing) ``offered_qos_profiles`` and
            ``topic_type_hash``.

        Returns
        -------
        int
            The channel id (that of the earlier registration for a known topic).

        Raises
        ------
        ValueError
            If ``topic`` is registered with another type, no definition is known for
            ``type_name``, or the writer is closed.

        """
        self._check_open()
        ch = self._channels.get(topic)
        if ch is not None:
            schema = self._schemas_by_id[ch.schema_id]
            if schema.name != type_name:
                raise ValueError(f'topic {topic} is already registered as {schema.name}, '
                                 f'not {type_name}')
            return ch.id
        schema = self._schemas.get(type_name)
        if schema is None:
            if definition is None:
                definition = DEFINITIONS.get(type_name)
            if definition is None:
                raise ValueError(f'no message definition given for {type_name}')
            schema = mcapfmt.Schema(len(self._schemas) + 1, type_name, schema_encoding,
                                    definition.encode('utf-8'))
            self._schemas[type_name] = schema
            self._write(mcapfmt.build_schema(schema))
        meta = {'offered_qos_profiles': DEFAULT_QOS}
        if type_name in TYPE_HASHES:
            meta['topic_type_hash'] = TYPE_HASHES[type_name]
        meta.update(metadata or {})
        ch = mcapfmt.Channel(len(self._channels) + 1, schema.id, topic, 'cdr', meta)
        self._channels[topic] = ch
        self._sequence[ch.id] = 0
        self._counts[ch.id] = 0
        self._write(mcapfmt.build_channel(ch))
        return ch.id

    @property
    def _schemas_by_id(self):
        return {s.id: s for s in self._schemas.values()}

    def _add(self, cid, log_time, rows=None, records=None):
        n = len(log_time)
        if n == 0:
            return
        if log_time.min() < 0:
            raise ValueError('MCAP log times must not be negative')
        nbytes = rows.nbytes if rows is not None else sum(len(r) for r in records)
        self._pending.append((cid, log_time, rows, records))
        self._pending_bytes += nbytes
        self._counts[cid] += n
        lo, hi = int(log_time.min()), int(log_time.max())
        self._t0 = lo if self._t0 is None else min(self._t0, lo)
        self._t1 = hi if self._t1 is None else max(self._t1, hi)
        if self._pending_bytes >= self.flush_bytes:
            self.flush()

    def _next_sequence(self, cid, n):
        s0 = self._sequence[cid]
        self._sequence[cid] = s0 + n
        return (np.arange(s0, s0 + n, dtype=np.int64) % (1 << 32)).astype(np.uint32)

    # -- messages ------------------------------------------------------------------------------

    def write_stamped(self, type_name: str, topic: str, t_ns: ArrayLike,
                      values: Mapping[str, ArrayLike], frame_id: str | Sequence[str],
                      log_time_ns: ArrayLike | None = None,
                      publish_time_ns: ArrayLike | None = None) -> None:
        """
        Write n stamped geometry messages of ``type_name`` (vectorised).

        Parameters
        ----------
        type_name : str
            A stamped geometry type (``pkg/msg/Type``, a key of :data:`cdr.LAYOUTS`).
        topic : str
            Topic name.
        t_ns : array_like
            (n,) ``header.stamp``, int64 ns (floats are rounded).
        values : mapping
            Dict field -> (n, k) array, fields as in :data:`cdr.LAYOUTS`.
        frame_id : str or sequence of str
            One str for all messages, or a sequence of n str.
        log_time_ns : array_like, optional
            (n,) MCAP log times, ns (default ``t_ns``).
        publish_time_ns : array_like, optional
            (n,) MCAP publish times, ns (default the log times).

        Raises
        ------
        ValueError
            On NaN or inf in ``values`` (unless ``allow_nonfinite``), a ``frame_id`` sequence
            not of length n, bad times, or a closed writer.

        """
        self._check_open()
        t_ns = np.atleast_1d(_times(t_ns, np.size(t_ns), 't_ns'))
        n = len(t_ns)
        log = t_ns if log_time_ns is None else _times(log_time_ns, n, 'log_time_ns')
        pub = log if publish_time_ns is None else _times(publish_time_ns, n, 'publish_time_ns')
        if not self.allow_nonfinite:
            for field_name, arr in values.items():
                bad = ~np.isfinite(np.asarray(arr, dtype=np.float64))
                if bad.any():
                    rows = np.flatnonzero(bad.reshape(len(bad), -1).any(axis=1))
                    raise ValueError(
                        f'{topic}: {field_name} holds {len(rows)} message(s) with NaN or inf '
                        f'(first: message {int(rows[0])}); a bag holds finite values '
                        '(BagWriter(..., allow_nonfinite=True) writes them anyway)')
        cid = self.channel(topic, type_name)
        seq = self._next_sequence(cid, n)
        frames = [frame_id] if isinstance(frame_id, str) else list(frame_id)
        if len(frames) == 1:
            rows = cdr.encode_records(type_name, frames[0], t_ns, values, cid, seq, log, pub)
            self._add(cid, log, rows=rows)
            return
        if len(frames) != n:
            raise ValueError(f'frame_id must be one str or {n} of them')
        frames = np.asarray(frames, dtype=object)
        for name in dict.fromkeys(frames):
            m = frames == name
            rows = cdr.encode_records(type_name, name, t_ns[m],
                                      {k: v[m] for k, v in values.items()},
                                      cid, seq[m], log[m], pub[m])
            self._add(cid, log[m], rows=rows)

    def write_pose(self, topic: str, t_ns: ArrayLike, position: ArrayLike,
                   orientation: ArrayLike | None = None, frame_id: str | Sequence[str] = 'tissue',
                   log_time_ns: ArrayLike | None = None,
                   publish_time_ns: ArrayLike | None = None) -> None:
        """
        Write n ``geometry_msgs/msg/PoseStamped``: position (n, 3) m, orientation (n, 4).

        Parameters
        ----------
        topic : str
            Topic name.
        t_ns : array_like
            (n,) ``header.stamp``, ns.
        position : array_like
            (n, 3) or (3,) positions, m.
        orientation : array_like, optional
            (n, 4) or (4,) quaternions, xyzw (default: identity).
        frame_id : str or sequence of str, default 'tissue'
            One str for all messages, or n of them.
        log_time_ns, publish_time_ns : array_like, optional
            As for :meth:`write_stamped`.

        """
        n = np.size(t_ns)
        self.write_stamped(POSE_STAMPED, topic, t_ns, {
            'position': _vectors(position, n, 3, 'position'),
            'orientation': _vectors(orientation, n, 4, 'orientation', (0.0, 0.0, 0.0, 1.0))},
            frame_id, log_time_ns, publish_time_ns)

    def write_twist(self, topic: str, t_ns: ArrayLike, linear: ArrayLike,
                    angular: ArrayLike | None = None, frame_id: str | Sequence[str] = 'tissue',
                    log_time_ns: ArrayLike | None = None,
                    publish_time_ns: ArrayLike | None = None) -> None:
        """
        Write n ``geometry_msgs/msg/TwistStamped``: linear (n, 3) m/s, angular (n, 3) rad/s.

        Parameters
        ----------
        topic : str
            Topic name.
        t_ns : array_like
            (n,) ``header.stamp``, ns.
        linear : array_like
            (n, 3) or (3,) linear velocities, m/s.
        angular : array_like, optional
            (n, 3) or (3,) angular velocities, rad/s (default: zero).
        frame_id : str or sequence of str, default 'tissue'
            One str for all messages, or n of them.
        log_time_ns, publish_time_ns : array_like, optional
            As for :meth:`write_stamped`.

        """
        n = np.size(t_ns)
        self.write_stamped(TWIST_STAMPED, topic, t_ns, {
            'linear': _vectors(linear, n, 3, 'linear'),
            'angular': _vectors(angular, n, 3, 'angular', (0.0, 0.0, 0.0))},
            frame_id, log_time_ns, publish_time_ns)

    def write_wrench(self, topic: str, t_ns: ArrayLike, force: ArrayLike,
                     torque: ArrayLike | None = None, frame_id: str | Sequence[str] = 'tissue',
                     log_time_ns: ArrayLike | None = None,
                     publish_time_ns: ArrayLike | None = None) -> None:
        """
        Write n ``geometry_msgs/msg/WrenchStamped``: force (n, 3) N, torque (n, 3) N·m.

        Parameters
        ----------
        topic : str
            Topic name.
        t_ns : array_like
            (n,) ``header.stamp``, ns.
        force : array_like
            (n, 3) or (3,) forces, N.
        torque : array_like, optional
            (n, 3) or (3,) torques, N·m (default: zero).
        frame_id : str or sequence of str, default 'tissue'
            One str for all messages, or n of them.
        log_time_ns, publish_time_ns : array_like, optional
            As for :meth:`write_stamped`.

        """
        n = np.size(t_ns)
        self.write_stamped(WRENCH_STAMPED, topic, t_ns, {
            'force': _vectors(force, n, 3, 'force'),
            'torque': _vectors(torque, n, 3, 'torque', (0.0, 0.0, 0.0))},
            frame_id, log_time_ns, publish_time_ns)

    def write_serialized(self, topic: str, type_name: str, definition: str | None,
                         log_time_ns: ArrayLike, payloads: Sequence[bytes] | np.ndarray,
                         publish_time_ns: ArrayLike | None = None) -> None:
        """
        Write already CDR-encoded messages (each with its 4-byte encapsulation header).

        Parameters
        ----------
        topic : str
            Topic name.
        type_name : str
            ``pkg/msg/Type``.
        definition : str or None
            ``ros2msg`` schema text (dependencies concatenated); None for a known type or a
            registered topic.
        log_time_ns : array_like
            (n,) MCAP log times, ns.
        payloads : sequence of bytes or numpy.ndarray
            A sequence of n ``bytes``, or an (n, size) uint8 array.
        publish_time_ns : array_like, optional
            (n,) MCAP publish times, ns (default the log times).

        """
        self._check_open()
        cid = self.channel(topic, type_name, definition)
        n = len(payloads)
        log = _times(log_time_ns, n, 'log_time_ns')
        pub = log if publish_time_ns is None else _times(publish_time_ns, n, 'publish_time_ns')
        seq = self._next_sequence(cid, n)
        if isinstance(payloads, np.ndarray) and payloads.ndim == 2:
            size = payloads.shape[1]
            dt = np.dtype({'names': ['opcode', 'length', 'channel', 'sequence', 'log', 'pub',
                                     'data'],
                           'formats': ['u1', '<u8', '<u2', '<u4', '<u8', '<u8',
                                       ('u1', (size,))],
                           'offsets': [0, 1, 9, 11, 15, 23, 31],
                           'itemsize': 31 + size})
            rec = np.zeros(n, dtype=dt)
            rec['opcode'] = mcapfmt.MESSAGE
            rec['length'] = 22 + size
            rec['channel'] = cid
            rec['sequence'] = seq
            rec['log'] = log
            rec['pub'] = pub
            rec['data'] = payloads
            self._add(cid, log, rows=rec.view(np.uint8).reshape(n, dt.itemsize))
            return
        import struct
        head = struct.Struct('<BQHIQQ')
        records = [head.pack(mcapfmt.MESSAGE, 22 + len(p), cid, int(s), int(lt), int(pt))
                   + bytes(p) for p, s, lt, pt in zip(payloads, seq, log, pub)]
        self._add(cid, log, records=records)

    def write_dicts(self, topic: str, type_name: str, definition: str, log_time_ns: ArrayLike,
                    messages: Iterable[dict], publish_time_ns: ArrayLike | None = None) -> None:
        """
        Encode messages given as dicts with mcap-ros2-support's generic CDR encoder and write them.

        Meant for low-rate typed messages (phases, events); use the ``write_*`` methods for the
        high-rate geometry topics.

        Parameters
        ----------
        topic : str
            Topic name.
        type_name : str
            ``pkg/msg/Type``.
        definition : str
            ``ros2msg`` schema text (dependencies concatenated).
        log_time_ns : array_like
            (n,) MCAP log times, ns.
        messages : iterable of dict
            The n messages, fields by name.
        publish_time_ns : array_like, optional
            (n,) MCAP publish times, ns (default the log times).

        """
        from mcap_ros2._dynamic import serialize_dynamic
        encoders = serialize_dynamic(type_name, definition)
        encode = encoders[type_name]
        self.write_serialized(topic, type_name, definition, log_time_ns,
                              [encode(m) for m in messages], publish_time_ns)

    # -- metadata ------------------------------------------------------------------------------

    def write_metadata(self, name: str, mapping: Mapping[object, object]) -> None:
        """
        Write an MCAP metadata record (str -> str).

        Parameters
        ----------
        name : str
            The record's name.
        mapping : mapping
            Its entries; keys and values are written as ``str``.

        """
        self._check_open()
        mapping = {str(k): str(v) for k, v in mapping.items()}
        rec = mcapfmt.build_metadata(name, mapping)
        self._metadata_indexes.append((self._pos, len(rec), name))
        self._write(rec)

    def write_setup(self, frame: str, entry_point: ArrayLike | None = None,
                    axis: ArrayLike | None = None) -> None:
        """
        Write the ``tissue_force_setup`` record: frame, entry point (m) and insertion axis.

        The axis is stored normalised to unit length. A field given as ``None`` is left out
        (readers then estimate it).

        Parameters
        ----------
        frame : str
            The frame the poses are given in.
        entry_point : array_like, optional
            Three numbers, m: where the tool meets the tissue surface.
        axis : array_like, optional
            Three numbers: the insertion direction (any non-zero length).

        Raises
        ------
        ValueError
            If ``entry_point`` is not three finite numbers or ``axis`` not a finite non-zero
            vector of three numbers.

        """
        record = {'frame': str(frame)}
        if entry_point is not None:
            entry = np.asarray(entry_point, dtype=np.float64).reshape(-1)
            if entry.shape != (3,) or not np.all(np.isfinite(entry)):
                raise ValueError('entry_point must be three finite numbers')
            record['entry_point'] = format_vector(entry)
        if axis is not None:
            u = np.asarray(axis, dtype=np.float64).reshape(-1)
            norm = float(np.linalg.norm(u)) if u.shape == (3,) else 0.0
            if not np.isfinite(norm) or norm == 0.0:
                raise ValueError('axis must be a finite non-zero vector of three numbers')
            record['axis'] = format_vector(u / norm)
        self.write_metadata(SETUP_RECORD, record)

    # -- chunks --------------------------------------------------------------------------------

    def flush(self) -> None:
        """Write every buffered message as chunks (log-time order within this flush)."""
        self._check_open()
        if not self._pending:
            return
        pending, self._pending, self._pending_bytes = self._pending, [], 0
        lens, bids, rids, logs, cids = [], [], [], [], []
        for b, (cid, log, rows, records) in enumerate(pending):
            n = len(log)
            if rows is not None:
                lens.append(np.full(n, rows.shape[1], dtype=np.int64))
            else:
                lens.append(np.fromiter((len(r) for r in records), dtype=np.int64, count=n))
            bids.append(np.full(n, b, dtype=np.int32))
            rids.append(np.arange(n, dtype=np.int64))
            logs.append(log)
            cids.append(np.full(n, cid, dtype=np.int32))
        log = np.concatenate(logs)
        order = np.argsort(log, kind='stable')
        log = log[order]
        lens = np.concatenate(lens)[order]
        bids = np.concatenate(bids)[order]
        rids = np.concatenate(rids)[order]
        cids = np.concatenate(cids)[order]
        ends = np.cumsum(lens)
        starts = ends - lens
        which = starts // self.chunk_size
        cuts = np.concatenate([[0], np.flatnonzero(np.diff(which)) + 1, [len(log)]])
        for i0, i1 in zip(cuts[:-1], cuts[1:]):
            self._write_chunk(pending, log[i0:i1], starts[i0:i1] - starts[i0],
                              int(ends[i1 - 1] - starts[i0]), bids[i0:i1], rids[i0:i1],
                              cids[i0:i1])

    def _write_chunk(self, pending, log, dst, size, bids, rids, cids):
        buf = np.empty(size, dtype=np.uint8)
        for b in np.unique(bids):
            m = bids == b
            rows, records = pending[b][2], pending[b][3]
            if rows is not None:
                width = rows.shape[1]
                buf[dst[m][:, None] + np.arange(width)] = rows[rids[m]]
            else:
                for d, r in zip(dst[m], rids[m]):
                    rec = records[r]
                    buf[d:d + len(rec)] = np.frombuffer(rec, dtype=np.uint8)
        data = buf.tobytes()
        crc = zlib.crc32(data)
        packed = self._compress(data)
        t0, t1 = int(log.min()), int(log.max())
        chunk = mcapfmt.build_chunk(t0, t1, size, crc, self.compression, packed)
        chunk_offset = self._pos
        self._write(chunk)
        mi_offsets = {}
        mi_start = self._pos
        for c in np.unique(cids):
            m = cids == c
            entries = np.empty((int(m.sum()), 2), dtype='<u8')
            entries[:, 0] = log[m]
            entries[:, 1] = dst[m]
            body = entries.tobytes()
            mi_offsets[int(c)] = self._pos
            self._write(mcapfmt.record(
                mcapfmt.MESSAGE_INDEX,
                int(c).to_bytes(2, 'little') + len(body).to_bytes(4, 'little') + body))
        self._chunk_indexes.append(mcapfmt.ChunkIndex(
            t0, t1, chunk_offset, len(chunk), mi_offsets, self._pos - mi_start,
            self.compression, len(packed), size))

    # -- finish --------------------------------------------------------------------------------

    def close(self) -> None:
        """
        Flush, write data end, summary, footer and closing magic, rename into ``path``.

        Idempotent. On an error the temporary file is removed and ``path`` is left as it was.
        """
        if self._closed:
            return
        done = False
        try:
            self.flush()
            self._write(mcapfmt.build_data_end(self._crc))
            summary_start = self._pos
            groups = []
            body = b''

            def group(opcode, records):
                nonlocal body
                if records:
                    groups.append((opcode, summary_start + len(body), len(b''.join(records))))
                    body += b''.join(records)

            group(mcapfmt.SCHEMA, [mcapfmt.build_schema(s) for s in self._schemas.values()])
            group(mcapfmt.CHANNEL, [mcapfmt.build_channel(c) for c in self._channels.values()])
            stats = mcapfmt.Statistics(
                sum(self._counts.values()), len(self._schemas), len(self._channels), 0,
                len(self._metadata_indexes), len(self._chunk_indexes), self._t0 or 0,
                self._t1 or 0, {c: n for c, n in self._counts.items() if n})
            group(mcapfmt.STATISTICS, [mcapfmt.build_statistics(stats)])
            group(mcapfmt.CHUNK_INDEX,
                  [mcapfmt.build_chunk_index(ci) for ci in self._chunk_indexes])
            group(mcapfmt.METADATA_INDEX,
                  [mcapfmt.build_metadata_index(*m) for m in self._metadata_indexes])
            offsets_start = summary_start + len(body)
            body += b''.join(mcapfmt.build_summary_offset(*g) for g in groups)
            head = mcapfmt.footer_head(summary_start, offsets_start)
            summary_crc = zlib.crc32(head, zlib.crc32(body))
            self._file.write(body + head + summary_crc.to_bytes(4, 'little') + mcapfmt.MAGIC)
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()
            commit(self._tmp, self.path)
            done = True
        finally:
            self._closed = True
            self._file.close()
            if not done:
                discard(self._tmp)
