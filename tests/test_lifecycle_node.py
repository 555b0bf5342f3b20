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
The managed (lifecycle) force node on a live ROS graph, driven through its lifecycle services.

The node (``ManagedForceNode``) runs in this process with its own rclpy Context, spun by the
executor ``main()`` uses in a thread of its own, in a namespace of its own (as in
``test_force_node.py``: its relative names move there, ``/diagnostics`` is remapped under it). A
client node in another thread calls ``<node>/change_state`` and ``<node>/get_state``
(``lifecycle_msgs``), feeds the tool pose from a thread at 500 Hz (stamped with the wall
clock) and records the wrench, phase, events, diagnostics and ``~/transition_event``. The last
test runs the executable itself (``--autostart``). Every wait is on a condition with a generous
timeout; the one fixed interval is the 0.4 s of silence a deactivated node must keep.
"""

import os
import signal
import subprocess
import sys
import threading
import time
import uuid

import pytest

from test_force_node import diag_values, isolation_args, stamp_of, under, wait_for  # noqa: I100

NS = 1_000_000_000
#: Static depth of the tool, m: deformation, short of the fracture (near 11 mm).
DEPTH = 0.005
#: Settings that keep a loaded 2-core host from going stale by a scheduling stall.
CALM = {'stale_timeout': 0.25, 'stale_ramp_time': 0.05, 'stale_fault_timeout': 3.0,
        'diagnostics_period': 0.1}
TIMEOUT = 20.0


def f_static(depth=DEPTH):
    """Return ``F_S(depth)`` of the default preset, N."""
    from tissue_force_ros.model.presets import sheep_cof_2019

    return sheep_cof_2019().f_static(depth)


class LifecycleGraph:
    """A managed force node and a client node in one context, each spun in its own thread."""

    def __init__(self, overrides=None):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter

        from lifecycle_msgs.msg import TransitionEvent
        from lifecycle_msgs.srv import ChangeState, GetState
        from tissue_force_ros import interfaces
        from tissue_force_ros.nodes import force_node as fn
        from tissue_force_ros.nodes.managed_force_node import ManagedForceNode

        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.ns = '/l' + uuid.uuid4().hex[:10]
        self.fqn = f'{self.ns}/force_node'
        params = [Parameter(k, value=v) for k, v in dict(overrides or {}).items()]
        self.node = ManagedForceNode(context=self.ctx, parameter_overrides=params,
                                     cli_args=isolation_args(self.ns))
        self.drv = rclpy.create_node('lifecycle_client', namespace=self.ns, context=self.ctx)

        def entry(key):
            e = interfaces.topic('force_node', key)
            e['name'] = under(self.ns, e)
            return e

        e = entry('pose')
        self.pose_type = interfaces.msg_type(e)
        self.pose_pub = self.drv.create_publisher(self.pose_type, e['name'],
                                                  interfaces.qos_profile(e))
        self.wrenches, self.phases, self.events, self.diags = [], [], [], []
        self.transitions = []

        def on_wrench(m):
            self.wrenches.append((stamp_of(m), -m.wrench.force.z))

        for key, store in (('phase', self.phases), ('events', self.events),
                           ('diagnostics', self.diags)):
            e = entry(key)
            self.drv.create_subscription(interfaces.msg_type(e), e['name'], store.append,
                                         interfaces.qos_profile(e))
        e = entry('wrench')
        self.drv.create_subscription(interfaces.msg_type(e), e['name'], on_wrench,
                                     interfaces.qos_profile(e))
        self.drv.create_subscription(TransitionEvent, f'{self.fqn}/transition_event',
                                     self.transitions.append, 10)
        self.change_client = self.drv.create_client(ChangeState, f'{self.fqn}/change_state')
        self.state_client = self.drv.create_client(GetState, f'{self.fqn}/get_state')
        self._stop = False
        self._feeding = False
        self._feeder = None
        self.depth = DEPTH
        self.last_pose_ns = None
        self._executors = [fn.make_executor(fn.DEFAULT_EXECUTOR, context=self.ctx),
                           SingleThreadedExecutor(context=self.ctx)]
        self._executors[0].add_node(self.node)
        self._executors[1].add_node(self.drv)
        self._threads = [threading.Thread(target=self._spin, args=(ex,), daemon=True)
                         for ex in self._executors]
        for th in self._threads:
            th.start()
        assert self.change_client.wait_for_service(timeout_sec=TIMEOUT)
        assert self.state_client.wait_for_service(timeout_sec=TIMEOUT)

    def _spin(self, executor):
        while not self._stop and self.ctx.ok():
            executor.spin_once(timeout_sec=0.05)

    def close(self):
        """Stop the feeder and the threads, destroy the nodes and shut the context down."""
        import rclpy

        self.stop_feeding()
        self._stop = True
        for th in self._threads:
            th.join(timeout=5.0)
        for ex in self._executors:
            ex.shutdown()
        self.node.destroy_node()
        self.drv.destroy_node()
        rclpy.try_shutdown(context=self.ctx)

    # --- lifecycle services ---------------------------------------------------------------------
    def _call(self, client, request):
        future = client.call_async(request)
        assert wait_for(future.done, TIMEOUT), f'{client.srv_name} did not answer'
        return future.result()

    def change(self, label):
        """Request the transition ``label`` (``'configure'``, ``'activate'``, ...)."""
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState

        request = ChangeState.Request(transition=Transition(label=label))
        return self._call(self.change_client, request).success

    def state(self):
        """Return the label of the node's current state, from ``get_state``."""
        from lifecycle_msgs.srv import GetState

        return self._call(self.state_client, GetState.Request()).current_state.label

    # --- input ----------------------------------------------------------------------------------
    def start_feeding(self, rate=500.0):
        """Publish the tool pose at ``self.depth`` at ``rate`` from a thread until stopped."""
        period = 1.0 / rate

        def feed():
            msg = self.pose_type()
            msg.header.frame_id = 'tissue'
            msg.pose.orientation.w = 1.0
            while self._feeding:
                stamp = time.time_ns()
                msg.header.stamp.sec, msg.header.stamp.nanosec = stamp // NS, stamp % NS
                msg.pose.position.z = float(self.depth)
                self.pose_pub.publish(msg)
                self.last_pose_ns = stamp
                time.sleep(period)

        self._feeding = True
        self._feeder = threading.Thread(target=feed, daemon=True)
        self._feeder.start()

    def stop_feeding(self):
        """Stop the pose feeder; return the stamp of its last pose, ns."""
        self._feeding = False
        if self._feeder is not None:
            self._feeder.join(timeout=5.0)
            self._feeder = None
        return self.last_pose_ns

    def wait_input_matched(self):
        """Wait until the node subscribes the pose (it does from configure on)."""
        assert wait_for(lambda: self.pose_pub.get_subscription_count() >= 1, TIMEOUT), \
            'the node did not subscribe the pose'

    def bring_up(self):
        """
        Feed the pose, configure, activate and wait until the ramp has ended; return the force.

        The ramp has ended when the wrench is at the full ``F_S`` of the fed depth; that force is
        returned, N.
        """
        self.start_feeding()
        assert self.change('configure')
        self.wait_input_matched()
        assert self.change('activate')
        full = f_static()
        assert wait_for(lambda: self.wrenches and
                        self.wrenches[-1][1] == pytest.approx(full, rel=1e-9), TIMEOUT)
        return full

    def wait_diagnostics_after(self, t_ns, count=1):
        """Wait for ``count`` /diagnostics messages stamped after ``t_ns``; return the last."""
        def later():
            got = [d for d in list(self.diags) if stamp_of(d) > t_ns]
            return got[count - 1] if len(got) >= count else None
        msg = wait_for(later, TIMEOUT)
        assert msg is not None, 'no /diagnostics'
        return msg

    def wrenches_since(self, t_ns):
        return [w for w in list(self.wrenches) if w[0] >= t_ns]


@pytest.fixture
def graph_factory():
    """Make :class:`LifecycleGraph` objects; close them all at the end of the test."""
    made = []

    def make(overrides=None):
        graph = LifecycleGraph(dict(CALM, **(overrides or {})))
        made.append(graph)
        return graph

    yield make
    for graph in made:
        graph.close()


def test_nothing_is_published_before_activation(graph_factory):
    """Unconfigured and inactive with the tool in tissue: no wrench, no phase, no event."""
    graph = graph_factory()
    graph.start_feeding()
    assert graph.state() == 'unconfigured'
    assert graph.pose_pub.get_subscription_count() == 0     # nothing subscribed yet
    assert graph.change('configure')
    assert graph.state() == 'inactive'
    graph.wait_input_matched()
    # the node spins and reports while inactive: its diagnostics say so, three periods later
    t = time.time_ns()
    values = diag_values(graph.wait_diagnostics_after(t, count=3))
    assert values['lifecycle_state'] == 'inactive'
    assert int(values['accepted_pose_count']) > 0          # input is received and checked
    assert values['ticks_count'] == '0'                    # the model is not stepped
    assert graph.wrenches == [] and graph.phases == [] and graph.events == []
    labels = [(m.start_state.label, m.goal_state.label) for m in graph.transitions]
    assert ('configuring', 'inactive') in labels, labels


def test_activation_ramps_the_force_in_when_the_tool_is_already_in_tissue(graph_factory):
    """
    Tool held at 5 mm before activation: the force goes 0 -> F_S(5 mm) over activation_ramp.

    The factor is ``(t_k - t_0) / activation_ramp`` clipped to [0, 1] with ``t_0`` the first
    tick (its input is fresh): every wrench equals ``F_S(x)`` times it, so no tick steps by
    more than the ramp allows (the plain node publishes the full force at its first tick).
    """
    ramp = 0.3
    graph = graph_factory({'activation_ramp': ramp})
    graph.start_feeding()
    assert graph.change('configure')
    graph.wait_input_matched()
    assert wait_for(lambda: diag_values(graph.diags[-1]).get('accepted_pose_count', '0') != '0'
                    if graph.diags else False, TIMEOUT), 'no pose reached the node'
    t_request = time.time_ns()
    assert graph.change('activate')
    assert graph.state() == 'active'
    full = f_static()
    assert wait_for(lambda: sum(1 for w in graph.wrenches_since(t_request)
                                if w[1] == pytest.approx(full, rel=1e-9)) >= 20, TIMEOUT), \
        'the force did not reach F_S(x)'
    got = graph.wrenches_since(t_request)
    assert graph.wrenches == got                      # nothing before the activation
    t0 = got[0][0]
    assert got[0][1] == 0.0
    for stamp, force in got:
        factor = min(1.0, max(0.0, (stamp - t0) / (ramp * NS)))
        assert force == pytest.approx(full * factor, abs=1e-6), (stamp - t0, force)
    ramping = [w for w in got if 0.0 < w[1] < full * (1 - 1e-9)]
    assert len(ramping) >= 10, 'too few ticks inside the ramp'
    # the ramp ends on time: the first full-force tick is ramp s after the first tick
    first_full = next(s for s, f in got if f == pytest.approx(full, rel=1e-9))
    assert ramp <= (first_full - t0) / NS <= ramp + 1.0     # + a stall of the host
    assert graph.phases and graph.phases[-1].phase_name == 'DEFORMATION'


def test_a_site_reset_while_active_ramps_the_force_in_again(graph_factory):
    """~/reset at full force: RESET event, the output drops to 0 and ramps in again."""
    from std_srvs.srv import Trigger

    ramp = 0.2
    graph = graph_factory({'activation_ramp': ramp})
    full = graph.bring_up()
    client = graph.drv.create_client(Trigger, f'{graph.fqn}/reset')
    assert client.wait_for_service(timeout_sec=TIMEOUT)
    t_request = time.time_ns()
    assert graph._call(client, Trigger.Request()).success
    assert wait_for(lambda: any(m.kind_name == 'RESET' for m in graph.events), TIMEOUT)
    reset_ns = stamp_of(next(m for m in graph.events if m.kind_name == 'RESET'))
    assert wait_for(lambda: sum(1 for w in graph.wrenches_since(reset_ns)
                                if w[1] == pytest.approx(full, rel=1e-9)) >= 5, TIMEOUT)
    after = graph.wrenches_since(t_request)
    zeros = [k for k, w in enumerate(after) if w[1] == 0.0]
    assert zeros and after[zeros[0]][0] == reset_ns        # 0 N at the reset tick
    t0 = after[zeros[-1]][0]                                # the ramp's first tick
    assert (t0 - reset_ns) / NS < 0.1
    for stamp, force in after[zeros[-1]:]:
        factor = min(1.0, (stamp - t0) / (ramp * NS))
        assert force == pytest.approx(full * factor, abs=1e-6), (stamp - t0, force)


def test_deactivate_stops_output_and_reactivation_ramps_in_again(graph_factory):
    """After deactivate: one zero wrench, the latched phase STALE, then silence; input runs."""
    graph = graph_factory({'activation_ramp': 0.05})
    full = graph.bring_up()
    t_request = time.time_ns()
    assert graph.change('deactivate')
    assert graph.state() == 'inactive'
    # the wrenches in flight arrive (reliable, in order), the last of them is the zero one
    assert wait_for(lambda: graph.wrenches[-1][1] == 0.0, TIMEOUT)
    n = len(graph.wrenches)
    last_stamp = graph.wrenches[-1][0]
    assert last_stamp >= t_request
    assert all(w[0] <= last_stamp for w in graph.wrenches)
    assert wait_for(lambda: graph.phases and graph.phases[-1].phase_name == 'STALE', TIMEOUT)
    poses = int(diag_values(graph.wait_diagnostics_after(time.time_ns()))
                ['accepted_pose_count'])
    # the silence to show: while the node accepts 200 more poses (0.4 s at 500 Hz)
    assert wait_for(lambda: int(diag_values(graph.diags[-1])['accepted_pose_count']) >=
                    poses + 200, TIMEOUT), 'the input stopped'
    assert diag_values(graph.diags[-1])['lifecycle_state'] == 'inactive'
    assert len(graph.wrenches) == n, 'a wrench after the deactivation'

    t_again = time.time_ns()
    assert graph.change('activate')
    assert wait_for(lambda: graph.wrenches_since(t_again) and
                    graph.wrenches[-1][1] == pytest.approx(full, rel=1e-9), TIMEOUT)
    again = graph.wrenches_since(t_again)
    assert again[0][1] == 0.0            # ramped in again, no step to the held force
    assert [m.kind_name for m in graph.events] == ['CONTACT']    # no fault, no reset


def test_stale_input_past_the_limit_gives_zero_wrench_fault_event_and_leaves_active(
        graph_factory):
    """Input stops for longer than stale_fault_timeout: zero wrench, FAULT, inactive."""
    limit = 0.4
    graph = graph_factory({'activation_ramp': 0.05, 'stale_timeout': 0.1,
                           'stale_fault_timeout': limit})
    graph.bring_up()
    last_pose = graph.stop_feeding()
    assert wait_for(lambda: graph.state() == 'inactive', TIMEOUT), 'still active'
    assert wait_for(lambda: any(m.kind_name == 'FAULT' for m in graph.events), TIMEOUT)
    fault = next(m for m in graph.events if m.kind_name == 'FAULT')
    assert 'input stale' in fault.detail and 'stale_fault_timeout' in fault.detail
    assert (fault.depth, fault.force) == (pytest.approx(DEPTH), 0.0)
    # the fault came after the limit (the node's clock is the wall clock of the stamps)
    assert limit <= (stamp_of(fault) - last_pose) / NS <= limit + 1.0
    kinds = [m.kind_name for m in graph.events]
    assert kinds.index('STALE') < kinds.index('FAULT'), kinds
    # the last wrench is zero, stamped at the fault; none after it
    assert wait_for(lambda: graph.wrenches[-1][1] == 0.0, TIMEOUT)
    assert graph.wrenches[-1][0] == stamp_of(fault)
    assert max(w[0] for w in graph.wrenches) == graph.wrenches[-1][0]
    labels = [(m.start_state.label, m.goal_state.label) for m in graph.transitions]
    assert wait_for(lambda: ('deactivating', 'inactive') in
                    [(m.start_state.label, m.goal_state.label) for m in graph.transitions],
                    TIMEOUT), labels
    diag = graph.wait_diagnostics_after(stamp_of(fault))
    values = diag_values(diag)
    assert diag.status[0].level == b'\x02'              # ERROR
    assert 'input stale' in values['lifecycle_fault']
    assert values['lifecycle_state'] == 'inactive' and values['lifecycle_fault_count'] == '1'
    n = len(graph.wrenches)
    graph.wait_diagnostics_after(time.time_ns(), count=2)
    assert len(graph.wrenches) == n


def test_a_model_fault_gives_zero_wrench_fault_event_and_leaves_active(graph_factory):
    """A model force that overflows (inf at 1.9 m): 0 N, FAULT, inactive at the first tick."""
    graph = graph_factory({'three_phase.fs_coeffs': [1e308, 1e308, 0.0]})
    graph.depth = 1.9
    graph.start_feeding()
    assert graph.change('configure')
    graph.wait_input_matched()
    assert wait_for(lambda: graph.diags and
                    diag_values(graph.diags[-1]).get('accepted_pose_count', '0') != '0',
                    TIMEOUT)
    assert graph.change('activate')
    assert wait_for(lambda: graph.state() == 'inactive', TIMEOUT), 'still active'
    assert wait_for(lambda: any(m.kind_name == 'FAULT' for m in graph.events), TIMEOUT)
    faults = [m for m in graph.events if m.kind_name == 'FAULT']
    assert len(faults) == 1 and 'non-finite model force' in faults[0].detail
    assert wait_for(lambda: graph.wrenches, TIMEOUT)
    assert all(f == 0.0 for _, f in graph.wrenches)
    assert len(graph.wrenches) <= 3          # the fault tick's wrench and the fault's zero


def test_bad_parameters_fail_configure_until_they_are_fixed(graph_factory):
    """``configure`` refuses a negative stiffness (unconfigured, FAULT event); fixed, it passes."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    graph = graph_factory({'three_phase.fs_coeffs': [-100.0, 0.0, 0.0]})
    assert wait_for(lambda: graph.node._event_pub.get_subscription_count() >= 1, TIMEOUT)
    assert not graph.change('configure')
    assert graph.state() == 'unconfigured'
    assert wait_for(lambda: graph.events, TIMEOUT), 'no FAULT event'
    (fault,) = graph.events
    assert fault.kind_name == 'FAULT' and 'configure failed' in fault.detail
    assert 'negative stiffness' in fault.detail, fault.detail
    assert graph.node.configure_error and graph.pose_pub.get_subscription_count() == 0

    client = graph.drv.create_client(SetParameters, f'{graph.fqn}/set_parameters')
    assert client.wait_for_service(timeout_sec=TIMEOUT)
    good = Parameter('three_phase.fs_coeffs', value=[8766.0, 2.087e6, 8e6])
    result = graph._call(client, SetParameters.Request(parameters=[good.to_parameter_msg()]))
    assert result.results[0].successful
    assert graph.change('configure')
    assert graph.state() == 'inactive'
    assert graph.wrenches == []


def test_cleanup_undoes_configure_and_shutdown_from_active_publishes_zero(graph_factory):
    """cleanup: the inputs go, a new configure and activate work; shutdown: 0 N, finalized."""
    graph = graph_factory({'activation_ramp': 0.05})
    graph.start_feeding()
    assert graph.change('configure')
    graph.wait_input_matched()
    assert graph.change('cleanup')
    assert graph.state() == 'unconfigured'
    assert wait_for(lambda: graph.pose_pub.get_subscription_count() == 0, TIMEOUT)
    assert graph.change('configure') and graph.change('activate')
    full = f_static()
    assert wait_for(lambda: graph.wrenches and
                    graph.wrenches[-1][1] == pytest.approx(full, rel=1e-9), TIMEOUT)
    assert graph.change('shutdown')
    assert graph.state() == 'finalized'
    assert wait_for(lambda: graph.wrenches[-1][1] == 0.0, TIMEOUT)
    assert wait_for(lambda: graph.pose_pub.get_subscription_count() == 0, TIMEOUT)


def _start(args):
    return subprocess.Popen(
        [sys.executable, '-m', 'tissue_force_ros.nodes.managed_force_node'] + args,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env=dict(os.environ, PYTHONUNBUFFERED='1'))


def test_executable_autostart_publishes_and_refuses_bad_parameters():
    """``--autostart``: configured and active without a call; bad parameters: exit code 1."""
    from test_namespaces import Driver   # noqa: I100 - sibling test module

    bad = _start(['--autostart', '--ros-args', '-p', 'three_phase.fs_coeffs:=[-100.0,0.0,0.0]'])
    ns = '/x' + uuid.uuid4().hex[:10]
    good = _start(['--autostart', '--ros-args', '-r', f'__ns:={ns}', '-r',
                   f'/diagnostics:={ns}/diagnostics', '-p', 'rate_hz:=200.0',
                   '-p', 'stale_fault_timeout:=0.0'])     # no input comes: no stale fault
    drv = Driver('autostart_client')
    wrenches = []
    try:
        from tissue_force_ros import interfaces
        e = interfaces.topic('force_node', 'wrench')
        drv.subscribe(e, f'{ns}/tissue_force/wrench', wrenches)
        assert wait_for(lambda: len(wrenches) >= 5, 60.0), 'no wrench from --autostart'
        out_bad, _ = bad.communicate(timeout=60.0)
    finally:
        drv.close()
        good.send_signal(signal.SIGINT)
        try:
            out_good, _ = good.communicate(timeout=15.0)
        except subprocess.TimeoutExpired:
            good.kill()
            out_good, _ = good.communicate()
        if bad.poll() is None:
            bad.kill()
            bad.communicate()
    assert all(m.wrench.force.z == 0.0 for m in wrenches)     # no input: zero, waiting
    assert good.returncode == 0, out_good
    assert 'active' in out_good
    assert bad.returncode == 1, out_bad
    assert 'negative stiffness' in out_bad and 'configure failed' in out_bad, out_bad
