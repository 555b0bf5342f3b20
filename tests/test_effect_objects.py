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
Effects as objects (issue 24, item 2): no effect name is tested outside its own class.

What is special about each built-in effect lives in its class: the model side in
``model/effects.py`` (:class:`~tissue_force_ros.model.effects.Effect` and its nine
subclasses), the diagnosis side in ``diagnose/candidates.py`` (one ``Candidate`` subclass per
effect). Every other module asks the object (``effect_object(name).side``,
``candidate(name).starts(...)``). The scan (:func:`name_tests`) parses every module of the
package with :mod:`ast` and reports each string constant equal to a built-in effect name that
is compared (``==``, ``!=``, ``in``, ``not in``, ``is``), an element of a tuple, list or set
literal (``name in ('a', 'b')``, or a table of names such as ``DEPTH_SIDE = (...)``), or a dict
key; in the two defining modules such a use must sit inside a class body.

:data:`DATA` lists the modules whose dict keys and tuples of names are data, not knowledge of
an effect: the proof cases (their hidden effects and expected findings) and the presets (an
effect set's values). :data:`KNOWN` lists the name tests left in files others are changing,
with their count and reason; the test fails when one is added there, or when one goes (then
shrink the count).
"""

import ast
import pathlib

import pytest

from tissue_force_ros.diagnose.candidates import builtin_candidates, Candidate, candidate
from tissue_force_ros.model import EFFECT_NAMES
from tissue_force_ros.model.effects import (BUILTIN_EFFECTS, DEPTH_SIDE, Effect, effect_object,
                                            EffectSpec, FORCE_SIDE, ParamSpec, register_effect,
                                            TIME_SIDE, unregister_effect, UserEffect)

ROOT = pathlib.Path(__file__).resolve().parent.parent / 'tissue_force_ros'
#: the modules that define the effect classes (a name use must be inside a class there)
DEFINING = ('model/effects.py', 'diagnose/candidates.py')
#: modules whose effect-name dict keys and tuples are data (cases, presets), not tests
DATA = ('cases/concealed.py', 'model/presets.py')
#: name tests left in files others change: module -> (count, why)
KNOWN = {}


def _parents(tree):
    parent = {}
    for node in ast.walk(tree):
        for child in ast.iter_child_nodes(node):
            parent[child] = node
    return parent


def _in_class(node, parent):
    while node in parent:
        node = parent[node]
        if isinstance(node, ast.ClassDef):
            return True
    return False


def _is_name(node, names):
    return isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in names


def name_tests(source, names=EFFECT_NAMES, data=False):
    """
    Return ``[(line, kind, constant node)]`` of the effect-name tests in ``source``.

    ``kind`` is ``'compare'``, ``'collection'`` or ``'dict key'``; with ``data`` only the
    comparisons count (the module's tuples and dict keys are data).
    """
    tree = ast.parse(source)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Compare):
            for operand in [node.left] + list(node.comparators):
                if _is_name(operand, names):
                    found.append((operand.lineno, 'compare', operand))
                if isinstance(operand, (ast.Tuple, ast.List, ast.Set)):
                    found += [(e.lineno, 'compare', e) for e in operand.elts
                              if _is_name(e, names)]
        elif data:
            continue
        elif isinstance(node, (ast.Tuple, ast.List, ast.Set)):
            found += [(e.lineno, 'collection', e) for e in node.elts if _is_name(e, names)]
        elif isinstance(node, ast.Dict):
            found += [(k.lineno, 'dict key', k) for k in node.keys
                      if k is not None and _is_name(k, names)]
    # a constant both in a compared tuple and a tuple: once
    seen, out = set(), []
    for line, kind, const in sorted(found, key=lambda item: (item[0], item[1] != 'compare')):
        if id(const) not in seen:
            seen.add(id(const))
            out.append((line, kind, const))
    return out


def violations(path, rel):
    """Return the effect-name tests of the module at ``path`` (``rel`` below the package)."""
    source = path.read_text()
    found = name_tests(source, data=rel in DATA)
    if rel in DEFINING:   # there, only the uses outside every class body
        tree = ast.parse(source)
        parent = _parents(tree)
        consts = {(n.lineno, n.col_offset): n for n in ast.walk(tree)
                  if isinstance(n, ast.Constant)}
        found = [(line, kind, c) for line, kind, c in found
                 if not _in_class(consts[(c.lineno, c.col_offset)], parent)]
    return [(line, kind) for line, kind, _ in found]


def test_the_scan_finds_planted_name_tests():
    planted = '\n'.join([
        "if name == 'tool_compliance':",
        '    pass',
        "DEPTH = ('contact_offset', 'tissue_motion')",
        "SEP = {'shaft_friction': 'holds'}",
        "ok = 'sensor_delay' in effects",
        "x = n in ['slow_relaxation']",
        "fine = effects['sensor_delay']",          # reading a value is not a test
        "other = name == 'stiffness'",
    ])
    kinds = [(line, kind) for line, kind, _ in name_tests(planted)]
    assert kinds == [(1, 'compare'), (3, 'collection'), (3, 'collection'), (4, 'dict key'),
                     (5, 'compare'), (6, 'compare')]
    assert [k for _, k, _ in name_tests(planted, data=True)] == ['compare'] * 3


def test_the_scan_fails_on_a_name_test_planted_in_a_package_module(tmp_path):
    rel = 'diagnose/backend.py'
    src = (ROOT / rel).read_text() + "\n\nDEPTH_SIDE = ('contact_offset', 'tool_compliance')\n"
    planted = tmp_path / 'backend.py'
    planted.write_text(src)
    assert len(violations(planted, rel)) == 2
    # in a defining module, outside a class body, it counts too
    rel = 'diagnose/candidates.py'
    planted.write_text((ROOT / rel).read_text() + "\n\nif 'tissue_motion' == x:\n    pass\n")
    assert len(violations(planted, rel)) == 1


def test_no_effect_name_is_tested_outside_its_class():
    problems, counts = [], {}
    for path in sorted(ROOT.rglob('*.py')):
        rel = path.relative_to(ROOT).as_posix()
        found = violations(path, rel)
        if rel in KNOWN:
            counts[rel] = len(found)
            continue
        problems += [f'{rel}:{line}: effect name as {kind}' for line, kind in found]
    assert not problems, ('ask the effect object (model.effects.effect_object, '
                          'diagnose.candidates.candidate) instead:\n' + '\n'.join(problems))
    assert counts == {rel: n for rel, (n, _) in KNOWN.items()}


def test_each_builtin_effect_is_one_object_of_its_own_class():
    assert tuple(e.name for e in BUILTIN_EFFECTS) == EFFECT_NAMES
    assert len({type(e) for e in BUILTIN_EFFECTS}) == 9
    for e in BUILTIN_EFFECTS:
        assert isinstance(e, Effect) and type(e) is not Effect
        assert effect_object(e.name) is e
        assert candidate(e.name).effect is e and type(candidate(e.name)) is not Candidate
        assert e.side in (FORCE_SIDE, DEPTH_SIDE, TIME_SIDE)
        assert e.separate
    assert [c.effect for c in builtin_candidates()] == list(BUILTIN_EFFECTS)
    with pytest.raises(ValueError, match='unknown effect'):
        effect_object('warp_drive')


def test_what_the_objects_say_is_what_the_tables_said():
    """The tables the objects replaced (DEPTH_SIDE, TIME_SIDE, REMAPS, DROP_MOVERS, ...)."""
    def named(pred):
        return {e.name for e in BUILTIN_EFFECTS if pred(e)}
    assert named(lambda e: e.side == DEPTH_SIDE) == {'contact_offset', 'tissue_motion',
                                                     'tool_compliance'}
    assert named(lambda e: e.side == TIME_SIDE) == {'sensor_delay'}
    assert named(lambda e: e.static_remap) == {'contact_offset', 'tool_compliance'}
    assert named(lambda e: e.moves_fracture) == {'contact_offset', 'tissue_motion',
                                                 'tool_compliance', 'sensor_delay'}
    from tissue_force_ros.identify.three_phase_fit import DROP_MOVERS
    assert set(DROP_MOVERS) == named(lambda e: e.moves_fracture)
    assert {e.name: e.strength_params for e in BUILTIN_EFFECTS}['tool_compliance'] == ('k_t',)
    assert effect_object('shaft_friction').strength_params == ('c_f', 'b_f')
    from tissue_force_ros.diagnose import layered
    assert layered.SURFACE_STEPS == (('tool_compliance', 'k_t'), ('contact_offset', 'x0'))
    assert layered.PEAK_STEPS == (('secondary_fracture', 'x2'),)
    assert layered.PROFILED == (('tool_compliance', 'k_t'),)


def test_a_user_effect_is_an_effect_like_the_nine():
    spec = EffectSpec('obj_drag', (ParamSpec('k', 10.0, 0.0, 1e3, 'N/m', 'drag'),),
                      ('retract',), False, 'Drag of {k:.3g} N/m.', {'k': 0.0})
    user = register_effect(spec, lambda ctx, k: -k * ctx.x, separate='retractions')
    try:
        assert isinstance(user, UserEffect) and isinstance(user, Effect)
        assert effect_object('obj_drag') is user
        assert user.side == FORCE_SIDE and not user.moves_fracture
        assert user.strength_params == ('k',)
        c = candidate('obj_drag')
        assert type(c) is Candidate and c.effect is user
        assert c.starts([], [], 0.1) == [{'k': 10.0}]
        assert c.layered_starts([], None) == [] and not c.scanned
    finally:
        unregister_effect('obj_drag')
