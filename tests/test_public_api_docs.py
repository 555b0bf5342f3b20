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
The public API of ``model/``, ``bag/``, ``identify/``, ``diagnose/`` has hints and numpydoc.

What is public is found, not listed: a top-level function or class of a module of
:data:`SUBPACKAGES` is public when its name is in a subpackage ``__init__``'s ``__all__``, or
when code outside the subpackage uses it (the rest of the package, ``tests/``, ``bench/``,
``tools/``, ``docs/*.py``, ``launch/``: ``from ..model.effects import register_effect``,
``from tissue_force_ros.bag import read_bag``, ``effects.register_effect`` on an imported
module), also through a module that re-exports it (``identify/three_phase_fit.py`` imports
``nrmsd`` from ``three_phase_base``: a use of ``three_phase_fit.nrmsd`` is one of
``three_phase_base.nrmsd``). The classes a public one derives from, and the classes a public
signature names, are public too; so are the public methods of a public class (and its
``__init__``). Helpers the subpackage uses only inside itself (``bag/mcapfmt.py``'s record
parsers, the numba kernels) are not held to it.

A public function or method must then have:

* a type hint on every parameter (``self``/``cls`` aside) and on its return;
* a docstring with a numpydoc ``Parameters`` section naming every parameter, when it takes any
  (for a class: its ``__init__``'s, in the class docstring or ``__init__``'s; for a dataclass:
  its fields, in ``Parameters`` or ``Attributes``);
* a ``Returns`` (or, for a generator, ``Yields``) section when it returns something (not for
  properties, whose docstring is the attribute's description, as numpydoc has it);
* a ``Raises`` section naming each exception it raises itself (``raise ValueError(...)`` in its
  own body; what its callees raise is not seen).

The checks read the source with :mod:`ast` rather than running ``numpydoc.validate``: they need
no new test dependency (the venv is shared and pinned by ``setup.py``'s hash in the Makefile),
import nothing of the package (so no numba compilation or ROS import), and check exactly the
rules above; ``numpydoc.validate`` would also demand what this package does not follow (a
summary of at most one line, an ``Examples`` section, no ``See Also`` omissions).
"""

import ast
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
PKG = 'tissue_force_ros'
#: the subpackages whose public API is checked
SUBPACKAGES = ('model', 'bag', 'identify', 'diagnose')
#: where uses of that API are looked for
USER_DIRS = ('tissue_force_ros', 'tests', 'bench', 'tools', 'docs', 'launch')
#: names the brief of issue 24 names as public API: the discovery must find each of them
EXPECTED = ('Model', 'Stepper', 'Simulation', 'Effects', 'register_effect', 'ThreePhaseParams',
            'LayeredParams', 'load_params', 'write_params', 'read_bag', 'load_trials', 'Trial',
            'BagWriter', 'load_preset', 'layered_preset')

_SECTION_RE = re.compile(r'^(\w[\w ]*)\n-{3,}$', re.M)


# --- what is public ---------------------------------------------------------------------------
def module_name(path):
    """Return the dotted module name of ``path`` (a file below :data:`ROOT`)."""
    parts = list(path.relative_to(ROOT).with_suffix('').parts)
    if parts[-1] == '__init__':
        parts = parts[:-1]
    return '.'.join(parts)


def subpackage_of(module):
    """Return the checked subpackage ``module`` lies in (``'model'``, ``'bag'``, ...) or None."""
    parts = module.split('.')
    if len(parts) >= 2 and parts[0] == PKG and parts[1] in SUBPACKAGES:
        return parts[1]
    return None


def is_module(dotted):
    """Return True if ``dotted`` names a module or package of this repository."""
    base = ROOT.joinpath(*dotted.split('.'))
    return base.with_suffix('.py').is_file() or (base / '__init__.py').is_file()


def absolute(path, node):
    """Return the absolute module an ``ImportFrom`` in ``path`` imports from."""
    if node.level == 0:
        return node.module or ''
    parts = module_name(path).split('.')
    if path.name != '__init__.py':
        parts = parts[:-1]
    if node.level > 1:
        parts = parts[:len(parts) - node.level + 1]
    return '.'.join(parts + ([node.module] if node.module else []))


def uses(path):
    """Yield ``(module, name)`` of every checked-subpackage name ``path`` uses from outside."""
    me = subpackage_of(module_name(path))
    tree = ast.parse(path.read_text(), str(path))
    aliases = {}   # local name -> the checked module it is bound to
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            mod = absolute(path, node)
            for a in node.names:
                full = f'{mod}.{a.name}'
                if is_module(full):
                    if subpackage_of(full) not in (None, me):
                        aliases[a.asname or a.name] = full
                elif subpackage_of(mod) not in (None, me):
                    yield mod, a.name
        elif isinstance(node, ast.Import):
            for a in node.names:
                if subpackage_of(a.name) not in (None, me):
                    aliases[a.asname or a.name] = a.name
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):
            dotted = ast.unparse(node.value)
            if isinstance(node.value, ast.Name) and dotted in aliases:
                yield aliases[dotted], node.attr
            elif subpackage_of(dotted) not in (None, me) and is_module(dotted):
                yield dotted, node.attr


def checked_modules():
    """Return ``{module: (path, ast.Module)}`` of every public module of the subpackages."""
    out = {}
    for sub in SUBPACKAGES:
        for path in sorted((ROOT / PKG / sub).rglob('*.py')):
            parts = path.relative_to(ROOT).parts
            if any(p.startswith('_') and p != '__init__.py' for p in parts):
                continue
            out[module_name(path)] = (path, ast.parse(path.read_text(), str(path)))
    return out


def annotation_names(fn):
    """Return the identifiers that the annotations of function ``fn`` name."""
    args = fn.args
    notes = [a.annotation for a in args.posonlyargs + args.args + args.kwonlyargs
             + [args.vararg, args.kwarg] if a is not None and a.annotation is not None]
    notes += [fn.returns] if fn.returns is not None else []
    names = set()
    for note in notes:
        if isinstance(note, ast.Constant) and isinstance(note.value, str):
            note = ast.parse(note.value, mode='eval')
        names |= {n.id for n in ast.walk(note) if isinstance(n, ast.Name)}
        names |= {n.attr for n in ast.walk(note) if isinstance(n, ast.Attribute)}
    return names


def public_api(modules=None):
    """
    Return ``{(module, name): node}`` of the public classes and functions (module doc).

    ``modules`` defaults to :func:`checked_modules`; uses are read from :data:`USER_DIRS`.
    """
    modules = checked_modules() if modules is None else modules
    defs = {(mod, node.name): node for mod, (_, tree) in modules.items() for node in tree.body
            if isinstance(node, (ast.FunctionDef, ast.ClassDef))
            and not node.name.startswith('_')}
    wanted = set()
    for mod, (_, tree) in modules.items():
        for node in tree.body:
            if isinstance(node, ast.Assign) and any(
                    isinstance(t, ast.Name) and t.id == '__all__' for t in node.targets):
                wanted |= {(mod, e.value) for e in node.value.elts}
    for d in USER_DIRS:
        for path in sorted((ROOT / d).rglob('*.py')):
            wanted |= set(uses(path))

    reexports = {}   # (module, name) -> (module it imports the name from, name there)
    for mod, (path, tree) in modules.items():
        for node in tree.body:
            if isinstance(node, ast.ImportFrom):
                src = absolute(path, node)
                if src in modules:
                    reexports.update({(mod, a.asname or a.name): (src, a.name)
                                      for a in node.names})

    def resolve(mod, name, seen=()):
        """Return the definitions ``mod.name`` may be: in ``mod``, or re-exported by it."""
        if (mod, name) in defs:
            return [(mod, name)]
        if (mod, name) in reexports and (mod, name) not in seen:
            return resolve(*reexports[mod, name], seen + ((mod, name),))
        return [key for key in defs if key[1] == name and key[0].startswith(mod + '.')]

    public = {}
    todo = [key for mod, name in sorted(wanted) for key in resolve(mod, name)]
    while todo:
        key = todo.pop()
        if key in public:
            continue
        node = public[key] = defs[key]
        sub = '.'.join(key[0].split('.')[:2])
        names = set()
        if isinstance(node, ast.ClassDef):
            names |= {ast.unparse(b).split('.')[-1] for b in node.bases}
            for fn in methods(node):
                names |= annotation_names(fn)
        else:
            names |= annotation_names(node)
        todo += [k for k in defs if k[1] in names and k[0].startswith(sub)]
    return public


def methods(cls):
    """Return the public methods of class ``cls``, its ``__init__`` and ``__call__`` too."""
    return [n for n in cls.body if isinstance(n, ast.FunctionDef)
            and (not n.name.startswith('_') or n.name in ('__init__', '__call__'))]


# --- what a docstring must hold ---------------------------------------------------------------
def sections(doc):
    """Return ``{title: text}`` of the numpydoc sections of docstring ``doc``."""
    heads = list(_SECTION_RE.finditer(doc or ''))
    return {m.group(1): doc[m.end():heads[i + 1].start() if i + 1 < len(heads) else None]
            for i, m in enumerate(heads)}


def documented_names(text):
    """Return the names a ``Parameters``-style section documents (``a, b : float`` lines)."""
    names = set()
    for line in (text or '').splitlines():
        if line and not line[0].isspace():
            for part in line.split(' : ')[0].split(','):
                names.add(part.strip().lstrip('*'))
    return names


def decorators(fn):
    """Return the plain names of the decorators of ``fn``."""
    return {ast.unparse(d).split('(')[0].split('.')[-1] for d in fn.decorator_list}


def own_nodes(fn):
    """Yield the nodes of ``fn``'s body, not those of functions or classes defined in it."""
    todo = list(fn.body)
    while todo:
        node = todo.pop()
        yield node
        if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef,
                                 ast.Lambda)):
            todo.extend(ast.iter_child_nodes(node))


def raised(fn):
    """Return the exception names ``fn`` raises in its own body (``raise X`` / ``X(...)``)."""
    out = set()
    for node in own_nodes(fn):
        if isinstance(node, ast.Raise) and node.exc is not None:
            exc = node.exc.func if isinstance(node.exc, ast.Call) else node.exc
            if isinstance(exc, (ast.Name, ast.Attribute)):
                name = ast.unparse(exc).split('.')[-1]
                if name[:1].isupper():
                    out.add(name)
    return out


def parameters(fn, method):
    """Return the parameters of ``fn`` as written (``self``/``cls`` of a method left out)."""
    args = fn.args
    params = args.posonlyargs + args.args
    if method and 'staticmethod' not in decorators(fn) and params:
        params = params[1:]
    params = params + args.kwonlyargs
    params += [a for a in (args.vararg, args.kwarg) if a is not None]
    return params


def returns_nothing(fn):
    """Return True if ``fn``'s return annotation is ``None`` or ``NoReturn``."""
    return fn.returns is not None and ast.unparse(fn.returns).strip('\'"') in ('None',
                                                                               'NoReturn')


def function_problems(fn, method=False, doc_holder=None):
    """
    Return what function ``fn`` lacks: hints, a docstring, its numpydoc sections.

    ``doc_holder`` is the node whose docstring documents the parameters besides ``fn``'s own
    (the class, for an ``__init__``).
    """
    problems = []
    params = parameters(fn, method)
    bare = [a.arg for a in params if a.annotation is None]
    if bare:
        problems.append(f'no type hint on {", ".join(bare)}')
    if fn.returns is None:
        problems.append('no return type hint')
    doc = ast.get_docstring(fn) or ''
    if not doc and doc_holder is None:
        return problems + ['no docstring']
    sec = sections(doc)
    held = sections(ast.get_docstring(doc_holder) or '') if doc_holder is not None else {}
    if params:
        text = sec.get('Parameters', '') + held.get('Parameters', '')
        if not text:
            problems.append('no Parameters section')
        else:
            undocumented = [a.arg for a in params if a.arg not in documented_names(text)]
            if undocumented:
                problems.append(f'Parameters does not name {", ".join(undocumented)}')
    is_generator = any(isinstance(n, (ast.Yield, ast.YieldFrom)) for n in own_nodes(fn))
    if fn.name != '__init__' and 'property' not in decorators(fn) \
            and not returns_nothing(fn):
        want = 'Yields' if is_generator else 'Returns'
        if want not in sec:
            problems.append(f'no {want} section')
    exc = raised(fn)
    if exc:
        text = sec.get('Raises', '') + held.get('Raises', '')
        missing = sorted(e for e in exc if e not in documented_names(text))
        if missing:
            problems.append(f'Raises does not name {", ".join(missing)}')
    return problems


def class_problems(cls):
    """Return what class ``cls`` lacks: a docstring, its fields or parameters documented."""
    doc = ast.get_docstring(cls) or ''
    if not doc:
        return ['no docstring']
    problems = []
    if 'dataclass' in decorators(cls):
        sec = sections(doc)
        fields = [n.target.id for n in cls.body if isinstance(n, ast.AnnAssign)
                  and isinstance(n.target, ast.Name) and not n.target.id.startswith('_')
                  and 'ClassVar' not in ast.unparse(n.annotation)]
        text = sec.get('Parameters', '') + sec.get('Attributes', '')
        undocumented = [f for f in fields if f not in documented_names(text)]
        if undocumented:
            problems.append(f'Parameters/Attributes does not name {", ".join(undocumented)}')
    return problems


def api_items():
    """Return ``[(id, problems)]`` for each public class, method and function."""
    items = []
    for (mod, name), node in sorted(public_api().items()):
        where = mod.replace('.', '/').replace(f'{PKG}/', '', 1)
        if isinstance(node, ast.ClassDef):
            items.append((f'{where}:{name}', class_problems(node)))
            for fn in methods(node):
                holder = node if fn.name == '__init__' else None
                items.append((f'{where}:{name}.{fn.name}',
                              function_problems(fn, method=True, doc_holder=holder)))
        else:
            items.append((f'{where}:{name}', function_problems(node)))
    return items


#: modules whose public API is not converted yet (issue 24 item 5): their items that lack
#: something are expected failures; :func:`test_pending_modules_are_still_pending` fails once
#: a module here has nothing left to convert, so that it is taken off the list
PENDING = ()

_ITEMS = api_items()


def _param(item_id, problems):
    """Return the pytest parameter of one item, an expected failure in a :data:`PENDING` module."""
    if problems and item_id.split(':')[0] in PENDING:
        return pytest.param(problems, id=item_id, marks=pytest.mark.xfail(
            strict=True, reason='issue 24 item 5: module not converted yet'))
    return pytest.param(problems, id=item_id)


@pytest.mark.parametrize('problems', [_param(i, p) for i, p in _ITEMS])
def test_public_api_has_hints_and_numpydoc(problems):
    assert not problems, '; '.join(problems)


def test_pending_modules_are_still_pending():
    done = [m for m in PENDING if not any(p for i, p in _ITEMS if i.split(':')[0] == m)]
    assert not done, f'take these off PENDING, nothing is left to convert: {done}'


def test_the_discovery_finds_the_named_api():
    names = {name for _, name in public_api()}
    assert set(EXPECTED) <= names, sorted(set(EXPECTED) - names)


BARE = '''
def load(path, strict=True):
    """Load it."""
    if not path:
        raise ValueError('no path')
    return path
'''

DOCUMENTED = '''
def load(path: str, strict: bool = True) -> str:
    """
    Load it.

    Parameters
    ----------
    path : str
        Where, a file.
    strict : bool, default True
        Fail on damage.

    Returns
    -------
    str
        The path.

    Raises
    ------
    ValueError
        If ``path`` is empty.

    """
    if not path:
        raise ValueError('no path')
    return path
'''


def test_the_checks_fail_on_a_bare_function_and_pass_a_documented_one():
    bare = function_problems(ast.parse(BARE).body[0])
    assert bare == ['no type hint on path, strict', 'no return type hint',
                    'no Parameters section', 'no Returns section',
                    'Raises does not name ValueError']
    assert function_problems(ast.parse(DOCUMENTED).body[0]) == []
    half = DOCUMENTED.replace('    strict : bool, default True\n        Fail on damage.\n', '')
    assert function_problems(ast.parse(half).body[0]) == ['Parameters does not name strict']
