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
Benchmark the force node against a bare rclpy timer, per executor, at 1 kHz and at its maximum.

In one run, for each executor (SingleThreadedExecutor, MultiThreadedExecutor,
rclpy.experimental.EventsExecutor) and each asked rate (1 kHz, and 20 kHz for the maximum),
two subjects run in turn as subprocesses:

- ``bare``: a node with a pose subscription and a timer that publishes WrenchStamped holding
  the newest pose's depth (the least a model node does), with the same period bookkeeping and
  /diagnostics as the force node;
- ``force_node``: ``python -m tissue_force_ros.nodes.force_node --executor E``, three-phase
  model, zero-order hold (``max_extrapolation: 0``) and a linear force ``F = a1 x``. The node
  reads its pose raw and publishes its wrench pre-serialized (docs/force_node.md, *Cost of the
  hot path*); the bare timer uses rclpy's messages, as a plain rclpy node does.

This process publishes /tool/pose at 1 kHz (depth ``x = x0 + v0 (t - t0)``) and receives the
wrench and /diagnostics. Figures, over a measurement window after a warm-up:

- achieved rate and period p50/p99/max: from each subject's own tick times (its /diagnostics,
  1 s windows: mean rate, median of the window p50s and p99s, largest max); the wrench stream
  received here gives the receiver-side rate as a cross-check;
- input->output latency p50/p99: receipt time of a wrench minus the stamp of the pose it holds
  (decoded from the force: ``stamp = t0 + (F/a1 - x0)/v0``): pose transport + wait for the next
  tick + wrench transport;
- CPU: the subject process's user+system time over the window (``/proc/<pid>/stat``), % of one
  core;
- ``load_1min``: the host's 1-minute load average after each window (the figures depend on it).

Targets (issue 4): at 1 kHz the force node keeps >= 0.99 x the bare timer's rate with a p99
period within 0.1 ms of the bare timer's; its maximum rate is >= 80 % of the bare timer's. The
default executor of ``force_node``'s ``main()`` is chosen from these figures.

Run: ``.venv/bin/python bench/node_rate.py [--window 5] [--executors events,single,multi]``;
prints a table and writes ``bench/results/node_rate.json``. Figures vary with the load of a
shared machine: the subjects run interleaved so that each pair shares the conditions.
"""

import argparse
import json
import os
import platform
import struct
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

NS = 1_000_000_000
A1 = 1.0e5        # N/m, linear force of the bench model
X0 = 1.0e-3       # m, depth at t0
V0 = 1.0e-3       # m/s, pose speed
RATES = (1000.0, 20000.0)
EXECUTORS = ('events', 'single', 'multi')
HERE = os.path.dirname(os.path.abspath(__file__))


# --- the bare subject ---------------------------------------------------------------------------
def run_bare(executor_name, rate):
    """Run the bare timer node until SIGINT (subprocess role)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node

    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import WrenchStamped

    from tissue_force_ros import interfaces
    from tissue_force_ros.nodes.force_node import make_executor, spin

    rclpy.init()
    node = Node('bare_timer')
    clock = node.get_clock()
    w = interfaces.topic('force_node', 'wrench')
    p = interfaces.topic('force_node', 'pose')
    d = interfaces.topic('force_node', 'diagnostics')
    pub = node.create_publisher(WrenchStamped, w['name'], interfaces.qos_profile(w))
    dpub = node.create_publisher(DiagnosticArray, d['name'], interfaces.qos_profile(d))
    state = {'x': 0.0, 'last': None, 'i': 0, 'n': 0, 'ticks': 0, 'diag_ns': None,
             'diag_ticks': 0}
    periods = np.zeros(int(rate * 2) + 16, dtype=np.int64)
    msg = WrenchStamped()
    msg.header.frame_id = 'tissue'

    def on_pose(m):
        state['x'] = m.pose.position.z

    def tick():
        now = clock.now().nanoseconds
        last = state['last']
        state['last'] = now
        if last is not None:
            i = state['i']
            periods[i] = now - last
            state['i'] = i + 1 if i + 1 < periods.shape[0] else 0
            state['n'] += 1
        state['ticks'] += 1
        msg.header.stamp.sec = now // NS
        msg.header.stamp.nanosec = now % NS
        msg.wrench.force.z = 0.0 - A1 * state['x']
        pub.publish(msg)

    def diagnostics():
        now = clock.now().nanoseconds
        n = min(state['n'], periods.shape[0])
        recent = np.roll(periods, -state['i'])[-n:] if n else np.zeros(1, dtype=np.int64)
        state['n'] = 0
        window = (now - state['diag_ns']) / NS if state['diag_ns'] else 0.0
        ticks = state['ticks'] - state['diag_ticks']
        state['diag_ns'], state['diag_ticks'] = now, state['ticks']
        p50, p99 = np.percentile(recent, [50, 99]) / NS
        status = DiagnosticStatus(level=DiagnosticStatus.OK, name='bare_timer: bench',
                                  message='ok')
        status.values = [KeyValue(key='rate_achieved_hz',
                                  value=f'{ticks / window if window else 0.0:.6g}'),
                         KeyValue(key='period_p50_s', value=f'{p50:.6g}'),
                         KeyValue(key='period_p99_s', value=f'{p99:.6g}'),
                         KeyValue(key='period_max_s', value=f'{recent.max() / NS:.6g}')]
        out = DiagnosticArray(status=[status])
        out.header.stamp = clock.now().to_msg()
        dpub.publish(out)

    node.create_subscription(interfaces.msg_type(p), p['name'], on_pose,
                             interfaces.qos_profile(p))
    node.create_timer(1.0 / rate, tick)
    node.create_timer(1.0, diagnostics)
    executor = make_executor(executor_name)
    executor.add_node(node)
    try:
        spin(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


# --- the harness --------------------------------------------------------------------------------
def write_node_params(path, rate):
    """Write the force node's bench parameter file (linear force, zero-order hold)."""
    from tissue_force_ros.model.paramfile import write_params
    from tissue_force_ros.model.three_phase import ThreePhaseParams

    params = ThreePhaseParams(fs_coeffs=[A1, 0.0, 0.0], K1=0.0, tau_s=0.02,
                              xf_coeffs=[10.0, 0.0, 0.0], ff_coeffs=[1.0, 0.0, 0.0])
    write_params(path, 'three_phase', params, extra={
        'rate_hz': float(rate), 'max_extrapolation': 0.0, 'max_force_n': 1.0e6,
        'stale_timeout': 0.5, 'velocity_cutoff_hz': 20.0})


def cpu_seconds(pid):
    """Return user + system CPU seconds of process ``pid`` (Linux /proc)."""
    with open(f'/proc/{pid}/stat') as fh:
        fields = fh.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


class Harness:
    """Pose publisher (1 kHz, own thread) and wrench/diagnostics receiver (own executor)."""

    def __init__(self):
        import rclpy
        from rclpy.context import Context
        from rclpy.experimental import EventsExecutor

        from tissue_force_ros import interfaces

        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node('node_rate_bench', context=self.ctx)
        p = interfaces.topic('force_node', 'pose')
        w = interfaces.topic('monitor', 'wrench')
        d = interfaces.topic('monitor', 'diagnostics')
        self.pose_type = interfaces.msg_type(p)
        self.pose_pub = self.node.create_publisher(self.pose_type, p['name'],
                                                   interfaces.qos_profile(p))
        self.rows = []
        self.diags = []
        self.recording = False
        # raw (serialized) wrenches, parsed with struct: a 20 kHz stream costs this process
        # little, so that it does not starve the subject of CPU
        self.node.create_subscription(interfaces.msg_type(w), w['name'], self._on_wrench,
                                      interfaces.qos_profile(w), raw=True)
        self.node.create_subscription(interfaces.msg_type(d), d['name'], self._on_diag,
                                      interfaces.qos_profile(d))
        self.executor = EventsExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.t0 = time.time_ns()
        self._stop = False
        self._threads = [threading.Thread(target=self._spin, daemon=True),
                         threading.Thread(target=self._publish, daemon=True)]
        for th in self._threads:
            th.start()

    def _on_wrench(self, data):
        if self.recording:
            self.rows.append((time.time_ns(), data))

    def _on_diag(self, msg):
        if self.recording:
            for status in msg.status:
                self.diags.append({kv.key: kv.value for kv in status.values})

    def _spin(self):
        while not self._stop and self.ctx.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def _publish(self):
        """Publish a pose at 1 kHz of the wall clock until :meth:`close` (own thread)."""
        send = self._pose_sender()
        period = NS // 1000
        k = 0
        while not self._stop:
            wait = self.t0 + k * period - time.time_ns()
            if wait > 0:
                time.sleep(wait / NS)
            now = time.time_ns()
            send(now)
            k = max(k + 1, (now - self.t0) // period)

    def _pose_sender(self):
        """
        Return ``send(now_ns)``: publish /tool/pose stamped ``now_ns``, return its depth, m.

        The depth is ``X0 + V0 (t - t0)``; a subclass wraps the sender to publish more with
        each pose (``bench/live_mismatch.py``: a measured wrench).
        """
        msg = self.pose_type()
        msg.header.frame_id = 'tissue'
        msg.pose.orientation.w = 1.0

        def send(now):
            msg.header.stamp.sec = now // NS
            msg.header.stamp.nanosec = now % NS
            z = X0 + V0 * (now - self.t0) / NS
            msg.pose.position.z = z
            self.pose_pub.publish(msg)
            return z
        return send

    def close(self):
        """Stop the threads and the context."""
        import rclpy

        self._stop = True
        for th in self._threads:
            th.join(timeout=5.0)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)

    def measure(self, cmd, warmup, window):
        """Start ``cmd``, record ``window`` s after ``warmup`` s; return the figures."""
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            deadline = time.monotonic() + 30.0
            self.rows, self.diags, self.recording = [], [], True
            while not self.rows and time.monotonic() < deadline and proc.poll() is None:
                time.sleep(0.05)
            if not self.rows:
                raise RuntimeError(f'no wrench from {cmd}: {proc.stderr.read().decode()}')
            time.sleep(warmup)
            self.recording = False
            self.rows, self.diags = [], []
            cpu0, wall0 = cpu_seconds(proc.pid), time.monotonic()
            self.recording = True
            time.sleep(window)
            self.recording = False
            cpu = (cpu_seconds(proc.pid) - cpu0) / (time.monotonic() - wall0)
            rows, diags = list(self.rows), list(self.diags)
            load = os.getloadavg()[0]
        finally:
            proc.send_signal(2)
            try:
                proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        fig = summarize(rows, diags, cpu)
        fig['load_1min'] = load       # the host's 1-minute load average after the window
        return fig


def parse_wrench(data):
    """Return ``(stamp ns, force.z)`` of a CDR-serialized WrenchStamped (little endian)."""
    sec, nsec, n = struct.unpack_from('<iII', data, 4)
    off = 16 + n                       # encapsulation 4, stamp 8, string length 4, chars n
    off += (-(off - 4)) % 8            # float64 alignment, relative to the CDR body
    return sec * NS + nsec, struct.unpack_from('<d', data, off + 16)[0]


def summarize(raw_rows, diags, cpu):
    """Return the figures of one measurement."""
    rows = []
    for receipt, data in raw_rows:
        stamp, fz = parse_wrench(data)
        rows.append((stamp, receipt, -fz))
    stamps = np.array([r[0] for r in rows], dtype=np.int64)
    out = {'cpu_percent': 100.0 * cpu, 'received': len(rows)}
    if stamps.size > 2:
        out['rx_rate_hz'] = (stamps.size - 1) / ((stamps[-1] - stamps[0]) / NS)
        pose_t = (np.array([r[2] for r in rows]) / A1 - X0) / V0       # s since t0
        receipt_t = (np.array([r[1] for r in rows], dtype=np.int64) - HARNESS_T0[0]) / NS
        latency = receipt_t - pose_t
        latency = latency[np.isfinite(latency)]
        out['latency_p50_ms'] = float(np.percentile(latency, 50) * 1e3)
        out['latency_p99_ms'] = float(np.percentile(latency, 99) * 1e3)
    windows = [d for d in diags if 'rate_achieved_hz' in d]
    if windows:
        def col(key):
            return np.array([float(d[key]) for d in windows])
        out['rate_hz'] = float(np.mean(col('rate_achieved_hz')))
        out['period_p50_ms'] = float(np.median(col('period_p50_s')) * 1e3)
        out['period_p99_ms'] = float(np.median(col('period_p99_s')) * 1e3)
        out['period_max_ms'] = float(np.max(col('period_max_s')) * 1e3)
        out['windows'] = len(windows)
        out['cpu_us_per_tick'] = 1e6 * cpu / out['rate_hz'] if out['rate_hz'] > 0 else None
    return out


HARNESS_T0 = [0]


def median_figures(figs):
    """Return the median of every numeric figure over repeated runs."""
    out = {}
    for key in figs[0]:
        vals = [f[key] for f in figs if isinstance(f.get(key), (int, float))]
        if vals:
            out[key] = float(np.median(vals))
    return out


def main(argv=None):
    """Run the benchmark; print the table; write bench/results/node_rate.json."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument('--role', choices=('harness', 'bare'), default='harness',
                        help='internal: the subprocess role')
    parser.add_argument('--executor', default='events', help='bare role: executor')
    parser.add_argument('--rate', type=float, default=1000.0, help='bare role: timer rate, Hz')
    parser.add_argument('--executors', default=','.join(EXECUTORS),
                        help='executors to compare, comma separated')
    parser.add_argument('--window', type=float, default=5.0, help='measurement window, s')
    parser.add_argument('--repeat', type=int, default=2,
                        help='runs of each subject and setting, interleaved; medians reported')
    parser.add_argument('--warmup', type=float, default=1.5, help='warm-up after the first '
                        'wrench, s (the first diagnostics window is dropped too)')
    parser.add_argument('--out', default=os.path.join(HERE, 'results', 'node_rate.json'),
                        help='JSON output')
    args = parser.parse_args(argv)
    if args.role == 'bare':
        return run_bare(args.executor, args.rate)

    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if 'ROS_DOMAIN_ID' not in os.environ:
        os.environ['ROS_DOMAIN_ID'] = str(215 + os.getpid() % 18)   # 215-232, away from tests
    load_start = os.getloadavg()
    harness = Harness()
    HARNESS_T0[0] = harness.t0
    results = []
    tmp = tempfile.mkdtemp(prefix='node_rate_')
    try:
        for executor in args.executors.split(','):
            for rate in RATES:
                runs = {'bare': [], 'force_node': []}
                for _ in range(max(1, args.repeat)):
                    for subject in ('bare', 'force_node'):
                        if subject == 'bare':
                            cmd = [sys.executable, os.path.abspath(__file__), '--role', 'bare',
                                   '--executor', executor, '--rate', str(rate)]
                        else:
                            path = os.path.join(tmp, f'params_{int(rate)}.yaml')
                            write_node_params(path, rate)
                            cmd = [sys.executable, '-m', 'tissue_force_ros.nodes.force_node',
                                   '--executor', executor, '--ros-args', '--params-file',
                                   path]
                        runs[subject].append(harness.measure(cmd, args.warmup, args.window))
                for subject, figs in runs.items():
                    fig = median_figures(figs)
                    fig.update({'subject': subject, 'executor': executor,
                                'rate_asked_hz': rate, 'runs': figs})
                    results.append(fig)
                    print(row_text(fig), flush=True)
    finally:
        harness.close()
    verdicts = judge(results)
    print()
    for line in verdicts['lines']:
        print(line)
    out = {
        'machine': {'python': platform.python_version(), 'cpu_count': os.cpu_count(),
                    'platform': platform.platform(), 'load_average_start': load_start,
                    'load_average_end': os.getloadavg()},
        'method': __doc__.split('\n\n', 1)[1],
        'window_s': args.window, 'warmup_s': args.warmup,
        'targets': {'rate_ratio_1khz_min': 0.99, 'p99_period_excess_1khz_max_ms': 0.1,
                    'max_rate_ratio_min': 0.8},
        'results': results,
        'verdicts': {k: v for k, v in verdicts.items() if k != 'lines'},
    }
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, 'w') as fh:
        json.dump(out, fh, indent=2)
    print(f'\nwritten {args.out}')
    return 0


HEADER = (f'{"subject":11s} {"executor":8s} {"asked":>7s} {"rate Hz":>9s} {"rx Hz":>9s} '
          f'{"p50 ms":>7s} {"p99 ms":>7s} {"max ms":>7s} {"lat50 ms":>8s} {"lat99 ms":>8s} '
          f'{"CPU %":>6s} {"us/tick":>7s}')


def row_text(fig):
    """Return one table row (prints the header before the first)."""
    def num(key, fmt):
        return format(fig[key], fmt) if key in fig else '-'
    row = (f'{fig["subject"]:11s} {fig["executor"]:8s} {fig["rate_asked_hz"]:7.0f} '
           f'{num("rate_hz", "9.1f"):>9s} {num("rx_rate_hz", "9.1f"):>9s} '
           f'{num("period_p50_ms", "7.3f"):>7s} {num("period_p99_ms", "7.3f"):>7s} '
           f'{num("period_max_ms", "7.2f"):>7s} {num("latency_p50_ms", "8.3f"):>8s} '
           f'{num("latency_p99_ms", "8.3f"):>8s} {num("cpu_percent", "6.1f"):>6s} '
           f'{num("cpu_us_per_tick", "7.1f"):>7s}')
    if not getattr(row_text, 'printed', False):
        row_text.printed = True
        return HEADER + '\n' + row
    return row


def judge(results):
    """Compare the force node with the bare timer per executor against the targets."""
    lines, per = [], {}
    for ex in sorted({r['executor'] for r in results}):
        def get(subject, rate):
            for r in results:
                if r['executor'] == ex and r['subject'] == subject and r['rate_asked_hz'] == rate:
                    return r
            return {}
        b1, n1 = get('bare', RATES[0]), get('force_node', RATES[0])
        bm, nm = get('bare', RATES[1]), get('force_node', RATES[1])
        v = {}
        if 'rate_hz' in b1 and 'rate_hz' in n1:
            v['rate_ratio_1khz'] = n1['rate_hz'] / b1['rate_hz']
            v['p99_excess_1khz_ms'] = n1['period_p99_ms'] - b1['period_p99_ms']
            v['ok_1khz'] = bool(v['rate_ratio_1khz'] >= 0.99 and v['p99_excess_1khz_ms'] <= 0.1)
        if 'rate_hz' in bm and 'rate_hz' in nm:
            v['max_rate_bare_hz'] = bm['rate_hz']
            v['max_rate_node_hz'] = nm['rate_hz']
            v['max_rate_ratio'] = nm['rate_hz'] / bm['rate_hz']
            v['ok_max'] = bool(v['max_rate_ratio'] >= 0.8)
        per[ex] = v
        if v:
            lines.append(
                f'{ex:7s}: 1 kHz rate ratio {v.get("rate_ratio_1khz", float("nan")):.4f} '
                f'(>= 0.99), p99 excess {v.get("p99_excess_1khz_ms", float("nan")):+.3f} ms '
                f'(<= 0.1); max rate {v.get("max_rate_node_hz", float("nan")):.0f} / '
                f'{v.get("max_rate_bare_hz", float("nan")):.0f} Hz = '
                f'{v.get("max_rate_ratio", float("nan")):.2f} (>= 0.8)')
    usable = {ex: v for ex, v in per.items() if 'max_rate_node_hz' in v}
    best = max(usable, key=lambda ex: usable[ex]['max_rate_node_hz']) if usable else None
    lines.append(f'fastest force node executor: {best}')
    return {'per_executor': per, 'fastest_node_executor': best, 'lines': lines}


if __name__ == '__main__':
    sys.exit(main())
