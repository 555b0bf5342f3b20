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
The managed (lifecycle) force node: the force node brought up by configure and activate.

Same node name (``force_node``), topics, services, parameters and tick as
:class:`~tissue_force_ros.nodes.force_node.ForceNode` (whose steps it runs), plus the lifecycle
services of ``rclpy.lifecycle`` (``~/change_state``, ``~/get_state``, ...):

- **unconfigured** (at start): parameters are declared; nothing is subscribed or published.
- **configure**: the parameters are read and checked and the model is built (as the plain
  node does at start); bad parameters fail the transition (back to unconfigured) with the
  broken rules in the log and in a FAULT event. Then the inputs and services are created.
- **inactive**: poses are received and checked, the model is not stepped, no wrench.
- **activate**: the timer starts; the published force is ramped in by a factor going from 0
  to 1 over ``activation_ramp`` s from the first tick with fresh input, so a tool that is
  already in tissue gets no force step (likewise after a site reset while active).
- **deactivate**: the timer stops after one zero wrench; the latched phase becomes STALE.
- **fault** while active (a non-finite model force, an error in the tick, input older than
  ``stale_fault_timeout``): a zero wrench, a FAULT event naming the cause, then the node
  deactivates itself (active -> inactive; ``rclpy`` offers no other transition from user
  code: error processing follows only a failing transition callback). /diagnostics stays
  at ERROR with the cause until the next activation.
- **cleanup** destroys what configure made; **shutdown** publishes a zero wrench when active.

States, transitions and parameters: ``docs/force_node.md`` (*Managed node*). Run::

    ros2 run tissue_force_ros managed_force_node --ros-args --params-file P.yaml
    ros2 lifecycle set /force_node configure && ros2 lifecycle set /force_node activate
    python -m tissue_force_ros.nodes.managed_force_node --autostart --ros-args -p rate_hz:=1000
"""

import sys

from diagnostic_msgs.msg import DiagnosticStatus
from rcl_interfaces.msg import SetParametersResult
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.subscription import Subscription

from tissue_force_ros.model import phases as ph
from tissue_force_ros.nodes import force_node as fn
from tissue_force_ros.nodes import safety

P_ACTIVATION_RAMP = 'activation_ramp'
P_STALE_FAULT = 'stale_fault_timeout'

#: The managed node's own settings, as :data:`force_node.NODE_PARAMETERS`.
LIFECYCLE_PARAMETERS = {
    P_ACTIVATION_RAMP: (0.5, 'Managed node: after activation (and after a site reset while '
                        'active) the published force is ramped in by a factor 0 -> 1 over '
                        'this time from the first tick with fresh input, s (0 = no ramp)',
                        (0.0, 60.0), False),
    P_STALE_FAULT: (0.5, 'Managed node: input older than this (tick time - newest accepted '
                    'stamp, or - the activation when that is later) is a fault: zero wrench, '
                    'FAULT event, the node deactivates, s (0 = never; else >= '
                    'stale_timeout)', (0.0, 60.0), False),
}

SUCCESS = TransitionCallbackReturn.SUCCESS
FAILURE = TransitionCallbackReturn.FAILURE


class ManagedForceNode(LifecycleNode, fn.ForceNode):
    """
    The force node as a managed (lifecycle) node; see the module docstring.

    :param trace_length: as :class:`~tissue_force_ros.nodes.force_node.ForceNode`.
    :param kwargs: passed to :class:`rclpy.lifecycle.LifecycleNode` (``context``,
        ``parameter_overrides``, ``cli_args``, ...).
    """

    def __init__(self, trace_length=0, **kwargs):
        LifecycleNode.__init__(self, fn.NODE_NAME, **kwargs)
        self._trace_length = trace_length
        self._configured = False
        self._active = False
        self._timer = None
        self._diag_timer = None
        self._inputs = []
        self._activated_ns = None
        self._ramp_start_ns = None
        self._fault_request = None      # a fault seen inside the tick, handled after it
        self._fault_reason = None       # the last fault, until the next activation
        self._lifecycle_faults = 0
        self.configure_error = None     #: the broken rules of the last failed configure
        self._init_node_state()
        ov = self._overrides()
        for name, (default, text, bounds, read_only) in LIFECYCLE_PARAMETERS.items():
            self._declare(name, default, text, bounds, read_only, ov)
        # unknown presets and models are declared as given and refused by configure
        self._declare_all_parameters(strict=False)
        self._frame = str(self.get_parameter(fn.P_FRAME).value)   # stamps of FAULT events
        # the wrench and the latched phase only while active; events and /diagnostics always
        self._create_publishers(managed=('wrench', 'phase'))
        self.add_on_set_parameters_callback(self.on_set_parameters_callback)
        self.add_post_set_parameters_callback(self.post_set_parameters_callback)
        self._log.info('managed force node unconfigured: configure, then activate to publish')

    # --- parameters -----------------------------------------------------------------------------
    def _settings_from_parameters(self):
        """Cache the settings of the plain node plus the activation ramp and fault limit."""
        super()._settings_from_parameters()
        self._activation_ramp = float(self.get_parameter(P_ACTIVATION_RAMP).value)
        self._stale_fault_ns = int(round(float(self.get_parameter(P_STALE_FAULT).value)
                                         * safety.NS))

    def _check_settings(self, changes):
        """Return the plain node's problems plus those of the stale fault limit."""
        problems = super()._check_settings(changes)
        limit = float(self._value(P_STALE_FAULT, changes))
        stale = float(self._value(fn.P_STALE_TIMEOUT, changes))
        if limit and limit < stale:
            problems.append(f'{P_STALE_FAULT} = {limit:g} s must be 0 (off) or >= '
                            f'{fn.P_STALE_TIMEOUT} = {stale:g} s')
        return problems

    def on_set_parameters_callback(self, params):
        """Accept any change while unconfigured (configure checks); else check as the node."""
        if not self._configured:
            return SetParametersResult(successful=True)
        return super().on_set_parameters_callback(params)

    def post_set_parameters_callback(self, params):
        """
        Apply an accepted change; unconfigured, only remember a preset for configure.

        Unconfigured, a model key set here (or by that preset) is no longer preset-filled.
        """
        if self._configured:
            super().post_set_parameters_callback(params)
            return
        self._note_model_sets(params)
        if not self._applying_preset and any(p.name == fn.P_PRESET for p in params):
            self._pending_preset = self.get_parameter(fn.P_PRESET).value

    # --- transitions ----------------------------------------------------------------------------
    def on_configure(self, state):
        """Read and check the parameters, build the model, create the inputs and timers."""
        try:
            if self._pending_preset is not None:
                name, self._pending_preset = self._pending_preset, None
                ok, message = self.apply_preset(name)
                if not ok:
                    raise ValueError(message)
            self._configure_core(self._trace_length)
        except (TypeError, ValueError) as exc:
            self.configure_error = str(exc)
            detail = f'configure failed: {exc}'
            self._log.error(detail)
            self._publish_event(ph.EV_FAULT, self._get_now().nanoseconds, 0.0, 0.0, 0.0,
                                detail)
            return FAILURE
        self.configure_error = None
        self._inputs = self._create_inputs()
        self._register_jump_callback()
        self._timer = self.create_timer(1.0 / self._rate, self.timer_callback, autostart=False)
        self._diag_timer = self.create_timer(self._diag_period, self.diagnostics_callback)
        self._configured = True
        self._log_started()
        return super().on_configure(state)

    def on_activate(self, state):
        """Start the timer; the force is ramped in from the first tick with fresh input."""
        self._activated_ns = self._get_now().nanoseconds
        self._ramp_start_ns = None
        self._output_gain = 0.0 if self._activation_ramp > 0.0 else 1.0
        self._fault_request = None
        self._fault_reason = None
        self._last_tick_ns = None       # dt 0 at the first step, no period across the pause
        self._reported_phase = None     # the first tick publishes the latched phase again
        ret = super().on_activate(state)    # enables the lifecycle publishers
        self._active = True
        self._timer.reset()
        self._log.info(f'active: {self._rate:g} Hz, force ramped in over '
                       f'{self._activation_ramp:g} s')
        return ret

    def on_deactivate(self, state):
        """Stop the timer after a zero wrench; the latched phase becomes STALE."""
        self._stop_output()
        self._log.info('inactive: no output')
        return super().on_deactivate(state)

    def on_cleanup(self, state):
        """Destroy what configure made; the parameters stay."""
        self._teardown()
        return super().on_cleanup(state)

    def on_shutdown(self, state):
        """Publish a zero wrench when active, then destroy what configure made."""
        self._stop_output()
        self._teardown()
        return super().on_shutdown(state)

    def on_error(self, state):
        """After a failing transition: zero wrench when active, back to unconfigured."""
        try:
            self._stop_output()
        finally:
            self._teardown()
        self._log.error(f'error in a transition from {state.label}: unconfigured')
        return super().on_error(state)

    def _stop_output(self, now_ns=None):
        """Stop the timer; when active, publish a zero wrench and the STALE phase at ``now_ns``."""
        if self._timer is not None:
            self._timer.cancel()
        if not self._active:
            return
        self._active = False
        if now_ns is None:
            now_ns = self._get_now().nanoseconds
        self._publish_wrench(now_ns, 0.0)     # a consumer holding the last sample holds 0
        self._report_phase(ph.STALE, now_ns, self._last_x, self._last_v, 0.0)

    def _teardown(self):
        self._active = False
        for timer in (self._timer, self._diag_timer):
            if timer is not None:
                self.destroy_timer(timer)
        self._timer = self._diag_timer = None
        for entity in self._inputs:
            if isinstance(entity, Subscription):
                self.destroy_subscription(entity)
            else:
                self.destroy_service(entity)
        self._inputs = []
        handle, self._jump_handle = self._jump_handle, None
        if handle is not None:
            handle.unregister()
        self._configured = False

    # --- the tick -------------------------------------------------------------------------------
    def timer_callback(self):
        """Run the force node's tick with the activation ramp; leave active on a fault."""
        if not self._active:
            return          # a tick queued before the deactivation
        now_ns = self._get_now().nanoseconds
        start = self._ramp_start_ns
        ramp = self._activation_ramp
        if ramp <= 0.0:
            self._output_gain = 1.0
        elif start is None:
            self._output_gain = 0.0
        else:
            self._output_gain = min(1.0, max(0.0, (now_ns - start) / (ramp * safety.NS)))
        ok = self._run_tick(now_ns)
        if self._ramp_start_ns is None and self._stale.state is safety.FRESH:
            self._ramp_start_ns = now_ns
        reason = self._fault_request
        if reason is None and not ok:
            reason = 'error in the tick (logged)'
        if reason is None:
            reason = self._stale_fault(now_ns)
        if reason is not None:
            self._enter_fault(now_ns, reason)

    def _stale_fault(self, now_ns):
        """Return the fault text when the input is older than the limit, else None."""
        limit = self._stale_fault_ns
        if not limit:
            return None
        if self._activated_ns is None:      # after a time jump: the new time line
            self._activated_ns = now_ns
        newest = self._input_ns
        ref = self._activated_ns if newest is None or newest < self._activated_ns else newest
        age = now_ns - ref
        if age <= limit:
            return None
        what = 'no input since the activation' if ref == self._activated_ns else \
            'input stale'
        return f'{what} for {age * 1e-9:.3g} s (limit {P_STALE_FAULT} = {limit * 1e-9:g} s)'

    def _model_fault(self, now_ns, x, v):
        """Count a non-finite model force (state restored, output 0); the node leaves active."""
        self._count_model_fault()
        if self._fault_request is None:
            self._fault_request = (f'non-finite model force at depth {x:.6g} m (model state '
                                   'restored to the last checkpoint)')

    def _swap_model(self, now_ns):
        """Install a pending model or reset the site; a reset ramps the force in again."""
        super()._swap_model(now_ns)
        if self._t0_ns is None:             # the site was reset (reset, time jump, model)
            self._ramp_start_ns = None
            if self._activation_ramp > 0.0:
                self._output_gain = 0.0

    def _time_jumped(self, reason):
        super()._time_jumped(reason)
        self._activated_ns = None           # the stale limit counts in the new time line

    def _enter_fault(self, now_ns, reason):
        """Publish a zero wrench and a FAULT event, then deactivate (active -> inactive)."""
        self._fault_request = None
        self._fault_reason = reason
        self._lifecycle_faults += 1
        detail = f'fault: {reason}; output 0, the node deactivates'
        self._stop_output(now_ns)   # the zero wrench, the latched STALE phase, the timer stopped
        self._publish_event(ph.EV_FAULT, now_ns, self._last_x, self._last_v, 0.0, detail)
        self._log.error(detail)
        self.trigger_deactivate()   # on_deactivate finds the output stopped

    # --- diagnostics ----------------------------------------------------------------------------
    def diagnostics_values(self):
        """Return the plain node's diagnostics with the lifecycle state and the last fault."""
        level, message, values = super().diagnostics_values()
        label = 'active' if self._active else 'inactive'
        if self._fault_reason is not None:
            level = DiagnosticStatus.ERROR
            message = f'{label} after a fault: {self._fault_reason}'
        elif not self._active:
            # a partial model namespace (model_keys_from_preset) stays a warning
            level = DiagnosticStatus.WARN if self.preset_fill_warning() else DiagnosticStatus.OK
            message = 'inactive: no output (activate to publish)'
        values = [('lifecycle_state', label),
                  ('lifecycle_fault', self._fault_reason or 'none'),
                  ('lifecycle_fault_count', str(self._lifecycle_faults))] + values
        return level, message, values


# --- executable ---------------------------------------------------------------------------------
def argument_parser():
    """Return the parser of the non-ROS arguments (``--executor``, ``--autostart``)."""
    parser = fn.argument_parser(prog='managed_force_node',
                                description='Managed (lifecycle) tissue force model node.')
    parser.add_argument('--autostart', action='store_true',
                        help='configure and activate at start (exit code 1 when configure '
                             'fails), as `ros2 lifecycle set` configure then activate')
    return parser


def make_node(options):
    """Return the managed node; with ``--autostart`` configured and active."""
    node = ManagedForceNode()
    if options.autostart:
        if node.trigger_configure() != SUCCESS:
            reason = node.configure_error or 'configure failed'
            node.destroy_node()
            raise ValueError(reason)
        node.trigger_activate()
    return node


def main(args=None):
    """Run the managed force node until Ctrl-C (unconfigured unless ``--autostart``)."""
    return fn.run_node(make_node, argument_parser(), args)


if __name__ == '__main__':
    sys.exit(main())
