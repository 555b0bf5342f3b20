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
Names, types and QoS of every topic, service and action of the package, from ``topics.yaml``.

``topics.yaml`` beside this module is the only place where a topic or service name, its type or
its QoS is written down; nodes take them from here::

    from tissue_force_ros import interfaces

    entry = interfaces.topic('force_node', 'wrench')
    pub = node.create_publisher(interfaces.msg_type(entry), entry['name'],
                                interfaces.qos_profile(entry))

This module imports no rclpy at module level (rclpy is imported inside :func:`qos_profile`), so
the file can be read and checked without a ROS installation.
"""

import copy
import functools
import importlib
import os

import yaml

#: Path of the interface file shipped with the package (``package_data``).
TOPICS_FILE = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'topics.yaml')
#: Value of the file's ``schema`` key that this loader understands.
SCHEMA = 'tissue_force.interfaces/1'

_KINDS = {'topics': 'topic', 'services': 'service', 'actions': 'action'}
#: interface kind -> the middle part of its type name
_TYPE_KIND = {'topic': 'msg', 'service': 'srv', 'action': 'action'}
_DIRECTIONS = ('in', 'out')
_POLICIES = {
    'reliability': ('reliable', 'best_effort'),
    'durability': ('volatile', 'transient_local'),
    'history': ('keep_last', 'keep_all'),
}
_ENTRY_KEYS = {'name', 'type', 'direction', 'qos', 'units', 'optional', 'description'}
_REQUIRED_ENTRY_KEYS = ('name', 'type', 'direction', 'qos', 'units')


def load_topics(path=None):
    """
    Return every topic, service and action entry of the interface file, by node and key.

    Each entry is a new dict (callers may modify it) holding the file's fields ``name``,
    ``type``, ``direction``, ``qos`` (profile name), ``units``, ``optional`` (default False) and
    ``description``, plus ``node``, ``key``, ``kind`` (``'topic'``, ``'service'`` or
    ``'action'``) and the profile's ``reliability``, ``durability``, ``history`` and ``depth``.

    :param path: interface file to read; default :data:`TOPICS_FILE`.
    :return: ``{node: {key: entry}}``; keys are unique per node across all three kinds.
    :raises: ValueError if the file does not follow the schema described in its header.
    """
    return copy.deepcopy(_load(os.path.abspath(path or TOPICS_FILE))[1])


def qos_profiles(path=None):
    """
    Return the QoS profiles of the interface file.

    :param path: interface file to read; default :data:`TOPICS_FILE`.
    :return: ``{profile name: {'reliability', 'durability', 'history', 'depth', ...}}``.
    """
    return copy.deepcopy(_load(os.path.abspath(path or TOPICS_FILE))[0])


def entries(path=None):
    """
    Return all entries of the interface file as one flat list, in file order.

    :param path: interface file to read; default :data:`TOPICS_FILE`.
    :return: list of entry dicts as described in :func:`load_topics`.
    """
    return [e for node in load_topics(path).values() for e in node.values()]


def topic(node, key, path=None):
    """
    Return the entry of topic or service ``key`` of ``node``.

    :param node: node name as in the file, e.g. ``'force_node'``.
    :param key: entry key, e.g. ``'wrench'``, ``'reset'`` or ``'identify'`` (an action).
    :param path: interface file to read; default :data:`TOPICS_FILE`.
    :return: the entry dict (``name``, ``type``, ``qos``, policies, ``units``, ...).
    :raises: KeyError if the node or the key is not in the file.
    """
    nodes = load_topics(path)
    if node not in nodes:
        raise KeyError(f'no node {node!r} in the interface file (have: {sorted(nodes)})')
    if key not in nodes[node]:
        raise KeyError(f'node {node!r} has no topic or service {key!r} '
                       f'(have: {sorted(nodes[node])})')
    return nodes[node][key]


def full_name(entry, namespace='/'):
    """
    Return the fully qualified ROS name of an entry, expanding a private ``~/`` name.

    Topic names are relative (``tool/pose``) except ``/diagnostics`` and ``/clock``, so they
    resolve in the namespace the node runs in.

    :param entry: an entry dict from :func:`topic` or :func:`load_topics`.
    :param namespace: namespace the node runs in.
    :return: e.g. ``'/force_node/reset'`` for ``'~/reset'`` of ``force_node`` in ``/``,
        ``'/psm1/tool/pose'`` for ``'tool/pose'`` in ``/psm1``.
    """
    name = entry['name']
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    if name.startswith('~'):
        return f'{ns}/{entry["node"]}{name[1:]}'
    if name.startswith('/'):
        return name
    return f'{ns}/{name}'


def qos_profile(entry):
    """
    Return the rclpy ``QoSProfile`` of an entry or of a named profile.

    :param entry: an entry dict, a profile dict (``reliability`` ... ``depth``), or a profile
        name of the interface file such as ``'latched'``.
    :return: ``rclpy.qos.QoSProfile`` with reliability, durability, history and depth set.
    :raises: KeyError if a profile name is not in the interface file.
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    if isinstance(entry, str):
        profiles = qos_profiles()
        if entry not in profiles:
            raise KeyError(f'no QoS profile {entry!r} (have: {sorted(profiles)})')
        entry = profiles[entry]
    history = HistoryPolicy.KEEP_LAST if entry['history'] == 'keep_last' else \
        HistoryPolicy.KEEP_ALL
    return QoSProfile(
        history=history,
        depth=int(entry.get('depth') or 1),
        reliability=ReliabilityPolicy[entry['reliability'].upper()],
        durability=DurabilityPolicy[entry['durability'].upper()])


def msg_type(entry):
    """
    Import and return the message, service or action class of an entry.

    :param entry: an entry dict, or a type string ``'pkg/msg/Type'``, ``'pkg/srv/Type'`` or
        ``'pkg/action/Type'``.
    :return: the class, e.g. ``geometry_msgs.msg.WrenchStamped``.
    :raises: ImportError if the interface package is not installed (for ``tissue_force_msgs``:
        run ``make venv``, which builds ``msg_specs/``).
    """
    type_name = entry if isinstance(entry, str) else entry['type']
    package, kind, name = _split_type(type_name)
    try:
        module = importlib.import_module(f'{package}.{kind}')
    except ImportError as exc:
        hint = ' (built from msg_specs/ by `make venv`)' if package == 'tissue_force_msgs' else ''
        raise ImportError(f'cannot import {type_name}: {exc}{hint}') from exc
    try:
        return getattr(module, name)
    except AttributeError:
        raise ImportError(f'{package}.{kind} has no {name} (type {type_name})') from None


def _split_type(type_name):
    parts = str(type_name).split('/')
    if len(parts) != 3 or parts[1] not in ('msg', 'srv', 'action') or not all(parts):
        raise ValueError(f"type {type_name!r} is not of the form 'pkg/msg/Type', "
                         "'pkg/srv/Type' or 'pkg/action/Type'")
    return parts


@functools.lru_cache(maxsize=8)
def _load(path):
    with open(path, encoding='utf-8') as f:
        doc = yaml.safe_load(f)
    where = os.path.basename(path)
    if not isinstance(doc, dict) or doc.get('schema') != SCHEMA:
        raise ValueError(f'{where}: schema must be {SCHEMA!r}')
    profiles = doc.get('qos_profiles')
    if not isinstance(profiles, dict) or not profiles:
        raise ValueError(f'{where}: qos_profiles missing')
    for pname, prof in profiles.items():
        for policy, allowed in _POLICIES.items():
            if prof.get(policy) not in allowed:
                raise ValueError(
                    f'{where}: qos_profiles.{pname}.{policy} must be one of {allowed}')
        depth = prof.get('depth')
        if prof['history'] == 'keep_last' and (not isinstance(depth, int) or depth < 1):
            raise ValueError(f'{where}: qos_profiles.{pname}.depth must be an int >= 1')
    nodes = doc.get('nodes')
    if not isinstance(nodes, dict) or not nodes:
        raise ValueError(f'{where}: nodes missing')
    out = {}
    for node, spec in nodes.items():
        out[node] = {}
        for section, kind in _KINDS.items():
            for key, raw in (spec.get(section) or {}).items():
                at = f'{where}: nodes.{node}.{section}.{key}'
                if key in out[node]:
                    raise ValueError(f'{at}: key used twice in node {node}')
                if not isinstance(raw, dict):
                    raise ValueError(f'{at}: must be a mapping')
                missing = [k for k in _REQUIRED_ENTRY_KEYS if k not in raw]
                unknown = sorted(set(raw) - _ENTRY_KEYS)
                if missing or unknown:
                    raise ValueError(f'{at}: missing {missing}, unknown {unknown}')
                _split_type(raw['type'])
                if raw['type'].split('/')[1] != _TYPE_KIND[kind]:
                    raise ValueError(f'{at}: type {raw["type"]} does not fit a {kind}')
                if raw['direction'] not in _DIRECTIONS:
                    raise ValueError(f'{at}: direction must be one of {_DIRECTIONS}')
                if raw['qos'] not in profiles:
                    raise ValueError(f'{at}: unknown QoS profile {raw["qos"]!r}')
                units = raw['units']
                if not isinstance(units, dict) or not all(
                        isinstance(u, str) for u in units.values()):
                    raise ValueError(f'{at}: units must map field paths to unit strings')
                entry = {'node': node, 'key': key, 'kind': kind, 'optional': False,
                         'description': ''}
                entry.update(raw)
                prof = profiles[raw['qos']]
                entry.update({p: prof[p] for p in _POLICIES})
                entry['depth'] = prof.get('depth')
                out[node][key] = entry
    return profiles, out
