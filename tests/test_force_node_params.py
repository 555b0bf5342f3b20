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
Force node parameters, services and live graph (no mocks).

The parameter file test runs the real executable (``python -m
tissue_force_ros.nodes.force_node --ros-args --params-file P.yaml``) as a subprocess and checks
the graph it creates against ``interfaces/topics.yaml``; the others run the node in-process
(see ``test_force_node.Graph``).
"""

import os
import signal
import subprocess
import sys
import time
import uuid

import numpy as np
import pytest

from test_force_node import diag_values, Graph, wait_for   # noqa: I100 - sibling test module

PYTHON = sys.executable


def _param_client(node, target, timeout=5.0):
    from rclpy.parameter_client import AsyncParameterClient

    client = AsyncParameterClient(node, target)
    assert client.wait_for_services(timeout_sec=timeout), 'force_node parameter services'
    return client


def _result(future, timeout=5.0):
    assert wait_for(future.done, timeout), 'parameter service did not answer'
    return future.result()


def _values(client, names):
    from rclpy.parameter import parameter_value_to_python

    response = _result(client.get_parameters(names))
    return {n: parameter_value_to_python(v) for n, v in zip(names, response.values)}


def test_params_file_in_spec_form_loads_and_graph_matches_topics_yaml(tmp_path):
    """A file written by paramfile.write_params loads unchanged; topics/QoS as topics.yaml."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    from tissue_force_ros import interfaces
    from tissue_force_ros.model import Effects
    from tissue_force_ros.model.paramfile import write_params
    from tissue_force_ros.model.presets import sheep_cof_2019

    params = sheep_cof_2019().scaled(1.1, 0.95)
    effects = Effects({'shaft_friction': {'c_f': 1500.0, 'b_f': 0.0, 'v_s': 5e-4}})
    path = tmp_path / 'fitted.yaml'
    write_params(str(path), 'three_phase', params, effects,
                 extra={'fit': {'nrmsd': 0.031, 'heldout_nrmsd': 0.044, 'n_insertions': 3,
                                'bags': ['a.mcap', 'b.mcap']},
                        'uncertainties': {'three_phase': {'K1': 1.5}},
                        'rate_hz': 500},
                 header='identify output (test)')
    text = path.read_text()
    assert 'force_node:' in text and 'ros__parameters:' in text and 'rate_hz: 500' in text

    # the root namespace: the file's `force_node:` key names the node /force_node
    ns = '/'
    proc = subprocess.Popen(
        [PYTHON, '-m', 'tissue_force_ros.nodes.force_node', '--ros-args', '--params-file',
         str(path)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=dict(os.environ))
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('graph_check_' + uuid.uuid4().hex[:8], context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    try:
        def spin_until(predicate, timeout):
            end = time.monotonic() + timeout
            while time.monotonic() < end:
                if predicate():
                    return True
                executor.spin_once(timeout_sec=0.05)
            return predicate()

        assert spin_until(lambda: ('force_node', ns) in
                          node.get_node_names_and_namespaces(), 20.0), \
            'force_node did not come up'
        client = _param_client(node, '/force_node')
        names = ['model', 'three_phase.K1', 'three_phase.fs_coeffs', 'three_phase.tau_s',
                 'effects.shaft_friction.enabled', 'effects.shaft_friction.c_f',
                 'effects.tool_inertia.enabled', 'fit.nrmsd', 'fit.bags', 'rate_hz',
                 'uncertainties.three_phase.K1']
        future = client.get_parameters(names)
        assert spin_until(future.done, 5.0)
        from rclpy.parameter import parameter_value_to_python
        got = {n: parameter_value_to_python(v) for n, v in zip(names, future.result().values)}
        assert got['model'] == 'three_phase'
        assert got['three_phase.K1'] == pytest.approx(params.K1)
        assert list(got['three_phase.fs_coeffs']) == pytest.approx(params.fs_coeffs)
        assert got['three_phase.tau_s'] == pytest.approx(params.tau_s)
        assert got['effects.shaft_friction.enabled'] is True
        assert got['effects.shaft_friction.c_f'] == 1500.0
        assert got['effects.tool_inertia.enabled'] is False
        assert got['fit.nrmsd'] == 0.031 and list(got['fit.bags']) == ['a.mcap', 'b.mcap']
        assert got['rate_hz'] == 500.0          # an integer in the file, a double parameter
        assert got['uncertainties.three_phase.K1'] == 1.5

        # the live graph against topics.yaml: names, types, direction, QoS
        def endpoints(entry):
            getter = node.get_publishers_info_by_topic if entry['direction'] == 'out' \
                else node.get_subscriptions_info_by_topic
            return [i for i in getter(interfaces.full_name(entry, ns))
                    if i.node_name == 'force_node' and i.node_namespace == ns]

        entries = interfaces.load_topics()['force_node']
        topics = [e for e in entries.values() if e['kind'] == 'topic']
        assert spin_until(lambda: all(endpoints(e) for e in topics), 10.0), \
            [e['name'] for e in topics if not endpoints(e)]
        for entry in topics:
            info = endpoints(entry)
            assert len(info) == 1, entry['name']
            info = info[0]
            assert info.topic_type == entry['type'], entry['name']
            assert info.qos_profile.reliability == \
                ReliabilityPolicy[entry['reliability'].upper()], entry['name']
            assert info.qos_profile.durability == \
                DurabilityPolicy[entry['durability'].upper()], entry['name']
        services = dict(node.get_service_names_and_types_by_node('force_node', ns))
        for entry in entries.values():
            if entry['kind'] == 'service':
                name = interfaces.full_name(entry, ns)
                assert services.get(name) == [entry['type']], (name, services.get(name))
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            out, _ = proc.communicate(timeout=10.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
            pytest.fail('force_node did not exit on SIGINT:\n' + out.decode(errors='replace'))
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    log = out.decode(errors='replace')
    assert proc.returncode == 0, log
    assert 'shaft_friction' in log and '500 Hz' in log, log


def test_unphysical_params_file_is_refused(tmp_path):
    """A negative stiffness in the file: the executable exits 1 with the rule it breaks."""
    path = tmp_path / 'bad.yaml'
    path.write_text('force_node:\n  ros__parameters:\n    model: three_phase\n'
                    '    three_phase:\n      fs_coeffs: [-100.0, 0.0, 0.0]\n')
    proc = subprocess.run(
        [PYTHON, '-m', 'tissue_force_ros.nodes.force_node', '--ros-args', '--params-file',
         str(path)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert 'negative stiffness' in proc.stdout + proc.stderr


def test_layered_params_file_and_puncture_events(tmp_path):
    """model: layered from a params file; punctures of layers N as events; phases name it."""
    from tissue_force_ros.model.layered import layered_preset
    from tissue_force_ros.model.paramfile import write_params

    path = tmp_path / 'layered.yaml'
    write_params(str(path), 'layered', layered_preset('L1-L2-L'))
    graph = Graph({'stale_timeout': 0.25, 'max_extrapolation': 0.1},
                  cli_args=['--ros-args', '--params-file', str(path)])
    try:
        assert graph.node._model_name == 'layered'
        assert wait_for(lambda: graph.phases, 3.0)
        time.sleep(0.3)
        speed = 0.02
        graph.stream(1.35, lambda t: -0.001 + speed * t, lambda t: speed)
        wait_for(lambda: any(m.kind_name == 'STALE' for m in graph.events), 3.0)
    finally:
        graph.close()
    punctures = [m for m in graph.events if m.kind_name == 'PUNCTURE']
    assert [m.layer for m in punctures] == [0, 1]
    # the batch model punctures at 16.02 and 22.00 mm; a tick is reported at its own depth,
    # so a host stall shows as a later one (23 mm once: a 25 ms late tick)
    assert [m.depth for m in punctures] == pytest.approx([16.02e-3, 22.0e-3], abs=1e-3)
    assert all(m.model == 'layered' for m in graph.phases)
    names = [m.phase_name for m in graph.phases]
    assert 'PUNCTURING' in names and 'CUTTING' in names
    layers = {m.layer for m in graph.phases if m.phase_name == 'DEFORMATION'}
    assert 0 in layers


@pytest.fixture()
def graph():
    """Yield an in-process force node with a driver; closed afterwards."""
    g = Graph()
    assert wait_for(lambda: g.phases, 3.0), 'no latched phase'
    yield g
    g.close()


@pytest.mark.parametrize('name, value, words', [
    ('three_phase.K1', -1.0, 'three_phase.K1'),                  # range of the descriptor
    ('three_phase.fs_coeffs', [-100.0, 0.0, 0.0], 'negative stiffness'),   # params.validate()
    ('three_phase.xf_coeffs', [0.01, float('nan'), 0.0], 'non-finite'),
    ('three_phase.cut_slope_coeffs', [1.0, 2.0], 'needs 5 coefficients'),
    ('axis', [0.0, 0.0, 0.0], 'zero vector'),
    ('velocity_source', 'imu', 'velocity_source'),
    ('model', 'fem', 'model must be one of'),
    ('preset', 'no_such_preset', 'unknown preset'),
    ('rate_hz', 500.0, 'read-only'),
    ('stale_timeout', -0.1, 'stale_timeout'),
])
def test_runtime_parameter_changes_are_validated(graph, name, value, words):
    from rclpy.parameter import Parameter

    client = _param_client(graph.drv, graph.fqn)
    before = graph.node._model
    results = _result(client.set_parameters([Parameter(name, value=value)])).results
    assert not results[0].successful
    assert words in results[0].reason, results[0].reason
    time.sleep(0.05)
    assert graph.node._model is before


def test_effect_tau2_rule_and_sensor_effects_are_excluded(graph):
    from rclpy.parameter import Parameter

    client = _param_client(graph.drv, graph.fqn)
    bad = [Parameter('effects.slow_relaxation.enabled', value=True),
           Parameter('effects.slow_relaxation.tau2', value=0.05)]
    result = _result(client.set_parameters_atomically(bad)).result
    assert not result.successful and '10 tau_s' in result.reason
    good = [Parameter('effects.slow_relaxation.enabled', value=True),
            Parameter('effects.slow_relaxation.tau2', value=1.0),
            Parameter('effects.sensor_bias_drift.enabled', value=True),
            Parameter('effects.sensor_bias_drift.b0', value=2.0),
            Parameter('three_phase.K1', value=70000.0)]
    assert _result(client.set_parameters_atomically(good)).result.successful
    assert wait_for(lambda: graph.node._model.params.K1 == 70000.0, 2.0)
    model = graph.node._model
    assert list(model.effects) == ['slow_relaxation']       # sensor effect not in the output
    assert 'sensor_bias_drift' in graph.node._effects
    diag = dict(graph.node.diagnostics_values()[2])
    assert diag['effects_excluded_sensor'] == 'sensor_bias_drift'
    assert _result(client.set_parameters(
        [Parameter('apply_sensor_effects', value=True)])).results[0].successful
    assert wait_for(lambda: 'sensor_bias_drift' in graph.node._model.effects, 2.0)


def test_reset_and_set_preset_services(graph):
    from rclpy.parameter import Parameter
    from std_srvs.srv import Trigger

    from tissue_force_msgs.srv import SetPreset

    bad = graph.call(SetPreset, 'set_preset', SetPreset.Request(preset='nope'))
    assert not bad.success and 'unknown preset' in bad.message
    ok = graph.call(SetPreset, 'set_preset', SetPreset.Request(preset='L1-L2-L'))
    assert ok.success, ok.message
    assert wait_for(lambda: any(m.kind_name == 'RESET' and 'L1-L2-L' in m.detail
                                for m in graph.events), 3.0)
    assert wait_for(lambda: graph.phases[-1].model == 'layered', 2.0)
    client = _param_client(graph.drv, graph.fqn)
    assert _values(client, ['model', 'preset']) == {'model': 'layered', 'preset': 'L1-L2-L'}
    # the preset parameter itself loads a preset too (at the next tick)
    assert _result(client.set_parameters(
        [Parameter('preset', value='sheep_cof_2019')])).results[0].successful
    assert wait_for(lambda: any('sheep_cof_2019' in m.detail for m in graph.events), 3.0)
    assert wait_for(lambda: graph.node._model_name == 'three_phase', 2.0)
    # reset in deformation: RESET event, and the site is intact again
    graph.stream(0.2, lambda t: 0.004)
    reset = graph.call(Trigger, 'reset', Trigger.Request())
    assert reset.success and 'deformation' in reset.message
    assert wait_for(lambda: [m.kind_name for m in graph.events].count('RESET') == 3, 2.0)
    graph.stream(0.1, lambda t: 0.004)
    kinds = [m.kind_name for m in graph.events]
    last_reset = len(kinds) - 1 - kinds[::-1].index('RESET')
    # the intact site sees the tip again: a new contact after the reset
    assert 'CONTACT' in kinds[last_reset + 1:], kinds
    assert wait_for(lambda: graph.diags, 2.0)
    assert diag_values(graph.diags[-1])['model'] == 'three_phase'


def test_effect_aliases_unknown_keys_and_integers_in_a_params_file(tmp_path):
    """Aliases map to canonical names, unknown effects are ignored, integers become doubles."""
    path = tmp_path / 'hand.yaml'
    path.write_text(
        'force_node:\n  ros__parameters:\n    model: three_phase\n'
        '    three_phase: {K1: 63620, tau_s: 0.021}\n'
        '    effects:\n'
        '      slow_relaxation: {K2: 10000, tau_2: 0.8}\n'
        '      sensor_delay: {delay: 0.01, enabled: false}\n'
        '      magnetic_pull: {strength: 3.0}\n'
        '    stale_timeout: 0.05\n')
    graph = Graph(cli_args=['--ros-args', '--params-file', str(path)])
    try:
        node = graph.node
        value = node.get_parameter
        assert value('three_phase.K1').value == 63620.0
        assert value('three_phase.fs_coeffs').value[0] > 0        # the rest from the preset
        assert value('effects.slow_relaxation.enabled').value is True
        assert value('effects.slow_relaxation.tau2').value == 0.8
        assert value('effects.slow_relaxation.K2').value == 10000.0
        assert value('effects.sensor_delay.enabled').value is False
        assert not node.has_parameter('effects.magnetic_pull.strength')
        assert list(node._model.effects) == ['slow_relaxation']
        assert value('stale_timeout').value == 0.05
    finally:
        graph.close()


def test_entry_from_first_contact_latches_the_first_pose():
    graph = Graph({'entry_from_first_contact': True, 'entry_point': [9.0, 9.0, 9.0],
                   'workspace_radius': 1.0}, trace=3000)
    try:
        assert wait_for(lambda: graph.phases, 3.0)
        time.sleep(0.2)
        _, stamps, xs, _ = graph.stream(0.5, lambda t: 0.5 + 0.004 * t)
        trace = list(graph.node.trace)
        latched = graph.node._entry_latched
    finally:
        graph.close()
    # the entry is the first pose published, not a later one
    assert latched is not None and latched[2] == pytest.approx(xs[0], abs=1e-9)
    fresh = [r for r in trace if r[6] != 6]
    # the first tick in contact sees no more depth than the tool moved since that pose (the
    # timer may run a few ms after it on a loaded machine: 33 um, 8 ms, was seen)
    assert 0.0 <= fresh[0][1] <= 0.004 * (fresh[0][0] - stamps[0]) / 1e9 + 1e-7
    assert max(r[1] for r in fresh) == pytest.approx(0.002, abs=2e-4)
    assert any(m.kind_name == 'CONTACT' for m in graph.events)


def test_shipped_config_matches_the_declared_parameters(tmp_path):
    """
    config/force_node.yaml loads and names exactly the node's own settings.

    It is keyed ``/**:`` so that it applies in any namespace: the node here runs in one, on a
    copy with one value changed (the shipped values are the defaults, which prove nothing).
    """
    import yaml

    from tissue_force_ros.nodes import force_node as fn

    path = os.path.join(os.path.dirname(__file__), '..', 'config', 'force_node.yaml')
    with open(path) as fh:
        doc = yaml.safe_load(fh)
    assert list(doc) == ['/**']
    body = doc['/**']['ros__parameters']
    assert set(body) == set(fn.NODE_PARAMETERS) | {fn.P_PRESET}
    for name, (default, _, _, _) in fn.NODE_PARAMETERS.items():
        assert body[name] == default, name
    with open(path) as fh:
        text = fh.read()
    assert text.count('stale_timeout: 0.02 ') == 1
    changed = tmp_path / 'force_node.yaml'
    changed.write_text(text.replace('stale_timeout: 0.02 ', 'stale_timeout: 0.25 '))
    graph = Graph(cli_args=['--ros-args', '--params-file', str(changed)], namespaced=True)
    try:
        assert graph.node.get_fully_qualified_name() == graph.fqn != '/force_node'
        assert graph.node._model_name == 'three_phase'
        assert graph.node.get_parameter('stale_timeout').value == 0.25
    finally:
        graph.close()


def test_params_file_from_a_real_fit_loads_and_is_used(tmp_path):
    """
    ``tissue-force identify`` on an example bag, then the node on its file, unchanged.

    The file carries the fit's extra keys (``fit.*`` with lists of numbers and of strings,
    ``stderr.*``) and the recording's fastest insertion (``model_speed_max_mps``, a node
    setting); the node must load it as it is, run the fitted coefficients (a static depth
    gives F_S(x) of the file's ``fs_coeffs``) and keep the extras as read-only parameters.
    """
    import yaml

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    bag = os.path.join(root, 'bags', 'sheep_clean_5speeds.mcap')
    out = tmp_path / 'fitted.yaml'
    proc = subprocess.run([PYTHON, '-m', 'tissue_force_ros.cli.main', 'identify', bag,
                           '--model', 'three_phase', '--out', str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    doc = yaml.safe_load(out.read_text())['force_node']['ros__parameters']
    a1, a2, a3 = doc['three_phase']['fs_coeffs']
    graph = Graph(cli_args=['--ros-args', '--params-file', str(out)])
    try:
        node = graph.node
        assert node.get_parameter('three_phase.K1').value == doc['three_phase']['K1']
        assert node.get_parameter('fit.nrmsd').value == doc['fit']['nrmsd']
        assert node.get_parameter(
            'stderr.fs_coeffs_0').value == doc['stderr']['fs_coeffs_0']
        assert node.describe_parameter('fit.nrmsd').read_only
        # the bag's fastest insertion is 500 mm/min: the node checks the speed against it
        assert doc['model_speed_max_mps'] == pytest.approx(500e-3 / 60.0, rel=0.02)
        assert node.get_parameter('model_speed_max_mps').value == doc['model_speed_max_mps']
        assert wait_for(lambda: graph.phases, 3.0)
        time.sleep(0.3)
        depth = 0.006
        _, stamps, _, _ = graph.stream(0.6, lambda t: depth)
        time.sleep(0.05)
    finally:
        graph.close()
    ticks, force = graph.axial(stamps[0] + 5_000_000, stamps[-1])
    # ~595 at 1 kHz; a loaded host managed 86 in 0.3 s once, hence 0.6 s
    assert ticks.size > 100
    expected = a1 * depth + a2 * depth ** 2 + a3 * depth ** 3
    assert np.median(force) == pytest.approx(expected, rel=1e-9)


def test_every_parameter_has_a_descriptor_with_unit_and_range(graph):
    """Over the parameter services: descriptions with units, the ranges, read-only flags."""
    from tissue_force_ros.model.effects import EFFECT_NAMES, SPECS
    from tissue_force_ros.nodes import force_node as fn

    client = _param_client(graph.drv, graph.fqn)
    names = [n for n in _result(client.list_parameters()).result.names
             if not n.startswith('qos_overrides.')]
    described = {d.name: d for d in _result(client.describe_parameters(names)).descriptors}
    assert set(described) == set(names)
    for name, (_, text, bounds, read_only) in fn.NODE_PARAMETERS.items():
        d = described[name]
        assert d.description == text and d.read_only == read_only, name
        if bounds is not None:
            r = d.floating_point_range[0]
            assert (r.from_value, r.to_value) == bounds, name
    for fname, (text, unit, bounds) in fn.THREE_PHASE_DOC.items():
        d = described[f'three_phase.{fname}']
        assert text in d.description and unit in d.description, fname
        if bounds is not None:
            r = d.floating_point_range[0]
            assert (r.from_value, r.to_value) == bounds, fname
    for effect in EFFECT_NAMES:
        assert f'effects.{effect}.enabled' in described
        for p in SPECS[effect].params:
            d = described[f'effects.{effect}.{p.name}']
            assert p.unit in d.description, (effect, p.name)
            r = d.floating_point_range[0]
            assert (r.from_value, r.to_value) == (p.lower, p.upper), (effect, p.name)
    undocumented = [n for n, d in described.items() if not d.description and n not in
                    ('use_sim_time', 'start_type_description_service')]
    assert not undocumented, undocumented


def _ros_params_file(path, three_phase):
    """Write a parameter file keyed ``/**:`` (any node) with a ``three_phase:`` namespace."""
    import yaml

    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': {
        'model': 'three_phase', 'three_phase': three_phase, 'diagnostics_period': 0.1}}}))
    return path


def _diag_status(msg):
    for status in msg.status:
        if 'force_node' in status.name:
            return status
    return None


def test_a_params_file_giving_only_k1_warns_and_names_the_preset_keys(tmp_path, capfd):
    """
    ``three_phase: {K1: ..}`` alone: the node runs on the preset's other values, and says so.

    check-params refuses the same file (paramfile.missing_keys is the one rule); the node keeps
    its documented behaviour (a partial namespace takes the rest from the preset) but warns
    once in its log, names the keys and the preset in /diagnostics (level WARN) and publishes
    a finite wrench. Loading a preset ends the mix: the key reads ``none`` again.
    """
    from diagnostic_msgs.msg import DiagnosticStatus

    from tissue_force_msgs.srv import SetPreset
    from tissue_force_ros.model.paramfile import load_params
    from tissue_force_ros.model.presets import sheep_cof_2019

    filled = 'fs_coeffs, tau_s, xf_coeffs, ff_coeffs, cut_slope_coeffs'
    path = _ros_params_file(tmp_path / 'k1.yaml', {'K1': 50000.0})
    with pytest.raises(ValueError, match='missing parameter.s. ' + filled):
        load_params(path)                                  # what check-params reports
    graph = Graph(cli_args=['--ros-args', '--params-file', str(path)], namespaced=True)
    try:
        assert graph.node.get_parameter('three_phase.K1').value == 50000.0
        assert wait_for(lambda: graph.phases, 3.0)
        _, stamps, _, _ = graph.stream(0.3, lambda t: 0.004)
        assert graph.wait_diagnostics_after(stamps[-1])
        statuses = [_diag_status(d) for d in list(graph.diags)]
        ok = graph.call(SetPreset, 'set_preset', SetPreset.Request(preset='sheep_cof_2019'))
        t = time.time_ns()
        assert ok.success, ok.message
        assert graph.wait_diagnostics_after(t + 50_000_000)
        after = diag_values(graph.diags[-1])
    finally:
        graph.close()
    log = capfd.readouterr().err
    warned = [ln for ln in log.splitlines() if '[WARN]' in ln and 'partial three_phase' in ln]
    assert len(warned) == 1, log
    assert f'K1 given, {filled} taken from preset sheep_cof_2019' in warned[0]
    assert 'check-params refuses' in warned[0]
    # every report while the mix holds: the key and level WARN; with fresh input (no other
    # warning) the message is the mix
    for status in statuses:
        values = {kv.key: kv.value for kv in status.values}
        assert values['model_keys_from_preset'] == \
            f'{filled.replace(", ", ",")} (sheep_cof_2019)'
        assert status.level == DiagnosticStatus.WARN
    assert any(st.message == f'partial three_phase parameters: {filled} from preset '
               'sheep_cof_2019' for st in statuses), [st.message for st in statuses]
    _, force = graph.axial(stamps[0] + 20_000_000, stamps[-1])
    assert force.size > 10 and np.all(np.isfinite(force))
    a1, a2, a3 = sheep_cof_2019().fs_coeffs             # the preset's F_S(x) at rest
    assert np.median(force) == pytest.approx(a1 * 0.004 + a2 * 0.004 ** 2 + a3 * 0.004 ** 3,
                                             rel=1e-6)
    assert after['model_keys_from_preset'] == 'none'


def test_a_complete_params_file_gives_no_preset_warning(tmp_path, capfd):
    """Every key without a documented default given (f_floor, delta_back left out): no warning."""
    from tissue_force_ros.model.paramfile import load_params
    from tissue_force_ros.model.presets import sheep_cof_2019

    values = sheep_cof_2019().scaled(1.1, 0.95).to_dict()
    del values['f_floor'], values['delta_back']        # documented defaults
    path = _ros_params_file(tmp_path / 'full.yaml', values)
    load_params(path)                                   # check-params accepts it too
    graph = Graph(cli_args=['--ros-args', '--params-file', str(path)], namespaced=True)
    try:
        assert graph.node.get_parameter('three_phase.K1').value == values['K1']
        t = time.time_ns()
        assert graph.wait_diagnostics_after(t)
        status = _diag_status(graph.diags[-1])
    finally:
        graph.close()
    log = capfd.readouterr().err
    assert 'partial three_phase' not in log and 'three_phase model at' in log, log
    assert {kv.key: kv.value for kv in status.values}['model_keys_from_preset'] == 'none'
    assert 'partial' not in status.message


def test_the_managed_node_warns_at_configure_on_a_partial_namespace():
    """The managed node runs the same step: the warning and the WARN level after configure."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from tissue_force_ros.nodes.managed_force_node import ManagedForceNode

    ctx = Context()
    rclpy.init(context=ctx)
    try:
        node = ManagedForceNode(context=ctx, cli_args=['--ros-args', '-r', '__ns:=/m' +
                                                       uuid.uuid4().hex[:8]],
                                parameter_overrides=[Parameter('three_phase.tau_s',
                                                               value=0.03)])
        node.trigger_configure()
        warning = node.preset_fill_warning()
        level, _, values = node.diagnostics_values()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    assert warning.startswith('partial three_phase parameters: tau_s given, fs_coeffs, K1, ')
    assert level == DiagnosticStatus.WARN
    assert dict(values)['model_keys_from_preset'].startswith('fs_coeffs,K1,xf_coeffs')
