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
The parameter tables of ``docs/force_node.md`` against a live node's descriptors.

A real ``ForceNode`` (and a ``ManagedForceNode`` for its own settings) is created in-process;
its declared parameters and their descriptors (``describe_parameters``) are compared with the
tables *Node settings*, *Model namespaces* (``three_phase.*``; ``layered.*`` is a list of field
names), *Effects* and the managed node's settings: every documented name is declared, every
declared name is documented, the documented ranges are the descriptors' ranges and
"(read-only)" marks exactly the read-only ones.
"""

import fnmatch
import math
import pathlib
import re
import uuid

import pytest

DOC = pathlib.Path(__file__).resolve().parents[1] / 'docs' / 'force_node.md'
#: Declared by rclpy itself, not by the node.
ROS_OWNED = {'use_sim_time', 'start_type_description_service'}
NO_RANGE = {'-', 'finite', 'non-zero'}


def _number(text):
    text = text.strip().replace('−', '-')
    if text in ('pi', '-pi'):
        return math.copysign(math.pi, -1.0 if text.startswith('-') else 1.0)
    return float(text)


def _range(text):
    """Return (lo, hi) of ``[lo, hi]``, None for no numeric range ('-', an enumeration, ...)."""
    m = re.fullmatch(r'\[([^,\]]+),\s*([^\]]+)\]', text.strip())
    return (_number(m.group(1)), _number(m.group(2))) if m else None


def _tables(text):
    """Yield (header cells, rows of cells) of every markdown table."""
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        if lines[i].startswith('|') and i + 1 < len(lines) and lines[i + 1].startswith('|---'):
            cells = [c.strip() for c in lines[i].strip('|').split('|')]
            rows, i = [], i + 2
            while i < len(lines) and lines[i].startswith('|'):
                rows.append([c.strip() for c in lines[i].strip('|').split('|')])
                i += 1
            yield cells, rows
        else:
            i += 1


def _section(text, heading):
    start = text.index(heading)
    end = text.find('\n## ', start + len(heading))
    return text[start:end if end >= 0 else len(text)]


def documented():
    """
    Return ``(plain, managed, layered_patterns)`` from the doc.

    ``plain`` / ``managed``: name -> {'range': (lo, hi) or None, 'read_only': bool or None}.
    """
    text = DOC.read_text()
    plain, managed = {}, {}
    params = _section(text, '\n## Parameters')
    for header, rows in _tables(params):
        if header[:1] == ['name'] and 'range' in header:
            col = header.index('range')
            desc = header.index('description') if 'description' in header else None
            for row in rows:
                name = row[0].strip('`')
                assert name not in plain, f'{name} documented twice'
                plain[name] = {'range': _range(row[col]), 'raw': row[col],
                               'read_only': None if desc is None else '(read-only)' in row[desc]}
        elif header[:1] == ['effect']:
            for row in rows:
                effect = row[0].strip('`')
                assert f'effects.{effect}.enabled' not in plain
                plain[f'effects.{effect}.enabled'] = {'range': None, 'raw': '-',
                                                      'read_only': None}
                found = re.findall(r'`(\w+)` \(([^()\[]*?), (\[[^\]]*\]), ([^)]*)\)', row[1])
                assert found, f'effect row {effect}: no parameters parsed'
                for pname, _unit, rng, _default in found:
                    plain[f'effects.{effect}.{pname}'] = {'range': _range(rng), 'raw': rng,
                                                          'read_only': None}
    layered = re.search(r'`layered\.\*`: every field of `LayeredParams` \((.*?)\)', params,
                        re.S)
    assert layered, 'the layered.* field list'
    patterns = re.findall(r'`([\w*]+)`', layered.group(1))
    managed_at = text.index('Settings of the managed node only')
    for header, rows in _tables(text[managed_at:text.index('\n## ', managed_at)]):
        col = header.index('range')
        for row in rows:
            managed[row[0].strip('`')] = {'range': _range(row[col]), 'raw': row[col],
                                          'read_only': '(read-only)' in row[-1]}
        break
    assert plain and managed and patterns
    return plain, managed, patterns


def live(node_class):
    """Return name -> {'range': (lo, hi) or None, 'read_only': bool} of a live node."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    try:
        node = node_class(context=ctx,
                          cli_args=['--ros-args', '-r', '__ns:=/d' + uuid.uuid4().hex[:10]])
        try:
            names = sorted(node._parameters)
            out = {}
            for name, d in zip(names, node.describe_parameters(names)):
                assert not d.integer_range, f'{name}: integer_range is not documented'
                rng = d.floating_point_range
                out[name] = {'range': (rng[0].from_value, rng[0].to_value) if rng else None,
                             'read_only': bool(d.read_only)}
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    return out


def _same_range(a, b):
    if a is None or b is None:
        return a is b
    return all(math.isclose(x, y, rel_tol=1e-9, abs_tol=1e-300) for x, y in zip(a, b))


def _compare(doc, declared, ignore=()):
    problems = []
    for name in sorted(set(doc) - set(declared)):
        problems.append(f'{name}: documented, not declared')
    for name in sorted(set(declared) - set(doc) - ROS_OWNED - set(ignore)):
        problems.append(f'{name}: declared, not documented')
    for name in sorted(set(doc) & set(declared)):
        d, n = doc[name], declared[name]
        if not _same_range(d['range'], n['range']):
            problems.append(f'{name}: range {d["raw"]} in the doc, {n["range"]} live')
        if d['read_only'] is not None and d['read_only'] != n['read_only']:
            problems.append(f'{name}: read_only {n["read_only"]} live, the doc says '
                            f'{d["read_only"]}')
    return problems


@pytest.fixture(scope='module')
def docs():
    return documented()


def test_the_doc_tables_parse(docs):
    plain, managed, patterns = docs
    assert plain['rate_hz']['range'] == (1.0, 20000.0) and plain['rate_hz']['read_only']
    assert plain['three_phase.K1']['range'] == (0.0, 1e9)
    assert plain['effects.tissue_motion.phi']['range'] == (-math.pi, math.pi)
    assert plain['frame_id']['range'] is None and 'activation_ramp' in managed
    assert 'tool_*' in patterns and 'layer_mu' in patterns


def test_force_node_parameters_equal_the_doc_tables(docs):
    """Names, ranges and read-only of every declared parameter as in docs/force_node.md."""
    from tissue_force_ros.nodes.force_node import ForceNode

    plain, _, patterns = docs
    declared = live(ForceNode)
    layered = {n for n in declared if n.startswith('layered.')}
    undocumented = [n for n in sorted(layered)
                    if not any(fnmatch.fnmatchcase(n[len('layered.'):], p) for p in patterns)]
    problems = _compare(plain, declared, ignore=layered)
    problems += [f'{n}: declared, not in the layered.* field list' for n in undocumented]
    assert not problems, '\n'.join(problems)


def test_managed_node_settings_equal_the_doc_table(docs):
    """The managed node declares the plain node's parameters plus exactly its own table."""
    from tissue_force_ros.nodes.managed_force_node import ManagedForceNode

    plain, managed, _ = docs
    declared = live(ManagedForceNode)
    own = {n: v for n, v in declared.items()
           if n not in plain and not n.startswith('layered.')}
    problems = _compare(managed, own)
    assert not problems, '\n'.join(problems)
