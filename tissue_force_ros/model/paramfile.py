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

The file form is ``force_node: ros__parameters: {model, three_phase|layered, effects}``;
a bare mapping with the same keys, or a preset name, is accepted too. Values are SI floats, so
the force node loads the file unchanged with ``--ros-args --params-file P.yaml``.
"""

import math
import os

import yaml

from .effects import Effects
from .presets import load_preset, preset_names

NODE_NAME = 'force_node'


def model_class(model_name):
    """Return the model class for ``'three_phase'`` or ``'layered'``."""
    if model_name == 'three_phase':
        from .three_phase import ThreePhaseModel
        return ThreePhaseModel
    if model_name == 'layered':
        from .layered import LayeredModel
        return LayeredModel
    raise ValueError(f"unknown model {model_name!r}; use 'three_phase' or 'layered'")


def parse_params(mapping, source='<mapping>'):
    """
    Return ``(model_name, params, effects, extra)`` from a parameter mapping.

    ``mapping`` is the ``ros__parameters`` dict (or the whole file dict). ``extra`` holds the
    keys that are not model parameters (fit statistics, uncertainties, node settings).

    :raises ValueError: on a missing model namespace or an unknown key.
    """
    if not isinstance(mapping, dict):
        raise ValueError(f'{source}: expected a mapping of parameters')
    for key in (NODE_NAME, '/' + NODE_NAME, '/**'):
        if key in mapping and isinstance(mapping[key], dict):
            mapping = mapping[key]
            break
    mapping = mapping.get('ros__parameters', mapping)
    if 'preset' in mapping and not any(k in mapping for k in ('three_phase', 'layered')):
        model_name, params = load_preset(mapping['preset'])
        effects = Effects(mapping.get('effects') or {})
        return model_name, params, effects, {k: v for k, v in mapping.items()
                                             if k not in ('effects',)}
    model_name = mapping.get('model', 'three_phase' if 'three_phase' in mapping else 'layered')
    if model_name not in mapping:
        raise ValueError(f'{source}: model is {model_name!r} but there is no '
                         f'{model_name!r} namespace')
    params = model_class(model_name).params_class.from_dict(dict(mapping[model_name]))
    effects = Effects(mapping.get('effects') or {})
    extra = {k: v for k, v in mapping.items() if k not in ('model', model_name, 'effects')}
    return model_name, params, effects, extra


def load_params(path_or_preset):
    """Return ``(model_name, params, effects, extra)`` from a YAML file or a preset name."""
    if not os.path.exists(path_or_preset) and path_or_preset in preset_names():
        model_name, params = load_preset(path_or_preset)
        return model_name, params, Effects(), {'preset': path_or_preset}
    try:
        with open(path_or_preset) as fh:
            data = yaml.safe_load(fh)
    except FileNotFoundError:
        raise ValueError(f'{path_or_preset}: no such file and no preset of that name '
                         f'(presets: {", ".join(preset_names())})') from None
    except yaml.YAMLError as exc:
        raise ValueError(f'{path_or_preset}: not valid YAML: {exc}') from None
    return parse_params(data or {}, path_or_preset)


def _ros_value(v):
    """Return ``v`` as a ROS 2 parameter value: floats stay floats, lists homogeneous."""
    if isinstance(v, bool) or isinstance(v, str):
        return v
    if isinstance(v, dict):
        return {k: _ros_value(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        if all(isinstance(x, str) for x in v):
            return list(v)
        return [float(x) for x in v]
    if isinstance(v, int):
        return v
    v = float(v)
    if not math.isfinite(v):
        raise ValueError(f'cannot write non-finite parameter value {v}')
    return v


def params_document(model_name, params, effects=None, extra=None):
    """Return the parameter-file mapping ``{force_node: {ros__parameters: ...}}``."""
    body = {'model': model_name, model_name: _ros_value(params.to_dict())}
    effects = effects if isinstance(effects, Effects) else Effects(effects)
    if len(effects):
        body['effects'] = _ros_value(effects.to_dict())
    for k, v in (extra or {}).items():
        body[k] = _ros_value(v)
    return {NODE_NAME: {'ros__parameters': body}}


def write_params(path, model_name, params, effects=None, extra=None, header=None):
    """Write a ROS 2 parameter file the force node loads unchanged."""
    doc = params_document(model_name, params, effects, extra)
    with open(path, 'w') as fh:
        if header:
            for line in header.splitlines():
                fh.write(f'# {line}\n')
        yaml.safe_dump(doc, fh, sort_keys=False, default_flow_style=None, width=99)
