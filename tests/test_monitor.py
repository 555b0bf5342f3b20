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

"""``tissue-force monitor``: the text view, and the command on a live graph."""

import threading
import time
import uuid

import pytest

from test_force_node import Graph, wait_for   # noqa: I100 - sibling test module


def test_state_text_lines():
    from tissue_force_ros.cli.monitor import MonitorState

    state = MonitorState(max_events=2)
    assert state.text().splitlines() == [
        'wrench   : none received yet', 'phase    : none received yet',
        'node     : no diagnostics yet', 'events   : 0 received']
    for k in range(11):
        state.add_wrench(100.0 + k * 1e-3, 0.0, 0.0, -12.5, 'tissue')
    state.add_phase('CUTTING', 'three_phase', -1, 0.0111, 0.0041667, 465.6)
    for kind in ('CONTACT', 'FRACTURE', 'EXIT'):
        state.add_event(100.0, kind, -1, 0.0111, 0.0041667, 465.6, '')
    state.add_diagnostics(1, 'input stale', {'rate_achieved_hz': '999.8', 'model': 'layered'})
    lines = state.text().splitlines()
    assert lines[0] == ('wrench   : |F| =    12.500 N   [+0.000, +0.000, -12.500] N in tissue   '
                        ' 1000.0 Hz (11 msgs)')
    assert lines[1] == ('phase    : CUTTING (three_phase) since depth 11.100 mm, v 4.167 mm/s, '
                        'F 465.600 N')
    assert lines[2] == 'node     : WARN input stale'
    assert lines[3] == '           node rate, Hz 999.8 | model layered'
    assert lines[4] == 'events   : 3 received, latest:'
    assert [ln.split()[2] for ln in lines[5:]] == ['FRACTURE', 'EXIT']   # the last 2 kept
    assert state.complete()


def test_once_snapshot_of_a_live_force_node(capsys):
    """
    ``--once`` against a live node fed a static depth: wrench, DEFORMATION, diagnostics.

    The poses flow until the monitor returns, however long its discovery takes on a loaded
    host, and the stale timeout is 0.25 s so that a stall of the feeding thread (one GIL for
    node, driver, feeder and monitor) does not show STALE: staleness has its own tests.
    """
    from tissue_force_ros.cli.main import main

    graph = Graph({'stale_timeout': 0.25, 'diagnostics_period': 0.2})
    try:
        assert wait_for(lambda: graph.phases, 3.0)
        time.sleep(0.2)
        done = threading.Event()

        def feed():
            while not done.is_set():
                graph.stream(0.2, lambda t: 0.004)

        feeder = threading.Thread(target=feed)
        feeder.start()
        # the monitor in the graph's namespace: its relative names move with it
        remaps = [f'--remap=__ns:={graph.ns}', f'--remap=/diagnostics:={graph.ns}/diagnostics']
        try:
            rc = main(['monitor', '--once', '--timeout', '8'] + remaps)
        finally:
            done.set()
            feeder.join()
    finally:
        graph.close()
    out = capsys.readouterr().out
    assert rc == 0, out
    assert 'phase    : DEFORMATION (three_phase)' in out, out
    assert '|F| =' in out and 'Hz' in out
    assert 'node     : OK' in out or 'node     : WARN' in out, out
    assert 'model three_phase' in out


def test_once_without_publisher_fails_quickly(capsys):
    from tissue_force_ros.cli.main import main

    start = time.monotonic()
    assert main(['monitor', '--once', '--timeout', '0.5']) == 1
    assert time.monotonic() - start < 5.0
    captured = capsys.readouterr()
    assert 'wrench   : none received yet' in captured.out
    assert 'no wrench received' in captured.err


def test_duration_and_plot(tmp_path, capsys):
    """
    ``--duration 2 --plot``: exits after 2 s, writes the PNG, lists a FRACTURE it received.

    The fake source publishes a FRACTURE every 0.1 s once the monitor's subscription has
    matched (events are volatile: one sent before is lost), so that its discovery may take
    most of the 2 s on a loaded host.
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    from tissue_force_ros import interfaces
    from tissue_force_ros.cli.main import main

    ctx = Context()
    rclpy.init(context=ctx)
    ns = '/m' + uuid.uuid4().hex[:10]       # apart from other sessions in the same domain
    node = rclpy.create_node('fake_force_source', context=ctx)
    w = interfaces.topic('force_node', 'wrench')
    e = interfaces.topic('force_node', 'events')
    wpub = node.create_publisher(interfaces.msg_type(w), f'{ns}/{w["name"]}',
                                 interfaces.qos_profile(w))
    epub = node.create_publisher(interfaces.msg_type(e), f'{ns}/{e["name"]}',
                                 interfaces.qos_profile(e))
    count = [0]

    def tick():
        msg = interfaces.msg_type(w)()
        msg.header.stamp = node.get_clock().now().to_msg()
        msg.wrench.force.z = -float(count[0] % 50)
        wpub.publish(msg)
        count[0] += 1
        if count[0] % 10 == 5 and epub.get_subscription_count() > 0:
            ev = interfaces.msg_type(e)(kind=0, kind_name='FRACTURE', layer=-1)
            ev.header.stamp = msg.header.stamp
            epub.publish(ev)

    node.create_timer(0.01, tick)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)

    th = threading.Thread(target=spin)
    th.start()
    png = tmp_path / 'force.png'
    try:
        start = time.monotonic()
        rc = main(['monitor', '--duration', '2', '--plot', str(png), '--plain',
                   '--refresh', '4', '--remap', f'{w["name"]}:={ns}/{w["name"]}',
                   '--remap', f'{e["name"]}:={ns}/{e["name"]}'])
        elapsed = time.monotonic() - start
    finally:
        stop.set()
        th.join()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    assert rc == 0
    assert 1.9 < elapsed < 10.0
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    out = capsys.readouterr().out
    assert 'force plot written' in out and 'FRACTURE' in out


@pytest.mark.parametrize('flag', ['--help'])
def test_help_lists_options(flag, capsys):
    from tissue_force_ros.cli.main import main

    assert main(['monitor', flag]) == 0          # the CLI returns argparse's exit code
    out = capsys.readouterr().out
    for option in ('--duration', '--plot', '--once', '--timeout', '--remap'):
        assert option in out
