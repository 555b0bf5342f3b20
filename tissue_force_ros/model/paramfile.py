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
Read and write ROS 2 parameter files of the force node (SPEC section 6).

The file form is ``force_node: ros__parameters: {model, three_phase|layered, effects}`` (the top
key may be ``/**`` or the node's name); a bare mapping with the same keys, or a preset name, is
accepted too. Values are SI floats, so the force node loads the file unchanged with
``--ros-args --params-file P.yaml``.

Reading is strict (the file and the key are named in every message):

- a model namespace must give every parameter that has no documented default
  (:data:`OPTIONAL_KEYS`: ``f_floor`` 0 N and ``delta_back`` 1 mm of the three-phase model; the
  tool geometry, friction and smoothing values of the layered model);
- an unknown key inside a model namespace or an effect is refused, with the nearest known name;
- values must be finite numbers (lists of them where the parameter is a list);
- at the top of ``ros__parameters`` extra keys are welcome (fit statistics, uncertainties), but
  a near-miss of a known key (``efects``, ``three_phse``) is refused with the suggestion, and
  any other unknown key is reported through ``warn``.

Writing is atomic: the file is written beside the target and renamed into place when complete.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
import difflib
import math
import os
from typing import TYPE_CHECKING
import warnings

import yaml

from .effects import effect_names, Effects, SPECS
from .presets import load_preset, preset_names
from ..atomic import atomic_write

if TYPE_CHECKING:
    from .layered import LayeredModel, LayeredParams
    from .three_phase import ThreePhaseModel, ThreePhaseParams

NODE_NAME = 'force_node'

#: parameters of each model namespace that have a documented default (may be left out)
OPTIONAL_KEYS = {
    'three_phase': frozenset({'f_floor', 'delta_back'}),
    'layered': frozenset({'layer_names', 'cutting_G_c', 'tool_tip_radius',
                          'tool_minor_diameter', 'tool_major_diameter', 'tool_taper_length',
                          'friction_coefficient', 'v_eps', 'delta_back'}),
}

#: keys of ``ros__parameters`` besides the model namespaces: the force node's own settings and
#: what ``identify`` writes (fit statistics, standard errors, bootstrap intervals)
KNOWN_BODY_KEYS = frozenset({
    'model', 'preset', 'effects', 'three_phase', 'layered',
    'rate_hz', 'entry_point', 'axis', 'entry_from_first_contact', 'frame_id', 'velocity_source',
    'velocity_cutoff_hz', 'max_extrapolation', 'stale_timeout', 'stale_ramp_time',
    'max_force_n', 'max_speed', 'model_speed_max_mps', 'workspace_radius', 'future_tolerance',
    'apply_sensor_effects', 'effects_modules', 'phase_hysteresis', 'diagnostics_period',
    'wrench_deadline_periods',
    'fit', 'stderr', 'bootstrap', 'use_sim_time', 'start_type_description_service'})

#: keys whose near-misses are refused rather than warned about (a typo there changes the model)
_STRUCTURAL = ('model', 'preset', 'effects', 'three_phase', 'layered')


def _near(word, choices, cutoff=0.6):
    hits = difflib.get_close_matches(str(word), sorted(choices), n=1, cutoff=cutoff)
    return hits[0] if hits else None


def _did_you_mean(word, choices, cutoff=0.6):
    hit = _near(word, choices, cutoff)
    return f' (did you mean {hit!r}?)' if hit else ''


def model_class(model_name: str) -> type[ThreePhaseModel] | type[LayeredModel]:
    """
    Return the model class for ``'three_phase'`` or ``'layered'``.

    Parameters
    ----------
    model_name : str
        ``'three_phase'`` or ``'layered'``.

    Returns
    -------
    type
        :class:`.three_phase.ThreePhaseModel` or :class:`.layered.LayeredModel`.

    Raises
    ------
    ValueError
        On any other name.

    """
    if model_name == 'three_phase':
        from .three_phase import ThreePhaseModel
        return ThreePhaseModel
    if model_name == 'layered':
        from .layered import LayeredModel
        return LayeredModel
    raise ValueError(f"unknown model {model_name!r}; use 'three_phase' or 'layered'")


def _number(value, where):
    """Return ``value`` as a finite float; raise ValueError naming ``where`` otherwise."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f'{where} = {value!r}: expected a number (SI units)')
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f'{where} = {value}: not a finite number')
    return value


def _check_value(value, default, where):
    """Check ``value`` against the kind of the dataclass ``default`` (list or scalar)."""
    if isinstance(default, list) or (default is None and isinstance(value, list)):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            raise ValueError(f'{where} = {value!r}: expected a list of numbers')
        if not isinstance(value, list):
            raise ValueError(f'{where} = {value!r}: expected a list')
        if all(isinstance(v, str) for v in value) and value and where.endswith('layer_names'):
            return list(value)
        return [_number(v, f'{where}[{i}]') for i, v in enumerate(value)]
    if where.endswith('interface_thickness') and isinstance(value, list):
        return [_number(v, f'{where}[{i}]') for i, v in enumerate(value)]
    return _number(value, where)


def missing_keys(model_name: str, keys: Iterable[str]) -> list[str]:
    """
    Return the parameters of a ``model_name`` namespace that ``keys`` leave out, without default.

    Those that have no documented default (:data:`OPTIONAL_KEYS`), in declaration order.

    The one rule of a complete namespace: :func:`check_model_namespace` (``check-params``, every
    reader of parameter files) refuses a namespace with any of them missing, and the force node
    warns when its overrides give a namespace in part (the preset supplies these).

    Parameters
    ----------
    model_name : str
        ``'three_phase'`` or ``'layered'``.
    keys : collection of str
        The keys the namespace gives.

    Returns
    -------
    list of str
        The parameters left out that have no documented default.

    """
    from dataclasses import fields
    optional = OPTIONAL_KEYS[model_name]
    return [f.name for f in fields(model_class(model_name).params_class)
            if not f.name.startswith('_') and f.name not in keys and f.name not in optional]


def check_model_namespace(model_name: str, values: Mapping,
                          source: str = '<mapping>') -> dict:
    """
    Return the checked ``values`` of a model namespace (``three_phase:`` or ``layered:``).

    Parameters
    ----------
    model_name : str
        ``'three_phase'`` or ``'layered'``.
    values : mapping
        The namespace's ``{parameter: value}``, SI.
    source : str, default '<mapping>'
        The file name, for the messages.

    Returns
    -------
    dict
        ``{parameter: value}``, numbers as floats (lists of floats).

    Raises
    ------
    ValueError
        On a non-mapping, an unknown key (with the nearest known one), a missing key without
        a documented default, or a value that is not a finite number.

    """
    from dataclasses import fields, MISSING
    where = f'{source}: {model_name}'
    if not isinstance(values, dict):
        raise ValueError(f'{where}: expected a mapping of parameters, not {values!r}')
    cls = model_class(model_name).params_class
    known = {f.name: f for f in fields(cls) if not f.name.startswith('_')}
    for key in values:
        if key not in known:
            raise ValueError(f'{where}.{key}: unknown parameter{_did_you_mean(key, known, 0.5)}'
                             f'; parameters: {", ".join(known)}')
    missing = missing_keys(model_name, values)
    if missing:
        raise ValueError(f'{where}: missing parameter(s) {", ".join(missing)} (only '
                         f'{", ".join(sorted(OPTIONAL_KEYS[model_name]))} have documented '
                         'defaults)')
    out = {}
    for key, value in values.items():
        f = known[key]
        default = f.default_factory() if f.default_factory is not MISSING else f.default
        if key == 'layer_names':
            if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
                raise ValueError(f'{where}.{key} = {value!r}: expected a list of names')
            out[key] = list(value)
            continue
        out[key] = _check_value(value, default, f'{where}.{key}')
    return out


def check_effects(mapping: Mapping | None, source: str = '<mapping>') -> dict:
    """
    Return ``mapping`` (``effects:`` of a parameter file) with checked values.

    Parameters
    ----------
    mapping : mapping or None
        ``{effect: {param: value}}``, SI.
    source : str, default '<mapping>'
        The file name, for the messages.

    Returns
    -------
    dict
        ``{effect: {param: value}}``, values as floats.

    Raises
    ------
    ValueError
        Unknown effect or parameter (nearest name suggested), a value that is not a finite
        number.

    """
    if mapping is None:
        return {}
    if not isinstance(mapping, dict):
        raise ValueError(f'{source}: effects: expected a mapping {{effect: {{param: value}}}}, '
                         f'not {mapping!r}')
    names = effect_names()
    out = {}
    for name, params in mapping.items():
        if name not in names:
            raise ValueError(f'{source}: effects.{name}: unknown effect'
                             f'{_did_you_mean(name, names)}; effects: {", ".join(names)}')
        params = params or {}
        if not isinstance(params, dict):
            raise ValueError(f'{source}: effects.{name} = {params!r}: expected a mapping of '
                             'parameters')
        spec = SPECS.get(name)
        valid = []
        if spec is not None:
            for p in spec.params:
                valid += [p.name, *p.aliases]
        checked = {}
        for key, value in params.items():
            if spec is not None and key not in valid:
                raise ValueError(f'{source}: effects.{name}.{key}: unknown parameter'
                                 f'{_did_you_mean(key, valid, 0.5)}; parameters: '
                                 f'{", ".join(spec.param_names)}')
            if key == 'enabled':
                continue
            checked[key] = _number(value, f'{source}: effects.{name}.{key}')
        out[name] = checked
    return out


def _default_warn(message):
    warnings.warn(message, UserWarning, stacklevel=3)


def _unwrap(mapping, source):
    """Return the ``ros__parameters`` body of a parameter-file mapping."""
    if not isinstance(mapping, dict):
        raise ValueError(f'{source}: expected a mapping of parameters, not '
                         f'{type(mapping).__name__} {mapping!r:.60}')
    for key in (NODE_NAME, '/' + NODE_NAME, '/**'):
        if key in mapping and isinstance(mapping[key], dict):
            mapping = mapping[key]
            break
    else:
        # any one node name (a namespaced node: /ns/force_node) with ros__parameters
        if len(mapping) == 1:
            (only,) = mapping.values()
            if isinstance(only, dict) and 'ros__parameters' in only:
                mapping = only
    if 'ros__parameters' in mapping:
        mapping = mapping['ros__parameters']
        if not isinstance(mapping, dict):
            raise ValueError(f'{source}: ros__parameters: expected a mapping, not {mapping!r}')
    return mapping


def parse_params(mapping: Mapping, source: str = '<mapping>',
                 warn: Callable[[str], object] | None = None
                 ) -> tuple[str, ThreePhaseParams | LayeredParams, Effects, dict]:
    """
    Return ``(model_name, params, effects, extra)`` from a parameter mapping.

    ``mapping`` is the ``ros__parameters`` dict (or the whole file dict). ``extra`` holds the
    keys that are not model parameters (fit statistics, uncertainties, node settings).

    Parameters
    ----------
    mapping : mapping
        The ``ros__parameters`` dict (or the whole file dict).
    source : str, default '<mapping>'
        The file name, for the messages.
    warn : callable, optional
        Called with a one-line message for each unknown extra key (default: a Python
        ``UserWarning``).

    Returns
    -------
    model_name : str
        ``'three_phase'`` or ``'layered'``.
    params : ThreePhaseParams or LayeredParams
        The model's parameters, SI.
    effects : Effects
        The enabled effects.
    extra : dict
        The keys that are not model parameters.

    Raises
    ------
    ValueError
        On a missing model namespace, an unknown or missing parameter, a near-miss of a known
        key, or a value that is not a finite number (see module doc).

    """
    warn = warn or _default_warn
    mapping = _unwrap(mapping, source)
    for key in mapping:
        if key in KNOWN_BODY_KEYS:
            continue
        hit = _near(key, _STRUCTURAL, 0.7)
        if hit is not None:
            raise ValueError(f'{source}: {key}: unknown key (did you mean {hit!r}?)')
        hit = _near(key, KNOWN_BODY_KEYS, 0.8)
        if hit is not None:
            raise ValueError(f'{source}: {key}: unknown key (did you mean {hit!r}?)')
        warn(f'{source}: key {key!r} is not a model or node parameter: kept as an extra key')
    if 'preset' in mapping and not any(k in mapping for k in ('three_phase', 'layered')):
        preset = mapping['preset']
        if not isinstance(preset, str) or preset not in preset_names():
            raise ValueError(f'{source}: preset = {preset!r}: unknown preset'
                             f'{_did_you_mean(preset, preset_names())}; presets: '
                             f'{", ".join(preset_names())}')
        model_name, params = load_preset(preset)
        effects = Effects(check_effects(mapping.get('effects'), source))
        return model_name, params, effects, {k: v for k, v in mapping.items()
                                             if k not in ('effects',)}
    if 'model' in mapping:
        model_name = mapping['model']
        if model_name not in ('three_phase', 'layered'):
            raise ValueError(f'{source}: model = {model_name!r}: expected three_phase or '
                             f'layered{_did_you_mean(model_name, ("three_phase", "layered"))}')
    elif 'three_phase' in mapping:
        model_name = 'three_phase'
    elif 'layered' in mapping:
        model_name = 'layered'
    else:
        raise ValueError(f'{source}: no model namespace (three_phase: or layered:) and no '
                         f'preset; keys found: {", ".join(map(str, mapping)) or "none"}')
    if model_name not in mapping:
        raise ValueError(f'{source}: model is {model_name!r} but there is no '
                         f'{model_name!r} namespace')
    values = check_model_namespace(model_name, mapping[model_name], source)
    try:
        params = model_class(model_name).params_class.from_dict(values)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{source}: {model_name}: {exc}') from None
    effects = Effects(check_effects(mapping.get('effects'), source))
    extra = {k: v for k, v in mapping.items() if k not in ('model', model_name, 'effects')}
    return model_name, params, effects, extra


def load_params(path_or_preset: str | os.PathLike[str],
                warn: Callable[[str], object] | None = None
                ) -> tuple[str, ThreePhaseParams | LayeredParams, Effects, dict]:
    """
    Return ``(model_name, params, effects, extra)`` from a YAML file or a preset name.

    Parameters
    ----------
    path_or_preset : str or os.PathLike
        A parameter file, or a preset name (:func:`.presets.preset_names`) when no file of
        that name exists.
    warn : callable, optional
        See :func:`parse_params`.

    Returns
    -------
    tuple
        ``(model_name, params, effects, extra)`` as :func:`parse_params` returns them.

    Raises
    ------
    ValueError
        No such file or preset, not YAML, or a parameter problem (the file and the key are
        named).

    """
    path_or_preset = os.fspath(path_or_preset)
    if not os.path.exists(path_or_preset) and path_or_preset in preset_names():
        model_name, params = load_preset(path_or_preset)
        return model_name, params, Effects(), {'preset': path_or_preset}
    if os.path.isdir(path_or_preset):
        raise ValueError(f'{path_or_preset}: is a folder, not a parameter file')
    try:
        with open(path_or_preset, encoding='utf-8') as fh:
            data = yaml.safe_load(fh)
    except FileNotFoundError:
        raise ValueError(f'{path_or_preset}: no such file and no preset of that name'
                         f'{_did_you_mean(path_or_preset, preset_names())} '
                         f'(presets: {", ".join(preset_names())})') from None
    except UnicodeDecodeError:
        raise ValueError(f'{path_or_preset}: not a text (UTF-8) file') from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f' (line {mark.line + 1}, column {mark.column + 1})' if mark else ''
        problem = getattr(exc, 'problem', None) or str(exc).splitlines()[0]
        raise ValueError(f'{path_or_preset}: not valid YAML{where}: {problem}') from None
    if data is None:
        raise ValueError(f'{path_or_preset}: the file is empty')
    return parse_params(data, path_or_preset, warn)


#: extra keys under which lists of integers stay integer arrays (``fit.provenance.bags.size``);
#: everywhere else a list of numbers is written as a double array, as the node declares them
_INT_LIST_KEYS = frozenset({'provenance'})


def _ros_value(v, keep_ints=False):
    """Return ``v`` as a ROS 2 parameter value: floats stay floats, lists homogeneous."""
    if isinstance(v, bool) or isinstance(v, str):
        return v
    if isinstance(v, dict):
        return {k: _ros_value(x, keep_ints or k in _INT_LIST_KEYS) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        if all(isinstance(x, str) for x in v):
            return list(v)
        if keep_ints and v and all(isinstance(x, int) and not isinstance(x, bool) for x in v):
            return [int(x) for x in v]
        return [_ros_value(float(x)) for x in v]
    if isinstance(v, int):
        return v
    v = float(v)
    if not math.isfinite(v):
        raise ValueError(f'cannot write non-finite parameter value {v}')
    return v


def params_document(model_name: str, params: ThreePhaseParams | LayeredParams,
                    effects: Effects | Mapping | None = None,
                    extra: Mapping | None = None) -> dict:
    """
    Return the parameter-file mapping ``{force_node: {ros__parameters: ...}}``.

    Parameters
    ----------
    model_name : str
        ``'three_phase'`` or ``'layered'``.
    params : ThreePhaseParams or LayeredParams
        The model's parameters, SI.
    effects : Effects or mapping, optional
        The enabled effects.
    extra : mapping, optional
        Further keys (fit statistics, uncertainties, node settings).

    Returns
    -------
    dict
        The document, values as ROS 2 parameter values.

    Raises
    ------
    ValueError
        If a value is not finite.

    """
    body = {'model': model_name, model_name: _ros_value(params.to_dict())}
    effects = effects if isinstance(effects, Effects) else Effects(effects)
    if len(effects):
        body['effects'] = _ros_value(effects.to_dict())
    for k, v in (extra or {}).items():
        body[k] = _ros_value(v)
    return {NODE_NAME: {'ros__parameters': body}}


def _rcl_reads_as_number(text):
    """Return True when ``rcl``'s YAML parser would read the plain scalar ``text`` as a number."""
    try:
        float(text.replace('_', 'x'))   # `1e3`, `inf`, `nan` (an `_` is not rcl syntax)
        return True
    except ValueError:
        pass
    try:
        int(text, 0)                    # `0x1f`, `0o7`
        return True
    except ValueError:
        return False


class _ParamDumper(yaml.SafeDumper):
    """A safe dumper that quotes every string ``rcl`` would otherwise read as a number."""


def _represent_str(dumper, text):
    style = "'" if _rcl_reads_as_number(text) else None
    return dumper.represent_scalar('tag:yaml.org,2002:str', text, style=style)


_ParamDumper.add_representer(str, _represent_str)


def write_params(path: str | os.PathLike[str], model_name: str,
                 params: ThreePhaseParams | LayeredParams,
                 effects: Effects | Mapping | None = None, extra: Mapping | None = None,
                 header: str | None = None) -> None:
    """
    Write a ROS 2 parameter file the force node loads unchanged.

    The document is built (and checked: every value finite) before anything is written, then
    written to a temporary file beside ``path`` and renamed into place.

    Parameters
    ----------
    path : str or os.PathLike
        The file to write.
    model_name : str
        ``'three_phase'`` or ``'layered'``.
    params : ThreePhaseParams or LayeredParams
        The model's parameters, SI.
    effects : Effects or mapping, optional
        The enabled effects.
    extra : mapping, optional
        Further keys (fit statistics, uncertainties, node settings).
    header : str, optional
        Text written as ``#`` comment lines above the document.

    Raises
    ------
    ValueError
        If a value is not finite (nothing is written then).

    """
    doc = params_document(model_name, params, effects, extra)
    text = ''.join(f'# {line}\n' for line in (header or '').splitlines())
    text += yaml.dump(doc, Dumper=_ParamDumper, sort_keys=False, default_flow_style=None,
                      width=99)
    with atomic_write(path) as fh:
        fh.write(text)
