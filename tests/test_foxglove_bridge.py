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
``tissue-force monitor --foxglove``: a live force node's topics reach a WebSocket client.

A force node on a real ROS graph (its own namespace) is fed poses at a fixed depth; the monitor
runs as the command, in its own process, with ``--foxglove``; a Foxglove-protocol client
(``foxglove_client.py``: RFC 6455 over a real socket) reads the advertised channels, subscribes
to the wrench and the phase and decodes what arrives with rclpy's own CDR deserializer.
"""

import signal
import socket
import subprocess
import sys
import threading
import time

from foxglove_client import FoxgloveClient
import pytest
from test_force_node import Graph, wait_for

#: a live node against the wall clock: ``make test`` runs these alone, before the rest
#: (conftest.py), so that a diagnosis beside them cannot stall the graph they time
pytestmark = pytest.mark.live_timing

EXE = [sys.executable, '-m', 'tissue_force_ros.cli.main']


def _free_port():
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def _connect(port, proc, timeout):
    end = time.monotonic() + timeout
    while True:
        try:
            return FoxgloveClient('127.0.0.1', port, timeout=5.0)
        except OSError:
            if time.monotonic() > end or proc.poll() is not None:
                raise
            time.sleep(0.1)


def test_live_topics_reach_a_websocket_client():
    from rclpy.serialization import deserialize_message

    from tissue_force_ros import interfaces

    graph = Graph({'stale_timeout': 0.25, 'diagnostics_period': 0.2})
    done = threading.Event()

    def feed():
        while not done.is_set():
            graph.stream(0.2, lambda t: 0.004)

    feeder = threading.Thread(target=feed)
    proc = client = None
    try:
        assert wait_for(lambda: graph.phases, 5.0)
        feeder.start()
        port = _free_port()
        proc = subprocess.Popen(
            EXE + ['monitor', '--foxglove', '--port', str(port), '--plain', '--refresh', '1',
                   f'--remap=__ns:={graph.ns}', f'--remap=/diagnostics:={graph.ns}/diagnostics'],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
            # SIGINT as a terminal gives it: a suite started in the background (nohup, `&`)
            # passes SIGINT on ignored, and the monitor would never see the Ctrl-C sent below
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        client = _connect(port, proc, 30.0)
        assert client.subprotocol in ('foxglove.sdk.v1', 'foxglove.websocket.v1')
        want = {f'{graph.ns}/tissue_force/{k}' for k in ('wrench', 'phase', 'events')}
        end = time.monotonic() + 10.0
        while not want <= {c['topic'] for c in client.channels.values()} and \
                time.monotonic() < end:
            client.poll(0.2)
        assert client.server_info is not None
        by_topic = {c['topic']: c for c in client.channels.values()}
        assert want | {f'{graph.ns}/diagnostics', f'{graph.ns}/tool/wrench'} <= set(by_topic)
        wrench = by_topic[f'{graph.ns}/tissue_force/wrench']
        phase = by_topic[f'{graph.ns}/tissue_force/phase']
        assert (wrench['encoding'], wrench['schemaEncoding'], wrench['schemaName']) == \
            ('cdr', 'ros2msg', 'geometry_msgs/msg/WrenchStamped')
        assert wrench['schema'].startswith('# A wrench with reference coordinate frame')
        assert 'MSG: builtin_interfaces/Time' in phase['schema']
        client.subscribe([wrench['id'], phase['id']])
        got = []
        end = time.monotonic() + 15.0
        while time.monotonic() < end and (
                sum(s == wrench['id'] for s, _, _ in got) < 50
                or not any(s == phase['id'] for s, _, _ in got)):
            got += client.poll(0.2)
    finally:
        done.set()       # first: a feeder left running keeps pytest from exiting
        if client is not None:
            client.close()
        if proc is not None and proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        err = ''
        if proc is not None:
            try:
                err = proc.communicate(timeout=30)[1]
            except subprocess.TimeoutExpired:     # never leave the server behind
                proc.kill()
                err = proc.communicate()[1] + '\n(monitor did not stop within 30 s of SIGINT)'
        if feeder.is_alive():
            feeder.join()
        graph.close()
    assert proc.returncode == 0, err
    assert 'Traceback' not in err, err
    assert f'to Foxglove at ws://127.0.0.1:{port}' in err
    wtype = interfaces.msg_type('geometry_msgs/msg/WrenchStamped')
    ptype = interfaces.msg_type('tissue_force_msgs/msg/Phase')
    wrenches = [deserialize_message(p, wtype) for s, _, p in got if s == wrench['id']]
    phases = [deserialize_message(p, ptype) for s, _, p in got if s == phase['id']]
    assert len(wrenches) >= 50, (len(wrenches), err)
    published = {(w[0], w[3]) for w in graph.wrenches}          # (stamp ns, fz) on the graph
    seen = [(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, m.wrench.force.z)
            for m in wrenches]
    assert all(m.header.frame_id == 'tissue' for m in wrenches)
    assert sum(s in published for s in seen) >= 0.9 * len(seen)
    assert max(-fz for _, fz in seen) > 1.0                     # 4 mm deep: resisting force
    # the latched phase, sent again to the client that subscribed after it was published
    assert phases and phases[-1].phase_name == 'DEFORMATION'
    assert all(log > 0 for _, log, _ in got)


def test_taken_port_is_one_line_error(capsys):
    from tissue_force_ros.cli.main import main

    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        s.listen(1)
        port = s.getsockname()[1]
        rc = main(['monitor', '--foxglove', '--port', str(port), '--once', '--timeout', '0.2'])
    err = capsys.readouterr().err
    assert rc != 0
    assert 'Traceback' not in err
    assert f'--foxglove: cannot serve on 127.0.0.1:{port}' in err, err
