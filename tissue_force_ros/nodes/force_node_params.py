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
The force node's parameters: names, descriptors, validation and the model built from them.

Module level, no node state: the parameter names (``P_*``) and tables (:data:`NODE_PARAMETERS`,
:data:`WATCH_PARAMETERS`, the model docs), the conversions between parameter and model values
(:func:`ros_value`, :func:`coerce_like`, :func:`plain`), the model defaults of a preset and
:func:`build_model`. :class:`ForceNodeParameters` is the node's side (a mixin of
:class:`~tissue_force_ros.nodes.force_node.ForceNode`): it declares every parameter from the
overrides, caches the settings the callbacks read, checks a runtime change
(``on_set_parameters_callback``) and applies an accepted one (``post_set_parameters_callback``:
settings at once, a rebuilt model at the next tick). Units and ranges: ``docs/force_node.md``.
"""

from collections.abc import Mapping, Sequence
from dataclasses import fields
import math
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
from rclpy.duration import Duration
from rclpy.parameter import Parameter

from tissue_force_ros.model.consistency import default_speed_range
from tissue_force_ros.model.effects import canonical_param, effect_names, Effects, \
    load_effects_module, SPECS
from tissue_force_ros.model.paramfile import missing_keys, model_class
from tissue_force_ros.model.presets import load_preset, preset_names
from tissue_force_ros.nodes import safety
from tissue_force_ros.watch import watcher as watch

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


# --- pure helpers (no node state) -------------------------------------------------------------
def model_available(model_name: str) -> bool:
    """Return True when the model class of ``model_name`` can be imported."""
    try:
        model_class(model_name)
    except (ImportError, ValueError):
        return False
    return True


def model_fields(model_name: str) -> list[str]:
    """Return the parameter names of a model's parameter class, in declaration order."""
    return [f.name for f in fields(model_class(model_name).params_class)]


def model_defaults(model_name: str, preset: str) -> tuple[str | None, dict[str, Any]]:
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


def default_model_values(model_name: str, preset: str) -> dict[str, Any]:
    """Return the default values of a model namespace (see :func:`model_defaults`)."""
    return model_defaults(model_name, preset)[1]


def preset_filled_keys(model_name: str,
                       overrides: Mapping[str, Any]) -> tuple[list[str], list[str]]:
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


def ros_value(value: Any) -> bool | str | int | float | list:
    """Return ``value`` as a ROS parameter value: floats, homogeneous lists, str, bool, int."""
    if isinstance(value, (bool, str, int, float)):
        return value
    if isinstance(value, (list, tuple)) or hasattr(value, 'tolist'):
        vals = list(value.tolist() if hasattr(value, 'tolist') else value)
        if vals and all(isinstance(v, str) for v in vals):
            return vals
        return [float(v) for v in vals]
    return float(value)


def coerce_like(value: Any, like: Any) -> Any:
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


def plain(value: Any) -> Any:
    """Return a parameter value read back from rclpy as plain Python (lists for arrays)."""
    if isinstance(value, (list, tuple)) or hasattr(value, 'tolist'):
        return list(value.tolist() if hasattr(value, 'tolist') else value)
    return value


def build_model(model_name: str, model_values: Mapping[str, Any],
                effect_values: Mapping[str, Mapping[str, Any]],
                apply_sensor_effects: bool) -> tuple[Any, Effects | None, list[str]]:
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


def load_modules(text: str | Sequence[str]) -> tuple[str, ...]:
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


def _source_text(preset: str | None) -> str:
    """Return where preset-filled model values come from, for messages."""
    return f'preset {preset}' if preset else 'the parameter class defaults'


def _descriptor(description: str, bounds: tuple[float, float] | None = None,
                read_only: bool = False, dynamic: bool = False) -> ParameterDescriptor:
    """Return the descriptor of one parameter; ``bounds`` ``(lower, upper)`` in its unit."""
    desc = ParameterDescriptor(description=description, read_only=read_only,
                               dynamic_typing=dynamic)
    if bounds is not None:
        desc.floating_point_range = [FloatingPointRange(
            from_value=float(bounds[0]), to_value=float(bounds[1]), step=0.0)]
    return desc


class ForceNodeParameters:
    """
    The force node's parameter handling, mixed into :class:`rclpy.node.Node` subclasses.

    Declares the parameters (:meth:`_declare_all_parameters`), caches the settings
    (:meth:`_settings_from_parameters`: ``self._rate``, ``self._axis``, ...), validates and
    applies runtime changes and presets. Reads and writes the node state that
    ``ForceNode._init_node_state`` and ``_configure_core`` set (``_log``, ``_gate``, ``_stale``,
    ``_vfilter``, ``_watcher``, the pending-change flags).
    """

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

    def on_set_parameters_callback(self, params: list[Parameter]) -> SetParametersResult:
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

    def post_set_parameters_callback(self, params: list[Parameter]) -> None:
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

    def apply_preset(self, name: str) -> tuple[bool, str]:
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

    # --- settings read by the node's set-up -------------------------------------------------
    def watch_config(self) -> watch.WatchConfig:
        """Return the :class:`..watch.watcher.WatchConfig` of the ``watch.*`` parameters."""
        cfg = watch.WatchConfig()
        for name in WATCH_PARAMETERS:
            if hasattr(cfg, name):
                setattr(cfg, name, type(getattr(cfg, name))(
                    self.get_parameter(f'{WATCH_NS}.{name}').value))
        return cfg

    def wrench_deadline(self) -> Duration:
        """
        Return the QoS deadline of tissue_force/wrench: ``wrench_deadline_periods / rate_hz``.

        A ``Duration`` of 0 (rclpy's "no deadline") when ``wrench_deadline_periods`` is 0.
        Both parameters are read-only, so the deadline fixed at start stays right.
        """
        periods = float(self.get_parameter(P_DEADLINE).value)
        rate = float(self.get_parameter(P_RATE).value)
        return Duration(nanoseconds=int(round(periods / rate * 1e9)) if periods > 0 else 0)

    def preset_fill_warning(self) -> str:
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
