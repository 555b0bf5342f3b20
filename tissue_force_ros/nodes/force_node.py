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

Parameters, behaviour, passivity and measured rates: ``docs/force_node.md``. Run::

    ros2 run tissue_force_ros force_node --ros-args --params-file P.yaml
    python -m tissue_force_ros.nodes.force_node [--executor events] --ros-args -p rate_hz:=1000
"""

import argparse
from dataclasses import fields
import math
import struct
import sys

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
import numpy as np
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
import rclpy
from rclpy.clock import ClockChange, JumpThreshold
from rclpy.duration import Duration
from rclpy.executors import Executor, ExternalShutdownException, MultiThreadedExecutor, \
    SingleThreadedExecutor
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message, serialize_message
from rclpy.utilities import remove_ros_args

from tissue_force_ros import interfaces
from tissue_force_ros.model import kernels
from tissue_force_ros.model import phases as ph
from tissue_force_ros.model.consistency import default_speed_range
from tissue_force_ros.model.effects import canonical_param, effect_names, Effects, \
    load_effects_module, SPECS
from tissue_force_ros.model.paramfile import missing_keys, model_class
from tissue_force_ros.model.presets import load_preset, preset_names
from tissue_force_ros.nodes import ctrl_c_stops
from tissue_force_ros.nodes import safety
from tissue_force_ros.watch import recent as watch_recent
from tissue_force_ros.watch import watcher as watch

NODE_NAME = 'force_node'

# --- parameter names -------------------------------------------------------------------------
P_MODEL = 'model'
P_PRESET = 'preset'
P_RATE = 'rate_hz'
P_ENTRY = 'entry_point'
P_AXIS = 'axis'
P_ENTRY_FROM_FIRST = 'entry_from_first_contact'
P_FRAME = 'frame_id'
P_VEL_SOURCE = 'velocity_source'
P_VEL_CUTOFF = 'velocity_cutoff_hz'
P_MAX_EXTRAP = 'max_extrapolation'
P_STALE_TIMEOUT = 'stale_timeout'
P_STALE_RAMP = 'stale_ramp_time'
P_MAX_FORCE = 'max_force_n'
P_MAX_SPEED = 'max_speed'
P_MODEL_SPEED = 'model_speed_max_mps'
P_WORKSPACE = 'workspace_radius'
P_FUTURE = 'future_tolerance'
P_APPLY_SENSOR = 'apply_sensor_effects'
P_PHASE_HYST = 'phase_hysteresis'
P_DIAG_PERIOD = 'diagnostics_period'
P_DEADLINE = 'wrench_deadline_periods'
P_EFFECTS_MODULES = 'effects_modules'
#: Namespace of the mismatch watch's settings (``watch.<name>``; docs/force_node.md).
WATCH_NS = 'watch'
#: The mismatch watch's settings: name -> (default, description, (lower, upper) or None,
#: read_only); read into :class:`..watch.watcher.WatchConfig` (same field names).
WATCH_PARAMETERS = {
    'enabled': (True, 'Watch the measured wrench (tool/wrench) when one arrives: residual, '
                'region statistics, mismatch events, /diagnostics level', None, False),
    'noise_n': (0.0, 'Noise standard deviation of the measured axial force, N; 0 = measured '
                'on line out of contact (after 200 free samples)', (0.0, 1.0e4), False),
    'z_threshold': (5.0, 'Test statistic a region must pass (excess variance over its '
                    'standard error; out of contact also the mean)', (1.0, 1000.0), False),
    'min_size': (1.5, 'RMS of the residual beyond the noise a region must have, noise '
                 'units', (0.0, 1000.0), False),
    'hold_time': (0.2, 'Time a region must stay significant before a mismatch event, s',
                  (0.0, 600.0), False),
    'rupture_window': (0.3, 'Half-width of the rupture region around a fracture or '
                       'puncture, s (samples are committed this much later)', (0.0, 5.0),
                       True),
    'specimen_tolerance': (0.1, 'A mismatch that a specimen scale within this fraction of 1 '
                           'explains raises no WARN', (0.0, 100.0), False),
    'history': (0.5, 'Predictions kept to align measured stamps with, s', (0.01, 10.0),
                True),
    'insertions': (5, 'Insertions (poses and measured wrenches) kept for ~/diagnose_recent',
                   None, True),
}
#: Namespace of the effect parameters: ``effects.<name>.enabled`` and ``effects.<name>.<param>``.
EFFECTS_NS = 'effects'
ENABLED = 'enabled'

MODEL_NAMES = ('three_phase', 'layered')
VELOCITY_SOURCES = ('auto', 'twist', 'pose')
DEFAULT_PRESET = 'sheep_cof_2019'
#: The fastest insertion of paper 000's experiments, m/s (500 mm/min): the three-phase speed
#: polynomials are extrapolated past it (``tissue-force check-params`` says from where the
#: preset stops being passive).
PAPER_SPEED_MAX = default_speed_range()[1]
#: A tick counts as faster than the model holds for past this factor of ``model_speed_max_mps``
#: (room for the noise of a speed differentiated from poses).
SPEED_MARGIN = 1.25

#: The node's own settings: name -> (default, description with units, (lower, upper) or None,
#: read_only).
NODE_PARAMETERS = {
    P_RATE: (1000.0, 'Timer rate, Hz: one model step and one wrench per tick', (1.0, 20000.0),
             True),
    P_ENTRY: ([0.0, 0.0, 0.0], 'Entry point e [x, y, z], m, in the pose frame; depth '
              'x = (p - e) . u', None, False),
    P_AXIS: ([0.0, 0.0, 1.0], 'Insertion axis u [ux, uy, uz] in the pose frame, unitless '
             '(normalised; the zero vector is rejected)', None, False),
    P_ENTRY_FROM_FIRST: (False, 'true: the entry point is the tip position of the first '
                         'accepted pose after start or ~/reset (touch-off: the tip rests on '
                         'the surface then); entry_point is ignored', None, False),
    P_FRAME: ('tissue', 'Expected header.frame_id of tool/pose and tool/twist; other frames '
              "are rejected ('' = lock onto the first accepted pose's frame)", None, False),
    P_VEL_SOURCE: ('auto', "Speed source: 'auto' (tool/twist while it is fresh, else the pose "
                   "filter), 'twist' (required: stale without it) or 'pose'", None, False),
    P_VEL_CUTOFF: (20.0, 'Cutoff of the first-order low-pass on the backward-difference speed '
                   'from poses, Hz (0 = no low-pass; the lag is 1/(2 pi f_c))', (0.0, 10000.0),
                   False),
    P_MAX_EXTRAP: (0.002, 'Longest first-order extrapolation of the newest pose to the tick '
                   'time, s (0 = zero-order hold); older input is held', (0.0, 0.1), False),
    P_STALE_TIMEOUT: (0.02, 'Input older than this (tick time - newest accepted stamp) is '
                      'stale, s', (1e-4, 10.0), False),
    P_STALE_RAMP: (0.05, 'Time over which a stale output ramps linearly to zero, s '
                   '(0 = at once)', (0.0, 10.0), False),
    P_MAX_FORCE: (1000.0, 'Clamp of the published axial force |F|, N', (0.0, 1.0e6), False),
    P_MAX_SPEED: (1.0, 'Fastest plausible tip speed, m/s: faster pose jumps and twists are '
                  'rejected', (1e-6, 1.0e3), False),
    P_MODEL_SPEED: (0.0, 'Fastest insertion speed the model parameters hold for, m/s: ticks '
                    'in contact faster than 1.25 times it are counted and warned about on '
                    '/diagnostics (the three-phase speed polynomials are extrapolated there; '
                    "identify writes the recording's fastest insertion; 0 = for three_phase "
                    "paper 000's 500 mm/min, for layered no check)", (0.0, 1.0e3), False),
    P_WORKSPACE: (2.0, 'Farthest plausible tip distance from the entry point, m',
                  (1e-6, 1.0e6), False),
    P_FUTURE: (0.02, 'Largest lead of an input stamp over the node clock (clock skew), s',
               (0.0, 10.0), False),
    P_APPLY_SENSOR: (False, 'true: include the sensor-side effects (sensor_bias_drift, '
                     'sensor_delay, tool_inertia and user effects registered as a '
                     'measurement) in the published force; false: publish the tissue force '
                     'only', None, False),
    P_PHASE_HYST: (2e-5, 'The phase topic reports BEHIND_FRONT only once the tip is more '
                   'than this behind the crack front (the force unloads from the first um), m',
                   (0.0, 0.01), False),
    P_DIAG_PERIOD: (1.0, 'Period of /diagnostics, s', (0.01, 60.0), True),
    P_DEADLINE: (5.0, 'QoS deadline offered on tissue_force/wrench, in timer periods '
                 '(deadline = wrench_deadline_periods / rate_hz s; a subscriber requesting a '
                 'deadline at least that long gets a deadline-missed event when the node falls '
                 'silent); 0 = no deadline', (0.0, 1000.0), True),
}

#: Model parameter documentation: field -> (description, unit, (lower, upper) or None).
THREE_PHASE_DOC = {
    'fs_coeffs': ('[a1, a2, a3] of F_S(x) = a1 x + a2 x^2 + a3 x^3 (eq. 12)',
                  'N/m, N/m^2, N/m^3', None),
    'K1': ('stiffness of the Maxwell branch', 'N/m', (0.0, 1.0e9)),
    'tau_s': ('relaxation time of the Maxwell branch', 's', (1e-9, 1.0e3)),
    'xf_coeffs': ('[h0, h1, h2] of the fracture depth X_f(v) = h0 + h1 v + h2 v^2 (eq. 27)',
                  'm, s, s^2/m', None),
    'ff_coeffs': ('[g0, g1, g2] of the fracture force G(v) = g0 + g1 v + g2 v^2 (eq. 28)',
                  'N, N s/m, N s^2/m^2', None),
    'cut_slope_coeffs': ('[c0..c4] of the cutting slope a(v) = sum c_k v^k (eq. 30)',
                         'N/m, N s/m^2, N s^2/m^3, N s^3/m^4, N s^4/m^5', None),
    'f_floor': ('lowest front force while cutting', 'N', (0.0, 1.0e6)),
    'delta_back': ('unloading distance behind the crack front', 'm', (1e-9, 1.0)),
}
LAYERED_DOC = {
    'layer_names': ('muscle names, top to bottom', '-', None),
    'layer_tops': ('depth of each layer top (the first is 0: the surface)', 'm', None),
    'layer_thicknesses': ('thickness of each layer', 'm', None),
    'layer_mu': ('neo-Hookean shear modulus of each layer', 'Pa', None),
    'interface_depths': ('top depth of each fascia interface', 'm', None),
    'interface_thickness': ('fascia thickness of each interface', 'm', None),
    'interface_K': ('cohesive opening stiffness of each interface', 'Pa/m', None),
    'interface_sigma_mn': ('maximum nominal stress of each interface', 'Pa', None),
    'interface_G_c': ('fracture toughness of each interface', 'J/m^2', None),
    'interface_delta0': ('published crack initiation displacement', 'm', None),
    'interface_delta_f': ('published critical failure displacement', 'm', None),
    'cutting_G_c': ('toughness of the muscle along the crack path', 'J/m^2', (0.0, 1.0e8)),
    'tool_tip_radius': ('radius of the rounded tool nose', 'm', (0.0, 1.0)),
    'tool_minor_diameter': ('diameter where the taper starts', 'm', (0.0, 1.0)),
    'tool_major_diameter': ('shaft diameter', 'm', (0.0, 1.0)),
    'tool_taper_length': ('taper length from the minor to the major diameter', 'm', (0.0, 1.0)),
    'friction_coefficient': ('Coulomb friction coefficient tool/tissue', '1', (0.0, 10.0)),
    'v_eps': ('smoothing speed of the friction sign tanh(v/v_eps)', 'm/s', (1e-9, 1.0)),
    'delta_back': ('unloading distance behind the front', 'm', (1e-9, 1.0)),
}
MODEL_DOCS = {'three_phase': THREE_PHASE_DOC, 'layered': LAYERED_DOC}

#: Overrides that rclpy itself declares or handles; never reported as extra keys.
_ROS_OWNED = ('use_sim_time', 'start_type_description_service')

#: Phase and event names as the message constants spell them.
PHASE_CONST = {code: name.upper() for code, name in ph.PHASE_NAMES.items()}
PHASE_CONST[ph.EXITED] = 'EXITED'
EVENT_CONST = {code: name.upper() for code, name in ph.EVENT_NAMES.items()}
_MODEL_EVENTS = (ph.EV_FRACTURE, ph.EV_PUNCTURE, ph.EV_EXIT, ph.EV_CONTACT)

EXECUTORS = ('events', 'single', 'multi')
#: Executor of main(): see docs/force_node.md (bench/node_rate.py figures).
DEFAULT_EXECUTOR = 'events'


# --- pure helpers (no node state) -------------------------------------------------------------
def model_available(model_name):
    """Return True when the model class of ``model_name`` can be imported."""
    try:
        model_class(model_name)
    except (ImportError, ValueError):
        return False
    return True


def model_fields(model_name):
    """Return the parameter names of a model's parameter class, in declaration order."""
    return [f.name for f in fields(model_class(model_name).params_class)]


def model_defaults(model_name, preset):
    """
    Return ``(source, values)``: the default values of a model namespace and where they are from.

    The preset's when it is of that model; otherwise the first preset of the model (three_phase:
    ``sheep_cof_2019``; layered: the first puncture case), so that every declared parameter has
    a usable value. ``source`` is that preset's name, or None for the parameter class defaults
    (a model without a preset).
    """
    try:
        name, params = load_preset(preset)
    except ValueError:
        name, params = None, None
    source = preset
    if name != model_name:
        first = [p for p in preset_names() if load_preset(p)[0] == model_name]
        source = first[0] if first else None
        params = load_preset(first[0])[1] if first else model_class(model_name).params_class()
    return source, params.to_dict()


def default_model_values(model_name, preset):
    """Return the default values of a model namespace (see :func:`model_defaults`)."""
    return model_defaults(model_name, preset)[1]


def preset_filled_keys(model_name, overrides):
    """
    Return the keys of a model namespace that the defaults fill in a partial override.

    :param overrides: ``{name: value}`` of the parameter overrides (``--params-file``, ``-p``).
    :return: ``(given, filled)``: the namespace's keys the overrides give and the keys without
        a documented default that they leave out (``paramfile.missing_keys``, the rule by which
        ``tissue-force check-params`` refuses a file); ``filled`` is empty when the overrides
        give none of the namespace (the preset runs as it is) or all of its required keys.
    """
    given = [f for f in model_fields(model_name) if f'{model_name}.{f}' in overrides]
    return given, (missing_keys(model_name, given) if given else [])


def ros_value(value):
    """Return ``value`` as a ROS parameter value: floats, homogeneous lists, str, bool, int."""
    if isinstance(value, (bool, str, int, float)):
        return value
    if isinstance(value, (list, tuple)) or hasattr(value, 'tolist'):
        vals = list(value.tolist() if hasattr(value, 'tolist') else value)
        if vals and all(isinstance(v, str) for v in vals):
            return vals
        return [float(v) for v in vals]
    return float(value)


def coerce_like(value, like):
    """
    Return an override ``value`` converted to the kind of the default ``like`` where lossless.

    A parameter file may write ``K1: 63`` (an integer) or ``fs_coeffs: [1, 2, 3]`` for a double
    parameter; ROS types those as integers, so they are converted to floats here.
    """
    if isinstance(like, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if isinstance(like, list) and (isinstance(value, (list, tuple)) or hasattr(value, 'tolist')):
        vals = list(value.tolist() if hasattr(value, 'tolist') else value)
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals) and \
                (not like or isinstance(like[0], float)):
            return [float(v) for v in vals]
        return vals
    if isinstance(like, list) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def plain(value):
    """Return a parameter value read back from rclpy as plain Python (lists for arrays)."""
    if isinstance(value, (list, tuple)) or hasattr(value, 'tolist'):
        return list(value.tolist() if hasattr(value, 'tolist') else value)
    return value


def build_model(model_name, model_values, effect_values, apply_sensor_effects):
    """
    Build a model from namespace values; return ``(model, effects, problems)``.

    :param model_name: ``'three_phase'`` or ``'layered'``.
    :param model_values: ``{field: value}`` of the model namespace.
    :param effect_values: ``{effect: {param: value}}`` of the enabled effects.
    :param apply_sensor_effects: False drops the measurement effects from the model.
    :return: the model (None when there are problems), the full :class:`Effects` set and the
        list of broken rules (``params.validate()`` and ``Effects.validate()``).
    """
    try:
        cls = model_class(model_name)
    except (ImportError, ValueError) as exc:
        return None, None, [f'model {model_name!r} is not available: {exc}']
    try:
        params = cls.params_class.from_dict(dict(model_values))
        effects = Effects(effect_values)
    except (TypeError, ValueError) as exc:
        return None, None, [str(exc)]
    problems = list(params.validate()) + effects.validate(getattr(params, 'tau_s', None))
    if problems:
        return None, effects, problems
    used = Effects({name: effects[name] for name in effects
                    if apply_sensor_effects or not SPECS[name].measurement})
    model = cls(params, used, check=False)
    try:
        model.stepper()     # a user effect registered without a stream_window cannot stream
    except ValueError as exc:
        return None, effects, [str(exc)]
    return model, effects, []


def load_modules(text):
    """
    Import the user effect modules named in ``text``; return the effects they registered.

    :param text: module names or ``.py`` paths separated by commas or spaces (the
        ``effects_modules`` parameter; a list of them is also accepted); '' for none
    :raises ValueError: one line naming the module that cannot be found or raised on import
    """
    if isinstance(text, (list, tuple)):
        text = ','.join(map(str, text))
    names = []
    for module in str(text or '').replace(',', ' ').split():
        try:
            names.extend(load_effects_module(module))
        except Exception as exc:  # noqa: B902 - any error of a user's module: one line
            raise ValueError(f'{P_EFFECTS_MODULES}: {module}: {type(exc).__name__}: {exc}') \
                from None
    return tuple(names)


# --- plain CDR of the stamped geometry messages (the hot path) ----------------------------------
# rclpy turns a received PoseStamped into six Python objects (measured: 30 us a take against
# 2.4 us for the serialized bytes) and a WrenchStamped to publish back into C (9.5 us against
# 2.5 us). The node therefore subscribes to its inputs raw and publishes its wrench from a
# pre-serialized buffer, reading and writing the few fields at their fixed offsets. Layout
# (XCDR1, what rmw_fastrtps and rmw_cyclonedds write for these types): 4 bytes of encapsulation
# (0x00 0x01 little endian, 0x00 0x00 big endian), header.stamp (int32 sec, uint32 nanosec),
# header.frame_id (uint32 length with the NUL, the bytes, NUL), padding to 8 bytes relative to
# the body (offset 4), then the float64 fields.
_HEADER = (struct.Struct('>iII'), struct.Struct('<iII'))     # by the encapsulation byte 1
_POSE_BODY = (struct.Struct('>7d'), struct.Struct('<7d'))     # position xyz, orientation xyzw
_TWIST_BODY = (struct.Struct('>3d'), struct.Struct('<3d'))    # linear xyz (angular not read)
_WRENCH_BODY = (struct.Struct('>6d'), struct.Struct('<6d'))  # force xyz, torque xyz
_STAMP_LE = struct.Struct('<iI')
_VEC3_LE = struct.Struct('<3d')
_VEC6_LE = struct.Struct('<6d')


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


def cdr_body_offset(frame_bytes_with_nul):
    """Return the offset of the first float64 after a header whose frame_id has this length."""
    end = 16 + frame_bytes_with_nul
    return end + (-(end - 4)) % 8


def read_stamped_cdr(data, body, cache):
    """
    Read a serialized stamped message: ``(sec, nanosec, frame_id, floats)``, or None.

    :param data: the CDR bytes of a message that starts with a std_msgs/Header.
    :param body: ``(big endian, little endian)`` :class:`struct.Struct` of the float64 fields
        read after the header (:data:`_POSE_BODY`, :data:`_TWIST_BODY`).
    :param cache: a two-item list ``[frame bytes, frame str]`` of the last frame read (filled
        here), so that the usual, unchanged frame is compared, not decoded.
    :return: None when the data is not plain CDR (another encapsulation, e.g. XCDR2) or too
        short: the caller deserializes it the slow way.
    """
    size = len(data)
    if size < 16 or data[0] != 0 or data[1] > 1:
        return None
    little = data[1]
    sec, nanosec, n = _HEADER[little].unpack_from(data, 4)
    end = 16 + n
    if n == 0:
        frame = ''
    elif end > size or data[end - 1] != 0:
        return None
    elif cache[0] is not None and len(cache[0]) == n + 4 and data.startswith(cache[0], 12):
        frame = cache[1]
    else:
        frame = data[16:end - 1].decode('utf-8', errors='replace')
        cache[0], cache[1] = data[12:end], frame
    off = end + (-(end - 4)) % 8
    fmt = body[little]
    if off + fmt.size > size:
        return None
    return sec, nanosec, frame, fmt.unpack_from(data, off)


def wrench_template(frame):
    """
    Return ``(bytearray, force offset)`` of a serialized WrenchStamped in ``frame``, or None.

    The buffer is what ``serialize_message`` writes for a zero wrench (stamp 0); the stamp sits
    at offset 4 (int32, uint32) and the force at the returned offset (3 float64), little
    endian. The offsets are checked against a serialized message with known values; None
    (publish messages instead) when the middleware writes another layout.
    """
    msg = WrenchStamped()
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = 0x12345678, 0x0ABCDEF0
    msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z = 1.25, -2.5, 3.75
    ref = bytes(serialize_message(msg))
    off = cdr_body_offset(len(frame.encode('utf-8')) + 1)
    if len(ref) < off + 48 or ref[:2] != b'\x00\x01' or \
            _STAMP_LE.unpack_from(ref, 4) != (0x12345678, 0x0ABCDEF0) or \
            _VEC3_LE.unpack_from(ref, off) != (1.25, -2.5, 3.75):
        return None
    buf = bytearray(ref)
    _STAMP_LE.pack_into(buf, 4, 0, 0)
    _VEC3_LE.pack_into(buf, off, 0.0, 0.0, 0.0)
    # the alignment padding after the frame string is unspecified in CDR and rclpy's
    # serializer leaves whatever was in memory there: clear it so the output is deterministic
    end = 16 + len(frame.encode('utf-8')) + 1
    buf[end:off] = bytes(off - end)
    return buf, off


def _source_text(preset):
    """Return where preset-filled model values come from, for messages."""
    return f'preset {preset}' if preset else 'the parameter class defaults'


def _descriptor(description, bounds=None, read_only=False, dynamic=False):
    desc = ParameterDescriptor(description=description, read_only=read_only,
                               dynamic_typing=dynamic)
    if bounds is not None:
        desc.floating_point_range = [FloatingPointRange(
            from_value=float(bounds[0]), to_value=float(bounds[1]), step=0.0)]
    return desc


class ForceNode(Node):
    """
    Real-time tissue force model node (``force_node``); see the module docstring.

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

    def watch_config(self):
        """Return the :class:`..watch.watcher.WatchConfig` of the ``watch.*`` parameters."""
        cfg = watch.WatchConfig()
        for name in WATCH_PARAMETERS:
            if hasattr(cfg, name):
                setattr(cfg, name, type(getattr(cfg, name))(
                    self.get_parameter(f'{WATCH_NS}.{name}').value))
        return cfg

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

    def wrench_deadline(self):
        """
        Return the QoS deadline of tissue_force/wrench: ``wrench_deadline_periods / rate_hz``.

        A ``Duration`` of 0 (rclpy's "no deadline") when ``wrench_deadline_periods`` is 0.
        Both parameters are read-only, so the deadline fixed at start stays right.
        """
        periods = float(self.get_parameter(P_DEADLINE).value)
        rate = float(self.get_parameter(P_RATE).value)
        return Duration(nanoseconds=int(round(periods / rate * 1e9)) if periods > 0 else 0)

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

    def preset_fill_warning(self):
        """
        Return the warning about a partial model namespace of the running model, or ''.

        The parameter files or ``-p`` give some keys of the model's namespace but not all
        those without a documented default: the node runs with the rest from a preset
        (documented), which ``tissue-force check-params`` refuses for a file. Said once at
        start (configure for the managed node) and in /diagnostics while it holds.
        """
        entry = self._preset_filled.get(getattr(self, '_model_name', None))
        if not entry or not entry[2]:
            return ''
        source, given, filled = entry
        return (f'partial {self._model_name} parameters: {", ".join(given)} given, '
                f'{", ".join(filled)} taken from {_source_text(source)} (tissue-force '
                'check-params refuses such a file; give every key of the namespace, or none to '
                'run the preset)')

    def _note_model_sets(self, params):
        """Forget the preset-filled keys that an accepted change (or a preset) sets."""
        for p in params:
            model, _, key = p.name.partition('.')
            entry = self._preset_filled.get(model)
            if entry and key in entry[2]:
                entry[2].remove(key)

    # --- parameters ---------------------------------------------------------------------------
    def _overrides(self):
        """Return ``{name: value}`` of the parameter overrides (params files, constructor)."""
        # rclpy keeps the overrides of --params-file / -p / parameter_overrides in this
        # attribute (all releases since Foxy) and has no public accessor for undeclared ones.
        return {name: p.value for name, p in getattr(self, '_parameter_overrides', {}).items()}

    def _declare(self, name, value, description, bounds=None, read_only=False, overrides=None):
        """Declare one parameter: the override (coerced to the default's kind) or ``value``."""
        if overrides is not None and name in overrides:
            value = coerce_like(overrides[name], value)
        try:
            self.declare_parameter(name, value, _descriptor(description, bounds, read_only),
                                   ignore_override=True)
        except Exception as exc:  # noqa: B902 - rclpy raises several types; report one
            raise ValueError(f'force_node: parameter {name} = {value!r}: {exc}') from None

    def _declare_all_parameters(self, strict=True):
        """
        Declare the node, model and effect parameters, then any extra keys of the file.

        :param strict: True raises ValueError for an unknown preset or model; False declares
            them as given (the defaults from the default preset) and leaves the refusal to
            :meth:`_check_settings` (the managed node's configure transition).
        """
        ov = self._overrides()
        preset = ov.get(P_PRESET, DEFAULT_PRESET)
        known_preset = preset in preset_names()
        if not known_preset and strict:
            raise ValueError(f'force_node: unknown preset {preset!r}; known: '
                             f'{", ".join(preset_names())}')
        given = [m for m in MODEL_NAMES if any(n.startswith(m + '.') for n in ov)]
        model_name = ov.get(P_MODEL) or (given[0] if given else load_preset(
            preset if known_preset else DEFAULT_PRESET)[0])
        if model_name not in MODEL_NAMES and strict:
            raise ValueError(f'force_node: model must be one of {MODEL_NAMES}, got '
                             f'{model_name!r}')
        if strict and not model_available(model_name):
            raise ValueError(f'force_node: the {model_name} model is not installed')
        self.declare_parameter(P_MODEL, model_name, _descriptor(
            "Model: 'three_phase' (paper 000) or 'layered' (paper 001); a change resets the "
            'site'), ignore_override=True)
        self.declare_parameter(P_PRESET, preset, _descriptor(
            'Preset used when the parameter file has no model namespace (and as defaults of a '
            'partial one): ' + ', '.join(preset_names()) + '; a runtime change loads it like '
            '~/set_preset'), ignore_override=True)
        for name, (default, description, bounds, read_only) in NODE_PARAMETERS.items():
            self._declare(name, default, description, bounds, read_only, ov)
        for name, (default, description, bounds, read_only) in WATCH_PARAMETERS.items():
            self._declare(f'{WATCH_NS}.{name}', default, f'Mismatch watch: {description}',
                          bounds, read_only, ov)

        for model in MODEL_NAMES:
            if not model_available(model):
                continue
            source, defaults = model_defaults(model, preset)
            given, filled = preset_filled_keys(model, ov)
            if filled:
                self._preset_filled[model] = (source, given, filled)
            doc = MODEL_DOCS[model]
            for fname in model_fields(model):
                default = defaults.get(fname)
                if default is None or default == []:
                    continue    # no ROS value for it: the parameter class default applies
                text, unit, bounds = doc.get(fname, (fname, 'SI, see docs', None))
                bounds = bounds if isinstance(default, float) else None
                self._declare(f'{model}.{fname}', ros_value(default),
                              f'{model} model: {text}, {unit}', bounds, False, ov)

        modules = ov.get(P_EFFECTS_MODULES, '')
        modules = ','.join(map(str, modules)) if isinstance(modules, (list, tuple)) \
            else str(modules)
        self.declare_parameter(P_EFFECTS_MODULES, modules, _descriptor(
            'User effect modules to import at start (dotted names on the Python path or .py '
            'paths, separated by commas or spaces; they register their effects, which are '
            "then declared as effects.<name>.*); '' = none. Importing runs the module's "
            'code: name only modules you trust', read_only=True), ignore_override=True)
        try:
            load_modules(modules)
        except ValueError as exc:
            if strict:
                raise ValueError(f'force_node: {exc}') from None
            self._module_problem = str(exc)
            self._log.error(str(exc))
        #: the effects whose parameters are declared: the nine, then the registered ones
        self._effect_names = effect_names()
        enabled_in_file = self._effect_overrides(ov)
        for name in self._effect_names:
            spec = SPECS[name]
            self._declare(f'{EFFECTS_NS}.{name}.{ENABLED}', bool(name in enabled_in_file),
                          f'Enable the {name} effect (default: true when the file gives any '
                          f'of its parameters); a measurement effect: {spec.measurement}',
                          None, False, ov)
            for p in spec.params:
                value = coerce_like(enabled_in_file.get(name, {}).get(p.name, p.default), 0.0)
                self._declare(f'{EFFECTS_NS}.{name}.{p.name}', value,
                              f'{name}: {p.description}, {p.unit}', (p.lower, p.upper))

        for name, value in ov.items():
            if self.has_parameter(name) or name in _ROS_OWNED or name.startswith('qos_overrides.'):
                continue
            if name.startswith(EFFECTS_NS + '.'):
                continue    # aliases (used above) and unknown effect keys (warned above)
            if any(name.startswith(m + '.') for m in MODEL_NAMES):
                self._log.warning(f'parameter {name} is not a model parameter: ignored')
            self.declare_parameter(name, value, _descriptor(
                'Extra key of the parameter file (e.g. fit statistics), not used by the node',
                read_only=True, dynamic=True), ignore_override=True)

    def _effect_overrides(self, ov):
        """Return ``{effect: {canonical param: value}}`` given in the overrides; warn on rest."""
        found = {}
        for key, value in ov.items():
            parts = key.split('.')
            if parts[0] != EFFECTS_NS:
                continue
            if len(parts) != 3 or parts[1] not in SPECS:
                self._log.error(f'parameter {key}: unknown effect or malformed key (effects: '
                                f'{", ".join(effect_names())}; a user effect needs its module '
                                f'in {P_EFFECTS_MODULES}): ignored')
                continue
            name, pname = parts[1], parts[2]
            if pname == ENABLED:
                continue
            try:
                canonical = canonical_param(name, pname)
            except ValueError as exc:
                self._log.error(f'parameter {key}: {exc}: ignored')
                continue
            found.setdefault(name, {})
            if canonical not in found[name] or canonical == pname:
                found[name][canonical] = value   # the canonical name wins over an alias
        return found

    def _value(self, name, changes):
        """Return the value of ``name`` with pending ``changes`` applied."""
        if name in changes:
            return plain(changes[name])
        return plain(self.get_parameter(name).value)

    def _model_inputs(self, changes):
        """Return the :func:`build_model` arguments from parameters plus ``changes``."""
        model_name = self._value(P_MODEL, changes)
        values = {}
        if model_name in MODEL_NAMES and model_available(model_name):
            for fname in model_fields(model_name):
                pname = f'{model_name}.{fname}'
                if self.has_parameter(pname):
                    values[fname] = self._value(pname, changes)
        effects = {}
        for name in self._effect_names:
            if self._value(f'{EFFECTS_NS}.{name}.{ENABLED}', changes):
                effects[name] = {p.name: self._value(f'{EFFECTS_NS}.{name}.{p.name}', changes)
                                 for p in SPECS[name].params}
        return model_name, values, effects, bool(self._value(P_APPLY_SENSOR, changes))

    def _settings_from_parameters(self):
        """Cache the node settings read in the callbacks (numbers, tuples)."""
        g = self.get_parameter
        self._rate = float(g(P_RATE).value)
        self._diag_period = float(g(P_DIAG_PERIOD).value)
        self._entry = tuple(float(v) for v in g(P_ENTRY).value)
        self._axis = safety.unit_axis(g(P_AXIS).value)
        self._entry_from_first = bool(g(P_ENTRY_FROM_FIRST).value)
        self._frame_id = str(g(P_FRAME).value)
        self._velocity_source = str(g(P_VEL_SOURCE).value)
        self._cutoff = float(g(P_VEL_CUTOFF).value)
        self._max_extrap = float(g(P_MAX_EXTRAP).value)
        self._stale_timeout = float(g(P_STALE_TIMEOUT).value)
        self._stale_ramp = float(g(P_STALE_RAMP).value)
        self._max_force = float(g(P_MAX_FORCE).value)
        self._max_speed = float(g(P_MAX_SPEED).value)
        self._model_speed = float(g(P_MODEL_SPEED).value) or (
            PAPER_SPEED_MAX if str(g(P_MODEL).value) == 'three_phase' else math.inf)
        self._fast_speed = SPEED_MARGIN * self._model_speed   # the tick's threshold, m/s
        self._workspace = float(g(P_WORKSPACE).value)
        self._future = float(g(P_FUTURE).value)
        self._apply_sensor = bool(g(P_APPLY_SENSOR).value)
        self._phase_hyst = float(g(P_PHASE_HYST).value)
        self._watch_on = bool(g(f'{WATCH_NS}.enabled').value)
        problems = self._check_settings({})
        if problems:
            raise ValueError('force_node: ' + '; '.join(problems))

    def _check_settings(self, changes):
        """Return the problems of the node settings with ``changes`` applied."""
        problems = []
        entry = self._value(P_ENTRY, changes)
        if len(entry) != 3 or not safety.all_finite(float(v) for v in entry):
            problems.append(f'{P_ENTRY} must be three finite numbers (m), got {entry}')
        try:
            safety.unit_axis(self._value(P_AXIS, changes))
        except (TypeError, ValueError) as exc:
            problems.append(f'{P_AXIS}: {exc}')
        source = self._value(P_VEL_SOURCE, changes)
        if source not in VELOCITY_SOURCES:
            problems.append(f'{P_VEL_SOURCE} must be one of {VELOCITY_SOURCES}, got {source!r}')
        model_name = self._value(P_MODEL, changes)
        if model_name not in MODEL_NAMES:
            problems.append(f'{P_MODEL} must be one of {MODEL_NAMES}, got {model_name!r}')
        elif not model_available(model_name):
            problems.append(f'the {model_name} model is not installed')
        preset = self._value(P_PRESET, changes)
        if preset not in preset_names():
            problems.append(f'unknown preset {preset!r}; known: {", ".join(preset_names())}')
        if self._module_problem:
            problems.append(self._module_problem)
        n = self._value(f'{WATCH_NS}.insertions', changes)
        if not isinstance(n, int) or isinstance(n, bool) or not 0 <= n <= 1000:
            problems.append(f'{WATCH_NS}.insertions must be an integer in [0, 1000], got {n!r}')
        return problems

    def on_set_parameters_callback(self, params):
        """Validate a runtime parameter change; reject it with the broken rules as reason."""
        changes = {p.name: p.value for p in params}
        try:
            problems = self._check_settings(changes)
            if not problems and any(self._affects_model(n) for n in changes):
                problems = build_model(*self._model_inputs(changes))[2]
        except Exception as exc:   # noqa: B902 - never let a bad request kill the node
            problems = [f'{type(exc).__name__}: {exc}']
        if problems:
            return SetParametersResult(successful=False, reason='; '.join(problems))
        return SetParametersResult(successful=True)

    @staticmethod
    def _affects_model(name):
        return name in (P_MODEL, P_APPLY_SENSOR) or name.split('.')[0] in \
            MODEL_NAMES + (EFFECTS_NS,)

    def post_set_parameters_callback(self, params):
        """Apply an accepted change: settings at once, the model at the next tick."""
        names = {p.name for p in params}
        self._note_model_sets(params)
        self._settings_from_parameters()
        gate = self._gate
        if P_FRAME in names:
            gate.frame_id = self._frame_id
            gate.locked_frame = self._frame_id or None
        gate.max_speed = self._max_speed
        gate.workspace_radius = self._workspace
        gate.future_tolerance_ns = int(round(self._future * safety.NS))
        self._stale.configure(self._stale_timeout, self._stale_ramp)
        self._vfilter.cutoff_hz = self._cutoff
        if P_AXIS in names:
            f = self._wrench_force
            f.x = f.y = f.z = 0.0
        if any(self._affects_model(n) for n in names):
            model, effects, problems = build_model(*self._model_inputs({}))
            if not problems:
                reason = f'preset {self.get_parameter(P_PRESET).value}' \
                    if self._applying_preset else None
                self._pending_model = (model, effects, reason)
        if P_PRESET in names and not self._applying_preset:
            self._pending_preset = self.get_parameter(P_PRESET).value
        if P_ENTRY_FROM_FIRST in names or P_ENTRY in names:
            self._entry_latched = None
        if any(n.startswith(WATCH_NS + '.') for n in names):
            self._watcher.configure(self.watch_config())

    def apply_preset(self, name):
        """
        Load preset ``name`` into the model parameters and reset the site at the next tick.

        :return: ``(success, message)``.
        """
        try:
            model_name, params = load_preset(name)
        except ValueError as exc:
            return False, str(exc)
        if not model_available(model_name):
            return False, f'preset {name} needs the {model_name} model, which is not installed'
        plist = [Parameter(P_MODEL, value=model_name), Parameter(P_PRESET, value=name)]
        for fname, value in params.to_dict().items():
            pname = f'{model_name}.{fname}'
            if value is not None and value != [] and self.has_parameter(pname):
                plist.append(Parameter(pname, value=ros_value(value)))
        self._applying_preset = True
        try:
            result = self.set_parameters_atomically(plist)
        finally:
            self._applying_preset = False
        if not result.successful:
            return False, f'preset {name} rejected: {result.reason}'
        return True, f'loaded preset {name} ({model_name} model); the site is reset'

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
        self.trace = None
        if trace_length:
            from collections import deque
            self.trace = deque(maxlen=int(trace_length))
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
            rec = None
            if type(msg) is bytes:
                rec = read_stamped_cdr(msg, _POSE_BODY, self._pose_cache)
                if rec is None:     # not plain CDR: the middleware's own deserialization
                    msg = deserialize_message(msg, self._input_types['pose'])
            if rec is None:
                header, p, q = msg.header, msg.pose.position, msg.pose.orientation
                rec = (header.stamp.sec, header.stamp.nanosec, header.frame_id,
                       (p.x, p.y, p.z, q.x, q.y, q.z, q.w))
            sec, nanosec, frame, vals = rec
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
            rec = None
            if type(msg) is bytes:
                rec = read_stamped_cdr(msg, _TWIST_BODY, self._twist_cache)
                if rec is None:
                    msg = deserialize_message(msg, self._input_types['twist'])
            if rec is None:
                header, lin = msg.header, msg.twist.linear
                rec = (header.stamp.sec, header.stamp.nanosec, header.frame_id,
                       (lin.x, lin.y, lin.z))
            reason = self._gate.check_twist(rec[0], rec[1], rec[2], rec[3], now_ns)
            if reason is not None:
                self._rejected('twist', reason, now_ns)
        except Exception as exc:  # noqa: B902
            self._internal_fault('twist callback', exc)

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
        if last is None:
            dt = 0.0
        else:
            period = now_ns - last
            dt = period * 1e-9
            i = self._period_i
            self._periods[i] = period
            self._period_i = i + 1 if i + 1 < self._periods.shape[0] else 0
            self._period_n += 1
            if period > self._late_ns:
                self._late += 1
        self._ticks += 1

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
            h = (now_ns - self._pose_ns) * 1e-9
            if h > self._max_extrap:
                h = self._max_extrap
            x = self._pose_x + v * h if h > 0.0 else self._pose_x
            self._x_hold = x
            # the instant the depth stands for (the pose's stamp plus the hold used): the
            # watch aligns measured stamps with it, not with the tick time
            x_ns = self._pose_ns + int(h * 1e9) if h > 0.0 else self._pose_ns
        elif state is safety.WAITING:
            self._publish_wrench(now_ns, 0.0)
            if self._reported_phase != ph.STALE:
                self._report_phase(ph.STALE, now_ns, 0.0, 0.0, 0.0)
            return
        else:
            x = self._x_hold
            v = 0.0
            self._velocity_used = 'none'

        if self._t0_ns is None:
            # the effects' time origin (SPEC 4: t from the first sample of the recording): the
            # first pose accepted since start or a time jump; after a reset, the newest pose
            first = self._first_pose_ns
            if first is None:
                first = self._pose_ns if self._pose_ns is not None else now_ns
            self._t0_ns = first
            self._first_pose_ns = None
            dt = 0.0
        stepper = self._stepper
        f_model, phase, events = stepper.step(x, v, dt, (now_ns - self._t0_ns) * 1e-9)
        if f_model - f_model != 0.0:       # NaN or inf (cheaper than math.isfinite)
            self._model_fault(now_ns, x, v)
            f_model, phase, events = 0.0, stepper.phase, 0
        elif self._ticks & 63 == 0:
            self._checkpoint = stepper.snapshot()
        model_phase = phase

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
        self._publish_wrench(now_ns, force)

        if transition == 'stale':
            self._publish_event(ph.EV_STALE, now_ns, x, v, force,
                                f'no input for {self._stale_timeout * 1e3:g} ms: output ramps '
                                f'to zero over {self._stale_ramp * 1e3:g} ms')
            self._log.warning('input stale: ramping the force to zero')
        elif transition == 'recovered':
            self._publish_event(ph.EV_RECOVERED, now_ns, x, v, force, 'input fresh again')
            self._log.info('input recovered')
        if events:
            for code in _MODEL_EVENTS:
                if events >> code & 1:
                    layer = int(stepper.state[kernels.S_EV_LAYER]) if code == ph.EV_PUNCTURE \
                        else -1
                    self._publish_event(code, now_ns, x, v, force, '', layer)
        if state is safety.STALE:
            phase = ph.STALE
        elif phase == ph.BEHIND_FRONT and self._reported_phase == ph.CUTTING:
            st = stepper.state
            if st[kernels.S_XC] - st[kernels.S_XM] <= self._phase_hyst:
                phase = ph.CUTTING     # a retreat within the hysteresis (noise, a hold)
        if phase != self._reported_phase:
            self._report_phase(phase, now_ns, x, v, force)
        if self.trace is not None:
            self.trace.append((now_ns, x, v, dt, f_model, force,
                               self._reported_phase, events))
        if self._watch_seen and state is safety.FRESH:
            self._watch_tick(x_ns, x, v, f_model, model_phase, events)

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
            rec = None
            if type(msg) is bytes:
                rec = read_stamped_cdr(msg, _WRENCH_BODY, self._wrench_cache)
                if rec is None:
                    msg = deserialize_message(msg, self._input_types['measured_wrench'])
            if rec is None:
                f, tq = msg.wrench.force, msg.wrench.torque
                rec = (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id,
                       (f.x, f.y, f.z, tq.x, tq.y, tq.z))
            sec, nanosec, frame, vals = rec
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

    def watch_values(self):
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

    def _model_fault(self, now_ns, x, v):
        """
        A non-finite model force: count it, restore the checkpoint; FAULT event at most 1/s.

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

    # --- diagnostics ------------------------------------------------------------------------
    def diagnostics_values(self):
        """Return the diagnostics as ``(level, message, [(key, value str)])``."""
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

    def diagnostics_callback(self):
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
