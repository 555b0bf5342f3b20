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
The QoS deadline of tissue_force/wrench on a live graph (issue 25 item 7).

The force node offers ``wrench_deadline_periods / rate_hz`` s on its wrench publisher. A
listener requesting the same deadline (``SubscriptionEventCallbacks(deadline=...)``) must get
no deadline-missed event while the node ticks and one once the node falls silent: the plain
node stopped and destroyed, the managed node deactivated. The deadline is set to 0.5 s here
(50 periods at 100 Hz) so that a loaded 2-core host does not miss it by a scheduling stall;
every wait is on a condition with a generous timeout.
"""

import threading
import time

import pytest

from test_force_node import isolation_args, under, wait_for  # noqa: I100 - sibling test module

RATE = 100.0
PERIODS = 50.0
DEADLINE_S = PERIODS / RATE
TIMEOUT = 20.0


class Spinner:
    """Spin one node in a thread of its own until :meth:`stop`."""

    def __init__(self, node, executor):
        self.node, self.executor, self._stop = node, executor, False
        executor.add_node(node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        while not self._stop and self.node.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def stop(self):
        self._stop = True
        self.thread.join(timeout=10.0)
        assert not self.thread.is_alive()
        self.executor.shutdown()


class Listener:
    """A node subscribing the wrench with a requested deadline; records messages and misses."""

    def __init__(self, ctx, ns, deadline_s):
        import rclpy
        from rclpy.duration import Duration
        from rclpy.event_handler import SubscriptionEventCallbacks
        from rclpy.executors import SingleThreadedExecutor

        from tissue_force_ros import interfaces

        self.node = rclpy.create_node('deadline_listener', namespace=ns, context=ctx)
        e = interfaces.topic('force_node', 'wrench')
        self.topic = under(ns, e)
        qos = interfaces.qos_profile(e)
        qos.deadline = Duration(nanoseconds=int(deadline_s * 1e9))
        self.received, self.missed = [], []
        self.sub = self.node.create_subscription(
            interfaces.msg_type(e), self.topic, lambda m: self.received.append(time.monotonic()),
            qos, event_callbacks=SubscriptionEventCallbacks(
                deadline=lambda ev: self.missed.append((time.monotonic(), ev.total_count))))
        self.spinner = Spinner(self.node, SingleThreadedExecutor(context=ctx))

    def wait_receiving(self, n=20):
        start = len(self.received)
        assert wait_for(lambda: len(self.received) >= start + n, TIMEOUT), \
            f'no wrench on {self.topic} (publishers: {self.node.count_publishers(self.topic)})'

    def close(self):
        self.spinner.stop()
        self.node.destroy_node()


def _context():
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    return ctx


def _offered_deadline_s(listener):
    infos = listener.node.get_publishers_info_by_topic(listener.topic)
    assert len(infos) == 1, infos
    return infos[0].qos_profile.deadline.nanoseconds / 1e9


def test_default_deadline_is_five_periods():
    """Without the parameter the node offers 5 / rate_hz s, visible in the graph."""
    import rclpy
    import uuid

    from tissue_force_ros.nodes import force_node as fn

    ctx = _context()
    ns = '/d' + uuid.uuid4().hex[:10]
    node = fn.ForceNode(context=ctx, cli_args=isolation_args(ns),
                        parameter_overrides=[rclpy.parameter.Parameter('rate_hz', value=RATE)])
    listener = Listener(ctx, ns, 5.0 / RATE)
    try:
        assert node.wrench_deadline().nanoseconds == pytest.approx(5.0 / RATE * 1e9)
        assert wait_for(lambda: listener.node.count_publishers(listener.topic) == 1, TIMEOUT)
        assert _offered_deadline_s(listener) == pytest.approx(5.0 / RATE, rel=1e-6)
    finally:
        listener.close()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def test_plain_node_silent_after_stop_is_seen_by_the_deadline():
    import rclpy
    from rclpy.parameter import Parameter
    import uuid

    from tissue_force_ros.nodes import force_node as fn

    ctx = _context()
    ns = '/d' + uuid.uuid4().hex[:10]
    node = fn.ForceNode(context=ctx, cli_args=isolation_args(ns), parameter_overrides=[
        Parameter('rate_hz', value=RATE), Parameter('wrench_deadline_periods', value=PERIODS)])
    listener = Listener(ctx, ns, DEADLINE_S)
    spinner = Spinner(node, fn.make_executor(fn.DEFAULT_EXECUTOR, context=ctx))
    destroyed = False
    try:
        assert _offered_deadline_s(listener) == pytest.approx(DEADLINE_S, rel=1e-6)
        listener.wait_receiving()
        # running: several deadlines pass without a miss
        t0 = time.monotonic()
        listener.wait_receiving(n=int(3 * PERIODS))
        assert time.monotonic() - t0 > 2 * DEADLINE_S
        assert not listener.missed, f'deadline missed while the node ran: {listener.missed}'
        # stopped and destroyed: the listener is told within a few deadlines
        spinner.stop()
        node.destroy_node()
        destroyed = True
        t_stop = time.monotonic()
        assert wait_for(lambda: listener.missed, TIMEOUT), 'no deadline-missed event'
        assert listener.missed[0][0] - t_stop < TIMEOUT
    finally:
        if not destroyed:
            spinner.stop()
            node.destroy_node()
        listener.close()
        rclpy.try_shutdown(context=ctx)


def test_managed_node_deactivated_is_seen_by_the_deadline():
    from test_lifecycle_node import LifecycleGraph

    g = LifecycleGraph({'rate_hz': RATE, 'wrench_deadline_periods': PERIODS,
                        'stale_fault_timeout': 0.0, 'diagnostics_period': 0.1})
    listener = Listener(g.ctx, g.ns, DEADLINE_S)
    try:
        assert g.change('configure') and g.change('activate')
        assert g.state() == 'active'
        listener.wait_receiving()
        assert _offered_deadline_s(listener) == pytest.approx(DEADLINE_S, rel=1e-6)
        listener.wait_receiving(n=int(3 * PERIODS))
        assert not listener.missed, f'deadline missed while active: {listener.missed}'
        assert g.change('deactivate') and g.state() == 'inactive'
        assert wait_for(lambda: listener.missed, TIMEOUT), 'no deadline-missed event'
        n = len(listener.received)
        time.sleep(2 * DEADLINE_S)
        assert len(listener.received) == n, 'the deactivated node still publishes'
    finally:
        listener.close()
        g.close()
