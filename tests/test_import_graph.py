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
The package's import graph: no circle, and a physics core without ROS.

Every module of ``tissue_force_ros`` is parsed (``ast``, nothing is imported) and each of
its imports resolved to the package's module it names (relative imports included;
``from .pkg import name`` is the submodule ``pkg.name`` when there is one, else ``pkg``
itself). An import inside a function (or a method, or under ``if``/``try``) is recorded as
*deferred*, one at the top of the module as *module-level*; both are edges of the one graph
the circle search walks. A deferred import that closes a circle only postpones the failure
to the first call: the two modules still need each other, so it is a circle in design and
fails like any other. The message names every module of the circle and marks the deferred
edges, which are usually where it can be cut.

A parent package is not an edge of its submodules (``a.b`` does not import ``a`` here,
although Python runs ``a/__init__.py`` first): only what a file says it imports counts.

:data:`KNOWN_CYCLES` lists circles that run through files others are changing; each has its
reason, and goes when its circle does (the test fails on a listed circle that is gone).
"""

import ast
import pathlib

import pytest

PACKAGE = 'tissue_force_ros'
ROOT = pathlib.Path(__file__).resolve().parent.parent / PACKAGE

#: the physics core and the identification, the mismatch watch's core, the worker jobs and the
#: proof cases: usable and testable without a ROS graph (N1)
ROS_FREE = ('tissue_force_ros.model', 'tissue_force_ros.identify', 'tissue_force_ros.watch',
            'tissue_force_ros.jobs', 'tissue_force_ros.cases')
#: top-level names a ROS-free module must not import, besides any message package
#: (``*_msgs``, ``*_srvs``, ``*_interfaces``)
ROS_NAMES = ('rclpy', 'rosbag2_py', 'rosidl_runtime_py', 'rosidl_parser', 'launch', 'launch_ros',
             'ament_index_python', 'rcl_interfaces', 'message_filters', 'tf2_ros')
ROS_SUFFIXES = ('_msgs', '_srvs', '_interfaces')


def is_ros(module):
    """Return whether the dotted ``module`` is part of ROS (a ROS package or a message one)."""
    top = module.split('.')[0]
    return top in ROS_NAMES or top.endswith(ROS_SUFFIXES)


#: circles (as sorted tuples of their modules) left for now, each with the reason
KNOWN_CYCLES = {}


def module_name(path):
    """Return the dotted name of the package file ``path``."""
    rel = path.relative_to(ROOT.parent).with_suffix('')
    parts = list(rel.parts)
    if parts[-1] == '__init__':
        parts.pop()
    return '.'.join(parts)


def modules():
    """Return {dotted name: path} of every module of the package."""
    return {module_name(p): p for p in sorted(ROOT.rglob('*.py'))
            if '__pycache__' not in p.parts}


def _base_of(name, path, level, module):
    """Return the absolute module of ``from <level dots><module> import ...`` in ``name``."""
    if level == 0:
        return module or ''
    package = name if path.name == '__init__.py' else name.rpartition('.')[0]
    parts = package.split('.')
    if level > 1:
        parts = parts[:len(parts) - (level - 1)]
    base = '.'.join(parts)
    return f'{base}.{module}' if module else base


def imports_of(name, path, known):
    """
    Return [(imported module, line, deferred)] of the module ``name`` at ``path``.

    ``imported module`` is a dotted name, the package's module when it is one of ``known``
    (``from .a import b`` is ``a.b`` when that module exists), else the name as written;
    ``deferred`` is True for an import that is not a statement of the module's top level.
    """
    tree = ast.parse(path.read_text(encoding='utf-8'), filename=str(path))
    top = {id(node) for node in tree.body}
    out = []
    for node in ast.walk(tree):
        deferred = id(node) not in top
        if isinstance(node, ast.Import):
            out.extend((alias.name, node.lineno, deferred) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = _base_of(name, path, node.level, node.module)
            for alias in node.names:
                sub = f'{base}.{alias.name}'
                out.append((sub if sub in known else base, node.lineno, deferred))
    return out


def graph():
    """Return {module: {imported package module: (line, deferred)}} over the package."""
    mods = modules()
    edges = {}
    for name, path in mods.items():
        own = edges.setdefault(name, {})
        for target, line, deferred in imports_of(name, path, mods):
            if target not in mods or target == name:
                continue
            # module-level wins over deferred when both import the same module
            if target not in own or (own[target][1] and not deferred):
                own[target] = (line, deferred)
    return edges


def strongly_connected(edges):
    """Return the strongly connected components of more than one module (Tarjan), sorted."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(tuple(sorted(comp)))
    for v in sorted(edges):
        if v not in index:
            visit(v)
    return sorted(out)


def a_circle(edges, comp):
    """Return one circle through the component ``comp``: [m0, m1, ..., m0] (breadth-first)."""
    inside = set(comp)
    start = comp[0]
    prev = {start: None}
    queue = [start]
    while queue:
        v = queue.pop(0)
        for w in sorted(edges[v]):
            if w == start:
                path = [v]
                while prev[path[-1]] is not None:
                    path.append(prev[path[-1]])
                return [start] + path[::-1][1:] + [start] if len(path) > 1 else [start, v, start]
            if w in inside and w not in prev:
                prev[w] = v
                queue.append(w)
    return list(comp)


def describe(edges, circle):
    """Return the circle in words: each edge with its line and (deferred) mark."""
    steps = []
    for a, b in zip(circle, circle[1:]):
        line, deferred = edges[a][b]
        steps.append(f'{a} -> {b} (line {line}{", deferred" if deferred else ""})')
    return '; '.join(steps)


def test_the_graph_sees_the_package():
    edges = graph()
    assert 'tissue_force_ros.diagnose.engine' in edges
    assert 'tissue_force_ros.model.kernels' in edges['tissue_force_ros.model.three_phase']
    # a relative import of a submodule by name resolves to that submodule
    assert 'tissue_force_ros.diagnose.candidates' in edges['tissue_force_ros.diagnose.engine']


def test_a_deferred_import_is_an_edge_and_a_circle_is_named(tmp_path):
    a, b = tmp_path / 'a.py', tmp_path / 'b.py'
    a.write_text('from b import f\n')
    b.write_text('def g():\n    import a\n')
    known = {'a': a, 'b': b}
    assert imports_of('a', a, known) == [('b', 1, False)]
    assert imports_of('b', b, known) == [('a', 2, True)]
    edges = {'a': {'b': (1, False)}, 'b': {'a': (2, True)}, 'c': {'a': (1, False)}}
    comps = strongly_connected(edges)
    assert comps == [('a', 'b')]
    assert describe(edges, a_circle(edges, comps[0])) == \
        'a -> b (line 1); b -> a (line 2, deferred)'


def test_no_import_circle():
    edges = graph()
    found = strongly_connected(edges)
    new = [c for c in found if c not in KNOWN_CYCLES]
    lines = [f'{" <-> ".join(c)}: {describe(edges, a_circle(edges, c))}' for c in new]
    assert not new, 'import circle(s) in the package:\n' + '\n'.join(lines)
    gone = [c for c in KNOWN_CYCLES if c not in found]
    assert not gone, f'listed as known but no longer a circle (remove from KNOWN_CYCLES): {gone}'


@pytest.mark.parametrize('name', sorted(n for n in modules() if n.startswith(ROS_FREE)))
def test_the_physics_core_imports_no_ros(name):
    mods = modules()
    ros = [(target, line) for target, line, _ in imports_of(name, mods[name], mods)
           if is_ros(target)]
    assert not ros, f'{name} imports ROS: {ros}'


def test_ros_imports_are_recognised():
    assert is_ros('rclpy.node') and is_ros('geometry_msgs.msg') and is_ros('std_srvs.srv')
    assert not is_ros('numpy') and not is_ros('tissue_force_ros.model')
    # the nodes do import ROS: the check sees it
    mods = modules()
    name = 'tissue_force_ros.nodes.identify_node'
    assert any(is_ros(t) for t, _, _ in imports_of(name, mods[name], mods))


def test_the_physics_core_reaches_no_ros_through_the_package():
    """What the ROS-free modules import of the package (transitively) imports no ROS either."""
    mods = modules()
    edges = graph()
    seen, todo = set(), [n for n in mods if n.startswith(ROS_FREE)]
    while todo:
        v = todo.pop()
        if v not in seen:
            seen.add(v)
            todo.extend(edges[v])
    ros = {n: sorted({t for t, _, _ in imports_of(n, mods[n], mods) if is_ros(t)})
           for n in sorted(seen)}
    assert not {n: r for n, r in ros.items() if r}
