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
The linear scan of an MCAP file, and recovery from damage (:class:`ScanningFile`).

Every record is read in order, as ``ros2 bag reindex`` does: the strict read of a file without
a usable summary, and ``recover=True``, which ignores the indexes, keeps every message of every
chunk whose CRC (or, unchecked, structure) is intact, lists what it skipped and resynchronises
on the next plausible record after damage.
"""

import zlib

import numpy as np

from .damage import Damage
from .decode import gather
from .mcapfile import McapFile
from .. import mcapfmt as fmt


class ScanningFile(McapFile):
    """An MCAP file read record by record (:meth:`scan`), recovering from damage."""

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
        except (fmt.Malformed, Damage) as exc:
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
            except Damage as exc:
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
                    raise Damage(f'invalid opcode 0x{op:02x}', pos)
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
                    except Damage as exc:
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
                        raise Damage('message record too short', pos)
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
            except Damage as exc:
                self._fail(exc.reason, exc.offset, exc.topic)
                pos = self._resync(pos + 1, end)
                last = None
        for cid, lst in loose.items():
            self._keep(cid, self.arr, np.asarray(lst, dtype=np.int64), None)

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
                raise Damage(f'chunk records end inside a record head (record at byte {pos} '
                             'of the uncompressed chunk)', location)
            op, ln = oplen(data, pos)
            end = pos + 9 + ln
            if end > n:
                raise Damage(f'record at byte {pos} of the uncompressed chunk runs past its '
                             'end', location)
            if op == fmt.MESSAGE:
                if ln < 22:
                    raise Damage(f'message record at byte {pos} of the uncompressed chunk is '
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
                    raise Damage(f'record in chunk: {exc.reason}', location) from None
            elif op == 0 or 0x10 <= op < 0x80:
                raise Damage(f'invalid opcode 0x{op:02x} at byte {pos} of the uncompressed '
                             'chunk', location)
            pos = end
        return {c: np.asarray(v, dtype=np.int64) for c, v in offs.items()}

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
            times = gather(buf, mine + 15, 8, '<u8')
            same = (np.array_equal(pairs[order, 1].astype(np.int64), mine)
                    and np.array_equal(pairs[order, 0], times))
        if not same:
            self._fail(f'message index of the chunk at byte {chunk_pos} '
                       f'({self._topics_of([cid]) or f"channel {cid}"}) disagrees with the '
                       'chunk (its messages are intact and read from the chunk)', pos)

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
            raise Damage('a second header record', pos)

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
        except (fmt.Malformed, Damage):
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
                lens = gather(arr, cand + 1, 8, '<u8')
                cand = cand[lens <= (end - cand - 9).astype(np.uint64)]
            for c in cand:
                if self._plausible(int(c), end):
                    self.damage.append((self.path, int(start) - 1,
                                        f'resynchronised at byte {int(c)}'))
                    return int(c)
            pos = stop
        return None
