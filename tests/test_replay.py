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
``tissue-force replay``: the time line (pure, fake clock) and the real thing on a live graph.

Pure part (:mod:`tissue_force_ros.bag.replay`): stamps vs log times, ordering, ``--start``,
``--topics``, clock modes, rate, loop, stop. Live part: a bag made by ``tissue-force simulate``
replayed by the CLI in a subprocess, every pose/twist/wrench received with its values and
``/clock`` equal to the stamps; other message types through rclpy's deserialisation; loop and
SIGINT; the force node with ``use_sim_time`` driven by the replay, once and in a loop.
"""

import importlib.util
import os
import re
import signal
import subprocess
import sys
import threading
import time

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PointStamped, PoseStamped, TwistStamped, WrenchStamped
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String

from tissue_force_ros.bag import BagError, BagWriter, read_bag
from tissue_force_ros.bag.msgdefs import DEFAULT_QOS
from tissue_force_ros.bag.replay import cdr_header_stamp, load_plan, Player
from tissue_force_ros.cli.main import main as cli

import yaml

T0 = 1_700_000_000_000_000_000
MS = 1_000_000
EXE = [sys.executable, '-m', 'tissue_force_ros.cli.main']


# --- bags built in code (T4) -----------------------------------------------------------------

def _pose_bag(path, n=5, period_ns=10 * MS, log_shift_ns=0):
    """Pose, twist and wrench at ``T0 + i * period``; field values encode the index."""
    t = T0 + np.arange(n, dtype=np.int64) * period_ns
    i = np.arange(n, dtype=float)[:, None]
    with BagWriter(path) as bag:
        bag.write_setup('tissue', [0.0, 0.0, 0.0], [0.0, 0.0, -1.0])
        bag.write_pose('/tool/pose', t, i * [1.0, 2.0, 3.0], np.tile([0, 0, 0, 1.0], (n, 1)),
                       'tissue', log_time_ns=t + log_shift_ns)
        bag.write_twist('/tool/twist', t, i * [0.1, 0.2, 0.3], None, 'tissue',
                        log_time_ns=t + log_shift_ns)
        bag.write_wrench('/tool/wrench', t[::2], i[::2] * [0.0, 0.0, 5.0], None, 'tool',
                         log_time_ns=t[::2] + log_shift_ns)
    return t


def _mixed_bag(path):
    """
    Write a bag of every kind of channel the replay meets.

    Geometry plus String (no header), PointStamped (header, 3 ms after the poses), a recorded
    /clock, an unknown type and a latched String channel; log times 1 s after the stamps.
    """
    shift = 1_000_000_000
    t = _pose_bag(path.with_suffix('.tmp.mcap'), 4)
    os.remove(path.with_suffix('.tmp.mcap'))
    with BagWriter(path) as bag:
        bag.write_pose('/tool/pose', t, np.zeros((4, 3)), None, 'tissue', log_time_ns=t + shift)
        strings = [serialize_message(String(data=f'm{k}')) for k in range(3)]
        bag.write_serialized('/notes', 'std_msgs/msg/String', 'string data\n',
                             t[1:] + shift, strings)
        points = []
        for k in range(4):
            msg = PointStamped()
            stamp = int(t[k]) + 3 * MS
            msg.header.stamp = Time(sec=stamp // 10**9, nanosec=stamp % 10**9)
            msg.header.frame_id = 'tissue'
            msg.point.x = float(k)
            points.append(serialize_message(msg))
        bag.write_serialized('/tip_point', 'geometry_msgs/msg/PointStamped',
                             '# a comment first\nstd_msgs/Header header\ngeometry_msgs/Point '
                             'point\n', t + shift + 3 * MS, points)
        clock = [serialize_message(Clock()) for _ in range(2)]
        bag.write_serialized('/clock', 'rosgraph_msgs/msg/Clock',
                             'builtin_interfaces/Time clock\n', t[:2] + shift, clock)
        bag.write_serialized('/alien', 'alien_msgs/msg/Blob', 'int32 a\n', t[:1] + shift,
                             [b'\x00\x01\x00\x00\x07\x00\x00\x00'])
        latched = DEFAULT_QOS.replace('durability: 2', 'durability: 1')
        bag.channel('/latched_note', 'std_msgs/msg/String', 'string data\n',
                    metadata={'offered_qos_profiles': latched})
        bag.write_serialized('/latched_note', 'std_msgs/msg/String', 'string data\n',
                             t[:1] + shift, [serialize_message(String(data='held'))])
    return t, shift


def test_plan_orders_by_header_stamp(tmp_path):
    t = _pose_bag(tmp_path / 'a.mcap', n=5, log_shift_ns=-7 * MS)
    plan = load_plan(tmp_path / 'a.mcap')
    assert [p.name for p in plan.topics] == ['/tool/pose', '/tool/twist', '/tool/wrench']
    assert plan.counts() == {'/tool/pose': 5, '/tool/twist': 5, '/tool/wrench': 3}
    assert plan.n_messages == 13 and plan.n_groups == 5
    assert plan.group_time_ns.tolist() == t.tolist()     # header stamps, not log times
    assert plan.log_offset_ns == -7 * MS
    assert all(p.time_source == 'header.stamp' for p in plan.topics)
    # within a stamp: topic order; the wrench every other stamp
    first = plan.topic_index[plan.group_start[0]:plan.group_start[1]].tolist()
    second = plan.topic_index[plan.group_start[1]:plan.group_start[2]].tolist()
    assert first == [0, 1, 2] and second == [0, 1]
    assert plan.duration_s == pytest.approx(0.04)
    assert plan.skipped == []


def test_plan_mixed_types(tmp_path):
    t, shift = _mixed_bag(tmp_path / 'm.mcap')
    plan = load_plan(tmp_path / 'm.mcap')
    by = {p.name: p for p in plan.topics}
    assert set(by) == {'/tool/pose', '/notes', '/tip_point', '/alien', '/latched_note'}
    assert {s[0]: s[2] for s in plan.skipped}['/clock'].startswith('replay publishes its own')
    assert by['/notes'].time_source == 'log time' and by['/notes'].kind == 'serialized'
    assert by['/tip_point'].time_source == 'header.stamp'
    assert by['/latched_note'].durability == 'transient_local'
    assert by['/tool/pose'].durability == 'volatile'
    assert plan.log_offset_ns == shift
    times = {}
    for i in range(plan.n_messages):
        name = plan.topics[plan.topic_index[i]].name
        times.setdefault(name, []).append(int(plan.time_ns[i]))
    assert times['/notes'] == t[1:].tolist()                 # log time moved onto the stamps
    assert times['/tip_point'] == (t + 3 * MS).tolist()      # its own header stamps
    assert np.all(np.diff(plan.time_ns) >= 0)


def test_plan_topics_and_start(tmp_path):
    t = _pose_bag(tmp_path / 'a.mcap', n=10)
    plan = load_plan(tmp_path / 'a.mcap', topics=['/tool/wrench', '/tool/pose'])
    assert [p.name for p in plan.topics] == ['/tool/wrench', '/tool/pose']
    assert plan.counts() == {'/tool/wrench': 5, '/tool/pose': 10}
    plan = load_plan(tmp_path / 'a.mcap', start_s=0.045)
    assert plan.group_time_ns[0] == t[5] and plan.bag_start_ns == t[0]
    assert plan.counts() == {'/tool/pose': 5, '/tool/twist': 5, '/tool/wrench': 2}
    with pytest.raises(BagError, match='/nope'):
        load_plan(tmp_path / 'a.mcap', topics=['/nope'])
    with pytest.raises(ValueError, match='beyond the last message'):
        load_plan(tmp_path / 'a.mcap', start_s=1.0)
    with pytest.raises(ValueError, match='>= 0'):
        load_plan(tmp_path / 'a.mcap', start_s=-1.0)


@pytest.mark.parametrize('encap, order', [(b'\x00\x01\x00\x00', '<'), (b'\x00\x00\x00\x00', '>'),
                                          (b'\x00\x07\x00\x00', '<')], ids=['le', 'be', 'xcdr2'])
def test_cdr_header_stamp(encap, order):
    body = np.array([(1_700_000_000, 123_456_789)], dtype=f'{order}i4,{order}u4').tobytes()
    assert cdr_header_stamp(encap + body + b'\x00' * 8) == 1_700_000_000_123_456_789
    assert cdr_header_stamp(b'\x00\x01') is None
    assert cdr_header_stamp(b'\x00\x0a\x00\x00' + body) is None


class FakeClock:
    """A wall clock that only moves when the player sleeps (or when told to)."""

    def __init__(self):
        self.t = 100.0

    def now(self):
        return self.t

    def sleep(self, dt):
        self.t += dt


def _record(plan, **kw):
    clock = FakeClock()
    events = []
    player = Player(plan, lambda k, i: events.append(('msg', clock.t, k, i)),
                    lambda ns: events.append(('clock', clock.t, ns)), now=clock.now,
                    sleep=clock.sleep, **kw)
    return player.run(), events, clock


@pytest.mark.parametrize('rate', [1.0, 2.0, 0.5])
def test_player_timing_and_clock_per_stamp(tmp_path, rate):
    t = _pose_bag(tmp_path / 'a.mcap', n=5)
    plan = load_plan(tmp_path / 'a.mcap')
    stats, events, _ = _record(plan, rate=rate)
    clocks = [e for e in events if e[0] == 'clock']
    assert [c[2] for c in clocks] == t.tolist()
    for c in clocks:                                   # wall time = (stamp - T0) / rate
        assert c[1] - 100.0 == pytest.approx((c[2] - T0) * 1e-9 / rate, abs=1e-9)
    # each clock tick comes right before the messages of its stamp
    kinds = [e[0] for e in events]
    assert kinds[:4] == ['clock', 'msg', 'msg', 'msg'] and kinds[4:7] == ['clock', 'msg', 'msg']
    assert stats.messages == 13 and stats.clock_messages == 5 and stats.loops == 1
    assert stats.wall_s == pytest.approx(0.04 / rate)
    assert stats.bag_s == pytest.approx(0.04)
    assert stats.max_lag_s == pytest.approx(0.0, abs=1e-9) and stats.late_groups == 0
    assert stats.per_topic == {'/tool/pose': 5, '/tool/twist': 5, '/tool/wrench': 3}


def test_player_clock_rate_mode(tmp_path):
    _pose_bag(tmp_path / 'a.mcap', n=11, period_ns=100 * MS)       # 1 s of bag, 10 Hz
    plan = load_plan(tmp_path / 'a.mcap')
    stats, events, _ = _record(plan, rate=2.0, clock_rate_hz=40.0)
    clocks = [e for e in events if e[0] == 'clock']
    assert 19 <= len(clocks) <= 22                                # 0.5 s wall at 40 Hz
    values = [c[2] for c in clocks]
    assert values == sorted(values) and values[0] == T0
    for w, ns in [(c[1], c[2]) for c in clocks]:                  # playback time, rate 2
        assert ns - T0 == pytest.approx((w - 100.0) * 2.0 * 1e9, abs=2e6)
    msgs = [e for e in events if e[0] == 'msg']
    assert len(msgs) == plan.n_messages


def test_player_loop_stop_and_lag(tmp_path):
    t = _pose_bag(tmp_path / 'a.mcap', n=3)
    plan = load_plan(tmp_path / 'a.mcap')
    stats, events, _ = _record(plan, loop=True, max_loops=3)
    clocks = [e[2] for e in events if e[0] == 'clock']
    assert clocks == t.tolist() * 3                 # the clock jumps back at each pass
    walls = [e[1] - 100.0 for e in events if e[0] == 'clock']
    assert walls[3] == pytest.approx(0.03) and walls[6] == pytest.approx(0.06)
    assert stats.loops == 3 and stats.bag_s == pytest.approx(0.08)
    # stop request after the first group
    seen = []
    player = Player(plan, lambda k, i: seen.append(k), None, should_stop=lambda: len(seen) > 0,
                    now=FakeClock().now, sleep=lambda dt: None)
    stats = player.run()
    assert stats.stopped and len(seen) == 3 and stats.clock_messages == 0
    # a slow publisher: late groups counted, nothing skipped
    clock = FakeClock()

    def slow(k, i):
        clock.t += 0.02

    stats = Player(plan, slow, None, now=clock.now, sleep=clock.sleep).run()
    assert stats.messages == plan.n_messages and stats.late_groups == 2
    assert stats.max_lag_s == pytest.approx(0.08)   # group 2: 5 messages x 20 ms - 20 ms
    with pytest.raises(ValueError):
        Player(plan, slow, rate=0.0)


# --- live graph ------------------------------------------------------------------------------

MOTION = {'rate_hz': 200, 'accel': 0.05, 'approach': 0.001,
          'insertions': [{'speed': '500 mm/min', 'depth': '12 mm', 'hold': 0.2,
                          'pause': 0.1}]}


@pytest.fixture(scope='module')
def sim_bag(tmp_path_factory):
    """One insertion of sheep_cof_2019 at 500 mm/min, 200 Hz, 0.5 N noise: 751 samples."""
    folder = tmp_path_factory.mktemp('replay')
    (folder / 'motion.yaml').write_text(yaml.safe_dump(MOTION))
    out = folder / 'sim.mcap'
    assert cli(['simulate', '--params', 'sheep_cof_2019', '--motion',
                str(folder / 'motion.yaml'), '--out', str(out), '--noise', '0.5',
                '--seed', '5']) == 0
    return out


def _ns(stamp):
    return stamp.sec * 1_000_000_000 + stamp.nanosec


class Listener:
    """A node on its own context recording every message of the replayed topics."""

    TYPES = {'/tool/pose': PoseStamped, '/tool/twist': TwistStamped,
             '/tool/wrench': WrenchStamped, '/clock': Clock, '/notes': String,
             '/tip_point': PointStamped, '/latched_note': String,
             '/tissue_force/wrench': WrenchStamped, '/rig/pose': PoseStamped}
    if importlib.util.find_spec('tissue_force_msgs') is not None:
        from tissue_force_msgs.msg import Event
        TYPES['/tissue_force/events'] = Event
    made = 0

    def __init__(self, topics, latched=()):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        Listener.made += 1
        self.node = rclpy.create_node(f'replay_test_listener_{Listener.made}',
                                      context=self.context)
        self.got = {name: [] for name in topics}
        for name in topics:
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                             reliability=ReliabilityPolicy.RELIABLE)
            if name in latched:
                from tissue_force_ros import interfaces
                qos = interfaces.qos_profile('latched')
            self.node.create_subscription(
                self.TYPES[name], name,
                lambda m, name=name: self.got[name].append((time.monotonic(), m)), qos)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def wait(self, name, n, timeout):
        deadline = time.monotonic() + timeout
        while len(self.got[name]) < n and time.monotonic() < deadline:
            time.sleep(0.02)
        return len(self.got[name])

    def close(self):
        self.executor.shutdown(timeout_sec=5.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self.thread.join(timeout=5.0)


@pytest.fixture
def listener():
    made = []

    def make(topics, latched=()):
        made.append(Listener(topics, latched))
        return made[-1]

    yield make
    for x in made:
        x.close()


def _replay(*args, timeout=60.0):
    proc = subprocess.run(EXE + ['replay', *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc.stdout


def _assert_paced(out: str, rate: float) -> None:
    """Check the player's own pacing: never ahead of ``rate``, behind by at most its lag."""
    m = re.search(r', ([0-9.]+) s, \d+ distinct stamps', out)
    n = re.search(r' in ([0-9.]+) s wall \(x([0-9.]+) of bag time\), max lag ([0-9.]+) ms', out)
    assert m and n, out
    bag_s, wall_s, lag_s = float(m[1]), float(n[1]), float(n[3]) * 1e-3
    assert bag_s / rate - 1e-3 <= wall_s <= bag_s / rate + lag_s + 1e-3, out


def test_live_replay_every_message_and_clock(sim_bag, listener):
    topics = ['/tool/pose', '/tool/twist', '/tool/wrench', '/clock']
    lis = listener(topics)
    t_start = time.monotonic()
    out = _replay(sim_bag, '--rate', '2', '--wait-for-subscribers', '1')
    assert 'replay: 2253 messages, 751 /clock, 1 pass(es)' in out, out
    _assert_paced(out, rate=2.0)
    bag = read_bag(sim_bag)
    pose, twist, wrench = bag['/tool/pose'], bag['/tool/twist'], bag['/tool/wrench']
    for name, n in [('/tool/pose', 751), ('/tool/twist', 751), ('/tool/wrench', 751),
                    ('/clock', 751)]:
        assert lis.wait(name, n, 10.0) == n, name
    got = [m for _, m in lis.got['/tool/pose']]
    assert [_ns(m.header.stamp) for m in got] == pose.stamp_ns.tolist()
    assert {m.header.frame_id for m in got} == {'tissue'}
    pos = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z] for m in got])
    ori = np.array([[m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
                     m.pose.orientation.w] for m in got])
    np.testing.assert_array_equal(pos, pose.position)          # bit for bit
    np.testing.assert_array_equal(ori, pose.orientation)
    tw = np.array([[m.twist.linear.x, m.twist.linear.y, m.twist.linear.z]
                   for _, m in lis.got['/tool/twist']])
    np.testing.assert_array_equal(tw, twist.linear)
    fz = np.array([[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z]
                   for _, m in lis.got['/tool/wrench']])
    np.testing.assert_array_equal(fz, wrench.force)
    clocks = [(w, _ns(m.clock)) for w, m in lis.got['/clock']]
    assert [c for _, c in clocks] == pose.stamp_ns.tolist()     # one tick per stamp, equal
    # paced, not dumped: at the receiver the clock runs at about twice the bag's pace (2.0 on
    # a quiet machine; a listener starved of CPU receives in bursts, hence the loose bounds)
    w = np.array([c[0] for c in clocks])
    s = (np.array([c[1] for c in clocks]) - clocks[0][1]) * 1e-9
    slope = np.polyfit(w - w[0], s, 1)[0]
    assert 1.0 < slope < 3.0, slope
    assert 3.75 / 2.0 / 1.5 < w[-1] - w[0] < 3.75 / 2.0 * 2.0
    assert time.monotonic() - t_start < 30.0


def test_live_replay_other_types_topics_and_latched(tmp_path, listener):
    t, shift = _mixed_bag(tmp_path / 'm.mcap')
    lis = listener(['/notes', '/tip_point', '/latched_note', '/clock', '/tool/pose'],
                   latched=['/latched_note'])
    out = _replay(tmp_path / 'm.mcap', '--wait-for-subscribers', '1', '--wait-topics',
                  '/notes', '/tip_point', '/clock')
    assert '/alien  alien_msgs/msg/Blob  not replayed: message class not available' in out
    assert '/clock  rosgraph_msgs/msg/Clock  not replayed' in out
    assert 'qos: latched' in out
    assert lis.wait('/notes', 3, 10.0) == 3
    assert [m.data for _, m in lis.got['/notes']] == ['m0', 'm1', 'm2']
    assert lis.wait('/tip_point', 4, 10.0) == 4
    assert [m.point.x for _, m in lis.got['/tip_point']] == [0.0, 1.0, 2.0, 3.0]
    assert [_ns(m.header.stamp) for _, m in lis.got['/tip_point']] == (t + 3 * MS).tolist()
    # the clock: the four pose stamps and the tip points' stamps 3 ms later
    assert lis.wait('/clock', 8, 10.0) >= 8
    want = sorted(set(t.tolist()) | {int(x) + 3 * MS for x in t})
    assert [_ns(m.clock) for _, m in lis.got['/clock']] == want
    # --topics: only the notes (and the clock); no stamped topic left, so the time line is
    # their log time
    late = listener(['/notes', '/tool/pose', '/clock'])
    _replay(tmp_path / 'm.mcap', '--topics', '/notes', '--wait-for-subscribers', '2')  # both
    assert late.wait('/notes', 3, 10.0) == 3
    time.sleep(0.3)
    assert late.got['/tool/pose'] == []
    assert [_ns(m.clock) for _, m in late.got['/clock']] == (t[1:] + shift).tolist()


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_live_loop_clock_jumps_back_and_stops_cleanly(sim_bag, listener, sig):
    lis = listener(['/clock'])
    proc = subprocess.Popen(EXE + ['replay', str(sim_bag), '--loop', '--rate', '8',
                                   '--wait-for-subscribers', '1', '--wait-topics', '/clock'],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            values = [_ns(m.clock) for _, m in list(lis.got['/clock'])]
            if np.any(np.diff(values) < 0):
                break
            time.sleep(0.05)
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=15.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, out
    assert 'Traceback' not in out and ', stopped' in out, out
    values = np.array([_ns(m.clock) for _, m in lis.got['/clock']])
    back = np.flatnonzero(np.diff(values) < 0)
    assert back.size >= 1
    assert values[back[0]] == values.max() and values[back[0] + 1] == values.min()


def test_live_ros_executable_with_remap(sim_bag, listener):
    lis = listener(['/rig/pose', '/tool/pose'])
    proc = subprocess.run(
        [sys.executable, '-m', 'tissue_force_ros.cli.replay', str(sim_bag), '--rate', '4',
         '--wait-for-subscribers', '1', '--wait-topics', '/rig/pose', '--ros-args',
         '-r', '/tool/pose:=/rig/pose', '-r', '__node:=replay_rig'],
        capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert lis.wait('/rig/pose', 751, 10.0) == 751
    assert lis.got['/tool/pose'] == []


def test_live_errors(tmp_path):
    proc = subprocess.run(EXE + ['replay', str(tmp_path / 'missing.mcap')],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 1 and 'no such file' in proc.stderr
    _pose_bag(tmp_path / 'a.mcap')
    proc = subprocess.run(EXE + ['replay', str(tmp_path / 'a.mcap'), '--topics', '/nope'],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 1 and '/nope' in proc.stderr
    proc = subprocess.run(EXE + ['replay', str(tmp_path / 'a.mcap'), '--rate', '0'],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and '--rate' in proc.stderr     # a usage error (the CLI's 2)


FORCE_NODE = importlib.util.find_spec('tissue_force_ros.nodes.force_node') is not None


def _wait_spinning(lis, service, timeout=60.0):
    """Return once ``service`` (std_srvs/Trigger) answers: the node's executor is spinning."""
    from std_srvs.srv import Trigger
    client = lis.node.create_client(Trigger, service)
    deadline = time.monotonic() + timeout
    assert client.wait_for_service(timeout_sec=timeout), f'no {service}'
    future = client.call_async(Trigger.Request())
    while not future.done() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert future.done(), f'{service} did not answer'


@pytest.mark.skipif(not FORCE_NODE, reason='tissue_force_ros/nodes/force_node.py is not in '
                                           'this checkout yet')
@pytest.mark.parametrize('executor', ['single', 'events'])
def test_live_force_node_on_sim_time_from_replay(sim_bag, listener, executor):
    """
    The force node (use_sim_time) driven by replay predicts the recorded force.

    The node's tick time is its sim time, so every wrench stamp must be one of the replayed
    header stamps. With either executor the node ticks on nearly every stamp (measured: 747-751
    of 751 with the single-threaded executor, 744-750 with the EventsExecutor). Under heavy
    CPU load ticks merge when two clock steps arrive before the timer is served (334 of 751
    once at rate 1 with a load average of 4 on two CPUs), hence half speed and a loose count.
    """
    lis = listener(['/tissue_force/wrench'])
    node = subprocess.Popen(
        [sys.executable, '-m', 'tissue_force_ros.nodes.force_node', '--executor', executor,
         '--ros-args', '-p', 'use_sim_time:=true', '-p', 'rate_hz:=200.0',
         '-p', 'axis:=[0.0, 0.0, -1.0]', '-p', 'entry_point:=[0.0, 0.0, 0.0]'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        _wait_spinning(lis, '/force_node/reset')
        out = _replay(sim_bag, '--rate', '0.5', '--wait-for-subscribers', '1', '--wait-topics',
                      '/tool/pose', '/clock')
        assert 'replay: 2253 messages' in out
        time.sleep(0.5)
        got = [m for _, m in lis.got['/tissue_force/wrench']]
    finally:
        node.send_signal(signal.SIGINT)
        try:
            node_out, _ = node.communicate(timeout=15.0)
        except subprocess.TimeoutExpired:
            node.kill()
            node_out, _ = node.communicate()
    assert node.returncode == 0, node_out
    bag = read_bag(sim_bag)
    stamps = bag['/tool/wrench'].stamp_ns
    measured = bag['/tool/wrench'].force[:, 2]           # axis -z: F = +force.z
    ticks = np.array([_ns(m.header.stamp) for m in got])
    assert ticks.size, node_out
    assert ticks.min() >= stamps[0] and ticks.max() <= stamps[-1]      # stamped in sim time
    unique = np.unique(ticks)
    assert np.isin(unique, stamps).all()                 # sim time steps through the stamps
    assert unique.size > 0.3 * stamps.size, unique.size  # about one tick per replayed stamp
    predicted = np.array([m.wrench.force.z for m in got])
    on_grid = np.interp(ticks, stamps, measured)
    nrmsd = np.sqrt(np.mean((predicted - on_grid) ** 2)) / np.ptp(measured)
    print(f'{executor}: {unique.size} distinct ticks of {stamps.size}, NRMSD {nrmsd:.3%}, '
          f'peak {predicted.max():.1f} N vs {measured.max():.1f} N')
    assert nrmsd < 0.3, nrmsd                 # a few % when idle; late poses under CPU load
    assert predicted.max() == pytest.approx(measured.max(), rel=0.15)


@pytest.mark.skipif(not FORCE_NODE, reason='tissue_force_ros/nodes/force_node.py is not in '
                                           'this checkout yet')
def test_live_force_node_follows_a_looped_replay(sim_bag, listener):
    """
    ``replay --loop --max-loops 2`` against the force node (use_sim_time): two whole passes.

    At the second pass /clock and the header stamps go back to the bag's start; the node
    resets on the backward time jump (one RESET event) and predicts the second insertion as
    the first (before the reset, every stamp of pass 2 was rejected as out of order and the
    force stayed 0 N). Replayed at twice the bag's pace to keep the test short; the peaks are
    compared loosely because ticks merge under CPU load.
    """
    lis = listener(['/tissue_force/wrench', '/tissue_force/events'])
    node = subprocess.Popen(
        [sys.executable, '-m', 'tissue_force_ros.nodes.force_node',
         '--ros-args', '-p', 'use_sim_time:=true', '-p', 'rate_hz:=200.0',
         '-p', 'axis:=[0.0, 0.0, -1.0]', '-p', 'entry_point:=[0.0, 0.0, 0.0]'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        _wait_spinning(lis, '/force_node/reset')
        out = _replay(sim_bag, '--loop', '--max-loops', '2', '--rate', '2',
                      '--wait-for-subscribers', '1', '--wait-topics', '/tool/pose', '/clock')
        assert 'replay: 4506 messages' in out and '2 pass(es)' in out, out
        time.sleep(0.5)
        got = [m for _, m in lis.got['/tissue_force/wrench']]
        events = [m for _, m in lis.got['/tissue_force/events']]
    finally:
        node.send_signal(signal.SIGINT)
        try:
            node_out, _ = node.communicate(timeout=15.0)
        except subprocess.TimeoutExpired:
            node.kill()
            node_out, _ = node.communicate()
    assert node.returncode == 0, node_out
    measured = read_bag(sim_bag)['/tool/wrench'].force[:, 2]
    ticks = np.array([_ns(m.header.stamp) for m in got])
    back = np.flatnonzero(np.diff(ticks) < 0)
    assert back.size == 1, (back, node_out)                 # one jump back: two passes
    force = np.array([m.wrench.force.z for m in got])
    peaks = [force[:back[0] + 1].max(), force[back[0] + 1:].max()]
    print(f'ticks per pass {back[0] + 1} / {ticks.size - back[0] - 1} of {measured.size}, '
          f'peaks {peaks[0]:.1f} / {peaks[1]:.1f} N vs {measured.max():.1f} N recorded')
    assert peaks == pytest.approx([measured.max()] * 2, rel=0.2), peaks
    events = [m for m in events if m.detail != 'service ~/reset']     # _wait_spinning's
    resets = [m for m in events if m.kind_name == 'RESET']
    assert len(resets) == 1 and 'ROS time jumped back by' in resets[0].detail, \
        [(m.kind_name, m.detail) for m in events]
    kinds = [m.kind_name for m in events if m.kind_name not in ('FAULT', 'STALE', 'RECOVERED')]
    assert kinds == ['CONTACT', 'FRACTURE', 'EXIT', 'RESET', 'CONTACT', 'FRACTURE', 'EXIT'], kinds
    assert node_out.count('site reset (ROS time jumped back') == 1, node_out
