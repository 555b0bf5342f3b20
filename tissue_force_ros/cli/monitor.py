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

"""``tissue-force monitor``: a live terminal view of the force node's topics."""

import collections
import math
import sys
import time

DESCRIPTION = """\
Live terminal view of the force node: wrench rate and force, the current phase, recent events
and the node's /diagnostics (its own rate, input age, rejected inputs), beside the measured
/tool/wrench when a rig or a replay publishes one. Topic names and QoS come from the package's
interfaces/topics.yaml. Uses `rich` when it is installed, plain ANSI otherwise.

  tissue-force monitor                       # until Ctrl-C
  tissue-force monitor --duration 10 --plot force.png
  tissue-force monitor --once                # one text snapshot (exit 1 if no wrench arrived)
  tissue-force monitor --remap /tissue_force/wrench:=/robot1/tissue_force/wrench
  tissue-force monitor --foxglove --port 8765  # and serve the topics to Foxglove
"""

#: Diagnostics keys shown, in order, with their labels.
DIAG_KEYS = (
    ('rate_achieved_hz', 'node rate, Hz'), ('period_p99_s', 'period p99, s'),
    ('input_age_s', 'input age, s'), ('velocity_source', 'speed from'),
    ('rejected_total_count', 'rejected inputs'), ('clamped_count', 'clamped outputs'),
    ('fault_count', 'faults'), ('effects_active', 'effects'), ('model', 'model'),
)


def add_arguments(parser):
    """Add the monitor's options to ``parser``."""
    parser.add_argument('--duration', type=float, default=0.0, metavar='S',
                        help='exit after S seconds (0: run until Ctrl-C)')
    parser.add_argument('--plot', metavar='FILE.png', default=None,
                        help='on exit, save the axial force over time (events marked) to this '
                             'PNG file')
    parser.add_argument('--once', action='store_true',
                        help='print one plain-text snapshot and exit: 0 when a wrench arrived '
                             'within --timeout, 1 otherwise')
    parser.add_argument('--timeout', type=float, default=5.0, metavar='S',
                        help='with --once: longest wait for the first wrench, phase and '
                             'diagnostics')
    parser.add_argument('--refresh', type=float, default=10.0, metavar='HZ',
                        help='screen refresh rate of the live view')
    parser.add_argument('--events', type=int, default=8, metavar='N',
                        help='number of recent events shown')
    parser.add_argument('--plain', action='store_true',
                        help='plain ANSI view even when rich is installed')
    parser.add_argument('--remap', action='append', default=[], metavar='FROM:=TO',
                        help='ROS remapping of a monitored name (repeatable), e.g. '
                             '/tissue_force/wrench:=/robot1/tissue_force/wrench')
    parser.add_argument('--foxglove', action='store_true',
                        help='also serve the monitored topics to Foxglove over its WebSocket '
                             'protocol (foxglove-sdk): Open connection > Foxglove WebSocket > '
                             'ws://HOST:PORT (docs/viewer.md)')
    parser.add_argument('--port', type=int, default=8765, metavar='P',
                        help='with --foxglove: TCP port of the WebSocket server (0: any free '
                             'port, printed)')
    parser.add_argument('--host', default='127.0.0.1', metavar='ADDR',
                        help='with --foxglove: address to bind (0.0.0.0: reachable from '
                             'other machines)')


class MonitorState:
    """
    What the monitor has received; independent of ROS so that it can be rendered in tests.

    Forces are N, times s (header stamps), depths m. The monitor does not know the insertion
    axis, so it shows the wrench as ``|f|`` and its vector; the phase and event messages carry
    the axial force ``F`` (positive when the tissue resists insertion).
    """

    def __init__(self, max_events=8, keep_history=False):
        self.wrench_count = 0
        self.stamps = collections.deque()      # wrench stamps of the last second
        self.force = None                      # (fx, fy, fz) of the newest wrench, N
        self.frame = ''
        self.measured = None                   # (fx, fy, fz) of the newest /tool/wrench
        self.residual = None                   # (fx, fy, fz) of the newest residual
        self.mismatch = None                   # (level name, detail) of the latest mismatch
        self.mismatch_count = 0
        self.phase = None                      # (name, model, layer, depth, velocity, force)
        self.events = collections.deque(maxlen=max(1, int(max_events)))
        self.event_count = 0
        self.diag = {}
        self.diag_level = None
        self.diag_message = ''
        self.history = [] if keep_history else None    # (stamp s, |f| N)
        self.event_marks = [] if keep_history else None
        self.started = time.monotonic()

    # --- inputs -------------------------------------------------------------------------------
    def add_wrench(self, t, fx, fy, fz, frame=''):
        """Record a predicted wrench at stamp ``t`` (s)."""
        self.wrench_count += 1
        self.force = (fx, fy, fz)
        self.frame = frame
        self.stamps.append(t)
        while self.stamps and self.stamps[0] < t - 1.0:
            self.stamps.popleft()
        if self.history is not None:
            self.history.append((t, math.sqrt(fx * fx + fy * fy + fz * fz)))

    def add_measured(self, fx, fy, fz):
        """Record a measured wrench."""
        self.measured = (fx, fy, fz)

    def add_residual(self, fx, fy, fz):
        """Record the node's residual (measured - model) at a measured stamp."""
        self.residual = (fx, fy, fz)

    def add_mismatch(self, level_name, detail):
        """Record a mismatch event of the node's watch."""
        self.mismatch_count += 1
        self.mismatch = (level_name, detail)

    def add_phase(self, name, model, layer, depth, velocity, force):
        """Record the current phase."""
        self.phase = (name, model, layer, depth, velocity, force)

    def add_event(self, t, kind_name, layer, depth, velocity, force, detail):
        """Record an event."""
        self.event_count += 1
        self.events.append((t, kind_name, layer, depth, velocity, force, detail))
        if self.event_marks is not None:
            self.event_marks.append((t, kind_name))

    def add_diagnostics(self, level, message, values):
        """Record the force node's diagnostics (``values``: key -> string)."""
        self.diag_level = level
        self.diag_message = message
        self.diag = dict(values)

    # --- figures ------------------------------------------------------------------------------
    @property
    def rate(self):
        """Return the wrench rate over the last second of stamps, Hz (0 with < 2 samples)."""
        if len(self.stamps) < 2 or self.stamps[-1] <= self.stamps[0]:
            return 0.0
        return (len(self.stamps) - 1) / (self.stamps[-1] - self.stamps[0])

    @property
    def force_norm(self):
        """Return ``|f|`` of the newest wrench, N, or None."""
        if self.force is None:
            return None
        return math.sqrt(sum(c * c for c in self.force))

    def complete(self):
        """Return True once a wrench, a phase and diagnostics have arrived."""
        return self.force is not None and self.phase is not None and bool(self.diag)

    def lines(self):
        """Return the view as plain-text lines."""
        out = []
        if self.force is None:
            out.append('wrench   : none received yet')
        else:
            fx, fy, fz = self.force
            out.append(f'wrench   : |F| = {self.force_norm:9.3f} N   '
                       f'[{fx:+.3f}, {fy:+.3f}, {fz:+.3f}] N in {self.frame or "?"}   '
                       f'{self.rate:7.1f} Hz ({self.wrench_count} msgs)')
        if self.measured is not None:
            mx, my, mz = self.measured
            norm = math.sqrt(mx * mx + my * my + mz * mz)
            out.append(f'measured : |F| = {norm:9.3f} N   [{mx:+.3f}, {my:+.3f}, {mz:+.3f}] N')
        if self.residual is not None:
            rx, ry, rz = self.residual
            norm = math.sqrt(rx * rx + ry * ry + rz * rz)
            out.append(f'residual : |r| = {norm:9.3f} N   [{rx:+.3f}, {ry:+.3f}, {rz:+.3f}] N '
                       '(measured - model)')
        if self.mismatch is not None:
            level, detail = self.mismatch
            out.append(f'mismatch : {self.mismatch_count} received, latest {level}: {detail}')
        if self.phase is None:
            out.append('phase    : none received yet')
        else:
            name, model, layer, depth, velocity, force = self.phase
            where = f', layer {layer}' if layer >= 0 else ''
            out.append(f'phase    : {name} ({model}{where}) since depth {depth * 1e3:.3f} mm, '
                       f'v {velocity * 1e3:.3f} mm/s, F {force:.3f} N')
        if self.diag:
            level = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}.get(self.diag_level, '?')
            out.append(f'node     : {level} {self.diag_message}')
            shown = [f'{label} {self.diag[key]}' for key, label in DIAG_KEYS if key in self.diag]
            for i in range(0, len(shown), 3):
                out.append('           ' + ' | '.join(shown[i:i + 3]))
        else:
            out.append('node     : no diagnostics yet')
        latest = ', latest:' if self.events else ''
        out.append(f'events   : {self.event_count} received{latest}')
        for t, kind, layer, depth, velocity, force, detail in self.events:
            where = f' layer {layer}' if layer >= 0 else ''
            text = f'  {t:.3f} s {kind}{where} at {depth * 1e3:.3f} mm, F {force:.3f} N'
            out.append(text + (f' ({detail})' if detail else ''))
        return out

    def text(self):
        """Return the view as one string."""
        return '\n'.join(self.lines())


def save_plot(state, path):
    """Save ``|F|`` over time with the events marked to ``path`` (PNG); return True if drawn."""
    if not state.history:
        return False
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    t0 = state.history[0][0]
    t = [h[0] - t0 for h in state.history]
    f = [h[1] for h in state.history]
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.plot(t, f, lw=1.0, label='|F| predicted')
    for te, kind in state.event_marks or ():
        ax.axvline(te - t0, color='0.6', lw=0.8, ls='--')
        ax.text(te - t0, max(f) if f else 0.0, kind, rotation=90, va='top', fontsize=7)
    ax.set_xlabel('time since first wrench, s')
    ax.set_ylabel('force, N')
    ax.set_title('tissue force (force node)')
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def _stamp(msg):
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def _subscribe(node, state):
    """Create the monitor's subscriptions (names and QoS from topics.yaml)."""
    from tissue_force_ros import interfaces

    def entry(key):
        return interfaces.topic('monitor', key)

    def on_wrench(msg):
        f = msg.wrench.force
        state.add_wrench(_stamp(msg), f.x, f.y, f.z, msg.header.frame_id)

    def on_measured(msg):
        f = msg.wrench.force
        state.add_measured(f.x, f.y, f.z)

    def on_residual(msg):
        f = msg.wrench.force
        state.add_residual(f.x, f.y, f.z)

    def on_mismatch(msg):
        state.add_mismatch(msg.level_name, msg.detail)

    def on_phase(msg):
        state.add_phase(msg.phase_name, msg.model, msg.layer, msg.depth, msg.velocity, msg.force)

    def on_event(msg):
        state.add_event(_stamp(msg), msg.kind_name, msg.layer, msg.depth, msg.velocity,
                        msg.force, msg.detail)

    def on_diagnostics(msg):
        for status in msg.status:
            if 'force_node' in status.name:
                level = status.level[0] if isinstance(status.level, bytes) else status.level
                state.add_diagnostics(int(level), status.message,
                                      {kv.key: kv.value for kv in status.values})

    for key, callback in (('wrench', on_wrench), ('phase', on_phase), ('events', on_event),
                          ('diagnostics', on_diagnostics), ('measured_wrench', on_measured),
                          ('residual', on_residual), ('mismatch', on_mismatch)):
        e = entry(key)
        node.create_subscription(interfaces.msg_type(e), e['name'], callback,
                                 interfaces.qos_profile(e))


def _live_renderer(plain):
    """Return ``(update(text), close())`` for rich when available, else plain ANSI."""
    if not plain:
        try:
            from rich.live import Live
            from rich.text import Text
        except ImportError:
            Live = None
        if Live is not None:
            live = Live(Text(''), refresh_per_second=10, transient=False)
            live.start()
            return (lambda text: live.update(Text(text))), live.stop
    tty = sys.stdout.isatty()

    def update(text):
        if tty:
            sys.stdout.write('\x1b[H\x1b[2J' + text + '\n')
        else:
            sys.stdout.write(text + '\n\n')
        sys.stdout.flush()

    return update, (lambda: None)


def run(args) -> int:
    """Run the monitor; return 0, or 1 with ``--once`` when no wrench arrived."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from .signals import stop_on_signals

    state = MonitorState(args.events, keep_history=bool(args.plot))
    context = Context()
    rclpy.init(context=context)
    stop, restore_signals = stop_on_signals()   # stop between two spins
    cli_args = None
    if args.remap:
        cli_args = ['--ros-args'] + [a for rule in args.remap for a in ('-r', rule)]
    node = rclpy.create_node(f'tissue_force_monitor_{int(time.time() * 1e3) % 100000}',
                             context=context, cli_args=cli_args)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    _subscribe(node, state)
    start = time.monotonic()
    rc = 0
    update = close = bridge = None
    try:
        from ..foxglove_bridge import monitor_bridge
        bridge = monitor_bridge(node, args)
        if args.once:
            while context.ok() and not stop.is_set() and \
                    time.monotonic() - start < args.timeout and not state.complete():
                executor.spin_once(timeout_sec=0.05)
            print(state.text())
            rc = 0 if state.force is not None else 1
            if rc:
                print(f'monitor: no wrench received within {args.timeout:g} s', file=sys.stderr)
        else:
            update, close = _live_renderer(args.plain)
            period = 1.0 / max(args.refresh, 0.1)
            next_draw = time.monotonic()
            while context.ok() and not stop.is_set():
                now = time.monotonic()
                if args.duration > 0 and now - start >= args.duration:
                    break
                executor.spin_once(timeout_sec=min(0.02, period))
                if now >= next_draw:
                    update(state.text())
                    next_draw = now + period
            update(state.text())
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if close is not None:
            close()
        if bridge is not None:
            bridge.stop()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        restore_signals()
    if args.plot:
        if save_plot(state, args.plot):
            print(f'monitor: force plot written to {args.plot}')
        else:
            print('monitor: no wrench received, no plot written', file=sys.stderr)
    return rc
