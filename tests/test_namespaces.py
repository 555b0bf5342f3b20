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
Two arms on one live graph: force nodes in ``/psm1`` and ``/psm2``, moved there by ``-r __ns:=``.

Each node is the real executable (``python -m tissue_force_ros.nodes.force_node``) in a process
of its own; a driver node in this process feeds each arm its own static depth on
``/psmN/tool/pose`` and records ``/psmN/tissue_force/wrench``, the root ``/tissue_force/wrench``
(which nobody may publish) and ``/diagnostics`` (one topic for both, told apart by the status
name and ``hardware_id``). The names are the ones a two-arm stack uses, so the isolation from
other test sessions is the session's own ROS_DOMAIN_ID (``conftest.py``).

Also: ``replay`` in a namespace with the remappings of ``launch/offline.launch.py`` (the bag's
absolute ``/tool/pose`` onto the relative ``tool/pose``) publishes in that namespace.
"""

import ast
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from test_force_node import stamp_of, wait_for   # noqa: I100 - sibling test module

PYTHON = sys.executable
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NS = 1_000_000_000
#: Static depth of each arm's tool, m: deformation, short of the fracture (near 11 mm).
DEPTHS = {'/psm1': 0.003, '/psm2': 0.006}
RATE = 200.0


def _start_force_node(ns):
    return subprocess.Popen(
        [PYTHON, '-m', 'tissue_force_ros.nodes.force_node', '--ros-args', '-r', f'__ns:={ns}',
         '-p', f'rate_hz:={RATE}', '-p', 'stale_timeout:=0.25', '-p', 'diagnostics_period:=0.2'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _stop(proc, timeout=15.0):
    """SIGINT ``proc``; return ``(returncode, output)``."""
    proc.send_signal(signal.SIGINT)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        return None, out
    return proc.returncode, out


class Driver:
    """A node in the root namespace on a context of its own, spun in a thread."""

    def __init__(self, name):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node(name, context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self._stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        while not self._stop and self.ctx.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def subscribe(self, entry, name, store):
        """Subscribe ``name`` with the type and QoS of a topics.yaml ``entry``."""
        from tissue_force_ros import interfaces

        return self.node.create_subscription(interfaces.msg_type(entry), name, store.append,
                                             interfaces.qos_profile(entry))

    def close(self):
        import rclpy

        self._stop = True
        self.thread.join(timeout=5.0)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def _pose(cls, stamp_ns, z):
    m = cls()
    m.header.stamp.sec, m.header.stamp.nanosec = stamp_ns // NS, stamp_ns % NS
    m.header.frame_id = 'tissue'
    m.pose.position.z, m.pose.orientation.w = float(z), 1.0
    return m


def test_two_force_nodes_in_psm1_and_psm2_publish_on_their_own_topics():
    from tissue_force_ros import interfaces
    from tissue_force_ros.model.presets import sheep_cof_2019

    pose_e = interfaces.topic('force_node', 'pose')
    wrench_e = interfaces.topic('force_node', 'wrench')
    diag_e = interfaces.topic('force_node', 'diagnostics')
    procs = {ns: _start_force_node(ns) for ns in DEPTHS}
    drv = Driver('two_arms_driver')
    outputs = {}
    try:
        node = drv.node
        wrenches = {ns: [] for ns in DEPTHS}
        root, diags = [], []
        for ns in DEPTHS:
            drv.subscribe(wrench_e, f'{ns}/tissue_force/wrench', wrenches[ns])
        drv.subscribe(wrench_e, '/tissue_force/wrench', root)
        drv.subscribe(diag_e, '/diagnostics', diags)
        pubs = {ns: node.create_publisher(interfaces.msg_type(pose_e), f'{ns}/tool/pose',
                                          interfaces.qos_profile(pose_e)) for ns in DEPTHS}
        want_nodes = {('force_node', ns) for ns in DEPTHS}
        assert wait_for(lambda: want_nodes <= set(node.get_node_names_and_namespaces()),
                        60.0), node.get_node_names_and_namespaces()
        assert wait_for(lambda: all(p.get_subscription_count() == 1 for p in pubs.values()) and
                        all(node.count_publishers(f'{ns}/tissue_force/wrench') == 1
                            for ns in DEPTHS), 30.0), 'the arms did not match'

        # the whole interface moved: topics and services under /psmN, nothing at the root
        for ns in DEPTHS:
            want = {f'{ns}/force_node/reset', f'{ns}/force_node/set_preset'}
            assert wait_for(lambda: want <= {name for name, _ in
                                             node.get_service_names_and_types_by_node(
                                                 'force_node', ns)}, 20.0), (ns, want)
            for e in interfaces.load_topics()['force_node'].values():
                if e['kind'] != 'topic':
                    continue
                want = interfaces.full_name(e, ns)
                getter = node.get_publishers_info_by_topic if e['direction'] == 'out' \
                    else node.get_subscriptions_info_by_topic
                mine = [i for i in getter(want)
                        if i.node_name == 'force_node' and i.node_namespace == ns]
                assert len(mine) == 1, (ns, want)
        assert node.count_publishers('/tissue_force/wrench') == 0
        assert node.count_subscribers('/tool/pose') == 0

        # each arm its own depth, published together at RATE for 1.5 s, stamped at the wall
        cls = interfaces.msg_type(pose_e)
        start = time.time_ns()
        period = int(NS / RATE)
        k = 0
        while time.time_ns() - start < 1.5 * NS:
            wait = start + k * period - time.time_ns()
            if wait > 0:
                time.sleep(wait / NS)
            stamp = time.time_ns()
            for ns, depth in DEPTHS.items():
                pubs[ns].publish(_pose(cls, stamp, depth))
            k += 1
        end = time.time_ns()
        assert wait_for(lambda: any(stamp_of(d) > end for d in diags), 5.0)
        time.sleep(0.1)
    finally:
        drv.close()
        for ns, proc in procs.items():
            outputs[ns] = _stop(proc)
    for ns, (rc, out) in outputs.items():
        assert rc == 0, out

    model = sheep_cof_2019()
    medians = {}
    for ns, depth in DEPTHS.items():
        got = [m for m in wrenches[ns] if start + 0.3 * NS <= stamp_of(m) <= end]
        assert len(got) > 50, (ns, len(got))       # ~240 at 200 Hz over 1.2 s
        # axis +z: the wrench is -F u, so F = -force.z
        force = np.array([-m.wrench.force.z for m in got])
        medians[ns] = float(np.median(force))
        assert medians[ns] == pytest.approx(model.f_static(depth), rel=1e-6), (ns, medians)
    assert medians['/psm2'] > 2.0 * medians['/psm1'] > 0.0, medians
    assert root == []

    # one /diagnostics for both arms, each status named with its namespace
    statuses = {(s.name, s.hardware_id) for d in diags for s in d.status}
    for ns in DEPTHS:
        assert (f'{ns[1:]}/force_node: tissue force model', f'{ns}/force_node') in statuses, \
            statuses


def _offline_replay_remappings():
    """
    Return the replay remappings of launch/offline.launch.py.

    They are a literal assigned at module level.
    """
    path = os.path.join(REPO, 'launch', 'offline.launch.py')
    with open(path, encoding='utf-8') as fh:
        tree = ast.parse(fh.read(), path)
    for stmt in tree.body:
        if isinstance(stmt, ast.Assign) and \
                [getattr(t, 'id', None) for t in stmt.targets] == ['REPLAY_REMAPPINGS']:
            return ast.literal_eval(stmt.value)
    raise AssertionError('launch/offline.launch.py defines no REPLAY_REMAPPINGS')


def test_replay_in_a_namespace_with_the_offline_launch_remappings(tmp_path):
    """The bag's absolute /tool/pose, remapped onto tool/pose, lands in the namespace."""
    from tissue_force_ros import interfaces
    from tissue_force_ros.bag import BagWriter

    remaps = _offline_replay_remappings()
    assert ('/tool/pose', 'tool/pose') in remaps
    n = 20
    t = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 10_000_000
    bag = tmp_path / 'poses.mcap'
    with BagWriter(bag) as w:
        w.write_pose('/tool/pose', t, np.zeros((n, 3)), np.tile([0, 0, 0, 1.0], (n, 1)),
                     'tissue')
    drv = Driver('replay_ns_listener')
    got, at_root = [], []
    entry = interfaces.topic('force_node', 'pose')
    # every pose is asserted: a reader queue of them all (at the topic's depth of 10 a test
    # process starved for 0.1 s on a loaded host lost 4 of 20 from its queue)
    reliable = dict(entry, reliability='reliable', depth=n)
    drv.subscribe(reliable, '/psm1/tool/pose', got)
    drv.subscribe(reliable, '/tool/pose', at_root)
    args = ['--ros-args', '-r', '__ns:=/psm1']
    for src, dst in remaps:
        args += ['-r', f'{src}:={dst}']
    try:
        proc = subprocess.run(
            [PYTHON, '-m', 'tissue_force_ros.cli.replay', str(bag), '--no-clock',
             '--wait-for-subscribers', '1', '--wait-topics', '/psm1/tool/pose',
             '--wait-timeout', '30', '--quiet'] + args,
            capture_output=True, text=True, timeout=90)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert wait_for(lambda: len(got) == n, 10.0), len(got)
    finally:
        drv.close()
    assert [stamp_of(m) for m in got] == t.tolist()
    assert at_root == []
