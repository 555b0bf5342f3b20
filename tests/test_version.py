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

"""``tissue-force --version`` / ``-V``: the package version, exit 0, documented."""

import os
import re
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _setup_version():
    with open(os.path.join(ROOT, 'setup.py'), encoding='utf-8') as fh:
        return re.search(r"version='([^']+)'", fh.read()).group(1)


@pytest.mark.parametrize('flag', ['--version', '-V'])
def test_version_flag_prints_the_package_version_and_exits_0(flag):
    from importlib import metadata
    out = subprocess.run([sys.executable, '-m', 'tissue_force_ros.cli.main', flag],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == f'tissue-force {metadata.version("tissue_force_ros")}'
    assert metadata.version('tissue_force_ros') == _setup_version()


def test_version_in_process_and_in_help(capsys):
    from tissue_force_ros.cli.main import main
    from tissue_force_ros.version import package_version
    assert main(['--version']) == 0
    assert capsys.readouterr().out.strip() == f'tissue-force {package_version()}'
    assert main(['--help']) == 0
    text = capsys.readouterr().out
    assert '-V, --version' in text and 'version' in text.split('-V, --version', 1)[1][:80]


def test_version_falls_back_to_setup_py(monkeypatch):
    from importlib import metadata
    from tissue_force_ros import version

    def missing(name):
        raise metadata.PackageNotFoundError(name)

    monkeypatch.setattr(metadata, 'version', missing)
    assert version.package_version() == _setup_version()


def test_readme_command_section_lists_version():
    with open(os.path.join(ROOT, 'README.md'), encoding='utf-8') as fh:
        text = fh.read()
    section = text.split('## Command line', 1)[1].split('\n## ', 1)[0]
    assert 'tissue-force --version' in section
