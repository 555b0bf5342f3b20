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
``identify_node`` on a live ROS graph.

``~/fit`` on a simulated bag (params file, latched result), busy answers during a fit,
``~/diagnose`` with and without the diagnosis module, failures, ``fit_on_start``, parameter
validation, and the executable under SIGINT.
"""

import hashlib
import importlib.util
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time
import types

import pytest
import rclpy
from rclpy.action import get_action_names_and_types
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.parameter import Parameter
from std_msgs.msg import String
from std_srvs.srv import Trigger

from tissue_force_ros import interfaces
from tissue_force_ros.cli.main import main as cli
from tissue_force_ros.model.paramfile import load_params
from tissue_force_ros.nodes import identify_node
from tissue_force_ros.nodes.identify_node import (DIAGNOSE_MODULE, DIAGNOSE_UNAVAILABLE,
                                                  IdentifyNode, RESULT_SCHEMA)

import yaml

MOTION = {
    'rate_hz': 200, 'accel': 0.05, 'approach': 0.001,
    'insertions': [{'speed': f'{v} mm/min', 'depth': '16 mm', 'hold': 0.3, 'pause': 0.2}
                   for v in (100, 250, 500)],
}


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    """Three insertions of sheep_cof_2019 at 100, 250, 500 mm/min, 1 N noise, 3 % scatter."""
    folder = tmp_path_factory.mktemp('identify_node')
    motion = folder / 'motion.yaml'
    motion.write_text(yaml.safe_dump(MOTION))
    out = folder / 'sheep3.mcap'
    rc = cli(['simulate', '--params', 'sheep_cof_2019', '--motion', str(motion), '--out',
              str(out), '--noise', '1.0', '--stiffness-cv', '0.03', '--fracture-cv', '0.03',
              '--seed', '11'])
    assert rc == 0
    return out


class Graph:
    """One rclpy context with the node under test, a client node and a spinning executor."""

    def __init__(self, overrides):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = IdentifyNode(context=self.context, parameter_overrides=overrides)
        self.client_node = rclpy.create_node('identify_node_test_client', context=self.context)
        self.results = []
        entry = interfaces.topic('identify_node', 'result')
        self.client_node.create_subscription(
            String, interfaces.full_name(entry), lambda m: self.results.append(m.data),
            interfaces.qos_profile(entry))
        self.executor = MultiThreadedExecutor(num_threads=4, context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.client_node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def call(self, service, timeout=120.0):
        """Call a Trigger service of the node; return (response, seconds)."""
        client = self.client_node.create_client(Trigger, f'/identify_node/{service}')
        assert client.wait_for_service(timeout_sec=10.0), f'no /identify_node/{service}'
        t0 = time.monotonic()
        future = client.call_async(Trigger.Request())
        deadline = t0 + timeout
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert future.done(), f'{service}: no answer in {timeout} s'
        return future.result(), time.monotonic() - t0

    def wait_results(self, n, timeout=30.0):
        """Wait until ``n`` result messages arrived; return them decoded."""
        deadline = time.monotonic() + timeout
        while len(self.results) < n and time.monotonic() < deadline:
            time.sleep(0.01)
        assert len(self.results) >= n, f'{len(self.results)} result(s), expected {n}'
        return [json.loads(r) for r in self.results]

    def close(self):
        """Shut the graph down."""
        self.executor.shutdown(timeout_sec=5.0)
        self.node.destroy_node()
        self.client_node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self.thread.join(timeout=5.0)


@pytest.fixture
def graph_factory():
    graphs = []

    def make(**params):
        overrides = []
        for name, value in params.items():
            if isinstance(value, list):
                overrides.append(Parameter(name, Parameter.Type.STRING_ARRAY, value))
            else:
                overrides.append(Parameter(name, value=value))
        graphs.append(Graph(overrides))
        return graphs[-1]

    yield make
    for g in graphs:
        g.close()


def _content(path):
    """
    Return a parameter file without its comment lines and its ``provenance`` block.

    The command and the time differ between the node and the CLI by design.
    """
    out, inside = [], None
    for ln in open(path).read().splitlines():
        indent = len(ln) - len(ln.lstrip())
        if inside is not None and (indent > inside or not ln.strip()):
            continue
        inside = indent if ln.strip() == 'provenance:' else None
        if inside is None and not ln.startswith('#'):
            out.append(ln)
    return out


def test_fit_writes_params_and_publishes_result(bag, tmp_path, graph_factory, capsys):
    out = tmp_path / 'fitted' / 'PARAMS.yaml'
    g = graph_factory(bags=[str(bag)], out=str(out))
    response, seconds = g.call('fit')
    assert response.success, response.message
    assert 'NRMSD' in response.message and str(out) in response.message
    assert out.is_file()
    model, params, effects, extra = load_params(str(out))
    assert model == 'three_phase'
    assert len(params.fs_coeffs) == 3 and params.K1 > 0 and params.tau_s > 0
    prov = extra['fit']['provenance']          # the node's files carry it as the CLI's do
    assert prov['command'][0] == 'identify_node'
    assert prov['bags']['sha256'] == [hashlib.sha256(open(bag, 'rb').read()).hexdigest()]
    (doc,) = g.wait_results(1)
    assert doc['schema'] == RESULT_SCHEMA and doc['kind'] == 'fit' and doc['success']
    assert doc['params_path'] == str(out)
    assert doc['bags'] == [str(bag)]
    assert [t['index'] for t in doc['trials']] == [0, 1, 2]
    for t in doc['trials']:
        assert 0.0 < t['nrmsd'] < 0.05, t
        assert t['fracture_found']
    assert 0.0 < doc['nrmsd'] < 0.05
    assert g.node.last_result == g.results[0]
    # the same file as `tissue-force identify` (comment line aside)
    cli_out = tmp_path / 'cli.yaml'
    assert cli(['identify', str(bag), '--out', str(cli_out)]) == 0
    capsys.readouterr()
    assert _content(out) == _content(cli_out)
    # a late subscriber gets the latched result
    late = []
    entry = interfaces.topic('identify_node', 'result')
    g.client_node.create_subscription(String, '/identify_node/result',
                                      lambda m: late.append(m.data),
                                      interfaces.qos_profile(entry))
    deadline = time.monotonic() + 10.0
    while not late and time.monotonic() < deadline:
        time.sleep(0.01)
    assert late == [g.results[0]]


def test_graph_matches_topics_yaml(bag, tmp_path, graph_factory):
    g = graph_factory(bags=[str(bag)], out=str(tmp_path / 'p.yaml'))
    want = {interfaces.full_name(e): e for e in interfaces.load_topics()['identify_node'].values()}
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        tables = {'service': dict(g.client_node.get_service_names_and_types()),
                  'topic': dict(g.client_node.get_topic_names_and_types()),
                  'action': dict(get_action_names_and_types(g.client_node))}
        if all(n in tables[e['kind']] for n, e in want.items()):
            break
        time.sleep(0.05)
    for name, entry in want.items():
        assert tables[entry['kind']].get(name) == [entry['type']], name
    info = g.client_node.get_publishers_info_by_topic('/identify_node/result')
    assert len(info) == 1
    qos = interfaces.qos_profile(want['/identify_node/result'])
    assert info[0].qos_profile.durability == qos.durability
    assert info[0].qos_profile.reliability == qos.reliability


def test_node_answers_while_fitting(bag, tmp_path, graph_factory, monkeypatch):
    real_fit = identify_node.run_fit

    def slow_fit(*args, **kwargs):
        time.sleep(1.5)          # a fit that surely outlasts the two calls below
        return real_fit(*args, **kwargs)

    monkeypatch.setattr(identify_node, 'run_fit', slow_fit)
    g = graph_factory(bags=[str(bag)], out=str(tmp_path / 'p.yaml'))
    answers = {}

    def first():
        answers['fit'] = g.call('fit')

    worker = threading.Thread(target=first)
    worker.start()
    deadline = time.monotonic() + 10.0
    while g.node.busy() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    assert g.node.busy() is not None, 'the fit never started'
    response, seconds = g.call('fit')
    assert not response.success and response.message.startswith('busy: a fit')
    assert seconds < 2.0
    response, seconds = g.call('diagnose')
    assert not response.success and seconds < 2.0
    worker.join(timeout=120.0)
    assert answers['fit'][0].success, answers['fit'][0].message
    assert g.node.busy() is None
    assert len(g.wait_results(1)) == 1


def test_diagnose_unavailable(bag, tmp_path, graph_factory, monkeypatch):
    monkeypatch.setitem(sys.modules, DIAGNOSE_MODULE, None)   # as if the module did not exist
    g = graph_factory(bags=[str(bag)], out=str(tmp_path / 'p.yaml'))
    response, _ = g.call('diagnose')
    assert not response.success
    assert response.message == DIAGNOSE_UNAVAILABLE
    time.sleep(0.3)
    assert g.results == []


def test_diagnose_calls_run_diagnosis(bag, tmp_path, graph_factory, monkeypatch):
    calls = []
    document = {'schema': 'tissue_force.diagnosis/1', 'model': 'three_phase',
                'verdict': 'no_significant_mismatch',
                'baseline': {'nrmsd': 0.01, 'heldout_nrmsd': float('nan')},
                'findings': [], 'unexplained': []}

    def run_diagnosis(paths, model):
        calls.append((paths, model))
        return document

    fake = types.ModuleType(DIAGNOSE_MODULE)
    fake.run_diagnosis = run_diagnosis
    monkeypatch.setitem(sys.modules, DIAGNOSE_MODULE, fake)
    g = graph_factory(bags=[str(bag)], out=str(tmp_path / 'p.yaml'))
    response, _ = g.call('diagnose')
    assert response.success, response.message
    assert 'no_significant_mismatch' in response.message
    assert calls == [([str(bag)], 'three_phase')]
    (doc,) = g.wait_results(1)
    assert doc['verdict'] == 'no_significant_mismatch'
    assert doc['baseline'] == {'nrmsd': 0.01, 'heldout_nrmsd': None}    # strict JSON


HAVE_DIAGNOSE = importlib.util.find_spec(DIAGNOSE_MODULE) is not None
SCHEMA = Path('/work/shared/schemas/diagnosis-1.schema.json')


@pytest.mark.skipif(not HAVE_DIAGNOSE, reason=f'{DIAGNOSE_MODULE} is not in this checkout')
def test_diagnose_with_the_real_module(bag, tmp_path, graph_factory):
    g = graph_factory(bags=[str(bag)], out=str(tmp_path / 'p.yaml'))
    response, seconds = g.call('diagnose', timeout=600.0)
    assert response.success, response.message
    (doc,) = g.wait_results(1)
    assert doc['schema'] == 'tissue_force.diagnosis/1'
    assert doc['verdict'] in response.message
    if SCHEMA.is_file():
        import jsonschema
        jsonschema.validate(doc, json.loads(SCHEMA.read_text()))


@pytest.mark.parametrize('params, expect', [
    ({'bags': ['/nonexistent/x.mcap']}, 'no such file'),
    ({'bags': None}, 'empty'),
    ({'model': 'layered'}, 'layered fit is not available'),
], ids=['missing-bag', 'no-bags', 'layered'])
def test_fit_failure_is_reported(bag, tmp_path, graph_factory, params, expect):
    config = {'bags': [str(bag)], 'out': str(tmp_path / 'p.yaml')}
    config.update(params)
    g = graph_factory(**{k: v for k, v in config.items() if v is not None})   # None: unset
    response, _ = g.call('fit')
    assert not response.success
    assert expect in response.message
    (doc,) = g.wait_results(1)
    assert doc['success'] is False and expect in doc['error']
    assert not (tmp_path / 'p.yaml').exists()


def test_bootstrap_parameter(bag, tmp_path, graph_factory, capsys):
    """``bootstrap: N``: intervals in the file and the result, the same file as the CLI's."""
    out = tmp_path / 'boot.yaml'
    g = graph_factory(bags=[str(bag)], out=str(out), bootstrap=4, bootstrap_seed=3)
    response, _ = g.call('fit')
    assert response.success, response.message
    (doc,) = g.wait_results(1)
    assert doc['bootstrap']['resamples'] == 4 and doc['bootstrap']['seed'] == 3
    assert doc['bootstrap']['lower']['K1'] <= doc['bootstrap']['upper']['K1']
    assert 'Bootstrap over trials' in doc['report']
    _, _, _, extra = load_params(str(out))
    assert extra['bootstrap']['resamples'] == 4
    assert extra['bootstrap']['lower']['fs_coeffs_0'] <= extra['bootstrap']['upper']['fs_coeffs_0']
    cli_out = tmp_path / 'cli_boot.yaml'
    assert cli(['identify', str(bag), '--out', str(cli_out), '--bootstrap', '4',
                '--bootstrap-seed', '3']) == 0
    capsys.readouterr()
    assert _content(out) == _content(cli_out)
    (bad,) = g.node.set_parameters([Parameter('bootstrap', value=-1)])
    assert not bad.successful and '>= 0' in bad.reason


def test_fit_on_start(bag, tmp_path, graph_factory):
    out = tmp_path / 'start.yaml'
    g = graph_factory(bags=[str(bag)], out=str(out), fit_on_start=True)
    (doc,) = g.wait_results(1, timeout=120.0)
    assert doc['success'] and os.path.isfile(doc['params_path'])


def test_parameter_validation(bag, tmp_path, graph_factory):
    g = graph_factory(bags=[str(bag)], out=str(tmp_path / 'p.yaml'))
    (bad,) = g.node.set_parameters([Parameter('model', value='quadratic')])
    assert not bad.successful and 'three_phase' in bad.reason
    (ok,) = g.node.set_parameters([Parameter('bags', Parameter.Type.STRING_ARRAY, ['a', 'b'])])
    assert ok.successful
    assert g.node._config['bags'] == ['a', 'b']
    (ro,) = g.node.set_parameters([Parameter('fit_on_start', value=True)])
    assert not ro.successful


def test_executable_fit_on_start_and_sigint(bag, tmp_path):
    out = tmp_path / 'exe.yaml'
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('identify_node_exe_test', context=context)
    got = []
    entry = interfaces.topic('identify_node', 'result')
    node.create_subscription(String, '/identify_node/result', lambda m: got.append(m.data),
                             interfaces.qos_profile(entry))
    proc = subprocess.Popen(
        [sys.executable, '-m', 'tissue_force_ros.nodes.identify_node', '--ros-args',
         '-p', f'bags:=["{bag}"]', '-p', f'out:={out}', '-p', 'fit_on_start:=true'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        deadline = time.monotonic() + 120.0
        while not got and time.monotonic() < deadline and proc.poll() is None:
            executor.spin_once(timeout_sec=0.05)
        assert got, 'no result from the executable'
        doc = json.loads(got[0])
        assert doc['success'] and doc['params_path'] == str(out) and out.is_file()
        proc.send_signal(signal.SIGINT)
        output, _ = proc.communicate(timeout=20.0)
        assert proc.returncode == 0, output
        assert 'Traceback' not in output, output
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
