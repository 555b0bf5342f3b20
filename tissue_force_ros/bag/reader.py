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
Read MCAP bags into numpy arrays, fast, and say exactly where a damaged file is damaged.

:func:`read_bag` parses the MCAP record stream itself (no per-message Python on the fast path):
it takes the chunk indexes from the summary, decompresses each chunk that holds a chosen topic
(zstd, lz4 or none), checks its CRC, takes the message offsets from the chunk's message indexes
and decodes the fixed-layout stamped geometry messages of a whole chunk at once through numpy
structured dtypes (see :mod:`.cdr`). Other message types are decoded one by one with
``mcap_ros2``'s generic CDR decoder.

Strict mode (default) raises :class:`BagError` on any damage: bad magic, a missing footer
(truncated file), summary or chunk CRC mismatches, undecodable chunks, inconsistent indexes,
malformed messages. ``recover=True`` works like ``ros2 bag reindex``: it ignores the indexes,
scans the records linearly, resynchronises after damage, and keeps every message of every chunk
whose CRC (or, for unchecked chunks, structure) is intact; what was skipped is listed in
:attr:`BagData.damage`.
"""

import mmap
import os
from pathlib import Path
import re
import zlib

import numpy as np

from . import cdr, mcapfmt as fmt
from .compression import Decompressor
from .errors import BagError
from .msgdefs import normalize_type
from .writer import SETUP_RECORD

#: types decoded vectorised
GEOMETRY_TYPES = frozenset(cdr.LAYOUTS)

#: pieces with fewer messages are decoded together (numpy's per-call overhead dominates)
_BATCH_MESSAGES = 2048

_SUMMARY_OPS = frozenset((fmt.SCHEMA, fmt.CHANNEL, fmt.STATISTICS, fmt.CHUNK_INDEX,
                          fmt.ATTACHMENT_INDEX, fmt.METADATA_INDEX, fmt.SUMMARY_OFFSET))


class TopicInfo:
    """What a bag holds on one topic: type, count, encodings."""

    __slots__ = ('name', 'type', 'schema_name', 'message_encoding', 'count')

    def __init__(self, name, type_name, schema_name, message_encoding, count):
        self.name = name
        self.type = type_name
        self.schema_name = schema_name
        self.message_encoding = message_encoding
        self.count = count

    def __repr__(self):
        """Return a short description."""
        return f'TopicInfo({self.name!r}, {self.type!r}, count={self.count})'


class TopicData:
    """
    The decoded messages of one topic, as numpy arrays in log-time order.

    :ivar name: topic name
    :ivar type: ``pkg/msg/Type``
    :ivar log_time: (n,) int64 ns, MCAP log time
    :ivar publish_time: (n,) int64 ns
    :ivar stamp_ns: (n,) int64 ns, ``header.stamp`` (geometry types; zeros without a header)
    :ivar stamp: (n,) float64 s, ``header.stamp``
    :ivar frame_id: (n,) str array, ``header.frame_id``
    :ivar offset: (n,) int64, byte offset in the file of the chunk (or record) holding the message
    :ivar fields: dict of (n, k) float64 arrays: ``position``/``orientation`` (xyzw),
        ``linear``/``angular`` or ``force``/``torque``; also reachable as attributes
    :ivar messages: decoded message objects (``mcap_ros2``) for non-geometry types, else None
    """

    def __init__(self, name, type_name, log_time, publish_time, stamp_ns, frame_id, offset,
                 fields, messages=None, sec=None, nanosec=None):
        self.name = name
        self.type = type_name
        self.log_time = log_time
        self.publish_time = publish_time
        self.stamp_ns = stamp_ns
        if sec is not None:
            self.stamp = sec.astype(np.float64) + nanosec.astype(np.float64) * 1e-9
        else:
            self.stamp = stamp_ns.astype(np.float64) * 1e-9
        self.frame_id = frame_id
        self.offset = offset
        self.fields = fields
        self.messages = messages

    def __len__(self):
        """Return the number of messages."""
        return len(self.log_time)

    def __getattr__(self, name):
        """Return a field array (``force``, ``position``, ...)."""
        fields = self.__dict__.get('fields') or {}
        if name in fields:
            return fields[name]
        raise AttributeError(f'topic {self.__dict__.get("name")} has no field {name!r}')

    def __repr__(self):
        """Return a short description."""
        return f'TopicData({self.name!r}, {self.type!r}, n={len(self)})'


class BagData:
    """
    The result of :func:`read_bag`.

    :ivar path: the bag (file or rosbag2 folder)
    :ivar files: the MCAP files read
    :ivar profile: MCAP profile of the first file (``ros2``)
    :ivar library: writer library of the first file
    :ivar topics: dict topic -> :class:`TopicInfo` for every topic in the bag
    :ivar data: dict topic -> :class:`TopicData` for the topics read
    :ivar metadata: dict name -> dict of every MCAP metadata record
    :ivar start_ns: first log time (ns), or None for an empty bag
    :ivar end_ns: last log time (ns), or None
    :ivar damage: list of ``(file, byte offset, what)`` skipped in recover mode
    """

    def __init__(self, path):
        self.path = str(path)
        self.files = []
        self.profile = None
        self.library = None
        self.topics = {}
        self.data = {}
        self.metadata = {}
        self.start_ns = None
        self.end_ns = None
        self.damage = []

    def __getitem__(self, topic):
        """Return the :class:`TopicData` of ``topic``."""
        try:
            return self.data[topic]
        except KeyError:
            raise BagError(f'topic {topic} was not read; read topics: '
                           f'{sorted(self.data) or "none"}', self.path, topic) from None

    def __contains__(self, topic):
        """Tell whether ``topic`` was read."""
        return topic in self.data

    @property
    def message_count(self):
        """Return the number of messages in the bag (all topics)."""
        return sum(t.count for t in self.topics.values())

    @property
    def duration_s(self):
        """Return last minus first log time, in s (0 for an empty bag)."""
        if self.start_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) * 1e-9

    @property
    def setup(self):
        """Return the ``tissue_force_setup`` metadata record (dict of str), or None."""
        return self.metadata.get(SETUP_RECORD)

    def topics_of_type(self, type_name):
        """Return the names of the topics of ``type_name`` (``pkg/msg/Type``)."""
        return sorted(n for n, t in self.topics.items() if t.type == type_name)


# ---------------------------------------------------------------------------------------------
# helpers


def _window(buf, width):
    """Return a read-only (len(buf) - width + 1, width) sliding view of ``buf``."""
    n = max(len(buf) - width + 1, 0)
    return np.lib.stride_tricks.as_strided(buf, shape=(n, width), strides=(1, 1),
                                           writeable=False)


def _rows(buf, offs, width):
    """Copy ``width`` bytes at each offset into an (m, width) uint8 array."""
    return _window(buf, width)[offs]


def _stride(offs):
    """Return the common step of evenly spaced offsets, or 0."""
    if len(offs) < 2:
        return 0
    step = int(offs[1] - offs[0])
    if step > 0 and int(offs[-1] - offs[0]) == step * (len(offs) - 1) and np.all(
            np.diff(offs) == step):
        return step
    return 0


def _gather(buf, offs, nbytes, dtype):
    """Read one integer of ``nbytes`` (``dtype``, e.g. ``'<u8'``) at each offset."""
    if len(offs) == 0:
        return np.zeros(0, dtype=dtype)
    step = _stride(offs)
    if step >= nbytes:
        return np.ndarray(len(offs), dtype=dtype, buffer=buf, offset=int(offs[0]),
                          strides=(step,)).copy()
    return _rows(buf, offs, nbytes).view(dtype).ravel()


class _Damage(Exception):
    def __init__(self, reason, offset, topic=None):
        super().__init__(reason)
        self.reason = reason
        self.offset = offset
        self.topic = topic


def _natural_key(p):
    return [int(s) if s.isdigit() else s for s in re.split(r'(\d+)', p.name)]


def bag_files(path):
    """
    Return the MCAP files of a bag: the file itself, or the parts of a rosbag2 folder.

    A folder's parts come from its ``metadata.yaml`` (``relative_file_paths``) when it has one,
    else from its ``*.mcap`` files in natural order.
    """
    p = Path(path)
    if not p.exists():
        raise BagError('no such file or folder', p)
    if p.is_file():
        return [p]
    meta = p / 'metadata.yaml'
    files = []
    if meta.is_file():
        import yaml
        try:
            info = yaml.safe_load(meta.read_text()) or {}
            rel = info.get('rosbag2_bagfile_information', {}).get('relative_file_paths') or []
        except (yaml.YAMLError, AttributeError) as exc:
            raise BagError(f'metadata.yaml does not parse: {exc}', p) from None
        files = [p / r for r in rel if (p / r).suffix == '.mcap']
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise BagError(f'metadata.yaml lists missing files: {", ".join(missing)}', p)
    if not files:
        files = sorted(p.glob('*.mcap'), key=_natural_key)
    if not files:
        raise BagError('folder holds no .mcap file', p)
    return files


# ---------------------------------------------------------------------------------------------
# one file


class _File:
    """Parse one MCAP file; collects channels, counts, metadata and message offsets."""

    def __init__(self, path, recover):
        self.path = str(path)
        self.recover = recover
        self.damage = []
        self.schemas = {}
        self.channels = {}
        self.metadata = {}
        self.counts = {}
        self.stats = None
        self.profile = None
        self.library = None
        self.parts = {}      # topic -> decoded parts
        self.stash = {}      # channel id -> [(buf, offsets, location)] of not yet known channels
        self.select = None
        self.factory = None
        self._selected = {}
        self._batch = {}
        self.t_range = None
        self.chunked = False
        self.chunks_read = 0
        self._decompress = Decompressor()
        size = os.path.getsize(self.path)
        self.size = size
        if size == 0:
            raise BagError('empty file (0 bytes), not an MCAP bag', self.path, offset=0)
        with open(self.path, 'rb') as f:
            self.mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        self.mv = memoryview(self.mm)
        self.arr = np.frombuffer(self.mm, dtype=np.uint8)

    def close(self):
        self.arr = None
        self.stash = {}
        self.mv.release()
        try:
            self.mm.close()
        except BufferError:
            pass  # a caller still holds a view; the map closes when it is collected

    # -- errors --------------------------------------------------------------------------------

    def _fail(self, reason, offset, topic=None):
        if self.recover:
            self.damage.append((self.path, offset, reason if topic is None
                                else f'{reason} (topics {topic})'))
            return
        raise BagError(reason, self.path, topic, offset)

    def _topics_of(self, cids):
        names = sorted({self.channels[c].topic for c in cids if c in self.channels})
        return ', '.join(names) if names else None

    # -- records -------------------------------------------------------------------------------

    def _add_schema(self, s, offset):
        old = self.schemas.get(s.id)
        if old is not None and old.key() != s.key():
            raise _Damage(f'schema {s.id} is defined twice with different content', offset)
        self.schemas[s.id] = s

    def _add_channel(self, c, offset):
        old = self.channels.get(c.id)
        if old is not None and old.key() != c.key():
            raise _Damage(f'channel {c.id} is defined twice with different content', offset)
        self.channels[c.id] = c

    def _header(self):
        mm = self.mm
        if self.size < 8 or mm[:8] != fmt.MAGIC:
            raise _Damage('not an MCAP file: the 8-byte magic at the start is missing', 0)
        op, a, b = fmt.record_at(mm, 8, self.size)
        if op != fmt.HEADER:
            raise _Damage(f'expected the header record, found opcode 0x{op:02x}', 8)
        self.profile, self.library = fmt.parse_header(mm, a, b)
        return b

    def _footer(self):
        """Return (summary_start, summary_offset_start, summary_crc, footer position) or None."""
        size, mm = self.size, self.mm
        pos = size - 8 - fmt.FOOTER_SIZE
        if pos < 8 or mm[size - 8:] != fmt.MAGIC:
            return None
        if mm[pos] != fmt.FOOTER or int.from_bytes(mm[pos + 1:pos + 9], 'little') != 20:
            return None
        return fmt.parse_footer(mm, pos + 9, pos + 29) + (pos,)

    def _summary(self, summary_start, summary_crc, footer_pos):
        """Parse the summary section; raise _Damage if it is inconsistent."""
        mm = self.mm
        if not 8 < summary_start <= footer_pos:
            raise _Damage(f'footer points to a summary at byte {summary_start}, outside the '
                          'file', footer_pos)
        if summary_crc:
            crc = zlib.crc32(mm[summary_start:footer_pos + 1 + 8 + 16])
            if crc != summary_crc:
                raise _Damage('summary section CRC mismatch', summary_start)
        chunks, meta_idx = [], []
        stats = None
        schemas, channels = {}, {}
        pos = summary_start
        while pos < footer_pos:
            try:
                op, a, b = fmt.record_at(mm, pos, footer_pos)
                if op not in _SUMMARY_OPS:
                    raise _Damage(f'unexpected opcode 0x{op:02x} in the summary section', pos)
                if op == fmt.SCHEMA:
                    s = fmt.parse_schema(mm, a, b)
                    schemas[s.id] = s
                elif op == fmt.CHANNEL:
                    c = fmt.parse_channel(mm, a, b)
                    channels[c.id] = c
                elif op == fmt.STATISTICS:
                    stats = fmt.parse_statistics(mm, a, b)
                elif op == fmt.CHUNK_INDEX:
                    chunks.append(fmt.parse_chunk_index(mm, a, b))
                elif op == fmt.METADATA_INDEX:
                    meta_idx.append(fmt.parse_metadata_index(mm, a, b))
            except fmt.Malformed as exc:
                raise _Damage(f'summary section: {exc.reason}', exc.offset) from None
            pos = b
        return schemas, channels, stats, chunks, meta_idx

    def _data_end_crc(self, summary_start):
        """Return (data end position, data CRC) when a data end record precedes the summary."""
        pos = summary_start - 13
        if pos < 8 or self.mm[pos] != fmt.DATA_END:
            return None, 0
        if int.from_bytes(self.mm[pos + 1:pos + 9], 'little') != 4:
            return None, 0
        return pos, int.from_bytes(self.mm[pos + 9:pos + 13], 'little')

    # -- chunks --------------------------------------------------------------------------------

    def _load_chunk(self, pos, end):
        """
        Decompress and CRC-check the chunk record at ``pos``.

        :return: (uint8 array of the chunk's records, record end position)
        :raises _Damage: on any inconsistency
        """
        mm = self.mm
        try:
            op, a, b = fmt.record_at(mm, pos, end)
            if op != fmt.CHUNK:
                raise _Damage(f'expected a chunk record, found opcode 0x{op:02x}', pos)
            t0, t1, usize, crc, comp, ra, rb = fmt.parse_chunk_head(mm, a, b)
        except fmt.Malformed as exc:
            raise _Damage(f'chunk record: {exc.reason}', exc.offset) from None
        if usize > 1 << 40:
            raise _Damage(f'chunk claims {usize} uncompressed bytes', pos)
        try:
            data = self._decompress(comp, self.mv[ra:rb], usize)
        except ValueError as exc:
            raise _Damage(f'chunk does not decompress: {exc}', pos) from None
        if crc and zlib.crc32(data) != crc:
            raise _Damage('chunk CRC mismatch (damaged chunk)', pos)
        return np.frombuffer(data, dtype=np.uint8), b, (t0, t1, comp, usize, rb - ra)

    def _walk(self, buf, location):
        """Walk the records of a chunk (or of the data section); return {channel: offsets}."""
        data = buf.data if isinstance(buf, np.ndarray) else buf
        data = memoryview(data).cast('B')
        n = len(data)
        offs = {}
        pos = 0
        oplen = fmt._OPLEN.unpack_from
        u2 = fmt._U2.unpack_from
        while pos < n:
            if pos + 9 > n:
                raise _Damage(f'chunk records end inside a record head (record at byte {pos} '
                              'of the uncompressed chunk)', location)
            op, ln = oplen(data, pos)
            end = pos + 9 + ln
            if end > n:
                raise _Damage(f'record at byte {pos} of the uncompressed chunk runs past its '
                              'end', location)
            if op == fmt.MESSAGE:
                if ln < 22:
                    raise _Damage(f'message record at byte {pos} of the uncompressed chunk is '
                                  f'too short ({ln} bytes)', location)
                cid = u2(data, pos + 9)[0]
                lst = offs.get(cid)
                if lst is None:
                    offs[cid] = lst = []
                lst.append(pos)
            elif op == fmt.SCHEMA or op == fmt.CHANNEL:
                try:
                    if op == fmt.SCHEMA:
                        self._add_schema(fmt.parse_schema(data, pos + 9, end), location)
                    else:
                        self._add_channel(fmt.parse_channel(data, pos + 9, end), location)
                except fmt.Malformed as exc:
                    raise _Damage(f'record in chunk: {exc.reason}', location) from None
            elif op == 0 or 0x10 <= op < 0x80:
                raise _Damage(f'invalid opcode 0x{op:02x} at byte {pos} of the uncompressed '
                              'chunk', location)
            pos = end
        return {c: np.asarray(v, dtype=np.int64) for c, v in offs.items()}

    def _keep(self, cid, buf, offs, location):
        """Count messages; decode them now when their channel is known and chosen."""
        self.counts[cid] = self.counts.get(cid, 0) + len(offs)
        if cid not in self.channels:
            self.stash.setdefault(cid, []).append((buf, offs, location))
            return
        chosen = self._selected.get(cid)
        if chosen is None:
            chosen = self._selected[cid] = bool(self.select(self.channels[cid], self.schemas))
        if not chosen:
            return
        loc = offs if location is None else np.full(len(offs), location, np.int64)
        if len(offs) >= _BATCH_MESSAGES and cid not in self._batch:
            self._decode_piece(cid, buf, offs, loc)
            return
        # small pieces (small chunks): decode many at once, the per-call overhead dominates
        batch = self._batch.setdefault(cid, [])
        batch.append((buf, offs, loc))
        if sum(len(b[1]) for b in batch) >= _BATCH_MESSAGES:
            self._flush_batch(cid)

    def _flush_batch(self, cid):
        batch = self._batch.pop(cid, None)
        if not batch:
            return
        if len(batch) == 1:
            self._decode_piece(cid, *batch[0])
            return
        bufs, offs, base = [], [], 0
        for buf, o, _ in batch:
            lo = int(o[0])
            hi = int(o[-1]) + 9 + int(_gather(buf, o[-1:] + 1, 8, '<u8')[0])
            bufs.append(buf[lo:hi])
            offs.append(o - lo + base)
            base += hi - lo
        self._decode_piece(cid, np.concatenate(bufs), np.concatenate(offs),
                           np.concatenate([b[2] for b in batch]))

    def finish(self):
        """Decode messages whose channel record came after them; drop orphans."""
        for cid in list(self._batch):
            self._flush_batch(cid)
        stash, self.stash = self.stash, {}
        for cid, pieces in stash.items():
            if cid not in self.channels:
                n = self.counts.pop(cid)
                self._fail(f'{n} messages of channel {cid} whose channel record was lost', None)
                continue
            self.counts[cid] -= sum(len(p[1]) for p in pieces)
            for piece in pieces:
                self._keep(cid, *piece)
            self._flush_batch(cid)

    def _decode_piece(self, cid, buf, offs, loc):
        if len(offs) == 0:
            return
        ch = self.channels[cid]
        schema = self.schemas.get(ch.schema_id)
        type_name = normalize_type(schema.name) if schema else ''
        parts = self.parts.setdefault(ch.topic, [])
        if type_name in GEOMETRY_TYPES and ch.message_encoding == 'cdr':
            out, frames, bad = _decode_geometry(type_name, buf, offs)
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                where = int(loc[i])
                reason = (f'{int(bad.sum())} {type_name} messages do not have the layout of '
                          f'their type (first at record byte {int(offs[i])} of the chunk)')
                if not self.recover:
                    raise BagError(reason, self.path, ch.topic, where)
                self.damage.append((self.path, where, f'{reason} (topic {ch.topic})'))
                keep = ~bad
                out = {k: v[keep] for k, v in out.items()}
                loc = loc[keep]
            fnames = np.asarray(frames, dtype=object) if frames else np.zeros(0, object)
            parts.append(('geometry', type_name, out, fnames, loc))
        else:
            if self.factory is None:
                from mcap_ros2.decoder import DecoderFactory
                self.factory = DecoderFactory()
            try:
                out, msgs = _decode_generic(ch, schema, buf, offs, self.factory)
            except _Damage as exc:
                raise BagError(exc.reason, self.path, ch.topic,
                               exc.offset if exc.offset is not None else int(loc[0])) from None
            parts.append(('generic', type_name, out, msgs, loc))

    # -- strict, indexed -----------------------------------------------------------------------

    def _message_index(self, pos, cid, limit):
        mm = self.mm
        try:
            op, a, b = fmt.record_at(mm, pos, limit)
            if op != fmt.MESSAGE_INDEX:
                raise fmt.Malformed(f'expected a message index, found opcode 0x{op:02x}', pos)
            c, p = fmt.u2(mm, a, b)
            ra, rb, p = fmt.prefixed_bytes(mm, p, b)
            if p != b or c != cid or (rb - ra) % 16:
                raise fmt.Malformed('message index record is inconsistent', pos)
        except fmt.Malformed as exc:
            raise _Damage(f'message index: {exc.reason}', exc.offset, self._topics_of([cid]))
        offs = self.arr[ra:rb].view('<u8').reshape(-1, 2)[:, 1].astype(np.int64)
        if len(offs) > 1 and not np.all(offs[1:] > offs[:-1]):
            offs = np.sort(offs)
        return offs

    def _check_offsets(self, buf, offs, cid, location):
        n = len(buf)
        bad = None
        if len(offs):
            if offs[0] < 0 or offs[-1] > n - 31 or np.any(np.diff(offs) <= 0):
                bad = 'offsets out of range or repeated'
            else:
                lens = _gather(buf, offs + 1, 8, '<u8').astype(np.int64)
                if np.any(buf[offs] != fmt.MESSAGE):
                    bad = 'an offset does not point to a message record'
                elif np.any(_gather(buf, offs + 9, 2, '<u2') != cid):
                    bad = 'an offset points to a message of another channel'
                elif np.any(lens < 22) or np.any(offs + 9 + lens > n):
                    bad = 'a message record runs past the end of the chunk'
        if bad:
            raise _Damage(f'message index of the chunk is inconsistent: {bad}', location,
                          self._topics_of([cid]))

    def read_indexed(self, select):
        """Strict read through the summary; return False when a linear scan is needed."""
        self.select = select
        try:
            end8 = self._header()
        except (fmt.Malformed, _Damage) as exc:
            raise BagError(getattr(exc, 'reason', str(exc)), self.path,
                           offset=getattr(exc, 'offset', 0)) from None
        footer = self._footer()
        if footer is None:
            raise BagError('no footer and closing magic at the end of the file: the file is '
                           'truncated or was not closed; read it with recover=True (like '
                           '`ros2 bag reindex`) to keep the intact messages',
                           self.path, offset=self.size)
        summary_start, _, summary_crc, footer_pos = footer
        if summary_start == 0:
            return False
        try:
            schemas, channels, stats, chunks, meta_idx = self._summary(
                summary_start, summary_crc, footer_pos)
        except _Damage as exc:
            raise BagError(exc.reason + '; read with recover=True to scan the data section',
                           self.path, offset=exc.offset) from None
        self.stats = stats
        for s in schemas.values():
            self.schemas[s.id] = s
        for c in channels.values():
            self.channels[c.id] = c
        data_end, data_crc = self._data_end_crc(summary_start)
        self.data_end = data_end if data_end is not None else summary_start
        needed = {c for ci in chunks for c in ci.message_index_offsets}
        if (not chunks and (stats is None or stats.message_count)) or (needed - set(channels)):
            return False
        if stats is not None and stats.metadata_count > len(meta_idx):
            return False
        if any(not ci.message_index_offsets for ci in chunks):
            return False
        selected = {c for c in channels if select(self.channels[c], self.schemas)}
        self.chunked = bool(chunks)
        for ci in sorted(chunks, key=lambda c: c.offset):
            self._note_time(ci.start_time, ci.end_time)
            wanted = sorted(selected & set(ci.message_index_offsets))
            topics = self._topics_of(ci.message_index_offsets)
            if not wanted:
                continue
            if not end8 <= ci.offset < self.data_end:
                raise BagError('chunk index points outside the data section', self.path,
                               topics, ci.offset)
            self.chunks_read += 1
            try:
                buf, b, (_, _, comp, usize, csize) = self._load_chunk(ci.offset, self.data_end)
                if (b - ci.offset != ci.length or comp != ci.compression
                        or usize != ci.uncompressed_size or csize != ci.compressed_size):
                    raise _Damage('chunk record and its chunk index disagree', ci.offset)
                for cid in wanted:
                    offs = self._message_index(ci.message_index_offsets[cid], cid,
                                               self.data_end)
                    self._check_offsets(buf, offs, cid, ci.offset)
                    self._keep(cid, buf, offs, ci.offset)
            except _Damage as exc:
                raise BagError(exc.reason + '; read with recover=True to keep the intact '
                               'chunks', self.path, exc.topic or topics, exc.offset) from None
        for offset, length, name in meta_idx:
            try:
                op, a, b = fmt.record_at(self.mm, offset, self.data_end)
                if op != fmt.METADATA or b - offset != length:
                    raise fmt.Malformed('metadata index does not point to a metadata record',
                                        offset)
                key, value = fmt.parse_metadata(self.mm, a, b)
                if key != name:
                    raise fmt.Malformed('metadata record name differs from its index', offset)
            except fmt.Malformed as exc:
                raise BagError(f'metadata record {name!r}: {exc.reason}', self.path,
                               offset=exc.offset) from None
            self.metadata[key] = value
        if stats is not None:
            for cid in selected:
                if self.counts.get(cid, 0) != stats.channel_message_counts.get(cid, 0):
                    return False  # messages outside chunks: scan
            for cid, n in stats.channel_message_counts.items():
                if cid not in selected:
                    self.counts[cid] = n
            self.t_range = (stats.start_time, stats.end_time) if stats.message_count else None
        else:
            for ci in chunks:
                for cid, pos in ci.message_index_offsets.items():
                    if cid in selected:
                        continue
                    try:
                        op, a, b = fmt.record_at(self.mm, pos, self.data_end)
                    except fmt.Malformed as exc:
                        raise BagError(f'message index: {exc.reason}', self.path,
                                       self._topics_of([cid]), exc.offset) from None
                    self.counts[cid] = self.counts.get(cid, 0) + max(0, (b - a - 6) // 16)
        if data_crc:
            if zlib.crc32(self.mv[:self.data_end]) != data_crc:
                where = ('the chunks read are intact, the damage is elsewhere in the data '
                         'section (metadata, schema, channel or index records, or a chunk not '
                         'read)' if self.chunks_read else 'no chunk was read to locate it')
                raise BagError(f'data section CRC mismatch: {where}; read with recover=True '
                               'to find and skip the damage', self.path, offset=8)
        return True

    def _note_time(self, t0, t1):
        if self.t_range is None:
            self.t_range = (t0, t1)
        else:
            self.t_range = (min(self.t_range[0], t0), max(self.t_range[1], t1))

    # -- linear scan (strict without summary, or recover) --------------------------------------

    def scan(self, select):
        """Read every record in order; in recover mode resynchronise after damage."""
        self.select = select
        self._selected = {}
        self._batch = {}
        self.parts = {}
        self.stash = {}
        self.counts = {}
        self.metadata = {}
        self.t_range = None
        mm, size = self.mm, self.size
        end = size
        pos = 8
        loose = {}
        try:
            pos = self._header()
        except (fmt.Malformed, _Damage) as exc:
            self._fail(getattr(exc, 'reason', str(exc)), getattr(exc, 'offset', 0))
            pos = self._resync(8, end) if size > 8 else None
        footer = self._footer() if self.recover else None
        if footer is not None and footer[0]:
            try:
                schemas, channels, stats, chunks, _ = self._summary(
                    footer[0], footer[2], footer[3])
                self.schemas.update(schemas)
                self.channels.update(channels)
                self.chunked = self.chunked or bool(chunks) or bool(stats and stats.chunk_count)
            except _Damage as exc:
                self._fail(exc.reason, exc.offset)
        elif self.recover and footer is None:
            self._fail('no footer and closing magic: file truncated or not closed', size)
        if not self.recover:
            footer = self._footer()
            if footer is not None:
                end = footer[3]
        last = None      # (position, {channel: offsets}, records) of the chunk just read
        while pos is not None and pos < end:
            try:
                op, a, b = fmt.record_at(mm, pos, end)
                if op == 0 or 0x10 <= op < 0x80:
                    raise _Damage(f'invalid opcode 0x{op:02x}', pos)
                if op == fmt.DATA_END:
                    if self.recover:
                        self._check_data_crc(pos, a, b)
                    break
                if op == fmt.FOOTER:
                    break
                if op == fmt.CHUNK:
                    self.chunked = True
                    last = None
                    buf, b, (t0, t1, _, _, _) = self._load_chunk(pos, end)
                    try:
                        offs = self._walk(buf, pos)
                    except _Damage as exc:
                        self._fail(exc.reason, exc.offset)
                        pos = self._resync(pos + 1, end)
                        continue
                    for cid, o in offs.items():
                        self._keep(cid, buf, o, pos)
                    if offs:
                        self._note_time(t0, t1)
                    last = (pos, offs, buf)
                elif op == fmt.MESSAGE_INDEX:
                    if self.recover and last is not None:
                        self._check_index(a, b, pos, last)
                elif op == fmt.MESSAGE:
                    if b - a < 22:
                        raise _Damage('message record too short', pos)
                    cid = int.from_bytes(mm[a:a + 2], 'little')
                    loose.setdefault(cid, []).append(pos)
                    lt = int.from_bytes(mm[a + 6:a + 14], 'little')
                    self._note_time(lt, lt)
                else:
                    self._record(op, a, b, pos)
                pos = b
            except fmt.Malformed as exc:
                self._fail(exc.reason, exc.offset)
                pos = self._resync(pos + 1, end)
                last = None
            except _Damage as exc:
                self._fail(exc.reason, exc.offset, exc.topic)
                pos = self._resync(pos + 1, end)
                last = None
        for cid, lst in loose.items():
            self._keep(cid, self.arr, np.asarray(lst, dtype=np.int64), None)

    def _check_index(self, a, b, pos, last):
        """
        Compare the message index record at ``pos`` with the chunk it follows (recover mode).

        The messages are read from the chunk whatever its index says; an index that disagrees
        with them is still damage (a strict read fails on it), so it is listed.
        """
        chunk_pos, offs, buf = last
        try:
            cid, p = fmt.u2(self.mm, a, b)
            ra, rb, p = fmt.prefixed_bytes(self.mm, p, b)
            if p != b or (rb - ra) % 16:
                raise fmt.Malformed('message index record is inconsistent', pos)
        except fmt.Malformed as exc:
            self._fail(f'message index of the chunk at byte {chunk_pos}: {exc.reason} '
                       '(its messages are intact and read from the chunk)', pos)
            return
        pairs = self.arr[ra:rb].view('<u8').reshape(-1, 2)
        mine = offs.get(cid, np.zeros(0, dtype=np.int64))
        same = len(pairs) == len(mine)
        if same and len(mine):
            order = np.argsort(pairs[:, 1], kind='stable')
            times = _gather(buf, mine + 15, 8, '<u8')
            same = (np.array_equal(pairs[order, 1].astype(np.int64), mine)
                    and np.array_equal(pairs[order, 0], times))
        if not same:
            self._fail(f'message index of the chunk at byte {chunk_pos} '
                       f'({self._topics_of([cid]) or f"channel {cid}"}) disagrees with the '
                       "chunk (its messages are intact and read from the chunk)", pos)

    def _check_data_crc(self, pos, a, b):
        """
        Check the data section CRC of the data end record at ``pos`` (recover mode).

        Only when nothing else was found damaged: the mismatch then lies outside every chunk's
        messages (header, schema, channel, metadata or message index records), where a strict
        read fails on it.
        """
        if self.damage or b - a != 4:
            return
        crc = int.from_bytes(self.mm[a:b], 'little')
        if crc and zlib.crc32(self.mv[:pos]) != crc:
            self._fail('data section CRC mismatch: the damage is outside the chunks, whose '
                       'messages are intact (in the header, a schema, channel, metadata or '
                       'message index record)', 8)

    def _record(self, op, a, b, pos):
        mm = self.mm
        if op == fmt.SCHEMA:
            self._add_schema(fmt.parse_schema(mm, a, b), pos)
        elif op == fmt.CHANNEL:
            self._add_channel(fmt.parse_channel(mm, a, b), pos)
        elif op == fmt.METADATA:
            name, value = fmt.parse_metadata(mm, a, b)
            self.metadata[name] = value
        elif op == fmt.HEADER:
            raise _Damage('a second header record', pos)

    def _plausible(self, pos, end):
        mm = self.mm
        try:
            op, a, b = fmt.record_at(mm, pos, end)
            if op == fmt.CHUNK:
                t0, t1, usize, crc, comp, ra, rb = fmt.parse_chunk_head(mm, a, b)
                return comp in fmt.COMPRESSIONS and t0 <= t1 and usize < 1 << 40
            if op == fmt.SCHEMA:
                fmt.parse_schema(mm, a, b)
            elif op == fmt.CHANNEL:
                fmt.parse_channel(mm, a, b)
            elif op == fmt.METADATA:
                fmt.parse_metadata(mm, a, b)
            elif op == fmt.MESSAGE:
                if self.chunked or b - a < 22:
                    return False
                if int.from_bytes(mm[a:a + 2], 'little') not in self.channels:
                    return False
            else:
                return False
            if b < end:
                op2, _, _ = fmt.record_at(mm, b, end)
                return op2 in fmt.KNOWN_OPCODES
            return True
        except (fmt.Malformed, _Damage):
            return False

    def _resync(self, start, end):
        """Return the position of the next plausible record after damage, or None."""
        arr = self.arr
        ops = np.array([fmt.CHUNK, fmt.SCHEMA, fmt.CHANNEL, fmt.METADATA, fmt.MESSAGE],
                       dtype=np.uint8)
        window = 1 << 22
        pos = start
        while pos < end - 9:
            stop = min(end, pos + window)
            seg = arr[pos:stop]
            cand = np.flatnonzero(np.isin(seg, ops)) + pos
            cand = cand[cand + 9 <= end]
            if len(cand):
                lens = _gather(arr, cand + 1, 8, '<u8')
                cand = cand[lens <= (end - cand - 9).astype(np.uint64)]
            for c in cand:
                if self._plausible(int(c), end):
                    self.damage.append((self.path, int(start) - 1,
                                        f'resynchronised at byte {int(c)}'))
                    return int(c)
            pos = stop
        return None


# ---------------------------------------------------------------------------------------------
# decoding


def _decode_geometry(type_name, buf, offs):
    """
    Decode stamped geometry messages at record offsets ``offs`` of ``buf``.

    :return: (dict of arrays, list of frame names, bad mask)
    """
    m = len(offs)
    head_len = cdr.RECORD_HEAD
    rec_len = _gather(buf, offs + 1, 8, '<u8').astype(np.int64)
    out = {'log_time': np.empty(m, np.int64), 'publish_time': np.empty(m, np.int64),
           'sec': np.empty(m, np.int64), 'nanosec': np.empty(m, np.int64),
           'frame': np.zeros(m, np.int32)}
    for name, k in cdr.LAYOUTS[type_name]:
        out[name] = np.empty((m, k), np.float64)
    bad = rec_len - 22 < 16
    frames = []
    ok = np.flatnonzero(~bad)
    if len(ok) == 0:
        return out, frames, bad
    head = _rows(buf, offs[ok] + head_len, 16)
    enc = head[:, 1].astype(np.int64)
    fl_le = head[:, 12:16].copy().view('<u4').ravel().astype(np.int64)
    fl_be = head[:, 12:16].copy().view('>u4').ravel().astype(np.int64)
    flen = np.where((enc & 1) == 1, fl_le, fl_be)
    key = ((enc | (head[:, 0].astype(np.int64) << 8)) << 48) | (np.minimum(flen, 1 << 23) << 24) \
        | np.minimum(rec_len[ok], (1 << 24) - 1)
    if np.all(key == key[0]):
        uniq, inv = key[:1], None
    else:
        uniq, inv = np.unique(key, return_inverse=True)
    frame_index = {}
    full = len(uniq) == 1 and len(ok) == m
    for g, kv in enumerate(uniq):
        idx = slice(None) if full else (ok if inv is None else ok[inv == g])
        e = int(kv >> 48)
        fl = int((kv >> 24) & ((1 << 24) - 1))
        rl = int(kv & ((1 << 24) - 1))
        if e not in cdr.ENCAPSULATIONS or fl < 1 or fl >= 1 << 23:
            bad[idx] = True
            continue
        order, align = cdr.ENCAPSULATIONS[e]
        expected = cdr.payload_size(type_name, fl - 1, align)
        if rl - 22 < expected:
            bad[idx] = True
            continue
        dt = cdr.message_dtype(type_name, fl - 1, order, align, record=True)
        o = offs[idx]
        step = _stride(o)
        if len(o) == 1 or step >= dt.itemsize:
            view = np.ndarray(len(o), dtype=dt, buffer=buf, offset=int(o[0]),
                              strides=(step or dt.itemsize,))
        else:
            view = _rows(buf, o, dt.itemsize).view(dt).ravel()
        out['log_time'][idx] = view['log_time']
        out['publish_time'][idx] = view['publish_time']
        out['sec'][idx] = view['sec']
        out['nanosec'][idx] = view['nanosec']
        for name, _ in cdr.LAYOUTS[type_name]:
            out[name][idx] = view[name]
        if fl > 1:
            fr = view['frame_id']
            first = fr[0]
            if np.all(fr == first):
                names, codes = [first], np.zeros(len(fr), np.int64)
            else:
                names, codes = np.unique(fr, return_inverse=True)
        else:
            names, codes = [b''], np.zeros(len(o), np.int64)
        remap = []
        for nm in names:
            s = bytes(nm).decode('utf-8', errors='replace')
            if s not in frame_index:
                frame_index[s] = len(frames)
                frames.append(s)
            remap.append(frame_index[s])
        if len(remap) == 1:
            out['frame'][idx] = remap[0]
        else:
            out['frame'][idx] = np.asarray(remap, np.int32)[codes]
    return out, frames, bad


def _decode_generic(channel, schema, buf, offs, factory):
    """Decode messages one by one with mcap_ros2; return (arrays, messages)."""
    from mcap.records import Schema as McapSchema
    if schema is None:
        raise _Damage(f'no schema for channel {channel.id}', None)
    try:
        decoder = factory.decoder_for(channel.message_encoding, McapSchema(
            id=schema.id, name=schema.name, encoding=schema.encoding, data=schema.data))
    except Exception as exc:  # noqa: B902 - the schema text comes from the file
        raise _Damage(f'schema {schema.name} does not parse: {exc}', None) from None
    if decoder is None:
        raise _Damage(f'no decoder for message encoding {channel.message_encoding!r} with '
                      f'schema encoding {schema.encoding!r}', None)
    m = len(offs)
    rec_len = _gather(buf, offs + 1, 8, '<u8').astype(np.int64)
    log = _gather(buf, offs + 15, 8, '<u8').astype(np.int64)
    pub = _gather(buf, offs + 23, 8, '<u8').astype(np.int64)
    msgs = []
    stamp = np.zeros(m, np.int64)
    frames = np.empty(m, dtype=object)
    raw = buf.data if isinstance(buf, np.ndarray) else buf
    for i in range(m):
        a = int(offs[i]) + cdr.RECORD_HEAD
        b = int(offs[i]) + 9 + int(rec_len[i])
        try:
            msg = decoder(bytes(raw[a:b]))
        except Exception as exc:  # noqa: B902 - any decode failure is a malformed message
            raise _Damage(f'message {i} does not decode: {exc}', int(offs[i])) from None
        msgs.append(msg)
        header = getattr(msg, 'header', None)
        st = getattr(header, 'stamp', None)
        if st is not None:
            stamp[i] = int(st.sec) * 1_000_000_000 + int(st.nanosec)
        frames[i] = str(getattr(header, 'frame_id', ''))
    return {'log_time': log, 'publish_time': pub, 'stamp_ns': stamp, 'frame_id': frames}, msgs


def _assemble(topic, parts):
    type_name = parts[0][1]
    if parts[0][0] == 'geometry':
        cat = {k: np.concatenate([p[2][k] for p in parts]) for k in parts[0][2] if k != 'frame'}
        names = list(dict.fromkeys(f for p in parts for f in p[3])) or ['']
        lookup = {f: i for i, f in enumerate(names)}
        codes = []
        for p in parts:
            remap = np.asarray([lookup[f] for f in p[3]] or [0], np.int32)
            codes.append(remap[p[2]['frame']])
        frames = np.concatenate(codes)
        loc = np.concatenate([p[4] for p in parts])
        order = None
        if len(cat['log_time']) > 1 and np.any(np.diff(cat['log_time']) < 0):
            order = np.argsort(cat['log_time'], kind='stable')
            cat = {k: v[order] for k, v in cat.items()}
            frames = frames[order]
            loc = loc[order]
        fields = {name: cat[name] for name, _ in cdr.LAYOUTS[type_name]}
        stamp_ns = cat['sec'] * 1_000_000_000 + cat['nanosec']
        frame_arr = np.asarray(names)[frames]
        return TopicData(topic, type_name, cat['log_time'], cat['publish_time'], stamp_ns,
                         frame_arr, loc, fields, sec=cat['sec'], nanosec=cat['nanosec'])
    cat = {k: np.concatenate([p[2][k] for p in parts]) for k in parts[0][2]}
    msgs = [m for p in parts for m in p[3]]
    loc = np.concatenate([p[4] for p in parts])
    order = np.argsort(cat['log_time'], kind='stable')
    cat = {k: v[order] for k, v in cat.items()}
    msgs = [msgs[i] for i in order]
    return TopicData(topic, type_name, cat['log_time'], cat['publish_time'], cat['stamp_ns'],
                     cat['frame_id'].astype(str), loc[order], {}, messages=msgs)


# ---------------------------------------------------------------------------------------------
# public


def read_bag(path, topics=None, recover=False):
    """
    Read a bag (an ``.mcap`` file or a rosbag2 folder of split ``.mcap`` parts) into arrays.

    :param path: ``.mcap`` file or rosbag2 folder
    :param topics: ``None`` reads every topic of a stamped geometry type (PoseStamped,
        TwistStamped, WrenchStamped); a list reads exactly those topics (other types through the
        generic decoder); ``[]`` reads only the summary (topics, counts, metadata)
    :param recover: ignore indexes, scan linearly and keep every intact message (see module doc)
    :return: :class:`BagData`
    :raises BagError: on damage (strict mode), on missing topics, or when nothing is readable
    """
    files = bag_files(path)
    if isinstance(topics, str):
        topics = [topics]
    want = None if topics is None else list(topics)

    def select(channel, schemas):
        if want is None:
            s = schemas.get(channel.schema_id)
            return (s is not None and normalize_type(s.name) in GEOMETRY_TYPES
                    and channel.message_encoding == 'cdr')
        return channel.topic in want

    result = BagData(path)
    parts = {}
    starts, ends = [], []
    for file in files:
        f = _File(file, recover)
        try:
            if recover or not f.read_indexed(select):
                f.scan(select)
            f.finish()
            for topic, p in f.parts.items():
                parts.setdefault(topic, []).extend(p)
            result.files.append(str(file))
            if result.profile is None:
                result.profile, result.library = f.profile, f.library
            result.damage.extend(f.damage)
            for name, value in f.metadata.items():
                result.metadata.setdefault(name, value)
            for cid, ch in f.channels.items():
                schema = f.schemas.get(ch.schema_id)
                sname = schema.name if schema else ''
                info = result.topics.get(ch.topic)
                if info is None:
                    result.topics[ch.topic] = TopicInfo(ch.topic, normalize_type(sname), sname,
                                                        ch.message_encoding, 0)
                    info = result.topics[ch.topic]
                info.count += f.counts.get(cid, 0)
            if f.t_range is not None:
                starts.append(f.t_range[0])
                ends.append(f.t_range[1])
        finally:
            f.close()
    if want:
        missing = [t for t in want if t not in result.topics]
        if missing:
            raise BagError(f'topic(s) {", ".join(missing)} not in the bag; it has: '
                           f'{", ".join(sorted(result.topics)) or "no topics"}', path,
                           missing[0])
    for topic, p in parts.items():
        if p:
            result.data[topic] = _assemble(topic, p)
    if result.data and all(len(d) for d in result.data.values()):
        starts += [int(d.log_time[0]) for d in result.data.values()]
        ends += [int(d.log_time[-1]) for d in result.data.values()]
    if starts:
        result.start_ns, result.end_ns = int(min(starts)), int(max(ends))
    if recover and not result.topics and result.damage:
        raise BagError('nothing could be recovered: ' + '; '.join(
            f'byte {o}: {r}' for _, o, r in result.damage[:3]), path)
    return result
