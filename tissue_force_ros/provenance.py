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
Provenance of a fitted parameter file: which bags, which package version, which command, when.

Written by ``tissue-force identify`` under ``fit: provenance:``::

    fit:
      provenance:
        package_version: 0.1.0
        command: [tissue-force, identify, run.mcap, --out, fitted.yaml]
        created: '2026-05-01T12:00:00Z'          # UTC, ISO 8601
        bags:                                    # one column per bag, in command-line order
          path: [/abs/path/run.mcap]
          sha256: [9f86d08...]
          size: [123456]                         # bytes

The bags are given as parallel lists rather than a list of mappings because a ROS 2 parameter
file cannot hold a list of mappings (``rcl`` refuses it: "Sequence should be of same type"), and
the force node must load the file unchanged with ``--params-file``.
"""

from datetime import datetime, timezone
import hashlib
import os

CHUNK = 1 << 20


def sha256_file(path, chunk=CHUNK):
    """Return the SHA-256 hex digest of the file at ``path``, read in ``chunk``-byte blocks."""
    h = hashlib.sha256()
    with open(path, 'rb') as fh:
        for block in iter(lambda: fh.read(chunk), b''):
            h.update(block)
    return h.hexdigest()


def bag_columns(paths):
    """Return ``{'path': [...], 'sha256': [...], 'size': [...]}`` of ``paths`` (absolute)."""
    cols = {'path': [], 'sha256': [], 'size': []}
    for p in paths:
        cols['path'].append(os.path.abspath(p))
        cols['sha256'].append(sha256_file(p))
        cols['size'].append(int(os.path.getsize(p)))
    return cols


def utc_now_iso():
    """Return the current UTC time as ISO 8601 with second resolution (``...Z``)."""
    return datetime.now(timezone.utc).strftime('%Y-%m-%dT%H:%M:%SZ')


def provenance(bags, command):
    """
    Return the ``fit.provenance`` mapping for a file fitted from ``bags`` by ``command``.

    :param bags: paths of the source bags (hashed here, streaming).
    :param command: the argv as run (a list of strings, program name first).
    """
    from .version import package_version
    return {'package_version': package_version(),
            'command': [str(a) for a in command],
            'created': utc_now_iso(),
            'bags': bag_columns(bags)}
