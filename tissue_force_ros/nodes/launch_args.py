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
What the launch files (``launch/*.launch.py``) do with their string arguments, in plain Python.

``launch`` and ``launch_ros`` are not on PyPI, so the launch files keep their own logic small and
call these functions, which are tested without them (``tests/test_launch_files.py``). Only the
standard library and PyYAML are imported: a launch process on a system ROS install has both.
"""

import os
import tempfile

import yaml

#: The wildcard key of a ROS 2 parameter file: every node that loads the file, in any namespace.
WILDCARD = '/**'
#: Key of the ROS parameters inside a node's section of a parameter file.
ROS_PARAMETERS = 'ros__parameters'


def parse_remappings(text):
    """
    Return the remapping rules of a launch argument as ``[(from, to), ...]``.

    :param text: rules ``FROM:=TO`` separated by spaces, commas or semicolons, e.g.
        ``'tool/pose:=/dvrk/PSM1/tip_pose tool/twist:=/dvrk/PSM1/tip_twist'``; empty: none.
    :raises: ValueError naming a rule without ``:=`` or with an empty side.
    """
    rules = []
    for rule in str(text or '').replace(',', ' ').replace(';', ' ').split():
        src, sep, dst = rule.partition(':=')
        if not sep or not src or not dst or ':=' in dst:
            raise ValueError(f'remapping {rule!r} is not of the form FROM:=TO '
                             "(e.g. 'tool/pose:=/robot/tip_pose')")
        rules.append((src, dst))
    return rules


def normalize_namespace(text):
    """Return ``'/psm1'`` for ``'psm1'`` or ``'/psm1/'``, and ``''`` for the root namespace."""
    name = str(text or '').strip().strip('/')
    return '/' + name if name else ''


def as_bool(text):
    """Return the boolean of a launch argument (``true``/``false``, ``1``/``0``, yes/no)."""
    value = str(text).strip().lower()
    if value in ('true', '1', 'yes', 'on'):
        return True
    if value in ('false', '0', 'no', 'off', ''):
        return False
    raise ValueError(f'{text!r} is not a boolean (true or false)')


def params_for_namespace(path, namespace, node_name='force_node', folder=None):
    """
    Return a parameter file that applies to node ``node_name`` in ``namespace``.

    A file keyed ``/**`` (any node) or with the node's full name (``/psm1/force_node``) is
    returned as it is. A file keyed with the bare node name (``force_node:``, as ``tissue-force
    identify`` wrote before its files were keyed ``/**``) names the node in the root namespace
    only: for another namespace, a copy keyed ``/**`` is written (in ``folder``, default a new
    temporary folder) and its path returned. Other files are returned unchanged.

    :param path: parameter file; ``''`` returns ``''`` (no file).
    :param namespace: namespace of the node (``''`` or ``'/'``: the root).
    :raises: ValueError when the file is not a mapping of node sections.
    """
    if not path:
        return ''
    with open(path, encoding='utf-8') as fh:
        doc = yaml.safe_load(fh)
    if not isinstance(doc, dict):
        raise ValueError(f'{path}: not a ROS 2 parameter file (a mapping of node sections)')
    ns = normalize_namespace(namespace)
    full = f'{ns}/{node_name}'
    keys = {str(k) for k in doc}
    if WILDCARD in keys or full in keys or (not ns and f'/{node_name}' in keys):
        return path
    if node_name not in keys or not ns:
        return path
    section = doc[node_name]
    if not isinstance(section, dict) or ROS_PARAMETERS not in section:
        raise ValueError(f'{path}: section {node_name}: has no {ROS_PARAMETERS}')
    folder = folder or tempfile.mkdtemp(prefix='tissue_force_launch_')
    out = os.path.join(folder, f'{ns.strip("/").replace("/", "_")}_{os.path.basename(path)}')
    with open(out, 'w', encoding='utf-8') as fh:
        fh.write(f'# {path}, keyed {WILDCARD} for {full} (it was keyed {node_name}:, which '
                 'names the node in the root namespace only)\n')
        yaml.safe_dump({WILDCARD: section}, fh, sort_keys=False)
    return out
