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
Full ``ros2msg`` schema text of any message type, from the ``.msg`` files installed with it.

rosbag2 and Foxglove want a message's definition followed by that of every type it uses, each
after a line of 80 ``=`` and ``MSG: pkg/Type`` (:mod:`.msgdefs`). :func:`definition` builds it
from ``share/<pkg>/msg/<Type>.msg`` under the ament prefixes (``AMENT_PREFIX_PATH`` and the
running Python's prefix: the venv), from this checkout's ``msg_specs/`` for
``tissue_force_msgs``, and takes the texts of :mod:`.msgdefs` verbatim for the types it holds
(so the stamped geometry types match a real recording byte for byte). No rclpy import.
"""

import functools
import os
from pathlib import Path
import sys

from .msgdefs import DEFINITIONS, SEPARATOR

#: primitive field types of ``.msg`` files (no definition of their own)
PRIMITIVES = frozenset((
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string', 'wstring'))

#: this checkout's interface package (``msg_specs/`` is ``tissue_force_msgs``)
_MSG_SPECS = Path(__file__).resolve().parents[2] / 'msg_specs'


def _known_texts():
    """Return ``{'pkg/Type': text}`` of the types whose text :mod:`.msgdefs` holds."""
    from . import msgdefs as d
    return {'std_msgs/Header': d._HEADER, 'builtin_interfaces/Time': d._TIME,
            'geometry_msgs/Vector3': d._VECTOR3, 'geometry_msgs/Point': d._POINT,
            'geometry_msgs/Quaternion': d._QUATERNION, 'geometry_msgs/Pose': d._POSE,
            'geometry_msgs/Twist': d._TWIST, 'geometry_msgs/Wrench': d._WRENCH,
            'geometry_msgs/PoseStamped': d._POSE_STAMPED,
            'geometry_msgs/TwistStamped': d._TWIST_STAMPED,
            'geometry_msgs/WrenchStamped': d._WRENCH_STAMPED}


def _roots():
    roots = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    roots.append(sys.prefix)
    return roots


@functools.lru_cache(maxsize=64)
def msg_text(name: str) -> str:
    """
    Return the ``.msg`` text of ``pkg/Type`` (or ``pkg/msg/Type``).

    Parameters
    ----------
    name : str
        ``pkg/Type`` or ``pkg/msg/Type``.

    Returns
    -------
    str
        The ``.msg`` text.

    Raises
    ------
    LookupError
        When no installed or checked-out ``.msg`` file holds it.

    """
    pkg, _, typ = name.replace('/msg/', '/').partition('/')
    known = _known_texts().get(f'{pkg}/{typ}')
    if known is not None:
        return known
    candidates = [Path(r) / 'share' / pkg / 'msg' / f'{typ}.msg' for r in _roots()]
    if pkg == 'tissue_force_msgs':
        candidates.insert(0, _MSG_SPECS / 'msg' / f'{typ}.msg')
    for path in candidates:
        if path.is_file():
            return path.read_text(encoding='utf-8')
    raise LookupError(f'no .msg file for {pkg}/{typ} (looked in share/{pkg}/msg/ under '
                      f'{", ".join(_roots())})')


def field_types(text: str, pkg: str) -> list:
    """
    Return the non-primitive field types of a ``.msg`` text as ``pkg/Type``, in order.

    Parameters
    ----------
    text : str
        The ``.msg`` text.
    pkg : str
        Its package, for types named without one.

    Returns
    -------
    list of str
        ``pkg/Type`` of each non-primitive field type.

    """
    out = []
    for line in text.splitlines():
        line = line.split('#', 1)[0].strip()
        if not line:
            continue
        tokens = line.split()
        if len(tokens) < 2 or '=' in tokens[1]:
            continue                                        # a constant (NAME=value)
        typ = tokens[0].split('[', 1)[0].split('<=', 1)[0]
        if typ in PRIMITIVES:
            continue
        if typ == 'Header':
            typ = 'std_msgs/Header'
        elif '/' not in typ:
            typ = f'{pkg}/{typ}'
        out.append(typ.replace('/msg/', '/'))
    return out


@functools.lru_cache(maxsize=64)
def definition(type_name: str) -> str:
    """
    Return the full schema text of ``type_name`` (``pkg/msg/Type``).

    Its ``.msg`` text, then each type it depends on (depth first, once each) after the ``MSG:``
    separator.

    Parameters
    ----------
    type_name : str
        ``pkg/msg/Type``.

    Returns
    -------
    str
        The schema text (``ros2msg``, dependencies concatenated).

    Raises
    ------
    LookupError
        When a ``.msg`` file of the type or of a dependency is missing.

    """
    if type_name in DEFINITIONS:
        return DEFINITIONS[type_name]
    top = type_name.replace('/msg/', '/')
    order = []

    def visit(name):
        pkg = name.split('/', 1)[0]
        for dep in field_types(msg_text(name), pkg):
            if dep not in order and dep != top:
                order.append(dep)
                visit(dep)

    visit(top)
    parts = [msg_text(top)]
    parts += [f'{SEPARATOR}\nMSG: {name}\n{msg_text(name)}' for name in order]
    return '\n'.join(parts)


__all__ = ['PRIMITIVES', 'definition', 'field_types', 'msg_text']
