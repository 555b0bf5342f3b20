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
Provenance in the parameter file ``tissue-force identify`` writes (issue 25 item 7).

Two small bags are simulated with ``tissue-force simulate`` and fitted with ``identify``; the
file must carry ``fit.provenance`` (the package version, the argv as run, the UTC time and each
bag's path, real SHA-256 and size) and still load with ``load_params``, ``check-params`` and the
force node (``--params-file``, parsed by ``rcl``).
"""

from datetime import datetime, timedelta, timezone
import hashlib
import os

import pytest
from sim_bags import one_insertion_bags

from tissue_force_ros.cli.main import main as cli
from tissue_force_ros.model.paramfile import load_params

import yaml

RATE = 200.0


@pytest.fixture(scope='module')
def fitted(tmp_path_factory):
    folder = tmp_path_factory.mktemp('provenance')
    bags = one_insertion_bags(folder, (100, 400), RATE, 40)
    params = folder / 'fitted.yaml'
    argv = ['identify', *map(str, bags), '--out', str(params), '--quiet']
    before = datetime.now(timezone.utc).replace(microsecond=0)
    assert cli(argv) == 0
    after = datetime.now(timezone.utc)
    return bags, params, argv, before, after


def _real_sha256(path):
    return hashlib.sha256(open(path, 'rb').read()).hexdigest()


def test_identify_writes_provenance_with_the_real_hashes(fitted):
    from importlib import metadata
    bags, params, argv, before, after = fitted
    doc = yaml.safe_load(params.read_text())
    prov = doc['force_node']['ros__parameters']['fit']['provenance']
    assert prov['package_version'] == metadata.version('tissue_force_ros')
    assert prov['command'] == ['tissue-force', *argv]
    created = datetime.strptime(prov['created'], '%Y-%m-%dT%H:%M:%SZ').replace(
        tzinfo=timezone.utc)
    assert before - timedelta(seconds=1) <= created <= after
    assert prov['bags']['path'] == [os.path.abspath(b) for b in bags]
    assert prov['bags']['sha256'] == [_real_sha256(b) for b in bags]
    assert prov['bags']['size'] == [os.path.getsize(b) for b in bags]
    assert all(isinstance(s, int) for s in prov['bags']['size'])


def test_file_with_provenance_loads_and_passes_check_params(fitted, capsys):
    _, params, _, _, _ = fitted
    warnings = []
    name, _, _, extra = load_params(str(params), warn=warnings.append)
    assert name == 'three_phase'
    assert extra['fit']['provenance']['bags']['sha256'][0] == _real_sha256(fitted[0][0])
    assert not warnings
    assert cli(['check-params', str(params)]) == 0


def test_force_node_loads_the_file_with_provenance(fitted):
    import rclpy
    from rclpy.context import Context

    from tissue_force_ros.nodes import force_node as fn

    bags, params, argv, _, _ = fitted
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        node = fn.ForceNode(context=ctx, cli_args=['--ros-args', '--params-file', str(params)])
        try:
            g = node.get_parameter
            assert g('model').value == 'three_phase'
            assert list(g('fit.provenance.bags.sha256').value) == [
                _real_sha256(b) for b in bags]
            assert list(g('fit.provenance.bags.size').value) == [
                os.path.getsize(b) for b in bags]
            assert list(g('fit.provenance.command').value) == ['tissue-force', *argv]
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


def test_sha256_is_streamed(tmp_path, monkeypatch):
    """The hash reads the file in blocks, never all of it at once."""
    from tissue_force_ros import provenance
    path = tmp_path / 'big.bin'
    data = os.urandom(3 * 4096 + 17)
    path.write_bytes(data)
    assert provenance.sha256_file(str(path), chunk=4096) == hashlib.sha256(data).hexdigest()
    sizes = []
    real_open = open

    class Spy:

        def __init__(self, fh):
            self.fh = fh

        def read(self, n=-1):
            sizes.append(n)
            return self.fh.read(n)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.close()

    monkeypatch.setattr('builtins.open', lambda *a, **k: Spy(real_open(*a, **k)))
    provenance.sha256_file(str(path), chunk=4096)
    assert sizes and all(0 < n <= 4096 for n in sizes)


def test_numeric_looking_argv_stays_a_string_for_rcl(tmp_path):
    """An argv such as ``--bootstrap-nfev 1e3`` must not turn the command into a mixed list."""
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node

    from tissue_force_ros.model.paramfile import write_params
    from tissue_force_ros.model.presets import sheep_cof_2019

    command = ['tissue-force', 'identify', 'a.mcap', '--bootstrap-nfev', '1e3', 'inf', '0x1f',
               '4', 'true']
    path = tmp_path / 'p.yaml'
    write_params(str(path), 'three_phase', sheep_cof_2019(),
                 extra={'fit': {'provenance': {'command': command,
                                               'bags': {'path': ['a.mcap'], 'sha256': ['0' * 64],
                                                        'size': [12]}}}})
    assert load_params(str(path))[3]['fit']['provenance']['command'] == command
    ctx = Context()
    rclpy.init(context=ctx, args=['x', '--ros-args', '--params-file', str(path)])
    try:
        node = Node('force_node', context=ctx,
                    automatically_declare_parameters_from_overrides=True)
        assert list(node.get_parameter('fit.provenance.command').value) == command
        assert list(node.get_parameter('fit.provenance.bags.sha256').value) == ['0' * 64]
        assert list(node.get_parameter('fit.provenance.bags.size').value) == [12]
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
