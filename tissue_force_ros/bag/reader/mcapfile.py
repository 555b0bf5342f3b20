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
One MCAP file as the reader parses it (:class:`McapFile`): records, chunks, messages kept.

What both ways of reading a file share: the memory map, the header, footer and summary
section, a chunk decompressed and CRC-checked, and the messages of each chosen channel handed
to the decoders (:mod:`.decode`) in batches. The strict indexed read (:mod:`.index`) and the
linear scan (:mod:`.recover`) add the walk through the file on top.
"""

import mmap
import os
import zlib

import numpy as np

from .damage import Damage
from .decode import decode_generic, decode_geometry, gather, GEOMETRY_TYPES
from .. import mcapfmt as fmt
from ..compression import Decompressor
from ..errors import BagError
from ..msgdefs import normalize_type

#: pieces with fewer messages are decoded together (numpy's per-call overhead dominates)
_BATCH_MESSAGES = 2048

_SUMMARY_OPS = frozenset((fmt.SCHEMA, fmt.CHANNEL, fmt.STATISTICS, fmt.CHUNK_INDEX,
                          fmt.ATTACHMENT_INDEX, fmt.METADATA_INDEX, fmt.SUMMARY_OFFSET))


class McapFile:
    """
    Parse one MCAP file; collect channels, counts, metadata and the decoded messages.

    :ivar path: the file
    :ivar recover: damage is listed in :attr:`damage` and skipped (else :class:`BagError`)
    :ivar damage: ``[(file, byte offset, what)]`` skipped in recover mode
    :ivar schemas: ``{id: schema record}``
    :ivar channels: ``{id: channel record}``
    :ivar metadata: ``{name: {key: value}}`` of the metadata records
    :ivar counts: ``{channel id: messages}``
    :ivar parts: ``{topic: [decoded piece]}`` for :func:`.decode.assemble`
    :ivar t_range: ``(first, last)`` log time, ns, or None
    """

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
        """Release the memory map (a view still held elsewhere keeps it until collected)."""
        self.arr = None
        self.stash = {}
        self.mv.release()
        try:
            self.mm.close()
        except BufferError:
            pass  # a caller still holds a view; the map closes when it is collected

    # -- errors ----------------------------------------------------------------------------------

    def _fail(self, reason, offset, topic=None):
        if self.recover:
            self.damage.append((self.path, offset, reason if topic is None
                                else f'{reason} (topics {topic})'))
            return
        raise BagError(reason, self.path, topic, offset)

    def _topics_of(self, cids):
        names = sorted({self.channels[c].topic for c in cids if c in self.channels})
        return ', '.join(names) if names else None

    # -- records ---------------------------------------------------------------------------------

    def _add_schema(self, s, offset):
        old = self.schemas.get(s.id)
        if old is not None and old.key() != s.key():
            raise Damage(f'schema {s.id} is defined twice with different content', offset)
        self.schemas[s.id] = s

    def _add_channel(self, c, offset):
        old = self.channels.get(c.id)
        if old is not None and old.key() != c.key():
            raise Damage(f'channel {c.id} is defined twice with different content', offset)
        self.channels[c.id] = c

    def _header(self):
        mm = self.mm
        if self.size < 8 or mm[:8] != fmt.MAGIC:
            raise Damage('not an MCAP file: the 8-byte magic at the start is missing', 0)
        op, a, b = fmt.record_at(mm, 8, self.size)
        if op != fmt.HEADER:
            raise Damage(f'expected the header record, found opcode 0x{op:02x}', 8)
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
        """Parse the summary section; raise Damage if it is inconsistent."""
        mm = self.mm
        if not 8 < summary_start <= footer_pos:
            raise Damage(f'footer points to a summary at byte {summary_start}, outside the '
                         'file', footer_pos)
        if summary_crc:
            crc = zlib.crc32(mm[summary_start:footer_pos + 1 + 8 + 16])
            if crc != summary_crc:
                raise Damage('summary section CRC mismatch', summary_start)
        chunks, meta_idx = [], []
        stats = None
        schemas, channels = {}, {}
        pos = summary_start
        while pos < footer_pos:
            try:
                op, a, b = fmt.record_at(mm, pos, footer_pos)
                if op not in _SUMMARY_OPS:
                    raise Damage(f'unexpected opcode 0x{op:02x} in the summary section', pos)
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
                raise Damage(f'summary section: {exc.reason}', exc.offset) from None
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

    # -- chunks ----------------------------------------------------------------------------------

    def _load_chunk(self, pos, end):
        """
        Decompress and CRC-check the chunk record at ``pos``.

        :return: (uint8 array of the chunk's records, record end position)
        :raises Damage: on any inconsistency
        """
        mm = self.mm
        try:
            op, a, b = fmt.record_at(mm, pos, end)
            if op != fmt.CHUNK:
                raise Damage(f'expected a chunk record, found opcode 0x{op:02x}', pos)
            t0, t1, usize, crc, comp, ra, rb = fmt.parse_chunk_head(mm, a, b)
        except fmt.Malformed as exc:
            raise Damage(f'chunk record: {exc.reason}', exc.offset) from None
        if usize > 1 << 40:
            raise Damage(f'chunk claims {usize} uncompressed bytes', pos)
        try:
            data = self._decompress(comp, self.mv[ra:rb], usize)
        except ValueError as exc:
            raise Damage(f'chunk does not decompress: {exc}', pos) from None
        if crc and zlib.crc32(data) != crc:
            raise Damage('chunk CRC mismatch (damaged chunk)', pos)
        return np.frombuffer(data, dtype=np.uint8), b, (t0, t1, comp, usize, rb - ra)

    def _note_time(self, t0, t1):
        if self.t_range is None:
            self.t_range = (t0, t1)
        else:
            self.t_range = (min(self.t_range[0], t0), max(self.t_range[1], t1))

    # -- messages --------------------------------------------------------------------------------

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
            hi = int(o[-1]) + 9 + int(gather(buf, o[-1:] + 1, 8, '<u8')[0])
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
            out, frames, bad = decode_geometry(type_name, buf, offs)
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
                out, msgs = decode_generic(ch, schema, buf, offs, self.factory)
            except Damage as exc:
                raise BagError(exc.reason, self.path, ch.topic,
                               exc.offset if exc.offset is not None else int(loc[0])) from None
            parts.append(('generic', type_name, out, msgs, loc))
