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

"""No function of the fitting and diagnosis packages is longer than a screenful or two."""

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parent.parent / 'tissue_force_ros'
#: the packages held to :data:`MAX_LINES` (issue 24: where a newcomer got lost)
PACKAGES = ('identify', 'diagnose')
#: the most lines a function (its signature, docstring and body) may have
MAX_LINES = 100


def _functions(path):
    """Yield ``(name, first line, lines)`` of every function in ``path``, nested ones too."""
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield node.name, node.lineno, node.end_lineno - node.lineno + 1


def test_no_function_is_over_100_lines():
    long = [f'{path.relative_to(ROOT.parent)}:{line} {name} ({n} lines)'
            for pkg in PACKAGES for path in sorted((ROOT / pkg).rglob('*.py'))
            for name, line, n in _functions(path) if n > MAX_LINES]
    assert not long, 'split these along their steps:\n' + '\n'.join(long)
