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
Round trips of the bag writer and reader through two other libraries, field by field.

Every bag :class:`BagWriter` writes is read back by ``rosbags`` (AnyReader) and by
``mcap-ros2-support`` (mcap reader with its ROS 2 decoder factory, CRCs validated) and every
field must be exactly equal; the fast reader must also read what those libraries write.
"""

import io
from pathlib import Path

from hypothesis import given, HealthCheck, settings, strategies as st
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.writer import IndexType, Writer as McapWriter
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer as Ros2Writer
import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import get_typestore, Stores
from tissue_force_ros.bag import BagError, BagWriter, load_trials, read_bag
from tissue_force_ros.bag import cdr
from tissue_force_ros.bag.msgdefs import (DEFINITIONS, POSE_STAMPED, TWIST_STAMPED,
                                          TYPE_HASHES, WRENCH_STAMPED)
import yaml

T0 = 1_700_000_000_123_456_789
STRING_DEF = 'string data\n'


@pytest.fixture(scope='module')
def typestore():
    return get_typestore(Stores.ROS2_JAZZY)


def _data(n, seed=0):
    rng = np.random.default_rng(seed)
    t = T0 + np.cumsum(rng.integers(1, 5_000_000, n))
    return {
        't': t.astype(np.int64),
        'position': rng.normal(size=(n, 3)), 'orientation': rng.normal(size=(n, 4)),
        'linear': rng.normal(size=(n, 3)), 'angular': rng.normal(size=(n, 3)),
        'force': rng.normal(size=(n, 3)), 'torque': rng.normal(size=(n, 3)),
    }


def _write(path, d, compression='zstd', chunk_size=4096):
    with BagWriter(path, compression=compression, chunk_size=chunk_size) as bag:
        bag.write_setup('tissue', [0.01, 0.02, 0.03], [0.0, 0.0, 1.0])
        bag.write_pose('/tool/pose', d['t'], d['position'], d['orientation'], 'tissue')
        bag.write_twist('/tool/twist', d['t'][::2] + 7, d['linear'][::2], d['angular'][::2],
                        '')
        bag.write_wrench('/tool/wrench', d['t'] + 3, d['force'], d['torque'],
                         'force_torque_sensor')
        bag.write_dicts('/note', 'std_msgs/msg/String', STRING_DEF, d['t'][:5],
                        [{'data': f'note {i}'} for i in range(5)])
    return path


def _expected(d):
    return {
        '/tool/pose': (POSE_STAMPED, d['t'], 'tissue',
                       {'position': d['position'], 'orientation': d['orientation']}),
        '/tool/twist': (TWIST_STAMPED, d['t'][::2] + 7, '',
                        {'linear': d['linear'][::2], 'angular': d['angular'][::2]}),
        '/tool/wrench': (WRENCH_STAMPED, d['t'] + 3, 'force_torque_sensor',
                         {'force': d['force'], 'torque': d['torque']}),
    }


def _fields(type_name, msg):
    if type_name == POSE_STAMPED:
        p, o = msg.pose.position, msg.pose.orientation
        return {'position': (p.x, p.y, p.z), 'orientation': (o.x, o.y, o.z, o.w)}
    if type_name == TWIST_STAMPED:
        a, b = msg.twist.linear, msg.twist.angular
        return {'linear': (a.x, a.y, a.z), 'angular': (b.x, b.y, b.z)}
    a, b = msg.wrench.force, msg.wrench.torque
    return {'force': (a.x, a.y, a.z), 'torque': (b.x, b.y, b.z)}


@pytest.mark.parametrize('frame_id', ['', 'a', 'ab', 'abc', 'tool', 'abcde', 'tissue', 'abcdefg',
                                      'sensor_1', 'force_torque_sensor', 'ü-frame'])
@pytest.mark.parametrize('type_name', [POSE_STAMPED, TWIST_STAMPED, WRENCH_STAMPED])
def test_cdr_bytes_equal_rosbags_serializer(typestore, type_name, frame_id):
    """The vectorised encoder writes exactly the bytes of rosbags' CDR serializer."""
    d = _data(3, seed=len(frame_id))
    names = [n for n, _ in cdr.LAYOUTS[type_name]]
    values = {n: d[n] for n in names}
    ours = cdr.encode_payloads(type_name, frame_id, d['t'], values)
    Time = typestore.types['builtin_interfaces/msg/Time']
    Header = typestore.types['std_msgs/msg/Header']
    V = typestore.types['geometry_msgs/msg/Vector3']
    for i in range(3):
        header = Header(stamp=Time(sec=int(d['t'][i] // 10**9), nanosec=int(d['t'][i] % 10**9)),
                        frame_id=frame_id)
        if type_name == POSE_STAMPED:
            P = typestore.types['geometry_msgs/msg/Point']
            Q = typestore.types['geometry_msgs/msg/Quaternion']
            body = typestore.types['geometry_msgs/msg/Pose'](
                position=P(*d['position'][i]), orientation=Q(*d['orientation'][i]))
            msg = typestore.types[type_name](header=header, pose=body)
        elif type_name == TWIST_STAMPED:
            body = typestore.types['geometry_msgs/msg/Twist'](
                linear=V(*d['linear'][i]), angular=V(*d['angular'][i]))
            msg = typestore.types[type_name](header=header, twist=body)
        else:
            body = typestore.types['geometry_msgs/msg/Wrench'](
                force=V(*d['force'][i]), torque=V(*d['torque'][i]))
            msg = typestore.types[type_name](header=header, wrench=body)
        assert bytes(ours[i]) == bytes(typestore.serialize_cdr(msg, type_name))


def test_type_hashes_match_rosbags(typestore):
    """The RIHS01 hashes written as ``topic_type_hash`` are those of the Jazzy definitions."""
    for type_name, digest in TYPE_HASHES.items():
        assert typestore.hash_rihs01(type_name) == digest


@pytest.mark.parametrize('compression', ['zstd', 'lz4', 'none'])
def test_rosbags_reads_every_field(tmp_path, compression):
    d = _data(500)
    path = _write(tmp_path / 'bag.mcap', d, compression)
    expected = _expected(d)
    seen = dict.fromkeys(expected, 0)
    with AnyReader([Path(path)]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert types == {'/tool/pose': POSE_STAMPED, '/tool/twist': TWIST_STAMPED,
                         '/tool/wrench': WRENCH_STAMPED, '/note': 'std_msgs/msg/String'}
        assert counts == {'/tool/pose': 500, '/tool/twist': 250, '/tool/wrench': 500,
                          '/note': 5}
        notes = []
        for conn, log_time, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == '/note':
                notes.append(msg.data)
                continue
            type_name, t, frame, values = expected[conn.topic]
            i = seen[conn.topic]
            seen[conn.topic] += 1
            assert log_time == t[i]
            assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == t[i]
            assert msg.header.frame_id == frame
            for name, got in _fields(type_name, msg).items():
                assert got == tuple(values[name][i])
        assert notes == [f'note {i}' for i in range(5)]
    assert seen == {'/tool/pose': 500, '/tool/twist': 250, '/tool/wrench': 500}


@pytest.mark.parametrize('compression', ['zstd', 'lz4', 'none'])
def test_mcap_ros2_reads_every_field(tmp_path, compression):
    d = _data(300, seed=1)
    path = _write(tmp_path / 'bag.mcap', d, compression)
    expected = _expected(d)
    seen = dict.fromkeys(expected, 0)
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()], validate_crcs=True)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        for schema in summary.schemas.values():
            assert schema.encoding == 'ros2msg'
            if schema.name in DEFINITIONS:
                assert schema.data.decode() == DEFINITIONS[schema.name]
                assert '=' * 80 + '\nMSG: std_msgs/Header\n' in schema.data.decode()
        for channel in summary.channels.values():
            assert channel.message_encoding == 'cdr'
            assert 'offered_qos_profiles' in channel.metadata
        for ci in summary.chunk_indexes:
            assert ci.compression == {'none': ''}.get(compression, compression)
        for schema, channel, message, msg in reader.iter_decoded_messages():
            if channel.topic == '/note':
                continue
            type_name, t, frame, values = expected[channel.topic]
            i = seen[channel.topic]
            seen[channel.topic] += 1
            assert schema.name == type_name
            assert message.log_time == message.publish_time == t[i]
            assert message.sequence == i
            assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == t[i]
            assert msg.header.frame_id == frame
            for name, got in _fields(type_name, msg).items():
                assert got == tuple(values[name][i])
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta == {'tissue_force_setup': {'frame': 'tissue',
                                               'entry_point': '0.01 0.02 0.03',
                                               'axis': '0.0 0.0 1.0'}}
    assert seen == {'/tool/pose': 300, '/tool/twist': 150, '/tool/wrench': 300}
    with open(path, 'rb') as f:
        # the stream reader checks the data section CRC of the data end record
        records = list(StreamReader(f, validate_crcs=True).records)
    assert type(records[-1]).__name__ == 'Footer'


@pytest.mark.parametrize('compression', ['zstd', 'lz4', 'none'])
@pytest.mark.parametrize('recover', [False, True])
def test_fast_reader_reads_every_field(tmp_path, compression, recover):
    d = _data(700, seed=2)
    path = _write(tmp_path / 'bag.mcap', d, compression)
    bag = read_bag(path, recover=recover)
    assert bag.profile == 'ros2'
    assert bag.damage == []
    assert {k: (v.type, v.count) for k, v in bag.topics.items()} == {
        '/tool/pose': (POSE_STAMPED, 700), '/tool/twist': (TWIST_STAMPED, 350),
        '/tool/wrench': (WRENCH_STAMPED, 700), '/note': ('std_msgs/msg/String', 5)}
    assert sorted(bag.data) == ['/tool/pose', '/tool/twist', '/tool/wrench']
    for topic, (type_name, t, frame, values) in _expected(d).items():
        got = bag[topic]
        assert got.type == type_name
        assert np.array_equal(got.stamp_ns, t)
        assert np.array_equal(got.log_time, t)
        assert np.array_equal(got.publish_time, t)
        assert np.allclose(got.stamp, t * 1e-9, rtol=0, atol=1e-6)
        assert got.frame_id.tolist() == [frame] * len(t)
        for name, v in values.items():
            assert np.array_equal(getattr(got, name), v)
    assert bag.setup == {'frame': 'tissue', 'entry_point': '0.01 0.02 0.03',
                         'axis': '0.0 0.0 1.0'}
    assert bag.start_ns == int(d['t'][0])
    assert bag.end_ns == max(int(t[-1]) for _, t, _, _ in _expected(d).values())


def test_generic_decoder_for_other_types(tmp_path):
    d = _data(20)
    path = _write(tmp_path / 'bag.mcap', d)
    bag = read_bag(path, topics=['/note', '/tool/wrench'])
    assert sorted(bag.data) == ['/note', '/tool/wrench']
    assert [m.data for m in bag['/note'].messages] == [f'note {i}' for i in range(5)]
    assert np.array_equal(bag['/note'].log_time, d['t'][:5])
    summary = read_bag(path, topics=[])
    assert summary.data == {} and summary.topics['/note'].count == 5


def test_reads_mcap_ros2_writer_with_mixed_frame_ids(tmp_path):
    """Another writer, several frame_id lengths in one topic, two chunk sizes, no compression."""
    rng = np.random.default_rng(3)
    frames = ['', 'a', 'tool', 'tool_frame_long_name', 'ab']
    n = 400
    force = rng.normal(size=(n, 3))
    path = tmp_path / 'other.mcap'
    with open(path, 'wb') as f:
        w = Ros2Writer(f, chunk_size=2000)
        schema = w.register_msgdef(WRENCH_STAMPED, DEFINITIONS[WRENCH_STAMPED])
        for i in range(n):
            w.write_message('/tool/wrench', schema, {
                'header': {'stamp': {'sec': 100 + i, 'nanosec': i}, 'frame_id': frames[i % 5]},
                'wrench': {'force': dict(zip('xyz', force[i])),
                           'torque': {'x': i, 'y': -i, 'z': 0.5}}},
                log_time=10**9 * (100 + i), publish_time=10**9 * (100 + i) + 1, sequence=i)
        w.finish()
    bag = read_bag(path)
    got = bag['/tool/wrench']
    assert got.frame_id.tolist() == [frames[i % 5] for i in range(n)]
    assert np.array_equal(got.force, force)
    assert np.array_equal(got.torque[:, 0], np.arange(n))
    assert np.array_equal(got.stamp_ns, (100 + np.arange(n)) * 10**9 + np.arange(n))
    assert np.array_equal(got.publish_time, got.log_time + 1)


def _raw_mcap(path, payloads, topic, type_name, definition, chunked=True, summary=True):
    with open(path, 'wb') as f:
        kwargs = {}
        if not summary:
            kwargs = {'index_types': IndexType.NONE, 'repeat_channels': False,
                      'repeat_schemas': False, 'use_statistics': False,
                      'use_summary_offsets': False}
        w = McapWriter(f, use_chunking=chunked, chunk_size=1500, **kwargs)
        w.start('ros2', 'test')
        sid = w.register_schema(type_name, 'ros2msg', definition.encode())
        cid = w.register_channel(topic, 'cdr', sid)
        for i, p in enumerate(payloads):
            w.add_message(cid, log_time=1000 + i, data=p, publish_time=1000 + i, sequence=i)
        w.finish()


@pytest.mark.parametrize('chunked', [True, False])
@pytest.mark.parametrize('summary', [True, False])
def test_big_endian_and_layouts_without_index(tmp_path, typestore, chunked, summary):
    """Big-endian CDR, unchunked files and files without summary section read right."""
    d = _data(60, seed=4)
    V = typestore.types['geometry_msgs/msg/Vector3']
    msgs = []
    for i in range(60):
        header = typestore.types['std_msgs/msg/Header'](
            stamp=typestore.types['builtin_interfaces/msg/Time'](sec=i, nanosec=7),
            frame_id='tool' if i % 2 else 'x')
        msg = typestore.types[WRENCH_STAMPED](header=header, wrench=typestore.types[
            'geometry_msgs/msg/Wrench'](force=V(*d['force'][i]), torque=V(*d['torque'][i])))
        msgs.append(bytes(typestore.serialize_cdr(msg, WRENCH_STAMPED,
                                                  little_endian=bool(i % 3))))
    path = tmp_path / 'be.mcap'
    _raw_mcap(path, msgs, '/w', WRENCH_STAMPED, DEFINITIONS[WRENCH_STAMPED], chunked, summary)
    got = read_bag(path)['/w']
    assert np.array_equal(got.force, d['force'][:60])
    assert np.array_equal(got.torque, d['torque'][:60])
    assert np.array_equal(got.stamp_ns, np.arange(60) * 10**9 + 7)
    assert got.frame_id.tolist() == ['tool' if i % 2 else 'x' for i in range(60)]
    assert np.array_equal(got.log_time, 1000 + np.arange(60))


def test_xcdr2_payloads(tmp_path):
    """XCDR2 (encapsulation 0x0007) aligns float64 to 4: packed by hand, decoded right."""
    import struct
    payloads = []
    for i in range(10):
        frame = b'tool' if i % 2 else b'ab'
        body = struct.pack('<iII', i, 5, len(frame) + 1) + frame + b'\0'
        body += b'\0' * (-len(body) % 4)
        body += struct.pack('<6d', *(float(i + k) for k in range(6)))
        payloads.append(b'\x00\x07\x00\x00' + body)
    path = tmp_path / 'xcdr2.mcap'
    _raw_mcap(path, payloads, '/w', WRENCH_STAMPED, DEFINITIONS[WRENCH_STAMPED])
    got = read_bag(path)['/w']
    assert np.array_equal(got.force, [[i, i + 1, i + 2] for i in range(10)])
    assert np.array_equal(got.torque, [[i + 3, i + 4, i + 5] for i in range(10)])
    assert got.frame_id.tolist() == ['tool' if i % 2 else 'ab' for i in range(10)]
    assert np.array_equal(got.stamp_ns, np.arange(10) * 10**9 + 5)


def test_split_bag_folder(tmp_path):
    folder = tmp_path / 'split'
    folder.mkdir()
    d = _data(90, seed=5)
    names = []
    for k in range(3):
        name = f'split_{k}.mcap'
        names.append(name)
        sl = slice(30 * k, 30 * (k + 1))
        with BagWriter(folder / name) as bag:
            if k == 0:
                bag.write_setup('tissue', [0, 0, 0], [0, 0, 1])
            bag.write_wrench('/tool/wrench', d['t'][sl], d['force'][sl], d['torque'][sl])
    (folder / 'metadata.yaml').write_text(yaml.safe_dump(
        {'rosbag2_bagfile_information': {'relative_file_paths': names}}))
    bag = read_bag(folder)
    assert bag.files == [str(folder / n) for n in names]
    assert bag.topics['/tool/wrench'].count == 90
    assert np.array_equal(bag['/tool/wrench'].force, d['force'])
    assert bag.setup['axis'] == '0.0 0.0 1.0'


def test_empty_bag_and_missing_topics(tmp_path):
    empty = tmp_path / 'empty.mcap'
    BagWriter(empty).close()
    with AnyReader([empty]) as reader:
        assert list(reader.messages()) == []
    with open(empty, 'rb') as f:
        assert list(make_reader(f, decoder_factories=[DecoderFactory()])
                    .iter_decoded_messages()) == []
    bag = read_bag(empty)
    assert bag.topics == {} and bag.data == {} and bag.duration_s == 0.0
    with pytest.raises(BagError, match='holds no messages'):
        load_trials(empty)
    zero = tmp_path / 'zero.mcap'
    zero.write_bytes(b'')
    with pytest.raises(BagError, match=r'zero\.mcap.*empty file') as exc:
        read_bag(zero)
    assert exc.value.offset == 0
    d = _data(10)
    path = _write(tmp_path / 'bag.mcap', d)
    with pytest.raises(BagError, match='/tool/force.*not in the bag') as exc:
        read_bag(path, topics=['/tool/force'])
    assert exc.value.topic == '/tool/force' and isinstance(exc.value, ValueError)
    with pytest.raises(BagError, match='no such file'):
        read_bag(tmp_path / 'nothing.mcap')


def test_writer_validates_input(tmp_path):
    with BagWriter(tmp_path / 'v.mcap') as bag:
        with pytest.raises(ValueError, match='shape'):
            bag.write_wrench('/w', [1, 2, 3], np.zeros((2, 3)))
        with pytest.raises(ValueError, match='non-zero'):
            bag.write_setup('tissue', [0, 0, 0], [0, 0, 0])
        with pytest.raises(ValueError, match='negative'):
            bag.write_wrench('/w', [-5], np.zeros((1, 3)))
        bag.write_wrench('/w', [1], np.zeros((1, 3)))
        with pytest.raises(ValueError, match='already registered'):
            bag.write_pose('/w', [2], np.zeros((1, 3)))
    with pytest.raises(ValueError, match='closed'):
        bag.write_wrench('/w', [3], np.zeros((1, 3)))
    with pytest.raises(ValueError, match='compression'):
        BagWriter(tmp_path / 'x.mcap', compression='gzip')


def test_flushes_keep_everything_readable(tmp_path):
    """Several automatic flushes; topics written one after the other still read in order."""
    d = _data(2000, seed=6)
    path = tmp_path / 'flush.mcap'
    with BagWriter(path, chunk_size=3000, flush_bytes=50_000) as bag:
        for k in range(0, 2000, 250):
            bag.write_wrench('/tool/wrench', d['t'][k:k + 250], d['force'][k:k + 250])
        bag.write_pose('/tool/pose', d['t'], d['position'])
    bag = read_bag(path)
    assert np.array_equal(bag['/tool/wrench'].force, d['force'])
    assert np.array_equal(bag['/tool/pose'].position, d['position'])
    with AnyReader([path]) as reader:
        assert sum(1 for _ in reader.messages()) == 4000


def test_in_memory_round_trip_via_mcap_reader(tmp_path):
    """The bytes also read from a BytesIO (seeking reader on a non-file stream)."""
    d = _data(50)
    path = _write(tmp_path / 'b.mcap', d)
    reader = make_reader(io.BytesIO(path.read_bytes()), decoder_factories=[DecoderFactory()])
    assert sum(1 for _ in reader.iter_decoded_messages(topics=['/tool/wrench'])) == 50


FRAME_CHARS = st.characters(blacklist_characters='\x00', blacklist_categories=('Cs',))


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(frames=st.lists(st.text(alphabet=FRAME_CHARS, max_size=12), min_size=1, max_size=30),
       values=st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64),
                       min_size=6, max_size=6),
       sec=st.integers(0, 2**31 - 2), nanosec=st.integers(0, 999_999_999))   # + n ns fits int32 s
def test_any_frame_ids_and_floats_survive(tmp_path, frames, values, sec, nanosec):
    """Random frame_ids (any length, unicode) and floats (NaN, inf, -0.0) read back bit-exact."""
    n = len(frames)
    force = np.tile(np.array(values[:3]), (n, 1))
    torque = np.tile(np.array(values[3:]), (n, 1))
    t = sec * 10**9 + nanosec + np.arange(n, dtype=np.int64)
    path = tmp_path / f'h{abs(hash((tuple(frames), sec))) % 10**9}.mcap'
    with BagWriter(path, chunk_size=256, allow_nonfinite=True) as bag:
        bag.write_wrench('/w', t, force, torque, frames)
    got = read_bag(path)['/w']
    assert got.frame_id.tolist() == frames
    assert np.array_equal(got.stamp_ns, t)
    assert got.force.tobytes() == force.tobytes() and got.torque.tobytes() == torque.tobytes()
    with AnyReader([path]) as reader:
        msgs = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()]
    assert [m.header.frame_id for m in msgs] == frames
