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
The strict read of an MCAP file through its summary (:class:`IndexedFile`).

The chunk indexes of the summary say where each chunk is and which channels it holds; each
chunk that holds a chosen topic is decompressed and CRC-checked, the message offsets come from
its message indexes and are checked against the chunk, and the metadata records come from the
metadata indexes. Any damage raises :class:`..errors.BagError`; a file whose summary cannot
serve (no summary, no chunk index, messages outside chunks) is left to the linear scan
(:mod:`.recover`).
"""

import zlib

import numpy as np

from .damage import Damage
from .decode import gather
from .mcapfile import McapFile
from .. import mcapfmt as fmt
from ..errors import BagError


class IndexedFile(McapFile):
    """An MCAP file read strictly through its summary (:meth:`read_indexed`)."""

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
            raise Damage(f'message index: {exc.reason}', exc.offset, self._topics_of([cid]))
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
                lens = gather(buf, offs + 1, 8, '<u8').astype(np.int64)
                if np.any(buf[offs] != fmt.MESSAGE):
                    bad = 'an offset does not point to a message record'
                elif np.any(gather(buf, offs + 9, 2, '<u2') != cid):
                    bad = 'an offset points to a message of another channel'
                elif np.any(lens < 22) or np.any(offs + 9 + lens > n):
                    bad = 'a message record runs past the end of the chunk'
        if bad:
            raise Damage(f'message index of the chunk is inconsistent: {bad}', location,
                         self._topics_of([cid]))

    def read_indexed(self, select):
        """Strict read through the summary; return False when a linear scan is needed."""
        self.select = select
        try:
            end8 = self._header()
        except (fmt.Malformed, Damage) as exc:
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
        except Damage as exc:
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
        self._read_chunks(chunks, selected, end8)
        self._read_metadata(meta_idx)
        if not self._count_unread(stats, chunks, selected):
            return False  # messages outside chunks: scan
        if data_crc:
            self._check_data_crc_strict(data_crc)
        return True

    def _read_chunks(self, chunks, selected, end8):
        """Decode the ``selected`` channels' messages of every chunk that holds one."""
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
                    raise Damage('chunk record and its chunk index disagree', ci.offset)
                for cid in wanted:
                    offs = self._message_index(ci.message_index_offsets[cid], cid,
                                               self.data_end)
                    self._check_offsets(buf, offs, cid, ci.offset)
                    self._keep(cid, buf, offs, ci.offset)
            except Damage as exc:
                raise BagError(exc.reason + '; read with recover=True to keep the intact '
                               'chunks', self.path, exc.topic or topics, exc.offset) from None

    def _read_metadata(self, meta_idx):
        """Read the metadata records the metadata indexes point to."""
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

    def _count_unread(self, stats, chunks, selected):
        """
        Count the messages of the channels not read, from the statistics or message indexes.

        :return: False when a chosen channel has messages outside the chunks (a scan is needed)
        """
        if stats is not None:
            for cid in selected:
                if self.counts.get(cid, 0) != stats.channel_message_counts.get(cid, 0):
                    return False
            for cid, n in stats.channel_message_counts.items():
                if cid not in selected:
                    self.counts[cid] = n
            self.t_range = (stats.start_time, stats.end_time) if stats.message_count else None
            return True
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
        return True

    def _check_data_crc_strict(self, data_crc):
        """Raise :class:`..errors.BagError` when the data section's CRC is not ``data_crc``."""
        if zlib.crc32(self.mv[:self.data_end]) != data_crc:
            where = ('the chunks read are intact, the damage is elsewhere in the data '
                     'section (metadata, schema, channel or index records, or a chunk not '
                     'read)' if self.chunks_read else 'no chunk was read to locate it')
            raise BagError(f'data section CRC mismatch: {where}; read with recover=True '
                           'to find and skip the damage', self.path, offset=8)
