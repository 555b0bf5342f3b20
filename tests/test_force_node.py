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
Force node on a live ROS graph (no mocks): streams, batch agreement, stale, fuzz.

The node runs in this process with its own rclpy Context, spun by the executor its ``main()``
uses, in a thread of its own; a driver node (another thread, same context) publishes the tool
pose and twist at 1 kHz from the wall clock and records every output. The session's
ROS_DOMAIN_ID and localhost discovery come from ``conftest.py``. Each graph also has a prefix of
its own, so that another test session that drew the same domain (1 in 102 for two sessions) cannot
mix its messages in: the node runs in a namespace of that name (its relative topic names move
there; the absolute ``/diagnostics`` and ``/clock`` are remapped under it) unless it loads a
parameter file keyed ``force_node:`` (the node in the root namespace): then every topic is
remapped.
"""

import math
import re
import threading
import time
import uuid

import numpy as np
import pytest

#: a live node against the wall clock: ``make test`` runs these alone, before the rest
#: (conftest.py), so that a diagnosis beside them cannot stall the graph they time
pytestmark = pytest.mark.live_timing

NS = 1_000_000_000


def wait_for(predicate, timeout, step=0.01):
    """Poll ``predicate`` until it is true or ``timeout`` s passed; return its last value."""
    end = time.monotonic() + timeout
    while True:
        value = predicate()
        if value or time.monotonic() > end:
            return value
        time.sleep(step)


def under(ns, entry):
    """Return the name of a force node topic entry under the graph prefix ``ns``."""
    return f'{ns}/{entry["name"].lstrip("/")}'


def isolation_args(ns, namespace=True):
    """
    Return ``--ros-args`` putting the force node's topics under ``ns``.

    In the namespace ``ns`` the relative names move there by themselves; only the absolute
    ``/diagnostics`` is remapped. Without the namespace (a parameter file keyed ``force_node:``)
    every topic is remapped.
    """
    from tissue_force_ros import interfaces

    args = ['--ros-args'] + (['-r', f'__ns:={ns}'] if namespace else [])
    for e in interfaces.load_topics()['force_node'].values():
        if e['kind'] == 'topic' and (not namespace or e['name'].startswith('/')):
            args += ['-r', f'{e["name"]}:={under(ns, e)}']
    return args


class Graph:
    """A force node and a driver node in one context, each spun in its own thread."""

    def __init__(self, overrides=None, cli_args=None, trace=0, sim_time=False, namespaced=None):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter

        from tissue_force_ros import interfaces
        from tissue_force_ros.nodes import force_node as fn

        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.ns = '/g' + uuid.uuid4().hex[:10]
        if namespaced is None:    # a parameter file keyed `force_node:` names the root one
            namespaced = '--params-file' not in (cli_args or [])
        self.fqn = f'{self.ns}/force_node' if namespaced else '/force_node'
        args = list(cli_args or ['--ros-args']) + isolation_args(self.ns, namespaced)[1:]
        overrides = dict(overrides or {})
        if sim_time:      # the node's time from this graph's own /clock
            overrides['use_sim_time'] = True
            args += ['-r', f'/clock:={self.ns}/clock']
        params = [Parameter(k, value=v) for k, v in overrides.items()]
        self.node = fn.ForceNode(context=self.ctx, parameter_overrides=params,
                                 cli_args=args, trace_length=trace)
        self.drv = rclpy.create_node('driver', namespace=self.ns, context=self.ctx)

        def entry(key):
            e = interfaces.topic('force_node', key)
            e['name'] = under(self.ns, e)
            return e

        def pub(key):
            e = entry(key)
            return self.drv.create_publisher(interfaces.msg_type(e), e['name'],
                                             interfaces.qos_profile(e))

        self.pose_pub, self.twist_pub = pub('pose'), pub('twist')
        self.clock_pub = None
        if sim_time:
            from rosgraph_msgs.msg import Clock
            self.clock_pub = self.drv.create_publisher(Clock, f'{self.ns}/clock', 10)
            self.clock_type = Clock
        self.pose_type = interfaces.msg_type(entry('pose'))
        self.twist_type = interfaces.msg_type(entry('twist'))
        self.wrenches, self.phases, self.events, self.diags = [], [], [], []

        def on_wrench(m):
            f = m.wrench.force
            self.wrenches.append((stamp_of(m),
                                  f.x, f.y, f.z, time.time_ns(), m.header.frame_id))

        for key, store in (('phase', self.phases), ('events', self.events),
                           ('diagnostics', self.diags)):
            e = entry(key)
            self.drv.create_subscription(interfaces.msg_type(e), e['name'], store.append,
                                         interfaces.qos_profile(e))
        e = entry('wrench')
        self.drv.create_subscription(interfaces.msg_type(e), e['name'], on_wrench,
                                     interfaces.qos_profile(e))
        self._stop = False
        self._executors = [fn.make_executor(fn.DEFAULT_EXECUTOR, context=self.ctx),
                           SingleThreadedExecutor(context=self.ctx)]
        self._executors[0].add_node(self.node)
        self._executors[1].add_node(self.drv)
        self._threads = [threading.Thread(target=self._spin, args=(ex,), daemon=True)
                         for ex in self._executors]
        for th in self._threads:
            th.start()

    def _spin(self, executor):
        while not self._stop and self.ctx.ok():
            executor.spin_once(timeout_sec=0.05)

    def wait_diagnostics_after(self, t_ns, timeout=3.0):
        """Wait for a /diagnostics message stamped after ``t_ns``; return whether it came."""
        return wait_for(lambda: any(stamp_of(d) > t_ns for d in self.diags), timeout)

    def close(self):
        """Stop the threads, destroy the nodes and shut the context down."""
        import rclpy

        self._stop = True
        for th in self._threads:
            th.join(timeout=5.0)
        for ex in self._executors:
            ex.shutdown()
        self.node.destroy_node()
        self.drv.destroy_node()
        rclpy.try_shutdown(context=self.ctx)

    # --- driving ------------------------------------------------------------------------------
    def pose_msg(self, stamp_ns, z, frame='tissue', x=0.0, y=0.0, q=(0.0, 0.0, 0.0, 1.0),
                 nanosec=None):
        """Return a PoseStamped at ``stamp_ns`` with the tip at ``(x, y, z)``."""
        m = self.pose_type()
        m.header.stamp.sec = stamp_ns // NS
        m.header.stamp.nanosec = stamp_ns % NS if nanosec is None else nanosec
        m.header.frame_id = frame
        m.pose.position.x, m.pose.position.y, m.pose.position.z = float(x), float(y), float(z)
        (m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
         m.pose.orientation.w) = (float(c) for c in q)
        return m

    def twist_msg(self, stamp_ns, vz, frame='tissue', vx=0.0):
        """Return a TwistStamped at ``stamp_ns`` with linear velocity ``(vx, 0, vz)``."""
        m = self.twist_type()
        m.header.stamp.sec = stamp_ns // NS
        m.header.stamp.nanosec = stamp_ns % NS
        m.header.frame_id = frame
        m.twist.linear.x, m.twist.linear.z = float(vx), float(vz)
        return m

    def stream(self, duration, x_of_t, v_of_t=None, rate=1000.0, frame='tissue'):
        """
        Publish poses (and twists when ``v_of_t`` is given) at ``rate`` for ``duration`` s.

        Each sample is stamped with the wall clock at publication and placed at
        ``x_of_t(stamp - start)``, so pose and stamp agree exactly whatever the jitter.

        :return: ``(start ns, stamps ns, x m, v m/s)`` arrays of what was published.
        """
        start = time.time_ns()
        period = int(NS / rate)
        stamps, xs, vs = [], [], []
        k = 0
        while True:
            wait = start + k * period - time.time_ns()
            if wait > 0:
                time.sleep(wait / NS)
            stamp = time.time_ns()
            t = (stamp - start) / NS
            if t > duration:
                break
            x = float(x_of_t(t))
            self.pose_pub.publish(self.pose_msg(stamp, x, frame=frame))
            v = 0.0
            if v_of_t is not None:
                v = float(v_of_t(t))
                self.twist_pub.publish(self.twist_msg(stamp, v))
            stamps.append(stamp)
            xs.append(x)
            vs.append(v)
            k += 1
        return start, np.array(stamps, dtype=np.int64), np.array(xs), np.array(vs)

    def sim_stream(self, t0_ns, duration, x_of_t, rate=1000.0):
        """
        Drive the node in sim time: per step, /clock = ``t0_ns + k / rate``, then a pose there.

        Steps are paced by the wall clock at ``rate``; the pose at sim time ``t`` (s after
        ``t0_ns``) is at depth ``x_of_t(t)``. Returns the stamps (ns) and depths published.
        """
        period = int(NS / rate)
        start = time.monotonic_ns()
        clock = self.clock_type()
        stamps, xs = [], []
        for k in range(int(duration * rate) + 1):
            wait = start + k * period - time.monotonic_ns()
            if wait > 0:
                time.sleep(wait / NS)
            stamp = t0_ns + k * period
            clock.clock.sec, clock.clock.nanosec = stamp // NS, stamp % NS
            self.clock_pub.publish(clock)
            x = float(x_of_t(k / rate))
            self.pose_pub.publish(self.pose_msg(stamp, x))
            stamps.append(stamp)
            xs.append(x)
        return np.array(stamps, dtype=np.int64), np.array(xs)

    def axial(self, since_ns=0, until_ns=None):
        """Return ``(stamps ns, F N)`` of the wrenches, ``F = -f . u`` with ``u = +z``."""
        rows = [w for w in list(self.wrenches)
                if w[0] >= since_ns and (until_ns is None or w[0] <= until_ns)]
        return (np.array([w[0] for w in rows], dtype=np.int64),
                np.array([-w[3] for w in rows]))

    def call(self, srv_type, key, request, timeout=5.0):
        """Call service ``key`` (``'reset'``, ``'set_preset'``) of the force node."""
        client = self.drv.create_client(srv_type, f'{self.fqn}/{key}')
        try:
            assert client.wait_for_service(timeout_sec=timeout), f'no service {key}'
            future = client.call_async(request)
            assert wait_for(future.done, timeout), f'{key} did not answer'
            return future.result()
        finally:
            self.drv.destroy_client(client)


def stamp_of(msg):
    """Return the header stamp of ``msg`` in ns."""
    return msg.header.stamp.sec * NS + msg.header.stamp.nanosec


def diag_values(msg):
    """Return ``{key: value}`` of the force node status of a DiagnosticArray."""
    for status in msg.status:
        if 'force_node' in status.name:
            return {kv.key: kv.value for kv in status.values}
    return {}


def motion_spec():
    """
    Insert at 250 mm/min to 13 mm (fracture near 11.1 mm), hold, retract at 500 mm/min.

    The stage accelerates at 2 m/s^2 (speed changes within 2-4 ms, 4-17 um of travel), so the
    path dependence of the front force on the speed during a stop stays below 0.5 N.
    """
    return {'rate_hz': 20000, 'accel': 2.0, 'approach': 0.001,
            'insertions': [{'speed': '250 mm/min', 'depth': '13 mm', 'hold': 0.3,
                            'retract_speed': '500 mm/min', 'pause': 0.15}]}


@pytest.fixture(scope='module')
def insertion_run():
    """Run one insert -> hold -> retract on a live node; yield the recording."""
    from tissue_force_ros.model.motion import build_motion

    motion = build_motion(motion_spec())
    # Scheduling stalls of tens of ms happen on a shared test host: a long stale timeout keeps
    # the insertion whole (staleness has its own test) and a long extrapolation horizon keeps
    # the node's depth on the constant-speed trajectory through a stall.
    graph = Graph({'stale_timeout': 0.25, 'max_extrapolation': 0.1}, trace=20000)
    try:
        assert wait_for(lambda: graph.phases, 3.0), 'no latched phase from the node'
        time.sleep(0.3)   # discovery of the pose/twist publishers

        def x_of_t(t):
            return np.interp(t, motion.t, motion.x)

        def v_of_t(t):
            return np.interp(t, motion.t, motion.v)

        start, stamps, xs, vs = graph.stream(motion.t[-1], x_of_t, v_of_t)
        # let the node go stale after the last pose
        wait_for(lambda: any(m.kind_name == 'STALE' for m in graph.events), 3.0)
        time.sleep(0.05)
    finally:
        graph.close()      # before the other tests: one force node on the graph at a time
    yield {'graph': graph, 'motion': motion, 'start': start, 'stamps': stamps, 'x': xs,
           'v': vs, 'wrenches': list(graph.wrenches), 'phases': list(graph.phases),
           'events': list(graph.events), 'trace': list(graph.node.trace)}


def batch_prediction(run, tick_ns):
    """Return ``model.simulate`` of the published poses and twists at the tick times."""
    from tissue_force_ros.model import Effects, ThreePhaseModel
    from tissue_force_ros.model.presets import sheep_cof_2019

    t = (tick_ns - tick_ns[0]) / NS
    ts = (run['stamps'] - tick_ns[0]) / NS
    x = np.interp(t, ts, run['x'])
    v = np.interp(t, ts, run['v'])
    return ThreePhaseModel(sheep_cof_2019(), Effects()).simulate(t, x, v)


def test_wrench_matches_batch_prediction(insertion_run):
    """
    1 kHz poses + twists -> wrenches equal to the batch core on the same poses and ticks.

    The batch runs ``model.simulate`` at the wrench stamps (the tick times) with the depth and
    speed interpolated between the published samples. Ticks that fall in a gap of the driver's
    publishing (> 5 ms between two poses: the driver thread stalled) are left out: there the
    batch interpolates towards a pose that the node, being causal, could not know yet (seen on
    a loaded host: the batch starting the retraction tens of ms early). Tolerance, up to the
    stop of the insertion (constant speed, path independent): the same value to 1e-6 N on at
    least half of the ticks (measured: about 90 %: on the constant-speed parts the node's
    first-order extrapolation gives the same depth); |dF| <= 0.5 N + 1 % of |F| on 97 % of the
    ticks; and <= 5 N + 2 % on every tick but the five around the fracture (one tick of timing
    there is the jump from F_S(X_f) to G(v)). From the stop on (hold, retraction), |dF| <=
    0.5 N + 3 % + D on 95 % of the ticks. The front force integrates a(v) dx with each step's
    speed, so a tick merged over the deceleration by a host stall of length T (the node then
    steps the last v T of cutting at the new speed) leaves an offset D = |a(v) - a(0)| v T
    that persists through the hold; T is the longest step of the node's trace around the stop
    (measured at a load average of 9-10 on 2 CPUs: offsets of 2.5-6.3 N at 200 N on up to 10 %
    of the ticks, the same with the node before its raw-input change). The unloading on
    retraction (1.7 N per ms) turns a late tick into a large error, hence 95 %. In the same way a
    step of length T over the fracture moves the fracture point by up to v T deeper and leaves
    |a(v)| v T on the front force (measured once at that load: 21 N after a stall there); both
    allowances come from the node's own longest step near the event (0.3-4 N measured).
    """
    from tissue_force_ros.model.presets import sheep_cof_2019

    run = insertion_run
    first, last = run['stamps'][0] + 2_000_000, run['stamps'][-1]
    ticks, f_node = run['graph'].axial(first, last)
    assert ticks.size > 1000, f'the node ran only {ticks.size} ticks'
    sim = batch_prediction(run, ticks)
    stamps = run['stamps']
    k = np.clip(np.searchsorted(stamps, ticks, side='right') - 1, 0, stamps.size - 2)
    in_gap = stamps[k + 1] - stamps[k] > 5_000_000
    # the ticks compared are those outside the gaps: enough of them, whatever the host's load
    # (two test workers on two cores stalled the driver on 21 % of the ticks once)
    assert np.count_nonzero(~in_gap) > 1000, \
        f'{np.mean(in_gap):.0%} of the ticks in publishing gaps, {np.count_nonzero(~in_gap)} left'
    err = np.abs(f_node - sim.force)
    t_stop = run['start'] + int(run['motion'].t[np.flatnonzero(run['motion'].v > 0)[-1]] * NS)
    pre = (ticks < t_stop) & ~in_gap
    post = (ticks >= t_stop) & ~in_gap
    summary = f'error p50/p99/max {np.percentile(err, 50):.3g}/{np.percentile(err, 99):.3g}/' \
              f'{err.max():.3g} N over {err.size} ticks ({np.count_nonzero(in_gap)} in ' \
              f'publishing gaps); before the stop p99 {np.percentile(err[pre], 99):.3g} N, ' \
              f'after it p95 {np.percentile(err[post], 95):.3g} N'
    # host stalls: a step of length T over the fracture or the stop leaves a lasting offset
    coeffs = sheep_cof_2019().cut_slope_coeffs
    v_ins = float(run['motion'].v.max())
    a_ins = sum(c * v_ins ** n for n, c in enumerate(coeffs))
    frac = sim.event_indices(0)
    assert frac.size == 1, 'the batch core must fracture once'
    t_frac = ticks[frac[0]]

    def longest_step(t_ns):     # the steps of the two ticks at or after t_ns span it
        steps = [r[3] for r in run['trace'] if r[0] >= t_ns][:2]
        return max(steps, default=0.1)

    d_frac = abs(a_ins) * v_ins * longest_step(t_frac)
    d_stop = abs(a_ins - coeffs[0]) * v_ins * longest_step(t_stop)
    allow = np.where(ticks > t_frac, d_frac, 0.0) + np.where(ticks >= t_stop, d_stop, 0.0)
    summary += f'; stall offsets allowed {d_frac:.3g} N (fracture) {d_stop:.3g} N (stop)'
    assert np.mean(err[pre] < 1e-6) >= 0.5, summary
    assert np.mean(err[pre] <= 0.5 + 0.01 * np.abs(sim.force[pre]) + allow[pre]) >= 0.97, \
        summary
    assert np.mean(err[post] <= 0.5 + 0.03 * np.abs(sim.force[post]) + allow[post]) >= 0.95, \
        summary
    mask = pre.copy()
    mask[max(0, frac[0] - 10):frac[0] + 11] = False
    # a pose that reaches the node a tick late under CPU load moves the fracture by a tick or
    # two; away from it at most 0.2 % of the ticks may miss the bound
    bad = err[mask] > 5.0 + 0.02 * np.abs(sim.force[mask]) + allow[mask]
    assert np.mean(bad) <= 0.002, summary
    assert np.all(np.isfinite(f_node))
    assert sim.force.max() > 200.0     # the test does reach the interesting range
    print(summary)


def test_trace_steps_are_the_batch_core(insertion_run):
    """
    The node's own steps (depth, speed, instant) through model.simulate give its forces exactly.

    A step's instant is the one its depth stands for (the trace's last column): the tick time,
    the pose's stamp plus the capped hold, or a missed pose's stamp in a late tick's catch-up.
    """
    from tissue_force_ros.model import Effects, ThreePhaseModel
    from tissue_force_ros.model.presets import sheep_cof_2019

    trace = insertion_run['trace']
    rows = [r for r in trace if r[6] != 6]     # stepped ticks with fresh input
    first = trace.index(rows[0])
    rows = trace[first:]
    tick = np.array([r[8] for r in rows], dtype=np.int64)
    assert np.all(np.diff(tick) >= 0)
    x = np.array([r[1] for r in rows])
    v = np.array([r[2] for r in rows])
    f_model = np.array([r[4] for r in rows])
    sim = ThreePhaseModel(sheep_cof_2019(), Effects()).simulate((tick - tick[0]) / NS, x, v,
                                                                dt0=rows[0][3])
    np.testing.assert_allclose(f_model, sim.force, rtol=1e-12, atol=1e-9)
    # discrete energy of the published force along the node's depth: >= 0 (passive)
    f_pub = np.array([r[5] for r in rows])
    assert np.sum(f_pub[1:] * np.diff(x)) >= 0.0


def test_phase_and_event_sequence_insert_hold_retract(insertion_run):
    run = insertion_run
    names = [m.phase_name for m in run['phases']]
    # the latched first phase is STALE (no input yet), then the insertion, then STALE again
    assert names == ['STALE', 'FREE', 'DEFORMATION', 'CUTTING', 'BEHIND_FRONT', 'EXITED',
                     'STALE'], names
    kinds = [m.kind_name for m in run['events']]
    assert kinds == ['CONTACT', 'FRACTURE', 'EXIT', 'STALE'], kinds
    fracture = run['events'][1]
    assert 10.5e-3 < fracture.depth < 11.6e-3          # X_f(250 mm/min) = 11.09 mm
    assert fracture.velocity == pytest.approx(250e-3 / 60, rel=0.01)
    assert 400.0 < fracture.force < 700.0               # G(250 mm/min) = 465.6 N
    cutting = run['phases'][3]
    # the phase is the tick's, at its depth; the event is the step's that raised it, which is
    # a missed pose's when a late tick catches up (a host stall): then up to the stall earlier
    assert cutting.model == 'three_phase'
    assert 0.0 <= cutting.depth - fracture.depth <= 0.1e-3    # a 25 ms stall at 250 mm/min
    for m in run['phases'] + run['events']:
        assert all(math.isfinite(val) for val in (m.depth, m.velocity, m.force))
        assert m.header.frame_id == 'tissue'


def test_stale_input_ramps_to_zero_then_recovers():
    """
    Hold still at 5 mm, stop publishing 0.4 s, publish again: ramp, STALE, RECOVERED.

    The timeout and ramp are 0.1 s each here (defaults 20 and 50 ms) so that a scheduling
    stall of the shared test host rarely adds a stale episode of its own; one that does (more
    than 0.1 s without input) is allowed only as the node counted it on /diagnostics
    (``stale_episodes_count``) and reported it (a STALE, RECOVERED pair, whose ticks the force
    checks leave out). The gap's STALE event must come at the node's first tick past the
    timeout (from its trace), however late the host lets that tick come.
    """
    from tissue_force_ros.model.presets import sheep_cof_2019

    timeout, ramp = 0.1, 0.1
    graph = Graph({'stale_timeout': timeout, 'stale_ramp_time': ramp,
                   'diagnostics_period': 0.2}, trace=20000)
    try:
        assert wait_for(lambda: graph.phases, 3.0)
        time.sleep(0.3)
        depth = 0.005
        _, stamps1, _, _ = graph.stream(0.6, lambda t: depth)
        time.sleep(0.4)
        _, stamps2, _, _ = graph.stream(0.3, lambda t: depth)
        assert wait_for(lambda: any(m.kind_name == 'STALE' and stamp_of(m) > stamps2[-1]
                                    for m in graph.events), 3.0), 'no STALE after the input'
        t_end = time.time_ns()
        assert graph.wait_diagnostics_after(t_end)
        episodes = int(diag_values(graph.diags[-1])['stale_episodes_count'])
        trace = np.array([r[0] for r in list(graph.node.trace)], dtype=np.int64)
    finally:
        graph.close()
    events = list(graph.events)
    kinds = [m.kind_name for m in events]
    assert episodes >= 2 and \
        kinds == ['CONTACT'] + ['STALE', 'RECOVERED'] * (episodes - 1) + ['STALE'], \
        (kinds, episodes)
    names = [m.phase_name for m in graph.phases]
    assert names == ['STALE'] + ['DEFORMATION', 'STALE'] * episodes, (names, episodes)
    last = stamps1[-1]
    gap = [i for i, m in enumerate(events)
           if m.kind_name == 'STALE' and last < stamp_of(m) < stamps2[0]]
    assert len(gap) == 1, kinds
    stale_event, recovered = events[gap[0]], events[gap[0] + 1]
    stale_ns = stamp_of(stale_event)
    k = int(np.searchsorted(trace, stale_ns))
    assert 0 < k < trace.size and trace[k] == stale_ns, 'the STALE tick is not in the trace'
    delay = (stale_ns - last) / NS
    # at the first tick past the timeout: the tick before it was within it
    assert (trace[k - 1] - last) / NS <= timeout < delay, (delay, (trace[k - 1] - last) / NS)
    f_static = sheep_cof_2019().f_static(depth)
    ticks, force = graph.axial(last - 100_000_000, stamps2[-1])
    other = np.zeros(ticks.size, dtype=bool)       # in a stale episode of a host stall
    for i, m in enumerate(events[:-1]):
        if m.kind_name == 'STALE' and i != gap[0]:
            other |= (ticks >= stamp_of(m)) & (ticks < stamp_of(events[i + 1]))
    age = (ticks - last) / NS
    before = (age <= timeout) & ~other
    np.testing.assert_allclose(force[before & (age > -0.05)], f_static, rtol=1e-6)
    during = (age > timeout) & (ticks < stamps2[0])
    expected = f_static * np.clip(1.0 - (age[during] - timeout) / ramp, 0.0, 1.0)
    np.testing.assert_allclose(force[during], expected, rtol=1e-6, atol=1e-9)
    assert np.all(force[during & (age > timeout + ramp)] == 0.0)
    after = (ticks >= stamp_of(recovered)) & ~other     # from the first fresh tick on
    assert np.count_nonzero(after) > 50
    np.testing.assert_allclose(force[after], f_static, rtol=1e-6)


def test_velocity_from_poses_without_twist():
    """Pose-only input: the filtered speed converges to the true speed after 3 tau."""
    speed = 0.004
    graph = Graph({'velocity_cutoff_hz': 20.0}, trace=5000)
    try:
        assert wait_for(lambda: graph.phases, 3.0)
        time.sleep(0.3)
        graph.stream(0.6, lambda t: -0.004 + speed * t)
        time.sleep(0.2)
        trace = list(graph.node.trace)
        diag = graph.node.diagnostics_values()[2]
    finally:
        graph.close()
    fresh = [r for r in trace if r[6] != 6]
    t0 = fresh[0][0]
    late = [r[2] for r in fresh if (r[0] - t0) / NS > 0.1]    # > 3 tau = 24 ms, and margin
    assert len(late) > 100
    assert np.median(late) == pytest.approx(speed, rel=0.01)
    assert dict(diag)['velocity_source'] == 'none'    # stale again at the end


def test_fuzzed_input_never_reaches_the_output():
    """10 000 fuzzed pose/twist messages: node alive, no NaN out, every message counted."""
    from std_srvs.srv import Trigger

    rng = np.random.default_rng(20260613)
    graph = Graph()
    sent = {'valid_pose': 0, 'valid_twist': 0}
    kinds = ['nan_pos', 'inf_pos', 'nan_quat', 'huge', 'jump', 'reversed', 'duplicate',
             'frame', 'future', 'bad_nanosec', 'twist_nan', 'twist_fast', 'twist_frame',
             'valid_pose', 'valid_twist']
    expected_reason = {
        'nan_pos': 'rejected_pose_non_finite_count', 'inf_pos': 'rejected_pose_non_finite_count',
        'nan_quat': 'rejected_pose_non_finite_count',
        'huge': 'rejected_pose_out_of_workspace_count', 'jump': 'rejected_pose_jump_count',
        'reversed': 'rejected_pose_out_of_order_count',
        'duplicate': 'rejected_pose_duplicate_count', 'frame': 'rejected_pose_wrong_frame_count',
        'future': 'rejected_pose_future_stamp_count',
        'bad_nanosec': 'rejected_pose_bad_stamp_count',
        'twist_nan': 'rejected_twist_non_finite_count',
        'twist_fast': 'rejected_twist_overspeed_count',
        'twist_frame': 'rejected_twist_wrong_frame_count',
    }
    try:
        assert wait_for(lambda: graph.phases, 3.0)
        time.sleep(0.3)
        counter = graph.node._gate.counter
        last_ns = time.time_ns()
        graph.pose_pub.publish(graph.pose_msg(last_ns, 0.002))
        sent['valid_pose'] += 1
        n = 10_000
        for i in range(n - 1):
            kind = kinds[rng.integers(len(kinds))]
            now = time.time_ns()
            z = 0.002 + 0.001 * math.sin(i * 1e-3)
            pub, msg = graph.pose_pub, None
            if kind == 'nan_pos':
                msg = graph.pose_msg(now, math.nan)
            elif kind == 'inf_pos':
                msg = graph.pose_msg(now, z, x=-math.inf)
            elif kind == 'nan_quat':
                msg = graph.pose_msg(now, z, q=(0.0, math.nan, 0.0, 1.0))
            elif kind == 'huge':
                msg = graph.pose_msg(now, float(rng.choice([1e12, -1e300, 3.0])))
            elif kind == 'jump':
                msg = graph.pose_msg(now, z + 0.5)
            elif kind == 'reversed':
                msg = graph.pose_msg(last_ns - int(rng.integers(1, 10**9)), z)
            elif kind == 'duplicate':
                msg = graph.pose_msg(last_ns, z)
            elif kind == 'frame':
                msg = graph.pose_msg(now, z, frame=str(rng.choice(['world', '', 'tool'])))
            elif kind == 'future':
                msg = graph.pose_msg(now + 5 * NS, z)
            elif kind == 'bad_nanosec':
                msg = graph.pose_msg(now, z, nanosec=int(rng.integers(NS, 2**32)))
            elif kind == 'twist_nan':
                pub, msg = graph.twist_pub, graph.twist_msg(now, math.nan)
            elif kind == 'twist_fast':
                pub, msg = graph.twist_pub, graph.twist_msg(now, 0.0, vx=50.0)
            elif kind == 'twist_frame':
                pub, msg = graph.twist_pub, graph.twist_msg(now, 0.0, frame='map')
            elif kind == 'valid_twist':
                pub, msg = graph.twist_pub, graph.twist_msg(now, 1e-3 * math.cos(i * 1e-3))
            else:
                msg = graph.pose_msg(now, z)
                last_ns = now
            pub.publish(msg)
            sent[kind] = sent.get(kind, 0) + 1
            # flow control: the input QoS is best effort with a queue of 10, so keep at most
            # 4 messages in flight (the node counts what it received)
            wait_for(lambda: i + 2 - sum(counter.received.values()) <= 4, 1.0, step=2e-4)
        t_end = time.time_ns()
        assert graph.wait_diagnostics_after(t_end + 200_000_000)
        diag = diag_values(graph.diags[-1])
        reset = graph.call(Trigger, 'reset', Trigger.Request())
    finally:
        graph.close()
    assert reset.success
    received = int(diag['received_pose_count']) + int(diag['received_twist_count'])
    accepted = int(diag['accepted_pose_count']) + int(diag['accepted_twist_count'])
    assert accepted + int(diag['rejected_total_count']) == received
    lost = n - received
    assert lost <= 5, f'only {received} of {n} messages reached the node'
    for key in set(expected_reason.values()):
        total = sum(sent.get(kind, 0) for kind, k2 in expected_reason.items() if k2 == key)
        assert total - lost <= int(diag[key]) <= total, (key, diag[key], total)
    assert sent['valid_pose'] - lost <= int(diag['accepted_pose_count']) <= sent['valid_pose']
    assert sent['valid_twist'] - lost <= int(diag['accepted_twist_count']) \
        <= sent['valid_twist']
    forces = np.array([w[1:4] for w in graph.wrenches])
    assert forces.size and np.all(np.isfinite(forces))
    assert np.abs(forces).max() <= 1000.0
    for m in graph.phases + graph.events:
        assert all(math.isfinite(val) for val in (m.depth, m.velocity, m.force))
    assert any(m.kind_name == 'FAULT' and 'rejected input' in m.detail for m in graph.events)


def test_backward_time_jump_resets_the_site_and_accepts_the_new_stamps():
    """
    Sim time: an insertion to fracture, /clock jumps back, the same insertion again.

    As a looped replay does: the second pass repeats the first one's stamps. The node must
    reset the site (RESET event, phase FREE), forget the last input stamps (else the whole
    second pass is rejected as out of order) and track the second pass as it did the first.
    The model fractures at 2 mm (X_f, G and a(v) constant) so that a pass takes 0.5 s.
    """
    t0 = 1000 * NS
    graph = Graph({'three_phase.xf_coeffs': [0.002, 0.0, 0.0],
                   'three_phase.ff_coeffs': [30.0, 0.0, 0.0],
                   'three_phase.cut_slope_coeffs': [0.0] * 5,
                   'stale_timeout': 0.25, 'diagnostics_period': 0.05,
                   # a loaded host lets the node's /clock fall behind the poses by more than
                   # the default 20 ms; future stamps are not what this test is about
                   'future_tolerance': 0.1}, sim_time=True)
    try:
        assert wait_for(lambda: graph.clock_pub.get_subscription_count() > 0
                        and graph.pose_pub.get_subscription_count() > 0, 5.0)
        time.sleep(0.2)

        def x_of_t(t):
            return -0.001 + 0.01 * t        # 10 mm/s from 1 mm outside: contact at 0.1 s

        stamps1, _ = graph.sim_stream(t0, 0.5, x_of_t)
        wait_for(lambda: 'FRACTURE' in [m.kind_name for m in graph.events], 2.0)
        n1 = len(graph.wrenches)
        stamps2, _ = graph.sim_stream(t0, 0.5, x_of_t)      # /clock back by 0.5 s
        wait_for(lambda: [m.kind_name for m in graph.events].count('FRACTURE') >= 2, 2.0)
        time.sleep(0.1)
        tail = t0 + 600_000_000    # more sim time, so that /diagnostics reports the second pass
        graph.sim_stream(tail, 0.15, lambda t: x_of_t(0.5))
        wait_for(lambda: any(diag_values(d).get('time_jump_resets_count') == '1'
                             and stamp_of(d) > tail
                             for d in graph.diags), 2.0)
        wrenches = list(graph.wrenches)
        events, phases, diags = list(graph.events), list(graph.phases), list(graph.diags)
    finally:
        graph.close()
    kinds = [m.kind_name for m in events if m.kind_name != 'FAULT']
    assert kinds == ['CONTACT', 'FRACTURE', 'RESET', 'CONTACT', 'FRACTURE'], kinds
    reset = [m for m in events if m.kind_name == 'RESET'][0]
    # by 0.5 s less the /clock steps the node did not see (its /clock queue holds one)
    jump = float(re.fullmatch(r'ROS time jumped back by (\S+) s', reset.detail).group(1))
    assert 0.4 < jump <= 0.5, reset.detail
    stamp = stamp_of(reset)
    assert t0 <= stamp < t0 + 50_000_000           # stamped in the new time line
    names = [m.phase_name for m in phases]
    i = names.index('CUTTING')
    after = [n for n in names[i + 1:] if n != 'STALE']   # STALE: waiting for the first pose
    assert after[:3] == ['FREE', 'DEFORMATION', 'CUTTING'], names
    # the same poses at the same stamps give the same force in both passes (the ticks are
    # where the node saw the /clock; on a loaded host it misses some, so pass 2 is compared
    # with pass 1 interpolated at its tick times)
    rows1 = sorted((w[0], -w[3]) for w in wrenches[:n1] if stamps1[0] <= w[0] <= stamps1[-1])
    rows2 = sorted((w[0], -w[3]) for w in wrenches[n1:] if stamps2[0] <= w[0] <= stamps2[-1])
    t1, f1 = np.array(rows1).T
    t2, f2 = np.array(rows2).T
    assert t1.size > 100 and t2.size > 100, (t1.size, t2.size)
    assert f2.max() > 30.0                         # deformation up to ~40 N, cutting at 30 N
    err = np.abs(f2 - np.interp(t2, t1, f1))
    print(f'ticks {t1.size} / {t2.size}, |dF| p50/p90/max {np.percentile(err, 50):.3g} / '
          f'{np.percentile(err, 90):.3g} / {err.max():.3g} N')
    assert np.median(err) < 0.2 and np.mean(err < 2.0) > 0.9, np.percentile(err, [50, 90])
    d = diag_values([m for m in diags if diag_values(m).get('time_jump_resets_count') == '1'][-1])
    # measured against the poses that reached the node: a loaded host drops best-effort 1 kHz
    # poses (queue 10) when the node falls behind, and that is not the node's doing
    received = int(d['received_pose_count'])
    assert received >= 0.5 * (stamps1.size + stamps2.size), d
    # what arrived is accepted but a few out-of-order poses (a second-pass pose that arrives
    # before the /clock jump) and those stamped ahead of the node's clock while a loaded host
    # lets its /clock fall behind (a host property: bounded by a share, not a count); no other
    # kind of rejection
    rejected = int(d['rejected_pose_out_of_order_count']), \
        int(d['rejected_pose_future_stamp_count'])
    assert rejected[0] <= 3, d
    assert int(d['rejected_total_count']) == sum(rejected), d
    assert int(d['accepted_pose_count']) >= 0.9 * received, d


def pose_at(stamp_ns, z):
    """Return a PoseStamped in frame ``tissue`` at ``stamp_ns`` with the tip at depth ``z``."""
    from geometry_msgs.msg import PoseStamped

    m = PoseStamped()
    m.header.stamp.sec, m.header.stamp.nanosec = int(stamp_ns // NS), int(stamp_ns % NS)
    m.header.frame_id = 'tissue'
    m.pose.position.z, m.pose.orientation.w = float(z), 1.0
    return m


def test_time_jump_seen_by_the_timer_and_sim_time_switch_reset_the_site():
    """
    The two other routes to a reset: a tick earlier than the last one, and use_sim_time set.

    The system clock has no jump callbacks (a clock stepped back is seen by the timer only);
    switching to sim time at run time changes the time line, reported by rclpy as
    ROS_TIME_ACTIVATED. The node is not spun: its callbacks are called with chosen times.
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from tissue_force_ros.nodes import force_node as fn

    ctx = Context()
    rclpy.init(context=ctx)
    ns = '/g' + uuid.uuid4().hex[:10]
    node = fn.ForceNode(context=ctx, cli_args=isolation_args(ns), trace_length=100)
    try:
        now = node.get_clock().now().nanoseconds - NS
        for k in range(3):
            node.pose_callback(pose_at(now + k * 1_000_000, 0.001))
            node._tick(now + k * 1_000_000)
        assert node._gate.last_ns['pose'] == now + 2_000_000 and node._time_jumps == 0
        assert node.trace[-1][5] > 0.0
        steps = len(node.trace)
        node._tick(now - NS)                              # the clock stepped back by 1 s
        assert node._time_jumps == 1 and node._gate.last_ns['pose'] is None
        assert node._reported_phase == 6 and len(node.trace) == steps   # waiting: STALE
        node.pose_callback(pose_at(now - NS + 1_000_000, 0.001))
        node._tick(now - NS + 1_000_000)                  # the earlier stamp is accepted
        assert node._gate.counter.nonzero() == {}
        assert node.trace[-1][5] > 0.0 and node.trace[-1][3] == 0.0   # dt 0 after the reset
        node.set_parameters([Parameter('use_sim_time', value=True)])
        assert node._time_jumps == 2
        assert node._reset_reason == 'sim time activated (use_sim_time)'
        values = dict(node.diagnostics_values()[2])
        assert values['time_jump_resets_count'] == '2'
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def _decelerating_cut(base_ns):
    """
    Return ``(stamps ns, depths m, i_stop)`` of poses at 1 kHz through a cut and a stop.

    1 mm of air, 250 mm/min to 13 mm (fracture near 11.1 mm), then a linear stop over 0.1 s in
    the cut (from sample ``i_stop``) and a 50 ms hold.
    """
    v0, dt = 250e-3 / 60.0, 1e-3
    t_run = 0.014 / v0
    t = np.arange(0.0, t_run + 0.15, dt)
    x = -0.001 + v0 * np.minimum(t, t_run)
    dec = (t > t_run) & (t < t_run + 0.1)
    s = t[dec] - t_run
    x[dec] += v0 * (s - s ** 2 / 0.2)                   # v falls linearly from v0 to 0
    x[t >= t_run + 0.1] = x[dec][-1] + v0 * (0.1 - 0.1 ** 2 / 0.2 - (s[-1] - s[-1] ** 2 / 0.2))
    return base_ns + (t * NS).astype(np.int64), x, int(np.flatnonzero(dec)[0])


@pytest.mark.parametrize('stall', ['none', 'poses_first', 'tick_first'])
def test_late_tick_steps_through_the_missed_poses(stall):
    """
    A 100 ms host stall in the stop after the cut: the model steps through the poses it missed.

    Ticks at the pose stamps (a zero hold) make the node the batch core on the pose samples
    (depth, the pose filter's speed, the stamp): with no stall to 1e-9 N. In the stall no tick
    runs; either the poses of the stall are delivered before the late tick (``poses_first``) or
    after it (``tick_first``: the late tick holds the last pose 2 ms, ``max_extrapolation``, and
    the next one catches up). The front force integrates ``a(v) dx`` with each step's speed:
    one step over the stall at the newest speed leaves an offset (checked here on the
    stepper alone, > 2 N), the catch-up none (``poses_first``: 1e-9 N; ``tick_first``: within
    ``|a(v)| v h`` of the 2 ms held step, < 0.1 N).
    """
    import rclpy
    from rclpy.context import Context

    from tissue_force_ros.model import Effects, ThreePhaseModel
    from tissue_force_ros.model.presets import sheep_cof_2019
    from tissue_force_ros.nodes import force_node as fn
    from tissue_force_ros.nodes.safety import VelocityFilter

    ctx = Context()
    rclpy.init(context=ctx)
    ns = '/g' + uuid.uuid4().hex[:10]
    node = fn.ForceNode(context=ctx, cli_args=isolation_args(ns) + [
        '-p', 'velocity_source:=pose', '-p', 'stale_timeout:=0.5'], trace_length=10000)
    try:
        base = node.get_clock().now().nanoseconds - 10 * NS
        stamps, x, i_stop = _decelerating_cut(base)
        lo, hi = i_stop + 10, i_stop + 110                 # no tick for stamps[lo:hi]
        for k in range(stamps.size):
            if stall == 'tick_first' and k == hi:
                node._tick(int(stamps[k]))                # late, before the stall's poses
            if stall != 'none' and lo <= k < hi:
                if stall == 'poses_first' or k < lo:
                    node.pose_callback(pose_at(stamps[k], x[k]))
                continue
            if stall == 'tick_first' and k == hi:
                for j in range(lo, hi + 1):
                    node.pose_callback(pose_at(stamps[j], x[j]))
                node._tick(int(stamps[k]) + 1_000_000)    # the next tick, 1 ms on
                continue
            node.pose_callback(pose_at(stamps[k], x[k]))
            node._tick(int(stamps[k]))
        trace = [r for r in node.trace if r[6] != 6]
        values = dict(node.diagnostics_values()[2])
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    vf = VelocityFilter(20.0)
    v = np.array([vf.update(int(s), float(z)) for s, z in zip(stamps, x)])
    t0 = stamps[0]
    model = ThreePhaseModel(sheep_cof_2019(), Effects())
    sim = model.simulate((stamps - t0) / NS, x, v)
    assert sim.event_indices(0).size == 1 and sim.event_indices(0)[0] < i_stop   # cutting
    at = np.array([r[8] for r in trace], dtype=np.int64)
    f_node = np.array([r[4] for r in trace])
    after = at >= stamps[hi]
    f_ref = np.interp(at[after], stamps, sim.force)
    err = np.abs(f_node[after] - f_ref)
    # the stepper alone with one step over the stall at the newest speed: the offset missed
    st = model.stepper()
    for k in range(stamps.size):
        if lo <= k < hi:
            continue
        dt = 0.0 if k == 0 else (stamps[k] - stamps[hi - 1 if k == hi else k - 1]) / NS
        f_one = st.step(x[k], v[k], dt, (stamps[k] - t0) / NS)[0]
    assert abs(f_one - sim.force[-1]) > 2.0, (f_one, sim.force[-1])
    bound = 1e-9 if stall != 'tick_first' else 0.1
    assert err.max() <= bound, (err.max(), f_one - sim.force[-1])
    if stall == 'none':
        assert values['catch_up_ticks_count'] == '0'
    else:
        assert int(values['catch_up_ticks_count']) == 1
        assert int(values['catch_up_steps_count']) >= 97


def test_a_puncture_in_a_stall_keeps_its_layer_and_depth():
    """
    Layered model, 20 mm/s at 1 kHz: a 100 ms host stall over the second puncture (22.2 mm).

    The late tick steps through the missed poses (:meth:`_tick_catch_up`); the puncture raised
    in one of them is sent with its own layer (1) and at its own depth, the batch model's on the
    same samples, not with the layer of the tick's step (-1: none) at the tick's depth, 0.8 mm
    on. The events are read from a real subscription.
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    from tissue_force_ros import interfaces
    from tissue_force_ros.model import Effects, phases as ph
    from tissue_force_ros.model.layered import LayeredModel, layered_preset
    from tissue_force_ros.nodes import force_node as fn

    ctx = Context()
    rclpy.init(context=ctx)
    ns = '/g' + uuid.uuid4().hex[:10]
    node = fn.ForceNode(context=ctx, cli_args=isolation_args(ns) + [
        '-p', 'model:=layered', '-p', 'velocity_source:=pose', '-p', 'stale_timeout:=0.5'])
    listener = rclpy.create_node('listener', namespace=ns, context=ctx)
    events = []
    e = interfaces.topic('force_node', 'events')
    listener.create_subscription(interfaces.msg_type(e), under(ns, e), events.append,
                                 interfaces.qos_profile(e))
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(listener)
    try:
        assert wait_for(lambda: node._event_pub.get_subscription_count() > 0, 5.0)
        base = node.get_clock().now().nanoseconds - 10 * NS
        speed, dt = 0.02, 1e-3
        t = np.arange(0.0, 1.4, dt)
        x = -0.001 + speed * t
        stamps = base + (t * NS).astype(np.int64)
        stall = (x > 0.021) & (x < 0.023)                 # no tick for these poses
        assert stall.sum() == 99
        for k in range(stamps.size):
            node.pose_callback(pose_at(stamps[k], x[k]))
            if not stall[k]:
                node._tick(int(stamps[k]))
        end = time.monotonic() + 5.0
        while time.monotonic() < end and sum(m.kind_name == 'PUNCTURE' for m in events) < 2:
            executor.spin_once(timeout_sec=0.05)
        values = dict(node.diagnostics_values()[2])
    finally:
        executor.shutdown()
        listener.destroy_node()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    assert int(values['catch_up_ticks_count']) == 1
    punctures = [m for m in events if m.kind_name == 'PUNCTURE']
    assert [m.layer for m in punctures] == [0, 1]
    # at the poses' own depths, as the batch model on the same samples punctures
    batch = LayeredModel(layered_preset('L1-L2-L'), Effects()).simulate(
        t, x, np.full_like(t, speed))
    at = batch.event_indices(ph.EV_PUNCTURE)
    assert stall[at[1]] and not stall[at[0]]
    assert [m.depth for m in punctures] == pytest.approx(x[at], abs=1e-9)


def test_clamp_frame_diagnostics_and_a_late_phase_subscriber():
    """
    A static depth whose model force (97 N at 5 mm) exceeds max_force_n = 50 N.

    Also: the wrench is in the pose frame (here one the node locks onto, ``frame_id: ''``),
    /diagnostics reports rate, jitter, input age, phase and the clamps while the input flows,
    and a subscriber that joins late gets the current phase from the latched topic.
    """
    from tissue_force_ros import interfaces
    from tissue_force_ros.model.presets import sheep_cof_2019

    # stale_timeout 0.25 s: a loaded host stalls the driver thread for tens of ms at times
    # (one GIL for node, driver and stream), which is not what this test is about
    graph = Graph({'max_force_n': 50.0, 'diagnostics_period': 0.2, 'frame_id': '',
                   'stale_timeout': 0.25})
    try:
        assert wait_for(lambda: graph.phases, 3.0)
        time.sleep(0.3)
        _, stamps, _, _ = graph.stream(0.6, lambda t: 0.005, frame='lab_frame')
        late = []
        e = interfaces.topic('force_node', 'phase')
        graph.drv.create_subscription(interfaces.msg_type(e), under(graph.ns, e),
                                      late.append, interfaces.qos_profile(e))
        assert wait_for(lambda: late, 3.0), 'the latched phase did not reach a late subscriber'
        t_end = time.time_ns()
        assert graph.wait_diagnostics_after(t_end)
        diags = list(graph.diags)
    finally:
        graph.close()
    assert sheep_cof_2019().f_static(0.005) > 90.0
    ticks, force = graph.axial(stamps[0] + 5_000_000, stamps[-1])
    assert ticks.size > 100     # ~595 at 1 kHz; CI's loaded two cores managed ~590 Hz
    assert np.all(force == 50.0), np.unique(force)
    frames = {w[5] for w in graph.wrenches if stamps[0] + 5_000_000 <= w[0] <= stamps[-1]}
    assert frames == {'lab_frame'}
    assert late[-1].phase_name == graph.phases[-1].phase_name   # the current one, latched
    during = [diag_values(d) for d in diags
              if stamps[0] + 300_000_000 < stamp_of(d) <= stamps[-1]]
    assert during, 'no /diagnostics while the input flowed'
    d = during[-1]
    assert 100.0 < float(d['rate_achieved_hz']) < 1100.0, d['rate_achieved_hz']
    assert 0.0 < float(d['period_p50_s']) < 0.002 and float(d['period_jitter_std_s']) >= 0.0
    assert float(d['input_age_s']) < 0.1 and d['input_state'] == 'fresh'
    assert d['phase'] == 'DEFORMATION' and float(d['force_n']) == 50.0
    assert int(d['clamped_count']) > 0
    assert int(diag_values(diags[-1])['clamped_count']) >= ticks.size


@pytest.mark.parametrize('speed_max', [0.0, 0.02], ids=['preset-range', 'from-identify'])
def test_insertions_faster_than_the_model_holds_for_are_counted_and_warned(speed_max):
    """
    A speed past the preset's range: counted and warned unless ``model_speed_max_mps`` says so.

    250 mm/min, then 700 mm/min (past paper 000's 500 mm/min, where the speed polynomials are
    extrapolated), with twists. With the default (0: the preset's range) /diagnostics counts
    the fast ticks in contact and warns; with ``model_speed_max_mps`` = 20 mm/s (as identify
    writes for a recording that fast) nothing is counted. The force is the model's either way.
    """
    from diagnostic_msgs.msg import DiagnosticStatus
    slow, fast = 250e-3 / 60.0, 700e-3 / 60.0
    graph = Graph({'diagnostics_period': 0.2, 'model_speed_max_mps': speed_max})

    def x_of_t(t):
        return 1e-3 + slow * min(t, 0.5) + fast * max(t - 0.5, 0.0)

    try:
        assert wait_for(lambda: graph.phases, 3.0)
        _, stamps, _, _ = graph.stream(1.0, x_of_t, lambda t: slow if t < 0.5 else fast)
        t_end = time.time_ns()
        assert graph.wait_diagnostics_after(t_end)
        diags = list(graph.diags)
    finally:
        graph.close()

    slow_part = [d for d in diags
                 if stamps[0] + 200_000_000 < stamp_of(d) <= stamps[0] + 450_000_000]
    assert slow_part, 'no /diagnostics during the slow part'
    assert int(diag_values(slow_part[-1])['speed_above_model_count']) == 0
    last = diag_values(diags[-1])
    fast_ticks = int(last['speed_above_model_count'])
    warned = [st for d in diags for st in d.status
              if 'force_node' in st.name and 'faster than the model' in st.message]
    if speed_max == 0.0:
        assert float(last['model_speed_max_mps']) == pytest.approx(500e-3 / 60.0)
        # ~0.5 s at 1 kHz when the node keeps its rate; measured against the ticks it made from
        # the last slow-part report on, so a loaded machine that drops ticks does not fail it.
        ticks = int(last['ticks_count']) - int(diag_values(slow_part[-1])['ticks_count'])
        assert 0.35 * ticks < fast_ticks <= ticks, (fast_ticks, ticks)
        assert fast_ticks < 600, fast_ticks
        assert warned and all(st.level == DiagnosticStatus.WARN for st in warned)
    else:
        assert float(last['model_speed_max_mps']) == 0.02
        assert fast_ticks == 0 and not warned


def test_non_finite_model_force_gives_zero_and_throttled_fault_events():
    """
    A model that overflows (F_S = 1e308 x + 1e308 x^2 at 1.9 m is inf) on every tick.

    Every tick publishes 0 N and counts a fault; the FAULT event comes at the first tick and
    then at most once a second (not 1000 a second); the node keeps serving.
    """
    from std_srvs.srv import Trigger

    graph = Graph({'three_phase.fs_coeffs': [1e308, 1e308, 0.0], 'diagnostics_period': 0.2})
    try:
        assert wait_for(lambda: graph.phases, 3.0)
        time.sleep(0.3)
        _, stamps, _, _ = graph.stream(0.5, lambda t: 1.9)
        t_end = time.time_ns()
        assert graph.wait_diagnostics_after(t_end)
        diag = diag_values(graph.diags[-1])
        level = graph.diags[-1].status[0].level
        reset = graph.call(Trigger, 'reset', Trigger.Request())
    finally:
        graph.close()
    assert reset.success
    ticks, force = graph.axial(stamps[0], stamps[-1])
    assert ticks.size > 100 and np.all(force == 0.0)    # ~500 at 1 kHz
    faults = [m for m in graph.events if m.kind_name == 'FAULT']
    assert 1 <= len(faults) <= 2, [m.detail for m in faults]
    assert 'non-finite model force' in faults[0].detail
    assert all(math.isfinite(v) for m in faults for v in (m.depth, m.velocity, m.force))
    assert int(diag['fault_count']) >= ticks.size
    assert level in (b'\x01', b'\x02')        # WARN (stale at the end) or ERROR (faults)
