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
Input validation, stale-input ramp, velocity filter and output guards of the force node.

Pure Python (no rclpy, no numpy): the force node calls these objects from its callbacks, and the
tests exercise them alone. Times are integer nanoseconds (header stamps and tick times), lengths
m, speeds m/s, forces N.

- :class:`InputGate` accepts or rejects pose and twist samples. A rejected sample never reaches
  the model; it is counted by stream and reason (:data:`REASONS`).
- :class:`StaleRamp` turns the age of the newest accepted input into an output scale: 1 while
  fresh, a linear ramp to 0 over ``ramp_time`` once the age exceeds ``timeout``, and back to 1
  (with a ``recovered`` transition) when fresh input arrives.
- :class:`VelocityFilter` derives the axial speed from the pose stream when no twist is used:
  backward difference, then a first-order low-pass with cutoff ``f_c``.
- :func:`clamp_force` and :func:`finite_or_zero` are the last two steps before publishing.
"""

import math

# --- rejection reasons ------------------------------------------------------------------------
NON_FINITE = 'non_finite'            # NaN or inf in a position, orientation or velocity
BAD_STAMP = 'bad_stamp'              # header stamp not a valid time (nanosec >= 1e9, sec < 0)
FUTURE_STAMP = 'future_stamp'        # stamp ahead of the node clock by more than the tolerance
OUT_OF_ORDER = 'out_of_order'        # stamp older than the last accepted one of the stream
DUPLICATE = 'duplicate'              # stamp equal to the last accepted one of the stream
WRONG_FRAME = 'wrong_frame'          # header.frame_id differs from the expected frame
OUT_OF_WORKSPACE = 'out_of_workspace'  # tip farther than the workspace radius from the entry
JUMP = 'jump'                        # implied speed since the last accepted pose > max_speed
OVERSPEED = 'overspeed'              # twist speed > max_speed

#: Every reason, in the order the checks run.
REASONS = (NON_FINITE, BAD_STAMP, FUTURE_STAMP, OUT_OF_ORDER, DUPLICATE, WRONG_FRAME,
           OUT_OF_WORKSPACE, JUMP, OVERSPEED)

#: Streams the gate keeps apart (each has its own last stamp) and the reasons each can have.
STREAMS = ('pose', 'twist')
STREAM_REASONS = {
    'pose': (NON_FINITE, BAD_STAMP, FUTURE_STAMP, OUT_OF_ORDER, DUPLICATE, WRONG_FRAME,
             OUT_OF_WORKSPACE, JUMP),
    'twist': (NON_FINITE, BAD_STAMP, FUTURE_STAMP, OUT_OF_ORDER, DUPLICATE, WRONG_FRAME,
              OVERSPEED),
}

NS = 1_000_000_000

#: Input states of :class:`StaleRamp`.
WAITING = 'waiting'   # no input accepted yet (or since the last reset of the ramp)
FRESH = 'fresh'
STALE = 'stale'


def stamp_ns(sec, nanosec):
    """
    Return a header stamp as integer nanoseconds, or None when it is not a valid time.

    :param sec: ``builtin_interfaces/Time.sec`` (int32).
    :param nanosec: ``builtin_interfaces/Time.nanosec`` (uint32, must be < 1e9).
    """
    if sec < 0 or not 0 <= nanosec < NS:
        return None
    return sec * NS + nanosec


def all_finite(values):
    """Return True when every value is a finite float."""
    for val in values:
        if not math.isfinite(val):
            return False
    return True


def depth_along(position, entry, axis):
    """
    Return the depth ``x = (p - e) . u``, m.

    :param position: tip position ``(px, py, pz)``, m.
    :param entry: entry point ``(ex, ey, ez)``, m, same frame.
    :param axis: unit insertion axis ``(ux, uy, uz)``.
    """
    return ((position[0] - entry[0]) * axis[0] + (position[1] - entry[1]) * axis[1]
            + (position[2] - entry[2]) * axis[2])


def unit_axis(axis):
    """
    Return ``axis`` normalised to unit length.

    :raises ValueError: if it does not have three finite components or its norm is below 1e-9.
    """
    vals = [float(a) for a in axis]
    if len(vals) != 3 or not all_finite(vals):
        raise ValueError(f'axis must be three finite numbers, got {vals}')
    norm = math.sqrt(sum(a * a for a in vals))
    if norm < 1e-9:
        raise ValueError('axis must not be the zero vector')
    return tuple(a / norm for a in vals)


class RejectionCounter:
    """Counts of rejected samples by ``(stream, reason)``, plus totals of received samples."""

    def __init__(self):
        self.rejected = {(s, r): 0 for s in STREAMS for r in STREAM_REASONS[s]}
        self.received = dict.fromkeys(STREAMS, 0)
        self.accepted = dict.fromkeys(STREAMS, 0)

    def add(self, stream, reason):
        """Count one rejected sample of ``stream`` for ``reason``."""
        self.rejected[(stream, reason)] = self.rejected.get((stream, reason), 0) + 1

    @property
    def total_rejected(self):
        """Return the number of rejected samples of all streams."""
        return sum(self.rejected.values())

    def nonzero(self):
        """Return ``{(stream, reason): count}`` of the reasons seen at least once."""
        return {k: n for k, n in self.rejected.items() if n}


class InputGate:
    """
    Accept or reject tool pose and twist samples before they reach the model.

    Checks, in order (the first failing one is the reason): finite numbers, a valid stamp, a
    stamp not in the future by more than ``future_tolerance``, a stamp newer than the stream's
    last accepted one, the expected ``frame_id``, the tip within ``workspace_radius`` of the entry
    point, and a speed not above ``max_speed`` (for poses: implied by the distance to the last
    accepted pose over the stamp difference; for twists: the linear velocity's norm).

    The jump check compares with the last *accepted* pose, so a real displacement (after a
    dropout) is accepted as soon as the elapsed time makes its implied speed plausible, and one
    bad sample cannot lock the stream out. An empty expected frame locks onto the frame of the
    first accepted pose.

    Attributes
    ----------
    frame_id : expected header.frame_id ('' = the first accepted pose's frame)
    max_speed : m/s, fastest plausible tip speed
    workspace_radius : m, farthest plausible tip distance from the entry point
    future_tolerance_ns : ns a stamp may lead the node clock (clock skew)
    counter : :class:`RejectionCounter`
    last_ns : ``{stream: stamp ns of the last accepted sample, or None}``
    position : last accepted tip position ``(px, py, pz)``, m, or None
    velocity : last accepted twist linear velocity ``(vx, vy, vz)``, m/s, or None

    """

    def __init__(self, frame_id='tissue', max_speed=1.0, workspace_radius=2.0,
                 future_tolerance=0.02):
        self.frame_id = frame_id
        self.max_speed = float(max_speed)
        self.workspace_radius = float(workspace_radius)
        self.future_tolerance_ns = int(round(float(future_tolerance) * NS))
        self.counter = RejectionCounter()
        self.last_ns = dict.fromkeys(STREAMS)
        self.position = None
        self.velocity = None
        self.locked_frame = frame_id or None

    def reset(self):
        """Forget the accepted history (stamps, position, locked frame); keep the counts."""
        self.last_ns = dict.fromkeys(STREAMS)
        self.position = None
        self.velocity = None
        self.locked_frame = self.frame_id or None

    def _common(self, stream, values, sec, nanosec, frame_id, now_ns):
        """Run the checks shared by both streams; return ``(reason, stamp_ns)``."""
        if not all_finite(values):
            return NON_FINITE, None
        t_ns = stamp_ns(sec, nanosec)
        if t_ns is None:
            return BAD_STAMP, None
        if now_ns is not None and t_ns > now_ns + self.future_tolerance_ns:
            return FUTURE_STAMP, t_ns
        last = self.last_ns[stream]
        if last is not None:
            if t_ns < last:
                return OUT_OF_ORDER, t_ns
            if t_ns == last:
                return DUPLICATE, t_ns
        expected = self.locked_frame
        if expected is not None and frame_id != expected:
            return WRONG_FRAME, t_ns
        return None, t_ns

    def check_pose(self, sec, nanosec, frame_id, position, orientation, entry, now_ns=None):
        """
        Validate one pose; on acceptance remember it and return None, else return the reason.

        :param sec: header stamp seconds.
        :param nanosec: header stamp nanoseconds.
        :param frame_id: header frame.
        :param position: ``(px, py, pz)``, m.
        :param orientation: ``(qx, qy, qz, qw)`` (checked for finiteness only).
        :param entry: entry point ``(ex, ey, ez)``, m, for the workspace check.
        :param now_ns: node clock, ns (None skips the future-stamp check).
        """
        counter = self.counter
        counter.received['pose'] += 1
        values = (position[0], position[1], position[2],
                  orientation[0], orientation[1], orientation[2], orientation[3])
        reason, t_ns = self._common('pose', values, sec, nanosec, frame_id, now_ns)
        if reason is None:
            dx = position[0] - entry[0]
            dy = position[1] - entry[1]
            dz = position[2] - entry[2]
            if dx * dx + dy * dy + dz * dz > self.workspace_radius ** 2:
                reason = OUT_OF_WORKSPACE
        if reason is None and self.position is not None:
            p = self.position
            dist = math.sqrt((position[0] - p[0]) ** 2 + (position[1] - p[1]) ** 2
                             + (position[2] - p[2]) ** 2)
            if dist > self.max_speed * (t_ns - self.last_ns['pose']) / NS:
                reason = JUMP
        if reason is not None:
            counter.add('pose', reason)
            return reason
        self.last_ns['pose'] = t_ns
        self.position = (float(position[0]), float(position[1]), float(position[2]))
        if self.locked_frame is None:
            self.locked_frame = frame_id
        counter.accepted['pose'] += 1
        return None

    def check_twist(self, sec, nanosec, frame_id, linear, now_ns=None):
        """
        Validate one twist; on acceptance remember it and return None, else return the reason.

        :param sec: header stamp seconds.
        :param nanosec: header stamp nanoseconds.
        :param frame_id: header frame (must equal the pose frame).
        :param linear: ``(vx, vy, vz)``, m/s.
        :param now_ns: node clock, ns (None skips the future-stamp check).
        """
        counter = self.counter
        counter.received['twist'] += 1
        reason, t_ns = self._common('twist', linear, sec, nanosec, frame_id, now_ns)
        if reason is None and (linear[0] ** 2 + linear[1] ** 2 + linear[2] ** 2
                               > self.max_speed ** 2):
            reason = OVERSPEED
        if reason is not None:
            counter.add('twist', reason)
            return reason
        self.last_ns['twist'] = t_ns
        self.velocity = (float(linear[0]), float(linear[1]), float(linear[2]))
        counter.accepted['twist'] += 1
        return None


class VelocityFilter:
    """
    Axial speed from successive depths: backward difference, then a first-order low-pass.

    ``v_raw = (x_k - x_{k-1}) / (t_k - t_{k-1})`` and ``v_k = v_{k-1} + a (v_raw - v_{k-1})``
    with ``a = 1 - exp(-2 pi f_c dt)``, the exact discretisation of ``tau dv/dt = v_raw - v``,
    ``tau = 1/(2 pi f_c)``, for an input held over the sample. ``f_c <= 0`` disables the
    low-pass (plain backward difference).

    Lag: the backward difference estimates the speed at ``t - dt/2``; the discrete low-pass
    follows a ramp ``dt/2`` earlier than its continuous counterpart (``tau - dt/2``), so the
    total lag behind the true speed is ``tau`` (8.0 ms at ``f_c = 20 Hz``, any pose rate; 0.5 ms
    at 1 kHz without the low-pass). A speed step reaches 95 % after ``3 tau`` (24 ms). The first
    sample after :meth:`reset` gives ``v = 0``.
    """

    def __init__(self, cutoff_hz=20.0):
        self.cutoff_hz = float(cutoff_hz)
        self.reset()

    def reset(self):
        """Forget the history: the next sample starts from ``v = 0``."""
        self.t_ns = None
        self.x = None
        self.v = 0.0

    @property
    def time_constant(self):
        """Return the low-pass time constant ``1/(2 pi f_c)``, s (0 when disabled)."""
        return 1.0 / (2.0 * math.pi * self.cutoff_hz) if self.cutoff_hz > 0 else 0.0

    def update(self, t_ns, x):
        """Add the depth ``x`` (m) sampled at ``t_ns`` and return the filtered speed, m/s."""
        if self.t_ns is None or t_ns <= self.t_ns:
            if self.t_ns is None:
                self.t_ns, self.x = t_ns, x
            return self.v
        dt = (t_ns - self.t_ns) / NS
        v_raw = (x - self.x) / dt
        if self.cutoff_hz > 0:
            a = 1.0 - math.exp(-2.0 * math.pi * self.cutoff_hz * dt)
            self.v += a * (v_raw - self.v)
        else:
            self.v = v_raw
        self.t_ns, self.x = t_ns, x
        return self.v


class StaleRamp:
    """
    Output scale from the age of the newest accepted input.

    With ``t_in`` the stamp of the newest accepted input and ``t`` the tick time, the input is
    fresh while ``t - t_in <= timeout`` (scale 1). Past it the scale falls linearly,
    ``1 - (t - t_in - timeout) / ramp_time``, to 0 (``ramp_time = 0``: at once) and stays 0.
    Before any input the state is WAITING with scale 0. :meth:`update` reports the transitions
    ``'stale'`` (FRESH -> STALE) and ``'recovered'`` (STALE -> FRESH); WAITING -> FRESH is
    ``'started'``.
    """

    def __init__(self, timeout=0.02, ramp_time=0.05):
        self.timeout_ns = int(round(float(timeout) * NS))
        self.ramp_ns = int(round(float(ramp_time) * NS))
        self.state = WAITING
        self.episodes = 0

    def configure(self, timeout, ramp_time):
        """Change the timeout and ramp time (s); the state is kept."""
        self.timeout_ns = int(round(float(timeout) * NS))
        self.ramp_ns = int(round(float(ramp_time) * NS))

    def restart(self):
        """Go back to WAITING (no input yet)."""
        self.state = WAITING

    def scale(self, now_ns, last_ns):
        """Return the output scale in [0, 1] for tick ``now_ns`` and input stamp ``last_ns``."""
        if last_ns is None:
            return 0.0
        over = now_ns - last_ns - self.timeout_ns
        if over <= 0:
            return 1.0
        if over >= self.ramp_ns:
            return 0.0
        return 1.0 - over / self.ramp_ns

    def update(self, now_ns, last_ns):
        """
        Advance the state for tick ``now_ns``; return ``(scale, transition)``.

        :param now_ns: tick time, ns.
        :param last_ns: stamp of the newest accepted input, ns, or None when there is none.
        :return: scale in [0, 1] and ``None``, ``'stale'``, ``'recovered'`` or ``'started'``.
        """
        fresh = last_ns is not None and now_ns - last_ns <= self.timeout_ns
        transition = None
        if fresh:
            if self.state == STALE:
                transition = 'recovered'
            elif self.state == WAITING:
                transition = 'started'
            self.state = FRESH
            return 1.0, transition
        if self.state == FRESH:
            self.state = STALE
            self.episodes += 1
            transition = 'stale'
        if self.state == WAITING:
            return 0.0, None
        return self.scale(now_ns, last_ns), transition


def extrapolate(x, v, t_sample_ns, t_ns, horizon):
    """
    Return the depth at ``t_ns`` from a sample ``x`` at ``t_sample_ns`` moving at ``v``.

    First-order hold: ``x + v h`` with ``h = t - t_sample`` clipped to ``[0, horizon]`` s, so
    ``horizon = 0`` is a zero-order hold and a late or early stamp never extrapolates far.
    """
    h = (t_ns - t_sample_ns) / NS
    if h <= 0.0 or horizon <= 0.0:
        return x
    return x + v * (h if h < horizon else horizon)


def clamp_force(force, limit):
    """Return ``(force clipped to [-limit, limit], True if it was clipped)``."""
    if force > limit:
        return limit, True
    if force < -limit:
        return -limit, True
    return force, False


def finite_or_zero(force):
    """Return ``(force, False)`` when finite, else ``(0.0, True)``: the last guard."""
    if math.isfinite(force):
        return force, False
    return 0.0, True
