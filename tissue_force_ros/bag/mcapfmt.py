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
MCAP record layer: opcodes, bounds-checked parsing of record contents, and record building.

Only what the bag layer needs, written against the MCAP specification
(https://mcap.dev/spec). Every parse function takes ``(data, start, end)`` where
``data[start:end]`` is the record content (after the opcode and the uint64 length) and raises
:class:`Malformed` with the byte offset of the first inconsistency.
"""

import struct

MAGIC = b'\x89MCAP0\r\n'

HEADER = 0x01
FOOTER = 0x02
SCHEMA = 0x03
CHANNEL = 0x04
MESSAGE = 0x05
CHUNK = 0x06
MESSAGE_INDEX = 0x07
CHUNK_INDEX = 0x08
ATTACHMENT = 0x09
ATTACHMENT_INDEX = 0x0A
STATISTICS = 0x0B
METADATA = 0x0C
METADATA_INDEX = 0x0D
SUMMARY_OFFSET = 0x0E
DATA_END = 0x0F

#: opcodes defined by the specification (0x80-0xFF are reserved for user records)
KNOWN_OPCODES = frozenset(range(0x01, 0x10))

#: size of the footer record (opcode, length, 8 + 8 + 4 bytes of content)
FOOTER_SIZE = 1 + 8 + 20

COMPRESSIONS = ('', 'zstd', 'lz4')

_U2 = struct.Struct('<H')
_U4 = struct.Struct('<I')
_U8 = struct.Struct('<Q')
_OPLEN = struct.Struct('<BQ')


class Malformed(Exception):
    """A record does not parse; ``offset`` is the absolute byte offset of the problem."""

    def __init__(self, reason, offset):
        super().__init__(reason)
        self.reason = reason
        self.offset = offset


class Schema:
    """An MCAP schema record."""

    __slots__ = ('id', 'name', 'encoding', 'data')

    def __init__(self, id_, name, encoding, data):
        self.id = id_
        self.name = name
        self.encoding = encoding
        self.data = data

    def key(self):
        """Return the content that must be identical between repeated records."""
        return (self.id, self.name, self.encoding, bytes(self.data))


class Channel:
    """An MCAP channel record."""

    __slots__ = ('id', 'schema_id', 'topic', 'message_encoding', 'metadata')

    def __init__(self, id_, schema_id, topic, message_encoding, metadata):
        self.id = id_
        self.schema_id = schema_id
        self.topic = topic
        self.message_encoding = message_encoding
        self.metadata = metadata

    def key(self):
        """Return the content that must be identical between repeated records."""
        return (self.id, self.schema_id, self.topic, self.message_encoding,
                tuple(sorted(self.metadata.items())))


class ChunkIndex:
    """An MCAP chunk index record."""

    __slots__ = ('start_time', 'end_time', 'offset', 'length', 'message_index_offsets',
                 'message_index_length', 'compression', 'compressed_size',
                 'uncompressed_size')

    def __init__(self, start_time, end_time, offset, length, message_index_offsets,
                 message_index_length, compression, compressed_size, uncompressed_size):
        self.start_time = start_time
        self.end_time = end_time
        self.offset = offset
        self.length = length
        self.message_index_offsets = message_index_offsets
        self.message_index_length = message_index_length
        self.compression = compression
        self.compressed_size = compressed_size
        self.uncompressed_size = uncompressed_size


class Statistics:
    """An MCAP statistics record."""

    __slots__ = ('message_count', 'schema_count', 'channel_count', 'attachment_count',
                 'metadata_count', 'chunk_count', 'start_time', 'end_time',
                 'channel_message_counts')

    def __init__(self, message_count, schema_count, channel_count, attachment_count,
                 metadata_count, chunk_count, start_time, end_time, channel_message_counts):
        self.message_count = message_count
        self.schema_count = schema_count
        self.channel_count = channel_count
        self.attachment_count = attachment_count
        self.metadata_count = metadata_count
        self.chunk_count = chunk_count
        self.start_time = start_time
        self.end_time = end_time
        self.channel_message_counts = channel_message_counts


# ---------------------------------------------------------------------------------------------
# parsing


def _need(pos, n, end):
    if pos + n > end:
        raise Malformed(f'record content ends after {end - pos} of {n} bytes', pos)


def u2(data, pos, end):
    """Read a uint16 at ``pos``; return (value, next position)."""
    _need(pos, 2, end)
    return _U2.unpack_from(data, pos)[0], pos + 2


def u4(data, pos, end):
    """Read a uint32 at ``pos``; return (value, next position)."""
    _need(pos, 4, end)
    return _U4.unpack_from(data, pos)[0], pos + 4


def u8(data, pos, end):
    """Read a uint64 at ``pos``; return (value, next position)."""
    _need(pos, 8, end)
    return _U8.unpack_from(data, pos)[0], pos + 8


def string(data, pos, end):
    """Read a uint32-prefixed UTF-8 string; return (str, next position)."""
    n, pos = u4(data, pos, end)
    _need(pos, n, end)
    try:
        text = bytes(data[pos:pos + n]).decode('utf-8')
    except UnicodeDecodeError as exc:
        raise Malformed(f'string is not UTF-8 ({exc.reason})', pos) from None
    return text, pos + n


def prefixed_bytes(data, pos, end, width=4):
    """Read uint32- (or uint64-) prefixed bytes; return (start, stop, next position)."""
    n, pos = (u4 if width == 4 else u8)(data, pos, end)
    _need(pos, n, end)
    return pos, pos + n, pos + n


def string_map(data, pos, end):
    """Read a Map<string, string>; return (dict, next position)."""
    n, pos = u4(data, pos, end)
    _need(pos, n, end)
    stop = pos + n
    out = {}
    while pos < stop:
        key, pos = string(data, pos, stop)
        value, pos = string(data, pos, stop)
        out[key] = value
    return out, pos


def _exact(pos, end, what):
    if pos != end:
        raise Malformed(f'{what} record has {end - pos} unexpected trailing bytes', pos)


def parse_header(data, start, end):
    """Return (profile, library)."""
    profile, pos = string(data, start, end)
    library, pos = string(data, pos, end)
    return profile, library


def parse_footer(data, start, end):
    """Return (summary_start, summary_offset_start, summary_crc)."""
    a, pos = u8(data, start, end)
    b, pos = u8(data, pos, end)
    c, pos = u4(data, pos, end)
    _exact(pos, end, 'footer')
    return a, b, c


def parse_schema(data, start, end):
    """Return a :class:`Schema`."""
    sid, pos = u2(data, start, end)
    name, pos = string(data, pos, end)
    encoding, pos = string(data, pos, end)
    a, b, pos = prefixed_bytes(data, pos, end)
    _exact(pos, end, 'schema')
    return Schema(sid, name, encoding, bytes(data[a:b]))


def parse_channel(data, start, end):
    """Return a :class:`Channel`."""
    cid, pos = u2(data, start, end)
    sid, pos = u2(data, pos, end)
    topic, pos = string(data, pos, end)
    encoding, pos = string(data, pos, end)
    meta, pos = string_map(data, pos, end)
    _exact(pos, end, 'channel')
    return Channel(cid, sid, topic, encoding, meta)


def parse_chunk_head(data, start, end):
    """
    Return the chunk fields and where its records are.

    :return: (start_time, end_time, uncompressed_size, uncompressed_crc, compression,
        records_start, records_stop)
    """
    t0, pos = u8(data, start, end)
    t1, pos = u8(data, pos, end)
    usize, pos = u8(data, pos, end)
    crc, pos = u4(data, pos, end)
    compression, pos = string(data, pos, end)
    a, b, pos = prefixed_bytes(data, pos, end, width=8)
    _exact(pos, end, 'chunk')
    return t0, t1, usize, crc, compression, a, b


def parse_chunk_index(data, start, end):
    """Return a :class:`ChunkIndex`."""
    t0, pos = u8(data, start, end)
    t1, pos = u8(data, pos, end)
    offset, pos = u8(data, pos, end)
    length, pos = u8(data, pos, end)
    n, pos = u4(data, pos, end)
    _need(pos, n, end)
    if n % 10:
        raise Malformed('chunk index: message index offsets are not 10-byte entries', pos)
    offsets = {}
    for k in range(n // 10):
        cid = _U2.unpack_from(data, pos + 10 * k)[0]
        offsets[cid] = _U8.unpack_from(data, pos + 10 * k + 2)[0]
    pos += n
    mi_length, pos = u8(data, pos, end)
    compression, pos = string(data, pos, end)
    csize, pos = u8(data, pos, end)
    usize, pos = u8(data, pos, end)
    _exact(pos, end, 'chunk index')
    return ChunkIndex(t0, t1, offset, length, offsets, mi_length, compression, csize, usize)


def parse_statistics(data, start, end):
    """Return a :class:`Statistics`."""
    _need(start, 42, end)
    fields = struct.unpack_from('<QHIIIIQQ', data, start)
    pos = start + 42
    n, pos = u4(data, pos, end)
    _need(pos, n, end)
    if n % 10:
        raise Malformed('statistics: channel counts are not 10-byte entries', pos)
    counts = {}
    for k in range(n // 10):
        cid = _U2.unpack_from(data, pos + 10 * k)[0]
        counts[cid] = _U8.unpack_from(data, pos + 10 * k + 2)[0]
    pos += n
    _exact(pos, end, 'statistics')
    return Statistics(*fields, counts)


def parse_metadata(data, start, end):
    """Return (name, dict)."""
    name, pos = string(data, start, end)
    meta, pos = string_map(data, pos, end)
    _exact(pos, end, 'metadata')
    return name, meta


def parse_metadata_index(data, start, end):
    """Return (offset, length, name)."""
    offset, pos = u8(data, start, end)
    length, pos = u8(data, pos, end)
    name, pos = string(data, pos, end)
    _exact(pos, end, 'metadata index')
    return offset, length, name


def record_at(data, pos, end):
    """
    Return (opcode, content start, content end) of the record at ``pos``.

    :raises Malformed: if the record head or its content would pass ``end``
    """
    if pos + 9 > end:
        raise Malformed(f'{end - pos} bytes left where a record head (9 bytes) was expected',
                        pos)
    op, n = _OPLEN.unpack_from(data, pos)
    if n > end - pos - 9:
        raise Malformed(f'record (opcode 0x{op:02x}) claims {n} bytes, only {end - pos - 9} '
                        'are left', pos)
    return op, pos + 9, pos + 9 + n


# ---------------------------------------------------------------------------------------------
# building


def record(opcode, content):
    """Return one record: opcode, uint64 content length, content."""
    return _OPLEN.pack(opcode, len(content)) + content


def p_string(text):
    """Encode a uint32-prefixed UTF-8 string."""
    b = text.encode('utf-8')
    return _U4.pack(len(b)) + b


def p_map(mapping):
    """Encode a Map<string, string>."""
    body = b''.join(p_string(k) + p_string(v) for k, v in mapping.items())
    return _U4.pack(len(body)) + body


def build_header(profile, library):
    """Return a header record."""
    return record(HEADER, p_string(profile) + p_string(library))


def build_schema(schema):
    """Return a schema record."""
    return record(SCHEMA, _U2.pack(schema.id) + p_string(schema.name)
                  + p_string(schema.encoding) + _U4.pack(len(schema.data)) + schema.data)


def build_channel(channel):
    """Return a channel record."""
    return record(CHANNEL, _U2.pack(channel.id) + _U2.pack(channel.schema_id)
                  + p_string(channel.topic) + p_string(channel.message_encoding)
                  + p_map(channel.metadata))


def build_metadata(name, mapping):
    """Return a metadata record."""
    return record(METADATA, p_string(name) + p_map(mapping))


def build_chunk(start_time, end_time, uncompressed_size, crc, compression, payload):
    """Return a chunk record around already compressed ``payload``."""
    return record(CHUNK, struct.pack('<QQQI', start_time, end_time, uncompressed_size, crc)
                  + p_string(compression) + _U8.pack(len(payload)) + payload)


def build_chunk_index(ci):
    """Return a chunk index record."""
    offsets = b''.join(_U2.pack(c) + _U8.pack(o) for c, o in ci.message_index_offsets.items())
    return record(CHUNK_INDEX, struct.pack('<QQQQ', ci.start_time, ci.end_time, ci.offset,
                                           ci.length)
                  + _U4.pack(len(offsets)) + offsets + _U8.pack(ci.message_index_length)
                  + p_string(ci.compression)
                  + struct.pack('<QQ', ci.compressed_size, ci.uncompressed_size))


def build_statistics(st):
    """Return a statistics record."""
    counts = b''.join(_U2.pack(c) + _U8.pack(n) for c, n in st.channel_message_counts.items())
    return record(STATISTICS, struct.pack(
        '<QHIIIIQQ', st.message_count, st.schema_count, st.channel_count, st.attachment_count,
        st.metadata_count, st.chunk_count, st.start_time, st.end_time)
        + _U4.pack(len(counts)) + counts)


def build_metadata_index(offset, length, name):
    """Return a metadata index record."""
    return record(METADATA_INDEX, struct.pack('<QQ', offset, length) + p_string(name))


def build_summary_offset(opcode, start, length):
    """Return a summary offset record."""
    return record(SUMMARY_OFFSET, struct.pack('<BQQ', opcode, start, length))


def build_data_end(crc):
    """Return a data end record."""
    return record(DATA_END, _U4.pack(crc))


def footer_head(summary_start, summary_offset_start):
    """Return the footer bytes covered by the summary CRC (all but the CRC itself)."""
    return _OPLEN.pack(FOOTER, 20) + struct.pack('<QQ', summary_start, summary_offset_start)
