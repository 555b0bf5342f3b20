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
The force node: tool pose (and twist) in; predicted wrench, phase, events and diagnostics out.

One timer tick at ``rate_hz`` runs one model step: the newest accepted pose is extrapolated to
the tick time (first-order hold with the current speed, at most ``max_extrapolation`` s; 0 is a
zero-order hold), the depth ``x = (p - e) . u`` and speed ``v`` go into ``stepper.step(x, v,
dt)`` with ``dt`` from consecutive tick times, and the axial force ``F`` is published as the
force of the tissue on the tool, ``-F u``, in the pose frame, stamped with the tick time.
Topic and service names, types and QoS come from ``interfaces/topics.yaml`` only. The topic
names are relative (``tool/pose``, ``tissue_force/wrench``), so ``--ros-args -r __ns:=/psm1``
moves them all (``/psm1/tool/pose``); ``/diagnostics`` and ``/clock`` stay absolute.

Safety (``safety.py``): invalid input is rejected and counted by reason; input older than
``stale_timeout`` ramps the output linearly to zero over ``stale_ramp_time`` (phase STALE, event
STALE) until fresh input returns (event RECOVERED); the output is clamped to ``max_force_n``;
a non-finite result is replaced by zero (event FAULT) and the model state restored.

A backward jump of ROS time (a looped replay's /clock going back; a system clock stepped back)
or a change of time source resets the site to intact, forgets the input history (the safety
layer's last stamps included, so that the new, earlier stamps are accepted) and sends a RESET
event; it is logged once and counted in /diagnostics (``time_jump_resets_count``).

The node is this module's :class:`ForceNode` (set-up, input callbacks, the tick, publishing,
the mismatch watch's hooks) and three modules beside it: :mod:`.force_node_params` (parameter
names, descriptors, validation, the model built from them), :mod:`.force_node_cdr` (the raw
CDR of its inputs and wrench) and :mod:`.force_node_diagnostics` (/diagnostics). Their names
are importable from here as well.

Parameters, behaviour, passivity and measured rates: ``docs/force_node.md``. Run::

    ros2 run tissue_force_ros force_node --ros-args --params-file P.yaml
    python -m tissue_force_ros.nodes.force_node [--executor events] --ros-args -p rate_hz:=1000
"""

import argparse
import collections
import math
import sys

from geometry_msgs.msg import WrenchStamped
import numpy as np
import rclpy
from rclpy.clock import ClockChange, JumpThreshold
from rclpy.duration import Duration
from rclpy.executors import Executor, ExternalShutdownException, MultiThreadedExecutor, \
    SingleThreadedExecutor
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rclpy.utilities import remove_ros_args

from tissue_force_ros import interfaces
from tissue_force_ros.model import kernels
from tissue_force_ros.model import phases as ph
from tissue_force_ros.nodes import ctrl_c_stops
from tissue_force_ros.nodes import safety
# the parameters, the raw CDR and the diagnostics live in their own modules; their names stay
# importable from here (other modules, tests and benches import them from force_node)
from tissue_force_ros.nodes.force_node_cdr import _HEADER, _POSE_BODY, _STAMP_LE, \
    _TWIST_BODY, _VEC3_LE, _VEC6_LE, _WRENCH_BODY, cdr_body_offset, pose_floats, \
    read_stamped_cdr, twist_floats, wrench_floats, wrench_template  # noqa: F401
from tissue_force_ros.nodes.force_node_diagnostics import EVENT_CONST, ForceNodeDiagnostics, \
    PHASE_CONST  # noqa: F401
from tissue_force_ros.nodes.force_node_params import _descriptor, _ROS_OWNED, _source_text, \
    build_model, coerce_like, default_model_values, DEFAULT_PRESET, EFFECTS_NS, ENABLED, \
    ForceNodeParameters, LAYERED_DOC, load_modules, model_available, model_defaults, \
    MODEL_DOCS, model_fields, MODEL_NAMES, NODE_PARAMETERS, P_APPLY_SENSOR, P_AXIS, \
    P_DEADLINE, P_DIAG_PERIOD, P_EFFECTS_MODULES, P_ENTRY, P_ENTRY_FROM_FIRST, P_FRAME, \
    P_FUTURE, P_MAX_EXTRAP, P_MAX_FORCE, P_MAX_SPEED, P_MODEL, P_MODEL_SPEED, P_PHASE_HYST, \
    P_PRESET, P_RATE, P_STALE_RAMP, P_STALE_TIMEOUT, P_VEL_CUTOFF, P_VEL_SOURCE, \
    P_WORKSPACE, PAPER_SPEED_MAX, plain, preset_filled_keys, ros_value, SPEED_MARGIN, \
    THREE_PHASE_DOC, VELOCITY_SOURCES, WATCH_NS, WATCH_PARAMETERS  # noqa: F401
from tissue_force_ros.watch import recent as watch_recent
from tissue_force_ros.watch import watcher as watch

NODE_NAME = 'force_node'

#: The model's events that the tick sends on the events topic.
_MODEL_EVENTS = (ph.EV_FRACTURE, ph.EV_PUNCTURE, ph.EV_EXIT, ph.EV_CONTACT)

EXECUTORS = ('events', 'single', 'multi')
#: Executor of main(): see docs/force_node.md (bench/node_rate.py figures).
DEFAULT_EXECUTOR = 'events'


CATCH_UP_MAX = 1000     # poses kept between ticks for a late tick to step through


def _rotate(q, vec):
    """Return ``vec`` turned by the unit quaternion ``q`` (x, y, z, w)."""
    qx, qy, qz, qw = q
    vx, vy, vz = vec
    # t = 2 q_v x v; v' = v + w t + q_v x t
    tx = 2.0 * (qy * vz - qz * vy)
    ty = 2.0 * (qz * vx - qx * vz)
    tz = 2.0 * (qx * vy - qy * vx)
    return (vx + qw * tx + (qy * tz - qz * ty), vy + qw * ty + (qz * tx - qx * tz),
            vz + qw * tz + (qx * ty - qy * tx))


class ForceNode(ForceNodeParameters, ForceNodeDiagnostics, Node):
    """
    Real-time tissue force model node (``force_node``); see the module docstring.

    Its parameter handling is :class:`~.force_node_params.ForceNodeParameters`, its
    /diagnostics :class:`~.force_node_diagnostics.ForceNodeDiagnostics` (mixins).

    :param trace_length: keep the last ``trace_length`` ticks in :attr:`trace` as tuples
        ``(tick ns, x m, v m/s, dt s, model force N, published force N, reported phase,
        event mask)`` (0: off; tests use it).
    :param kwargs: passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``,
        ``cli_args``, ...).
    """

    def __init__(self, trace_length=0, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self._init_node_state()
        self._declare_all_parameters()
        self._configure_core(trace_length)
        self._create_publishers()
        self._create_inputs()
        self.add_on_set_parameters_callback(self.on_set_parameters_callback)
        self.add_post_set_parameters_callback(self.post_set_parameters_callback)
        self._timer = self.create_timer(1.0 / self._rate, self.timer_callback)
        self._diag_timer = self.create_timer(self._diag_period, self.diagnostics_callback)
        self._register_jump_callback()
        self._log_started()

    # --- set-up steps (the managed node runs them from its lifecycle transitions) -------------
    def _init_node_state(self):
        """Set what every other step reads: the logger, the clock, the pending-change flags."""
        self._log = self.get_logger()
        self._clock = self.get_clock()
        # the rcl clock's own reader: 1 us instead of 4 us for Clock.now() (and sim time aware)
        self._get_now = self._clock.handle.get_now
        self._applying_preset = False
        self._module_problem = ''       # an effects module that failed (the managed node)
        self._pending_model = None
        self._pending_preset = None
        self._reset_reason = None
        #: Factor on the published force, 1 here; the managed node's activation ramp.
        self._output_gain = 1.0
        self._input_ns = None           # the newest input stamp the last tick used, ns
        self._jump_handle = None
        #: model -> (defaults preset, keys given, required keys still from that preset) of a
        #: model namespace that the overrides give in part (filled by _declare_all_parameters)
        self._preset_filled = {}

    def _configure_core(self, trace_length):
        """
        Read and check the settings, build the model, the input gate and the runtime state.

        :raises ValueError: with the broken rules, for unusable settings or model parameters.
        """
        self._settings_from_parameters()
        model, effects, problems = build_model(*self._model_inputs({}))
        if problems:
            raise ValueError('force_node: unphysical or unusable model parameters: '
                             + '; '.join(problems))
        self._model = model
        self._effects = effects
        self._model_name = model.name
        self._stepper = model.stepper()
        self._stepper.step(0.0, 0.0, 0.0)   # compile / load the kernel before the first tick
        self._stepper.reset()
        self._checkpoint = self._stepper.snapshot()

        self._gate = safety.InputGate(self._frame_id, self._max_speed, self._workspace,
                                      self._future)
        self._stale = safety.StaleRamp(self._stale_timeout, self._stale_ramp)
        self._vfilter = safety.VelocityFilter(self._cutoff)
        self._init_runtime_state(trace_length)
        self._watch_setup()

    def _watch_setup(self):
        """Make the mismatch watcher (its screen on a thread of its own) and the ring."""
        if getattr(self, '_watch_pool', None) is None:
            from concurrent.futures import ThreadPoolExecutor
            # the screen's batch runs release the GIL (numba nogil): off the timer's thread
            self._watch_pool = ThreadPoolExecutor(max_workers=1,
                                                  thread_name_prefix='mismatch_screen')
        self._watcher = watch.MismatchWatcher(self.watch_config(), model=self._model,
                                              executor=self._watch_pool)
        self._ring = watch_recent.InsertionRing(
            int(self.get_parameter(f'{WATCH_NS}.insertions').value))
        self._watch_seen = False            # a measured wrench has arrived
        self._pose_q = (0.0, 0.0, 0.0, 1.0)
        self._wrench_cache = [None, None]
        self._residual_frame = None
        self._residual_buf = None
        self._residual_off = 0

    def _create_publishers(self, managed=()):
        """
        Create the output publishers (topics.yaml keys ``wrench``, ``phase``, ``events``, ...).

        :param managed: keys created as lifecycle publishers (``create_lifecycle_publisher``
            of a managed node: they publish only while the node is active).
        """
        def publisher(key):
            e = interfaces.topic(NODE_NAME, key)
            create = self.create_lifecycle_publisher if key in managed else \
                self.create_publisher
            qos = interfaces.qos_profile(e)
            if key == 'wrench':
                qos.deadline = self.wrench_deadline()
            return create(interfaces.msg_type(e), e['name'], qos)

        # /diagnostics is one topic for the whole graph: the status names the node with its
        # namespace ('psm1/force_node: ...'; 'force_node: ...' in the root namespace) and
        # hardware_id is its fully qualified name, so that two arms' nodes stay apart
        self._hardware_id = self.get_fully_qualified_name()
        self._diag_name = f'{self._hardware_id.lstrip("/")}: tissue force model'
        self._wrench_pub = publisher('wrench')
        self._phase_pub = publisher('phase')
        self._event_pub = publisher('events')
        self._diag_pub = publisher('diagnostics')
        self._residual_pub = publisher('residual')
        self._mismatch_pub = publisher('mismatch')
        self._mismatch_type = interfaces.msg_type(interfaces.topic(NODE_NAME, 'mismatch'))
        self._phase_type = interfaces.msg_type(interfaces.topic(NODE_NAME, 'phase'))
        self._event_type = interfaces.msg_type(interfaces.topic(NODE_NAME, 'events'))

    def _create_inputs(self):
        """Create the pose and twist subscriptions and the services; return them in a list."""
        made = []
        self._input_types = {}
        for key, callback in (('pose', self.pose_callback), ('twist', self.twist_callback)):
            e = interfaces.topic(NODE_NAME, key)
            self._input_types[key] = interfaces.msg_type(e)
            # raw: the callbacks read the serialized bytes (read_stamped_cdr)
            made.append(self.create_subscription(self._input_types[key], e['name'], callback,
                                                 interfaces.qos_profile(e), raw=True))
        e = interfaces.topic(NODE_NAME, 'measured_wrench')
        self._input_types['measured_wrench'] = interfaces.msg_type(e)
        made.append(self.create_subscription(self._input_types['measured_wrench'], e['name'],
                                             self.measured_wrench_callback,
                                             interfaces.qos_profile(e), raw=True))
        if getattr(self, '_recent_host', None) is None:
            from tissue_force_ros.nodes.recent_action import RecentDiagnosisHost
            self._recent_host = RecentDiagnosisHost(self, NODE_NAME)
        for key, callback in (('reset', self.reset_callback),
                              ('set_preset', self.set_preset_callback)):
            e = interfaces.topic(NODE_NAME, key)
            made.append(self.create_service(interfaces.msg_type(e), e['name'], callback,
                                            qos_profile=interfaces.qos_profile(e)))
        return made

    def _register_jump_callback(self):
        """Watch the node clock for backward jumps and time source changes."""
        # any backward jump of ROS time (>= 1 ns) and any switch between system and sim time;
        # rclpy calls it from the /clock subscription, in the node's default callback group
        self._jump_handle = self._clock.create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=Duration(nanoseconds=-1),
                          on_clock_change=True),
            post_callback=self.time_jump_callback)

    def _log_started(self):
        pose_name = interfaces.topic(NODE_NAME, 'pose')['name']
        self._log.info(
            f'{self._model_name} model at {self._rate:g} Hz; effects: '
            f'{", ".join(self._effects) or "none"}'
            f'{"" if self._apply_sensor else " (sensor effects excluded)"}; '
            f'waiting for {self.resolve_topic_name(pose_name)}')
        warning = self.preset_fill_warning()
        if warning:
            self._log.warning(warning)

    # --- runtime state --------------------------------------------------------------------------
    def _init_runtime_state(self, trace_length):
        cap = max(16, int(self._rate * self._diag_period * 2) + 16)
        self._periods = np.zeros(cap, dtype=np.int64)
        self._period_i = 0
        self._period_n = 0          # periods recorded since the last diagnostics
        self._ticks = 0
        self._late = 0
        self._last_tick_ns = None
        self._t0_ns = None              # the effects' time origin (a pose stamp), ns
        self._first_pose_ns = None      # first pose accepted while the origin is unset, ns
        self._diag_last_ns = None
        self._diag_last_ticks = 0
        self._x_hold = 0.0
        self._pose_x = 0.0
        self._pose_ns = None
        self._frame = self._frame_id
        self._entry_latched = None
        self._last_x = 0.0
        self._last_v = 0.0
        self._last_force = 0.0
        self._last_scale = 0.0
        self._reported_phase = None
        self._clamped = 0
        self._fast = 0                  # ticks in contact faster than the model's speed range
        self._fast_window = 0
        self._faults = 0
        self._fault_reported = {}
        self._fault_event_ns = None
        self._fault_log_ns = None
        self._model_fault_ns = None     # last FAULT event of a non-finite model force
        self._model_faults_unreported = 0
        self._rejected_window = 0
        self._faults_window = 0
        self._clamped_window = 0
        self._time_jumps = 0
        self._time_jumps_window = 0
        self._velocity_used = 'none'
        # (stamp ns, depth m, filtered speed m/s) of the poses since the last tick
        self._since_tick = collections.deque(maxlen=CATCH_UP_MAX)
        self._model_ns = None           # the instant of the model's last step, ns
        self._catch_up_ticks = 0        # late ticks that stepped through missed poses
        self._catch_up_steps = 0
        self.trace = None
        if trace_length:
            self.trace = collections.deque(maxlen=int(trace_length))
        self._late_ns = int(1.5e9 / self._rate)     # a tick period above it is late
        msg = WrenchStamped()
        msg.header.frame_id = self._frame_id
        self._wrench_msg = msg                  # the fallback when no template can be made
        self._wrench_force = msg.wrench.force   # components along a zero axis stay 0
        self._wrench_frame = None               # frame of the serialized template
        self._wrench_buf = None
        self._wrench_off = 0
        self._pose_cache = [None, None]         # last frame read from the raw input
        self._twist_cache = [None, None]

    # --- input callbacks ----------------------------------------------------------------------
    def pose_callback(self, msg):
        """
        Validate a tool pose; an accepted one becomes the newest input.

        :param msg: the serialized PoseStamped (the node's raw subscription) or a message.
        """
        try:
            now_ns = self._get_now().nanoseconds
            sec, nanosec, frame, vals = self._read_stamped(msg, _POSE_BODY, self._pose_cache,
                                                           'pose', pose_floats)
            pos = vals[:3]
            entry = self._entry
            if self._entry_from_first:
                entry = self._entry_latched or pos
            reason = self._gate.check_pose(sec, nanosec, frame, pos, vals[3:], entry, now_ns)
            if reason is not None:
                self._rejected('pose', reason, now_ns)
                return
            if self._entry_from_first and self._entry_latched is None:
                self._entry_latched = self._gate.position
                self._log.info(f'entry point latched at the first pose: {self._entry_latched}')
            self._pose_ns = self._gate.last_ns['pose']
            if self._t0_ns is None and self._first_pose_ns is None:
                self._first_pose_ns = self._pose_ns     # the next step takes it as t = 0
            self._frame = frame
            self._pose_x = safety.depth_along(pos, entry, self._axis)
            self._vfilter.update(self._pose_ns, self._pose_x)
            self._since_tick.append((self._pose_ns, self._pose_x, self._vfilter.v))
            self._pose_q = vals[3:]
            if self._watch_seen:
                self._ring.pose(self._pose_ns, pos, vals[3:])
        except Exception as exc:  # noqa: B902 - never let one message kill the node
            self._internal_fault('pose callback', exc)

    def twist_callback(self, msg):
        """
        Validate a tool twist; an accepted one gives the speed while it is fresh.

        :param msg: the serialized TwistStamped (the node's raw subscription) or a message.
        """
        try:
            now_ns = self._get_now().nanoseconds
            rec = self._read_stamped(msg, _TWIST_BODY, self._twist_cache, 'twist', twist_floats)
            reason = self._gate.check_twist(rec[0], rec[1], rec[2], rec[3], now_ns)
            if reason is not None:
                self._rejected('twist', reason, now_ns)
        except Exception as exc:  # noqa: B902
            self._internal_fault('twist callback', exc)

    def _read_stamped(self, msg, body, cache, key, floats):
        """
        Return ``(sec, nanosec, frame_id, floats)`` of an input: raw CDR, else deserialized.

        :param msg: the serialized message (the raw subscriptions) or a message object.
        :param body: the float64 fields after the header (``_POSE_BODY``, ``_TWIST_BODY``,
            ``_WRENCH_BODY``), read by :func:`~.force_node_cdr.read_stamped_cdr`.
        :param cache: the input's ``[frame bytes, frame str]`` of :func:`read_stamped_cdr`.
        :param key: the input's topics.yaml key: its type deserializes data that is not plain
            CDR (the middleware's own deserialization).
        :param floats: the same floats from a message object (:func:`pose_floats`, ...).
        """
        if type(msg) is bytes:
            rec = read_stamped_cdr(msg, body, cache)
            if rec is not None:
                return rec
            msg = deserialize_message(msg, self._input_types[key])
        stamp = msg.header.stamp
        return stamp.sec, stamp.nanosec, msg.header.frame_id, floats(msg)

    def _rejected(self, stream, reason, now_ns):
        """Count a rejected sample; at most once a second log it and send a FAULT event."""
        self._rejected_window += 1
        key = (stream, reason)
        counts = self._fault_reported
        counts[key] = counts.get(key, 0) + 1
        # rclpy's own throttled logging inspects the caller's frame (~300 us a call): keep a
        # flood of bad input cheap by deciding here, once a second
        if self._fault_event_ns is None or now_ns - self._fault_event_ns >= safety.NS:
            self._fault_event_ns = now_ns
            summary = self._summary(counts)
            self._log.warning(f'rejected input: {summary} (total '
                              f'{self._gate.counter.total_rejected})')
            self._publish_event(ph.EV_FAULT, now_ns, self._last_x, self._last_v,
                                self._last_force, 'rejected input: ' + summary)
            self._fault_reported = {}

    @staticmethod
    def _summary(counts):
        return ', '.join(f'{s} {r} x{n}' for (s, r), n in sorted(counts.items()))

    def _internal_fault(self, where, exc):
        self._faults += 1
        self._faults_window += 1
        now = self._get_now().nanoseconds
        if self._fault_log_ns is None or now - self._fault_log_ns >= safety.NS:
            self._fault_log_ns = now
            self._log.error(f'{where}: {type(exc).__name__}: {exc}')

    # --- services -------------------------------------------------------------------------------
    def reset_callback(self, request, response):
        """Return the insertion site to intact (phase FREE) and forget the fracture."""
        self._reset_reason = 'service ~/reset'
        depth = self._last_x
        response.success = True
        response.message = 'site reset to intact (phase FREE) at the next tick'
        if depth > 0.0:
            response.message += (f'; the tip is {depth * 1e3:.3g} mm deep, so the intact model '
                                 'sees it in deformation')
        return response

    def set_preset_callback(self, request, response):
        """Load a named preset into the model parameters and reset the site."""
        response.success, response.message = self.apply_preset(request.preset)
        if not response.success:
            self._log.warning(f'~/set_preset: {response.message}')
        return response

    # --- time jumps -----------------------------------------------------------------------------
    def time_jump_callback(self, jump):
        """
        React to a jump of the node clock (rclpy jump callback, ``rclpy.clock.TimeJump``).

        Called for a backward jump of ROS time and for a switch between system and sim time
        (``use_sim_time`` changed at run time); forward jumps are not registered (the input
        then goes stale in the ordinary way).
        """
        try:
            change = int(jump.clock_change)
            delta = jump.delta.nanoseconds
            if change == int(ClockChange.ROS_TIME_ACTIVATED):
                reason = 'sim time activated (use_sim_time)'
            elif change == int(ClockChange.ROS_TIME_DEACTIVATED):
                reason = 'sim time deactivated (use_sim_time)'
            elif delta < 0:
                reason = f'ROS time jumped back by {-delta * 1e-9:.6g} s'
            else:
                return
            self._time_jumped(reason)
        except Exception as exc:  # noqa: B902 - an exception here would skip rclpy's others
            self._internal_fault('time jump callback', exc)

    def _time_jumped(self, reason):
        """
        Forget the input history and ask the next tick to reset the site (RESET event, log).

        The input stamps of the new time line are earlier than the remembered ones, so the gate's
        last stamps (else every new sample is ``out_of_order``), the pose, the speed filter and
        the stale state go; the throttle and diagnostics times are in the old time line too.
        """
        self._gate.reset()
        self._vfilter.reset()
        self._stale.restart()
        self._pose_ns = None
        self._t0_ns = None              # the new time line's first pose is the origin
        self._first_pose_ns = None
        self._pose_x = 0.0
        self._x_hold = 0.0
        self._since_tick.clear()
        self._model_ns = None
        self._last_tick_ns = None
        self._diag_last_ns = None
        self._fault_event_ns = None
        self._fault_log_ns = None
        self._model_fault_ns = None
        self._time_jumps += 1
        self._time_jumps_window += 1
        self._reset_reason = reason
        self._watcher.time_jumped()
        self._ring.clear()

    # --- the tick -------------------------------------------------------------------------------
    def timer_callback(self):
        """Run one model step and publish the wrench (plus phase/events when they change)."""
        self._run_tick(self._get_now().nanoseconds)

    def _run_tick(self, now_ns):
        """Run the tick at ``now_ns``; return False when it raised (counted, 0 N published)."""
        try:
            self._tick(now_ns)
        except Exception as exc:  # noqa: B902 - a tick must never take the node down
            if not self.context.ok():
                return True     # shutting down: publishers are gone
            self._internal_fault('tick', exc)
            try:
                self._publish_wrench(now_ns, 0.0)
            except Exception:  # noqa: B902
                pass
            return False
        return True

    def _tick(self, now_ns):
        """
        Run one tick at ``now_ns`` (ns): input -> model step -> publish.

        The input is the newest pose held to the tick time (or the held depth while stale); no
        input yet publishes 0 N and the STALE phase only. The model steps to the instant its
        depth stands for (the tick time unless the hold is capped), through the poses it missed
        when that is more than a late period on (:meth:`_tick_catch_up`). The rare steps
        (events, a phase change, the STALE phase) are called only when they have something to do.
        """
        restart = self._tick_start(now_ns) == 0.0
        held = self._tick_input(now_ns)
        if held is None:
            self._tick_waiting(now_ns)
            return
        x, v, x_ns, scale, transition, state = held
        at_ns = now_ns if x_ns is None else x_ns
        if self._t0_ns is None:
            self._start_time_origin(now_ns)
            restart = True
        missed = ()
        if restart or self._model_ns is None:
            dt = 0.0
            self._model_ns = at_ns
        else:
            if at_ns - self._model_ns > self._late_ns and x_ns is not None \
                    and len(self._since_tick) > 1:
                missed = self._tick_catch_up(now_ns, at_ns, v)
            dt = 0.0
            if at_ns > self._model_ns:      # never back: a late pose held short of the last
                dt = (at_ns - self._model_ns) * 1e-9
                self._model_ns = at_ns
        self._since_tick.clear()
        f_model, phase, events = self._tick_step(now_ns, self._model_ns, x, v, dt)
        force = self._tick_force(f_model, scale, x, v)
        self._publish_wrench(now_ns, force)
        if transition is not None or events or missed:
            self._tick_events(now_ns, x, v, force, transition, events, missed)
        if state is not safety.FRESH or phase != self._reported_phase:
            self._tick_phase(now_ns, x, v, force, phase, state)
        if self.trace is not None:
            self.trace.append((now_ns, x, v, dt, f_model, force,
                               self._reported_phase, events, self._model_ns))
        if self._watch_seen and state is safety.FRESH:
            self._watch_tick(x_ns, x, v, f_model, phase, events)

    def _tick_start(self, now_ns):
        """
        Apply pending changes, catch the clock going back, record the tick period.

        :return: ``dt``, s, since the last tick (0 at the first, after a jump or a pause).
        """
        if self._pending_preset is not None:
            name, self._pending_preset = self._pending_preset, None
            ok, message = self.apply_preset(name)
            (self._log.info if ok else self._log.warning)(message)
        last = self._last_tick_ns
        if last is not None and now_ns < last:
            # a clock without jump callbacks (system time stepped back) or a missed callback
            self._time_jumped(f'ROS time jumped back by {(last - now_ns) * 1e-9:.6g} s '
                              '(seen by the timer)')
            last = None
        if self._pending_model is not None or self._reset_reason is not None:
            self._swap_model(now_ns)
        self._last_tick_ns = now_ns
        self._ticks += 1
        if last is None:
            return 0.0
        period = now_ns - last
        i = self._period_i
        self._periods[i] = period
        self._period_i = i + 1 if i + 1 < self._periods.shape[0] else 0
        self._period_n += 1
        if period > self._late_ns:
            self._late += 1
        return period * 1e-9

    def _tick_input(self, now_ns):
        """
        Advance the input freshness; return the tick's input, or None while waiting for input.

        :return: ``(x m, v m/s, x_ns, output scale, stale transition, input state)``: fresh, the
            newest pose held to the tick time (first order, at most ``max_extrapolation``) and
            the instant ``x_ns`` it stands for; stale, the held depth at rest (``x_ns`` None).
        """
        gate = self._gate
        ramp = self._stale
        source = self._velocity_source
        twist_ns = gate.last_ns['twist']
        input_ns = self._pose_ns
        if source == 'twist':
            input_ns = None if twist_ns is None or input_ns is None else min(input_ns, twist_ns)
        self._input_ns = input_ns
        scale, transition = ramp.update(now_ns, input_ns)
        state = ramp.state
        if state is safety.FRESH:
            if source != 'pose' and twist_ns is not None and \
                    now_ns - twist_ns <= ramp.timeout_ns:
                vel = gate.velocity
                ax = self._axis
                v = vel[0] * ax[0] + vel[1] * ax[1] + vel[2] * ax[2]
                self._velocity_used = 'twist'
            else:
                v = self._vfilter.v
                self._velocity_used = 'pose'
            # first-order hold of the newest pose to the tick time, at most max_extrapolation
            pose_ns = self._pose_ns
            h_ns = now_ns - pose_ns
            cap_ns = int(self._max_extrap * 1e9)
            if h_ns > cap_ns:
                h_ns = cap_ns
            x = self._pose_x + v * (h_ns * 1e-9) if h_ns > 0 else self._pose_x
            self._x_hold = x
            # the instant the depth stands for (the pose's stamp plus the hold used): the model
            # steps to it and the watch aligns measured stamps with it
            x_ns = pose_ns + h_ns if h_ns > 0 else pose_ns
            return x, v, x_ns, scale, transition, state
        if state is safety.WAITING:
            return None
        self._velocity_used = 'none'
        return self._x_hold, 0.0, None, scale, transition, state

    def _tick_waiting(self, now_ns):
        """Publish 0 N and, once, the STALE phase: no input accepted yet (or since a reset)."""
        self._publish_wrench(now_ns, 0.0)
        if self._reported_phase != ph.STALE:
            self._report_phase(ph.STALE, now_ns, 0.0, 0.0, 0.0)

    def _start_time_origin(self, now_ns):
        """
        Set the effects' time origin ``t = 0``, ns (SPEC 4: the first sample of the recording).

        The first pose accepted since start or a time jump; after a reset, the newest pose.
        """
        first = self._first_pose_ns
        if first is None:
            first = self._pose_ns if self._pose_ns is not None else now_ns
        self._t0_ns = first
        self._first_pose_ns = None

    def _tick_catch_up(self, now_ns, at_ns, v_tick):
        """
        Step the model through the poses it missed; return the events they raised.

        Called when the tick would step over more than a late period (1.5 nominal: the host or
        the executor stalled): the poses received since the last tick and stamped between the
        model's last step and the tick's depth instant ``at_ns`` are stepped at their own stamps,
        depths and speeds, as the batch steps every sample, so the crack front advances by
        ``a(v) dx`` at each instant's speed rather than all at the newest one. The twist's speed
        ``v_tick`` is used for them when the tick uses the twist. A non-finite force restores the
        state (:meth:`_model_fault`) and ends the catch-up; the tick's own step comes after.
        :return: ``[(event mask, depth m, speed m/s, force N, puncture layer)]``, one per step
        that raised an event, each with its own depth and layer.
        """
        prev = prev_tick = self._model_ns
        events = []
        use_pose_v = self._velocity_used == 'pose'
        t0 = self._t0_ns
        stepper = self._stepper
        watch = self._watch_seen
        trace = self.trace
        for s_ns, x, v in self._since_tick:
            if s_ns <= prev or s_ns >= at_ns:
                continue
            if not use_pose_v:
                v = v_tick
            dt = (s_ns - prev) * 1e-9
            f, phase, ev = stepper.step(x, v, dt, (s_ns - t0) * 1e-9)
            if f - f != 0.0:                # NaN or inf
                self._model_fault(now_ns, x, v)
                break
            prev = self._model_ns = s_ns
            if ev:
                events.append((ev, x, v, f, int(stepper.state[kernels.S_EV_LAYER])))
            self._catch_up_steps += 1
            if trace is not None:
                trace.append((now_ns, x, v, dt, f, f, phase, ev, s_ns))
            if watch:
                self._watch_tick(s_ns, x, v, f, phase, ev)
        if self._model_ns != prev_tick:
            self._catch_up_ticks += 1       # a late tick that did step through missed poses
        return events

    def _tick_step(self, now_ns, at_ns, x, v, dt):
        """
        Run the model step at depth ``x`` m, speed ``v`` m/s over ``dt`` s to instant ``at_ns``.

        A non-finite force is a fault (:meth:`_model_fault`: the state restored, 0 N); every
        64th tick the state is checkpointed. :return: ``(model force N, phase, event mask)``.
        """
        stepper = self._stepper
        f_model, phase, events = stepper.step(x, v, dt, (at_ns - self._t0_ns) * 1e-9)
        if f_model - f_model != 0.0:       # NaN or inf (cheaper than math.isfinite)
            self._model_fault(now_ns, x, v)
            return 0.0, stepper.phase, 0
        if self._ticks & 63 == 0:
            self._checkpoint = stepper.snapshot()
        return f_model, phase, events

    def _tick_force(self, f_model, scale, x, v):
        """
        Return the force to publish, N: the model's times the stale ramp and the output gain.

        Clamped to ``max_force_n``, never non-finite; counts the ticks in contact faster than the
        model holds for and keeps the tick's values for /diagnostics.
        """
        if v > self._fast_speed and x > 0.0:
            self._fast += 1
            self._fast_window += 1
        scale *= self._output_gain      # 1, or the managed node's activation ramp
        force = f_model * scale
        limit = self._max_force
        if force > limit or force < -limit:
            force = limit if force > 0.0 else -limit
            self._clamped += 1
            self._clamped_window += 1
        if force - force != 0.0:           # final guard: never publish a non-finite force
            force = 0.0
        self._last_x, self._last_v, self._last_force, self._last_scale = x, v, force, scale
        return force

    def _tick_events(self, now_ns, x, v, force, transition, events, missed=()):
        """
        Send the STALE / RECOVERED event of a stale ``transition`` and the model's events.

        The events of the poses a late tick stepped through (``missed``, from
        :meth:`_tick_catch_up`) go first, each at its own depth and with its own layer; then
        the tick's own.
        """
        if transition == 'stale':
            self._publish_event(ph.EV_STALE, now_ns, x, v, force,
                                f'no input for {self._stale_timeout * 1e3:g} ms: output ramps '
                                f'to zero over {self._stale_ramp * 1e3:g} ms')
            self._log.warning('input stale: ramping the force to zero')
        elif transition == 'recovered':
            self._publish_event(ph.EV_RECOVERED, now_ns, x, v, force, 'input fresh again')
            self._log.info('input recovered')
        for ev, x_ev, v_ev, f_ev, layer in missed:
            self._publish_model_events(now_ns, ev, x_ev, v_ev, f_ev, layer)
        if events:
            layer = int(self._stepper.state[kernels.S_EV_LAYER])
            self._publish_model_events(now_ns, events, x, v, force, layer)

    def _publish_model_events(self, now_ns, events, x, v, force, layer):
        """Publish each model event of the mask ``events``; a puncture names ``layer``."""
        for code in _MODEL_EVENTS:
            if events >> code & 1:
                self._publish_event(code, now_ns, x, v, force, '',
                                    layer if code == ph.EV_PUNCTURE else -1)

    def _tick_phase(self, now_ns, x, v, force, phase, state):
        """
        Publish the phase when it changed (STALE while the input is stale).

        A retreat behind the crack front while CUTTING reports BEHIND_FRONT only past
        ``phase_hysteresis`` m (noise, a hold).
        """
        if state is safety.STALE:
            phase = ph.STALE
        elif phase == ph.BEHIND_FRONT and self._reported_phase == ph.CUTTING:
            st = self._stepper.state
            if st[kernels.S_XC] - st[kernels.S_XM] <= self._phase_hyst:
                phase = ph.CUTTING     # a retreat within the hysteresis (noise, a hold)
        if phase != self._reported_phase:
            self._report_phase(phase, now_ns, x, v, force)

    # --- the mismatch watch -------------------------------------------------------------------
    def _watch_tick(self, x_ns, x, v, f_model, phase, events):
        """
        Hand the tick's prediction to the watcher; publish residuals and finished events.

        :param x_ns: the instant the tick's depth stands for: the newest pose's stamp plus the
            first-order hold used (the tick time when the hold reaches it)
        """
        w = self._watcher
        w.predict(x_ns, x, v, f_model, phase, events)
        if phase != ph.FREE and phase != ph.EXITED:
            self._ring.touched = True
        if events >> ph.EV_EXIT & 1:
            self._ring.cut()        # the insertion is complete; the free time opens the next
        aligned = w.take_aligned()
        for t_ns, r, _f, extra in aligned:
            self._publish_residual(t_ns, r, extra)
        if w._events:
            for ev in w.poll():
                self._publish_mismatch(ev)

    def measured_wrench_callback(self, msg):
        """
        Take a measured wrench (an F/T sensor): axial force along the axis, queued for the watch.

        :param msg: the serialized WrenchStamped (raw subscription) or a message. Its frame is
            the pose frame, or else the tool frame, turned into the pose frame by the newest
            pose's orientation.
        """
        try:
            if not self._watch_on:
                return
            sec, nanosec, frame, vals = self._read_stamped(
                msg, _WRENCH_BODY, self._wrench_cache, 'measured_wrench', wrench_floats)
            if vals[0] - vals[0] != 0.0 or vals[1] - vals[1] != 0.0 or \
                    vals[2] - vals[2] != 0.0:
                return
            t_ns = sec * 1_000_000_000 + nanosec
            force, torque = vals[:3], vals[3:]
            if frame and frame != self._frame:      # the tool frame: turn it by the pose's
                force = _rotate(self._pose_q, force)
                torque = _rotate(self._pose_q, torque)
            ax = self._axis
            axial = -(force[0] * ax[0] + force[1] * ax[1] + force[2] * ax[2])
            lateral = (force[0] + axial * ax[0], force[1] + axial * ax[1],
                       force[2] + axial * ax[2])
            if not self._watch_seen:
                self._watch_seen = True
                self._log.info('measured wrench received: the mismatch watch is on')
            self._watcher.measured(t_ns, axial, (lateral, torque))
            self._ring.wrench(t_ns, force, torque)
        except Exception as exc:  # noqa: B902 - never let one message kill the node
            self._internal_fault('measured wrench callback', exc)

    def _publish_residual(self, t_ns, r, extra):
        """Publish measured - predicted at ``t_ns``: ``-r u`` + the lateral force, torque."""
        if self._frame != self._residual_frame:
            self._residual_frame = self._frame
            made = wrench_template(self._frame)
            self._residual_buf, self._residual_off = made if made else (None, 0)
        lateral, torque = extra
        ax = self._axis
        fx = 0.0 - r * ax[0] + lateral[0]
        fy = 0.0 - r * ax[1] + lateral[1]
        fz = 0.0 - r * ax[2] + lateral[2]
        buf = self._residual_buf
        if buf is not None:
            _STAMP_LE.pack_into(buf, 4, t_ns // 1_000_000_000, t_ns % 1_000_000_000)
            _VEC6_LE.pack_into(buf, self._residual_off, fx, fy, fz, *torque)
            self._residual_pub.publish(bytes(buf))
            return
        msg = WrenchStamped()
        self._header(msg, t_ns)
        f, tq = msg.wrench.force, msg.wrench.torque
        f.x, f.y, f.z = fx, fy, fz
        tq.x, tq.y, tq.z = (float(c) for c in torque)
        self._residual_pub.publish(msg)

    def _publish_mismatch(self, ev):
        """Publish a :class:`..watch.watcher.MismatchEvent` as tissue_force_msgs/Mismatch."""
        msg = self._mismatch_type()
        self._header(msg, ev.stamp_ns)
        msg.region, msg.region_name = int(ev.region), ev.region_name
        msg.level, msg.level_name = int(ev.level), watch.LEVEL_NAMES[ev.level]
        for field, t_ns in (('time_from', ev.t_from_ns), ('time_to', ev.t_to_ns)):
            stamp = getattr(msg, field)
            stamp.sec, stamp.nanosec = int(t_ns // 1_000_000_000), int(t_ns % 1_000_000_000)

        def fin(value):
            return float(value) if math.isfinite(value) else 0.0
        msg.depth_from, msg.depth_to = fin(ev.depth_from), fin(ev.depth_to)
        msg.n_samples = int(ev.n)
        for name in ('noise_n', 'size', 'z', 'bias_n', 'bias_noise', 'slope_n_per_m',
                     'corr_speed', 'corr_accel', 'period_s', 'period_depth_m',
                     'specimen_scale', 'specimen_offset_n'):
            setattr(msg, name, fin(getattr(ev, name)))
        msg.shape = [str(s) for s in ev.shape]
        msg.effects = [m.effect for m in ev.effects]
        msg.effect_scores = [fin(m.score) for m in ev.effects]
        msg.detail = ev.detail
        self._mismatch_pub.publish(msg)
        (self._log.error if ev.level == watch.ERROR else self._log.warning)(
            f'mismatch: {ev.detail}')

    def recent_job(self, goal):
        """
        Return the ``~/diagnose_recent`` worker's job (:func:`..watch.recent.run_recent`).

        :raises ValueError: no insertion with measured wrenches recorded yet
        """
        import os
        import tempfile
        from tissue_force_ros.model.paramfile import write_params
        insertions = self._ring.insertions()
        if not insertions:
            raise ValueError('no complete insertion with measured wrenches yet (an insertion '
                             'ends when the tip leaves the tissue or at ~/reset)')
        fd, path = tempfile.mkstemp(suffix='.yaml', prefix='force_node_params_')
        os.close(fd)
        try:
            write_params(path, self._model_name, self._model.params, self._effects,
                         header=f'the running {self.get_fully_qualified_name()}')
            with open(path, encoding='utf-8') as fh:
                text = fh.read()
        finally:
            os.unlink(path)
        entry = self._entry_latched if self._entry_from_first and self._entry_latched \
            else self._entry
        return {'insertions': insertions, 'frame': self._frame or self._frame_id or 'tissue',
                'entry': [float(c) for c in entry], 'axis': [float(c) for c in self._axis],
                'params_text': text, 'model': self._model_name,
                'json_out': os.path.abspath(goal.json_out) if goal.json_out else None,
                'report_dir': os.path.abspath(goal.report_dir) if goal.report_dir else None,
                'candidates': list(goal.candidates) or None,
                'max_effects': goal.max_effects if goal.max_effects >= 0 else 3,
                'calibration_sets': goal.calibration_sets if goal.calibration_sets >= 0
                else 3, 'loo': not goal.no_heldout}

    def _model_fault(self, now_ns, x, v):
        """
        Count a non-finite model force and restore the checkpoint; a FAULT event at most 1/s.

        A model that overflows at the current depth does so on every tick: the event (and one
        log line) comes at the first and then once a second with the count since the last.
        """
        self._count_model_fault()
        self._model_faults_unreported += 1
        last = self._model_fault_ns
        if last is None or now_ns - last >= safety.NS:
            n, self._model_faults_unreported = self._model_faults_unreported, 0
            self._model_fault_ns = now_ns
            detail = ('non-finite model force: state restored to the last checkpoint, output 0 '
                      f'({n} tick{"s" if n > 1 else ""} since the last report)')
            self._publish_event(ph.EV_FAULT, now_ns, x, v, 0.0, detail)
            self._log.error(f'{detail}; depth {x:.6g} m')

    def _count_model_fault(self):
        """Count a non-finite model force and restore the model state of the last checkpoint."""
        self._faults += 1
        self._faults_window += 1
        self._stepper.restore(self._checkpoint)

    def _swap_model(self, now_ns):
        """Install a pending model (keeping the site state when the model kind is unchanged)."""
        reason = self._reset_reason
        self._reset_reason = None
        if self._pending_model is not None:
            model, effects, why = self._pending_model
            self._pending_model = None
            reason = why or reason
            stepper = model.stepper()
            if model.name == self._model_name and reason is None:
                stepper.restore(self._stepper.snapshot())
            elif reason is None:
                reason = f'model changed to {model.name}'
            self._model, self._effects, self._model_name = model, effects, model.name
            self._stepper = stepper
            self._watcher.model = model
            self._reported_phase = None     # republish the latched phase with the new model
            self._log.info(f'model rebuilt: {model.name}, effects: '
                           f'{", ".join(effects) or "none"}')
        if reason is not None:
            self._stepper.reset()
            self._t0_ns = None
            self._checkpoint = self._stepper.snapshot()
            if self._entry_from_first:
                self._entry_latched = None
            self._publish_event(ph.EV_RESET, now_ns, self._last_x, self._last_v, 0.0, reason)
            self._log.info(f'site reset ({reason})')
            self._watcher.site_reset(now_ns)
            self._ring.cut()
        else:
            self._checkpoint = self._stepper.snapshot()

    # --- publishing -----------------------------------------------------------------------------
    def _publish_wrench(self, now_ns, force):
        """Publish ``-force u`` stamped ``now_ns`` in the pose frame (serialized buffer)."""
        if self._frame != self._wrench_frame:
            self._wrench_frame = self._frame
            made = wrench_template(self._frame)
            self._wrench_buf, self._wrench_off = made if made else (None, 0)
        buf = self._wrench_buf
        ax = self._axis
        if buf is not None:
            _STAMP_LE.pack_into(buf, 4, now_ns // 1_000_000_000, now_ns % 1_000_000_000)
            # 0.0 - ...: never a negative zero
            _VEC3_LE.pack_into(buf, self._wrench_off, 0.0 - force * ax[0],
                               0.0 - force * ax[1], 0.0 - force * ax[2])
            self._wrench_pub.publish(bytes(buf))   # rclpy publishes bytes as serialized
            return
        msg = self._wrench_msg
        header = msg.header
        stamp = header.stamp
        stamp.sec = now_ns // 1_000_000_000
        stamp.nanosec = now_ns % 1_000_000_000
        if header.frame_id != self._frame:
            header.frame_id = self._frame
        f = self._wrench_force
        if ax[0]:
            f.x = 0.0 - force * ax[0]
        if ax[1]:
            f.y = 0.0 - force * ax[1]
        if ax[2]:
            f.z = 0.0 - force * ax[2]
        self._wrench_pub.publish(msg)

    def _header(self, msg, now_ns):
        msg.header.stamp.sec = now_ns // 1_000_000_000
        msg.header.stamp.nanosec = now_ns % 1_000_000_000
        msg.header.frame_id = self._frame

    def _report_phase(self, phase, now_ns, x, v, force):
        if phase == self._reported_phase:
            return
        self._reported_phase = phase
        msg = self._phase_type()
        self._header(msg, now_ns)
        msg.phase = int(phase)
        msg.phase_name = PHASE_CONST.get(phase, str(phase))
        msg.model = self._model_name
        layer = int(self._stepper.state[kernels.S_LAYER])
        msg.layer = layer if self._model_name == 'layered' else -1
        msg.depth, msg.velocity, msg.force = (float(x), float(v), float(force))
        self._phase_pub.publish(msg)

    def _publish_event(self, code, now_ns, x, v, force, detail='', layer=-1):
        msg = self._event_type()
        self._header(msg, now_ns)
        msg.kind = int(code)
        msg.kind_name = EVENT_CONST[code]
        msg.layer = int(layer)
        values = [float(x), float(v), float(force)]
        msg.depth, msg.velocity, msg.force = [val if math.isfinite(val) else 0.0
                                              for val in values]
        msg.detail = detail
        self._event_pub.publish(msg)

    def destroy_node(self):
        """Unregister the clock jump callback, then destroy the node."""
        handle, self._jump_handle = getattr(self, '_jump_handle', None), None
        if handle is not None:
            handle.unregister()
        host, self._recent_host = getattr(self, '_recent_host', None), None
        if host is not None:
            host.destroy()
        pool, self._watch_pool = getattr(self, '_watch_pool', None), None
        if pool is not None:
            pool.shutdown(wait=False)
        return super().destroy_node()


# --- executable ---------------------------------------------------------------------------------
def make_executor(name, context=None):
    """Return an executor by name: ``'events'``, ``'single'`` or ``'multi'``."""
    if name == 'events':
        from rclpy.experimental import EventsExecutor
        try:
            sys.stderr.fileno()
        except (AttributeError, ValueError, OSError):
            # EventsExecutor() enables faulthandler on sys.stderr, which needs a real file
            # (not so under pytest's capsys or in some embedding hosts): use the process's.
            saved, sys.stderr = sys.stderr, sys.__stderr__
            try:
                return EventsExecutor(context=context)
            finally:
                sys.stderr = saved
        return EventsExecutor(context=context)
    if name == 'single':
        return SingleThreadedExecutor(context=context)
    if name == 'multi':
        return MultiThreadedExecutor(context=context)
    raise ValueError(f'unknown executor {name!r}; use one of {EXECUTORS}')


def spin(executor, context=None):
    """
    Spin ``executor`` until its context shuts down (Ctrl-C, ``rclpy.shutdown()``).

    The rclpy executors use their own ``spin()``. The EventsExecutor of the rclpy 7.1 wheels
    does not return from ``spin()`` on shutdown or SIGINT (measured), so it is driven by
    ``spin_once`` with a 0.1 s timeout, which returns as soon as a callback ran, and the
    context is checked between calls.
    """
    context = context or executor.context
    if isinstance(executor, Executor):
        try:
            executor.spin()
        except Exception:  # noqa: B902
            # the MultiThreadedExecutor may raise RCLError (invalid context) at shutdown
            if context.ok():
                raise
        return
    while context.ok():
        try:
            executor.spin_once(timeout_sec=0.1)
        except Exception:  # noqa: B902 - a callback racing the shutdown
            if context.ok():
                raise


def argument_parser(prog='force_node', description='Real-time tissue force model node.'):
    """Return the parser of the non-ROS arguments of the executable (``--executor``)."""
    parser = argparse.ArgumentParser(
        prog=prog, description=description,
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument('--executor', choices=EXECUTORS, default=DEFAULT_EXECUTOR,
                        help='rclpy executor that spins the node (docs/force_node.md)')
    return parser


def parse_arguments(argv=None):
    """Parse the non-ROS arguments of the executable."""
    return argument_parser().parse_args(argv)


def main(args=None):
    """Run the force node until Ctrl-C; return 1 when the parameters are unusable."""
    return run_node(lambda options: ForceNode(), argument_parser(), args)


def run_node(make_node, parser, args=None):
    """
    Run a node made by ``make_node(options)`` until Ctrl-C (the mains of the force nodes).

    :param make_node: called after ``rclpy.init`` with the parsed non-ROS options; may raise
        ValueError (unusable parameters: logged as fatal, exit code 1).
    :param parser: the :class:`argparse.ArgumentParser` of the non-ROS arguments.
    :param args: the command line (``sys.argv`` when None).
    :return: the exit code, 0 or 1.
    """
    argv = list(sys.argv if args is None else args)
    options = parser.parse_args(remove_ros_args(args=argv)[1:])
    ctrl_c_stops()
    rclpy.init(args=argv)
    node = None
    try:
        node = make_node(options)
        executor = make_executor(options.executor)
        executor.add_node(node)
        spin(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as exc:
        get_logger(NODE_NAME).fatal(str(exc))
        return 1
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
