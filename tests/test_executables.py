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
The ROS executables: ``lib/tissue_force_ros`` only, generic names off the venv's ``bin/``.

``setup.py`` has one console script, ``tissue-force``; ``force_node``, ``managed_force_node``,
``identify_node`` and ``replay`` are the launchers of ``scripts/``, installed by ``data_files``
to ``lib/tissue_force_ros`` (where ``ros2 run`` and ``launch_ros`` look). A launcher runs the
Python that the installer wrote into ``tissue-force`` (beside it under colcon, in
``<prefix>/bin`` under pip, short or long shebang form), checked here with a PATH that holds
no venv, in install prefixes laid out as each installer does. The colcon build itself is
``tests/test_interfaces.py::test_colcon_workspace_build``.
"""

import importlib
import os
import re
import shutil
import subprocess
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGE = 'tissue_force_ros'
GENERIC = ('force_node', 'managed_force_node', 'identify_node', 'replay')
#: a PATH with no venv and no python of this project
BARE_PATH = '/usr/bin:/bin'


def test_one_console_script_and_the_launchers_go_to_lib(setup_kwargs):
    scripts = [line.split('=')[0].strip()
               for line in setup_kwargs['entry_points']['console_scripts']]
    assert scripts == ['tissue-force']
    lib = dict(setup_kwargs['data_files'])[os.path.join('lib', PACKAGE)]
    assert sorted(os.path.basename(f) for f in lib) == sorted(GENERIC)
    for f in lib:
        assert os.access(os.path.join(REPO, f), os.X_OK), f


@pytest.mark.parametrize('name', GENERIC)
def test_launcher_runs_the_module_main(name):
    text = open(os.path.join(REPO, 'scripts', name), encoding='utf-8').read()
    assert text.startswith('#!/bin/sh\n')
    (module,) = re.findall(r'from (\S+) import main', text)
    assert f'sys.argv[0] = "{name}"' in text
    assert callable(importlib.import_module(module).main)


def test_generic_names_are_not_in_the_venv_bin():
    """The venv ``make venv`` installed (an editable install of this setup.py)."""
    bindir = os.path.dirname(sys.executable)
    assert os.path.isfile(os.path.join(bindir, 'tissue-force'))
    for name in GENERIC:
        assert shutil.which(name, path=bindir) is None, name


def _prefix(root, layout, shebang):
    """Return an install prefix as colcon (console script beside) or pip (in bin/) lays it out."""
    lib = root / 'lib' / PACKAGE
    lib.mkdir(parents=True)
    for name in GENERIC:
        shutil.copy2(os.path.join(REPO, 'scripts', name), lib / name)
    where = lib if layout == 'colcon' else root / 'bin'
    where.mkdir(parents=True, exist_ok=True)
    if shebang == 'short':
        head = f'#!{sys.executable}\n'
    else:   # pip/distlib's form for a long interpreter path
        head = f"#!/bin/sh\n'''exec' \"{sys.executable}\" \"$0\" \"$@\"\n' '''\n"
    (where / 'tissue-force').write_text(head + 'import sys\n')
    return lib


@pytest.mark.parametrize('layout', ['colcon', 'pip'])
@pytest.mark.parametrize('shebang', ['short', 'long'])
def test_launcher_finds_the_installed_python(tmp_path, layout, shebang):
    lib = _prefix(tmp_path / 'prefix', layout, shebang)
    env = dict(os.environ, PATH=BARE_PATH)
    out = subprocess.run([str(lib / 'replay'), '--help'], env=env, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out
    assert out.stdout.startswith('usage: replay'), out.stdout


def test_launcher_passes_arguments_and_exit_code(tmp_path):
    """Bad input: replay's one-line error and its exit code, through the launcher."""
    lib = _prefix(tmp_path / 'prefix', 'colcon', 'short')
    env = dict(os.environ, PATH=BARE_PATH)
    missing = tmp_path / 'missing file.mcap'
    out = subprocess.run([str(lib / 'replay'), str(missing)], env=env, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 1, out
    assert 'Traceback' not in out.stderr and str(missing) in out.stderr, out.stderr
