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
The force node's /diagnostics: one DiagnosticStatus a ``diagnostics_period``.

:class:`ForceNodeDiagnostics` (a mixin of :class:`~tissue_force_ros.nodes.force_node.ForceNode`)
turns the counters the tick and the callbacks keep into ``(level, message, [(key, value)])``
(:meth:`~ForceNodeDiagnostics.diagnostics_values`: tick rate and period percentiles in s,
input ages in s, depth m, speed m/s, force N, counts of rejections, clamps, faults and time
jumps, the mismatch watch's state) and publishes it; the window counters restart with each
call. The keys and levels are listed in ``docs/force_node.md`` (*Diagnostics*).
"""

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np

from tissue_force_ros.model import phases as ph
from tissue_force_ros.nodes import safety
from tissue_force_ros.nodes.force_node_params import _source_text, P_PRESET
from tissue_force_ros.watch import watcher as watch

#: Phase and event names as the message constants spell them.
PHASE_CONST = {code: name.upper() for code, name in ph.PHASE_NAMES.items()}
PHASE_CONST[ph.EXITED] = 'EXITED'
EVENT_CONST = {code: name.upper() for code, name in ph.EVENT_NAMES.items()}


class ForceNodeDiagnostics:
    """
    The force node's health report, mixed into :class:`rclpy.node.Node` subclasses.

    Reads the node's counters and state (``_periods``, ``_ticks``, ``_gate``, ``_stale``,
    ``_watcher``, ...); resets the counters of the last window (``*_window``, ``_period_n``).
    """

    def diagnostics_values(self) -> tuple[bytes, str, list[tuple[str, str]]]:
        """Return ``(level, message, [(key, value str)])`` of the last window; start the next."""
        now_ns = self._get_now().nanoseconds
        n = min(self._period_n, self._periods.shape[0])
        i = self._period_i
        recent = np.roll(self._periods, -i)[-n:] if n else np.zeros(0, dtype=np.int64)
        self._period_n = 0
        ticks = self._ticks - self._diag_last_ticks
        window = (now_ns - self._diag_last_ns) * 1e-9 if self._diag_last_ns else 0.0
        self._diag_last_ns, self._diag_last_ticks = now_ns, self._ticks
        rate = ticks / window if window > 0 else 0.0
        if recent.size:
            p50, p99 = np.percentile(recent, [50, 99]) * 1e-9
            pmax = recent.max() * 1e-9
            jitter = float(np.std(recent)) * 1e-9
        else:
            p50 = p99 = pmax = jitter = 0.0
        counter = self._gate.counter
        pose_age = (now_ns - self._pose_ns) * 1e-9 if self._pose_ns else float('inf')
        twist_ns = self._gate.last_ns['twist']
        twist_age = (now_ns - twist_ns) * 1e-9 if twist_ns else float('inf')
        state = self._stale.state
        level, message = DiagnosticStatus.OK, 'ok'
        filled = self._preset_filled.get(self._model_name)
        filled = filled if filled and filled[2] else None
        if filled is not None:      # lowest priority: any other message replaces it
            level = DiagnosticStatus.WARN
            message = (f'partial {self._model_name} parameters: {", ".join(filled[2])} from '
                       f'{_source_text(filled[0])}')
        if self._clamped_window or self._rejected_window:
            level = DiagnosticStatus.WARN
            message = (f'{self._rejected_window} input samples rejected, '
                       f'{self._clamped_window} outputs clamped in the last {window:.3g} s')
        if self._fast_window:
            level = DiagnosticStatus.WARN
            message = (f'{self._fast_window} ticks in contact faster than the model holds for '
                       f'(> {self._fast_speed * 6e4:.4g} mm/min) in the last '
                       f'{window:.3g} s: its speed polynomials are extrapolated')
        if state != safety.FRESH:
            level = DiagnosticStatus.WARN
            message = 'waiting for input' if state == safety.WAITING else \
                'input stale: output ramped to zero'
        if self._time_jumps_window:
            level = max(level, DiagnosticStatus.WARN)
            message = (f'{self._time_jumps_window} backward time jumps (site and input reset) '
                       f'in the last {window:.3g} s')
        if self._faults_window:
            level = DiagnosticStatus.ERROR
            message = f'{self._faults_window} faults in the last {window:.3g} s'
        self._rejected_window = self._clamped_window = self._faults_window = 0
        self._time_jumps_window = self._fast_window = 0
        w_level, w_message, w_values = self.watch_values()
        if w_level > ord(level):
            level, message = bytes([w_level]), f'mismatch: {w_message}'
        phase = self._reported_phase
        excluded = [n for n in self._effects if n not in self._model.effects]
        values = [
            ('model', self._model_name),
            ('preset', str(self.get_parameter(P_PRESET).value)),
            ('model_keys_from_preset', 'none' if filled is None else
             f'{",".join(filled[2])} ({filled[0] or "class defaults"})'),
            ('effects_active', ','.join(self._model.effects) or 'none'),
            ('effects_excluded_sensor', ','.join(excluded) or 'none'),
            ('phase', PHASE_CONST.get(phase, 'NONE') if phase is not None else 'NONE'),
            ('input_state', state),
            ('rate_target_hz', f'{self._rate:.6g}'),
            ('rate_achieved_hz', f'{rate:.6g}'),
            ('period_p50_s', f'{p50:.6g}'),
            ('period_p99_s', f'{p99:.6g}'),
            ('period_max_s', f'{pmax:.6g}'),
            ('period_jitter_std_s', f'{jitter:.6g}'),
            ('late_ticks_count', str(self._late)),
            ('catch_up_ticks_count', str(self._catch_up_ticks)),
            ('catch_up_steps_count', str(self._catch_up_steps)),
            ('ticks_count', str(self._ticks)),
            ('input_age_s', f'{pose_age:.6g}'),
            ('twist_age_s', f'{twist_age:.6g}'),
            ('velocity_source', self._velocity_used),
            ('depth_m', f'{self._last_x:.6g}'),
            ('velocity_mps', f'{self._last_v:.6g}'),
            ('force_n', f'{self._last_force:.6g}'),
            ('output_scale', f'{self._last_scale:.6g}'),
            ('clamped_count', str(self._clamped)),
            ('model_speed_max_mps', f'{self._model_speed:.6g}'),
            ('speed_above_model_count', str(self._fast)),
            ('stale_episodes_count', str(self._stale.episodes)),
            ('time_jump_resets_count', str(self._time_jumps)),
            ('fault_count', str(self._faults)),
            ('received_pose_count', str(counter.received['pose'])),
            ('received_twist_count', str(counter.received['twist'])),
            ('accepted_pose_count', str(counter.accepted['pose'])),
            ('accepted_twist_count', str(counter.accepted['twist'])),
            ('rejected_total_count', str(counter.total_rejected)),
        ]
        for (stream, reason), count in sorted(counter.rejected.items()):
            values.append((f'rejected_{stream}_{reason}_count', str(count)))
        return level, message, values + w_values

    def diagnostics_callback(self) -> None:
        """Publish the node's health on /diagnostics."""
        try:
            level, message, values = self.diagnostics_values()
        except Exception as exc:  # noqa: B902
            self._internal_fault('diagnostics', exc)
            return
        status = DiagnosticStatus(level=level, name=self._diag_name, message=message,
                                  hardware_id=self._hardware_id)
        status.values = [KeyValue(key=k, value=v) for k, v in values]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self._clock.now().to_msg()
        self._diag_pub.publish(msg)

    def watch_values(self) -> tuple[int, str, list[tuple[str, str]]]:
        """Return the watch's ``(level, message, [(key, value)])`` for /diagnostics."""
        w = self._watcher
        noise = w.sigma()
        if not self._watch_on:
            state = 'off'
        elif not self._watch_seen:
            state = 'waiting_for_measured'
        elif noise is None:
            state = 'measuring_noise'
        else:
            state = 'watching'
        level = w.level()
        last = w.last_event
        message = last.detail if last is not None and level else ''
        c = w.counts
        values = [('watch_state', state),
                  ('watch_noise_n', f'{noise[0]:.6g}' if noise else 'nan'),
                  ('watch_noise_source', 'parameter' if w.config.noise_n > 0 else
                   f'measured ({w.noise.samples()} free samples)'),
                  ('watch_level', watch.LEVEL_NAMES[level]),
                  ('watch_measured_count', str(c['measured'])),
                  ('watch_aligned_count', str(c['aligned'])),
                  ('watch_dropped_count', str(c['too_old'] + c['gap'] + c['overflow'])),
                  ('watch_events_count', str(c['events'])),
                  ('watch_last_event', last.detail if last is not None else 'none'),
                  ('watch_insertions_kept', str(len(self._ring)))]
        return level, message, values + w.region_values()
