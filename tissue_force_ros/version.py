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

"""The package version: installed metadata first, else ``setup.py`` of a source checkout."""

import os
import re

DISTRIBUTION = 'tissue_force_ros'


def _setup_py_version():
    """Return ``version=...`` of the ``setup.py`` beside the package (``None`` if absent)."""
    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), 'setup.py')
    try:
        with open(path, encoding='utf-8') as fh:
            text = fh.read()
    except OSError:
        return None
    m = re.search(r"""\bversion\s*=\s*['"]([^'"]+)['"]""", text)
    return m.group(1) if m else None


def package_version():
    """
    Return the version of ``tissue_force_ros`` as a string.

    From ``importlib.metadata`` (the installed distribution); when the package runs from a
    source tree that is not installed, from ``setup.py``'s ``version=``; ``'unknown'`` if neither.
    """
    from importlib import metadata
    try:
        return metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:
        return _setup_py_version() or 'unknown'
