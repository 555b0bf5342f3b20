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
``identify_node``'s actions on a live ROS graph, through rclpy's ``ActionClient``.

``~/identify`` (tissue_force_msgs/Identify): feedback with the fit's stages and counts, the
typed result (insertions, NRMSD, speeds, paths written) equal to the file it wrote, the
report; cancel stops the worker process (status CANCELED, nothing written, no temporary file
left) while the node keeps answering; a goal during a job is rejected and the Trigger
services answer busy. ``~/diagnosis`` (tissue_force_msgs/Diagnose): a recording with shaft
friction gives ``missing_physics`` with the typed finding and the JSON it wrote;
``no_heldout`` says in-sample. Bad goals end aborted with a one-line message. Ctrl-C on the
executable during a goal stops the worker and exits 0 without a traceback. Short bags
(three insertions at 200 Hz), so the whole file runs in well under a minute.
"""

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time

from action_msgs.msg import GoalStatus
import pytest
import rclpy
from rclpy.action import ActionClient, get_action_names_and_types
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.parameter import Parameter
from std_msgs.msg import String
from std_srvs.srv import Trigger
from tissue_force_msgs.action import Diagnose, Identify

from tissue_force_ros import interfaces
from tissue_force_ros.cli.main import main as cli
from tissue_force_ros.model.paramfile import load_params
from tissue_force_ros.nodes.identify_node import IdentifyNode

import yaml

SPEEDS_MM_MIN = (100, 250, 500)
MOTION = {
    'rate_hz': 200, 'accel': 0.05, 'approach': 0.001,
    'insertions': [{'speed': f'{v} mm/min', 'depth': '16 mm', 'hold': 0.3, 'pause': 0.2}
                   for v in SPEEDS_MM_MIN],
}


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    """Two short bags: the sheep preset as recorded, and with shaft friction (c_f 3000 N/m)."""
    folder = tmp_path_factory.mktemp('identify_actions')
    motion = folder / 'motion.yaml'
    motion.write_text(yaml.safe_dump(MOTION))
    out = {}
    for name, extra in (('clean', []), ('friction', ['--effect', 'shaft_friction=c_f=3000'])):
        out[name] = folder / f'{name}.mcap'
        assert cli(['simulate', '--params', 'sheep_cof_2019', '--motion', str(motion),
                    '--out', str(out[name]), '--noise', '0.5', '--seed', '3', *extra]) == 0
    return out


class Graph:
    """The node under test and a client node with both action clients, spun in a thread."""

    def __init__(self, overrides=()):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = IdentifyNode(context=self.context, parameter_overrides=list(overrides))
        self.client_node = rclpy.create_node('identify_actions_test', context=self.context)
        self.results = []
        entry = interfaces.topic('identify_node', 'result')
        self.client_node.create_subscription(
            String, interfaces.full_name(entry), lambda m: self.results.append(m.data),
            interfaces.qos_profile(entry))
        self.clients = {
            'identify': ActionClient(self.client_node, Identify, '/identify_node/identify'),
            'diagnosis': ActionClient(self.client_node, Diagnose, '/identify_node/diagnosis'),
        }
        self.executor = MultiThreadedExecutor(num_threads=4, context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.client_node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()
        for name, client in self.clients.items():
            assert client.wait_for_server(timeout_sec=10.0), f'no action server {name}'

    def send(self, action, goal, feedback=None):
        """Send ``goal``; return the goal handle once the server answered (accept or reject)."""
        future = self.clients[action].send_goal_async(
            goal, feedback_callback=(lambda m: feedback.append(m.feedback))
            if feedback is not None else None)
        return wait(future, 10.0, f'{action}: no answer to the goal')

    def run(self, action, goal, timeout=120.0):
        """Send ``goal``, wait for its result; return (wrapped result, feedback list, seconds)."""
        feedback = []
        t0 = time.monotonic()
        handle = self.send(action, goal, feedback)
        assert handle.accepted, f'{action} goal rejected'
        res = wait(handle.get_result_async(), timeout, f'{action}: no result in {timeout} s')
        return res, feedback, time.monotonic() - t0

    def call(self, service):
        """Call a Trigger service of the node; return (response, seconds)."""
        client = self.client_node.create_client(Trigger, f'/identify_node/{service}')
        assert client.wait_for_service(timeout_sec=10.0)
        t0 = time.monotonic()
        response = wait(client.call_async(Trigger.Request()), 10.0, f'{service}: no answer')
        return response, time.monotonic() - t0

    def close(self):
        """Shut the graph down (a running worker is stopped by destroy_node)."""
        for client in self.clients.values():
            client.destroy()
        self.executor.shutdown(timeout_sec=5.0)
        self.node.destroy_node()
        self.client_node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self.thread.join(timeout=5.0)


def wait(future, timeout, what):
    """Wait for an rclpy future spun by the graph's thread; return its result."""
    deadline = time.monotonic() + timeout
    while not future.done() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert future.done(), what
    return future.result()


@pytest.fixture
def graph(request):
    overrides = getattr(request, 'param', ())
    g = Graph(overrides)
    yield g
    g.close()


def test_graph_lists_both_actions_as_topics_yaml_says(graph):
    want = {interfaces.full_name(e): e['type'] for e in interfaces.entries()
            if e['node'] == 'identify_node' and e['kind'] == 'action'}
    assert set(want) == {'/identify_node/identify', '/identify_node/diagnosis'}
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        have = dict(get_action_names_and_types(graph.client_node))
        if all(name in have for name in want):
            break
        time.sleep(0.05)
    for name, type_name in want.items():
        assert have.get(name) == [type_name], name


def test_identify_goal_feedback_result_and_report(bags, tmp_path, graph):
    out = tmp_path / 'fitted' / 'PARAMS.yaml'
    report = tmp_path / 'report'
    goal = Identify.Goal(bags=[str(bags['clean'])], out=str(out), report_dir=str(report))
    res, feedback, seconds = graph.run('identify', goal)
    r = res.result
    assert res.status == GoalStatus.STATUS_SUCCEEDED and r.success, r.message
    assert r.model == 'three_phase' and r.params_path == str(out)
    assert r.paths_written[0] == str(out) and str(report / 'index.html') in r.paths_written
    assert all(os.path.isfile(p) for p in r.paths_written)
    assert r.n_insertions == 3 and len(r.trial_nrmsd) == 3
    assert 0.0 < r.nrmsd < 0.05 and all(0.0 < n < 0.05 for n in r.trial_nrmsd)
    assert r.trial_speed == pytest.approx([v / 60000.0 for v in SPEEDS_MM_MIN], rel=0.05)
    assert 0.3 < r.noise_n < 0.8                       # the simulated 0.5 N
    assert r.nfev > 0 and 0.0 < r.elapsed_s <= seconds
    doc = json.loads(r.result_json)
    assert doc['params_path'] == str(out) and doc['nrmsd'] == pytest.approx(r.nrmsd)
    model, params, _, extra = load_params(str(out))
    assert model == 'three_phase' and params.K1 > 0
    assert extra['fit']['provenance']['command'][0] == 'identify_node'
    # feedback: the fit's stages in order, with counts, and the seconds since the goal
    stages = [f.stage for f in feedback]
    assert stages[0] == 'fracture points' and 'joint refinement' in stages
    assert stages[-1] == 'report'
    fractures = [(f.done, f.total) for f in feedback if f.stage == 'fracture points' and f.total]
    assert fractures and fractures[-1] == (3, 3)
    evals = [f for f in feedback if f.stage == 'joint refinement' and f.total]
    assert evals and evals[-1].text == f'joint refinement {evals[-1].done}/{evals[-1].total}'
    times = [f.elapsed_s for f in feedback]
    assert times == sorted(times) and times[-1] <= seconds
    # the result is latched on ~/result too
    deadline = time.monotonic() + 10.0
    while not graph.results and time.monotonic() < deadline:
        time.sleep(0.01)
    assert graph.results and json.loads(graph.results[-1])['params_path'] == str(out)


def test_cancel_stops_the_worker_and_the_node_stays_responsive(bags, tmp_path, graph):
    out = tmp_path / 'never.yaml'
    # 500 bootstrap refits: far longer than the test waits
    goal = Identify.Goal(bags=[str(bags['clean'])], out=str(out), bootstrap=500)
    feedback = []
    handle = graph.send('identify', goal, feedback)
    assert handle.accepted
    deadline = time.monotonic() + 60.0
    while not any(f.stage == 'fracture points' for f in feedback) and \
            time.monotonic() < deadline:
        time.sleep(0.02)
    assert feedback, 'no feedback from the worker'
    # while it runs: a second goal is rejected, the services answer busy at once
    second = graph.send('diagnosis', Diagnose.Goal(bags=[str(bags['clean'])]))
    assert not second.accepted
    response, seconds = graph.call('fit')
    assert not response.success and response.message.startswith('busy: a identify')
    assert seconds < 2.0
    worker = graph.node._worker
    assert worker is not None and worker.is_alive()
    t0 = time.monotonic()
    cancel = wait(handle.cancel_goal_async(), 10.0, 'no answer to the cancel')
    assert len(cancel.goals_canceling) == 1
    res = wait(handle.get_result_async(), 15.0, 'no result after the cancel')
    assert res.status == GoalStatus.STATUS_CANCELED
    assert time.monotonic() - t0 < 8.0
    assert not res.result.success and 'canceled after' in res.result.message
    assert not worker.is_alive()
    assert not out.exists()
    assert os.listdir(tmp_path) == []                 # no temporary file left behind
    # free again: the next goal is accepted (a quick one: a bag that does not exist)
    res, _, _ = graph.run('identify', Identify.Goal(bags=[str(tmp_path / 'none.mcap')],
                                                    out=str(out)))
    assert res.status == GoalStatus.STATUS_ABORTED and 'no such file' in res.result.message


def test_diagnosis_goal_names_the_friction_with_a_typed_finding(bags, tmp_path, graph):
    out = tmp_path / 'diagnosis.json'
    goal = Diagnose.Goal(bags=[str(bags['friction'])], json_out=str(out),
                         candidates=['shaft_friction', 'sensor_delay'], calibration_sets=1)
    res, feedback, seconds = graph.run('diagnosis', goal, timeout=180.0)
    r = res.result
    assert res.status == GoalStatus.STATUS_SUCCEEDED and r.success, r.message
    assert r.verdict == 'missing_physics' and r.verdict in r.message
    assert r.heldout == 'leave-one-insertion-out' and r.n_insertions == 3
    assert r.paths_written == [str(out)]
    doc = json.loads(out.read_text())
    assert doc == json.loads(r.result_json)
    (f,) = r.findings
    assert f.effect == 'shaft_friction' and f.confidence > 0.5
    values = dict(zip(f.parameter_names, f.parameter_values))
    assert values['c_f'] == pytest.approx(doc['findings'][0]['parameters']['c_f'])
    assert 1000.0 < values['c_f'] < 6000.0                  # N/m, the truth 3000
    assert f.heldout_nrmsd_after < f.heldout_nrmsd_before and f.delta_bic < 0
    assert 'cutting' in f.phases and len(f.depth_m) == 2
    assert r.baseline_nrmsd == pytest.approx(doc['baseline']['nrmsd'])
    assert math.isfinite(r.noise_n) and 0.0 < r.elapsed_s <= seconds
    stages = [fb.stage for fb in feedback]
    assert stages[:3] == ['baseline fit', 'baseline held-out predictions', 'round']
    screens = [(fb.done, fb.total) for fb in feedback if fb.stage == 'screening']
    assert screens == [(1, 2), (2, 2)]
    assert any('c_f' in fb.text and 'kN/m' in fb.text for fb in feedback)


def test_no_heldout_goal_says_in_sample(bags, tmp_path, graph):
    goal = Diagnose.Goal(bags=[str(bags['clean'])], candidates=['sensor_delay'],
                         calibration_sets=0, no_heldout=True)
    res, feedback, _ = graph.run('diagnosis', goal, timeout=120.0)
    r = res.result
    assert r.success, r.message
    assert r.heldout == 'in-sample (--no-heldout)' and r.paths_written == []
    assert 'baseline in-sample predictions' in [fb.stage for fb in feedback]
    assert not any('held-out' in fb.text for fb in feedback)


@pytest.mark.parametrize('action, goal, expect', [
    ('identify', Identify.Goal(bags=['/nonexistent/x.mcap']), 'no such file'),
    ('identify', Identify.Goal(model='quadratic'), "model 'quadratic'"),
    ('identify', Identify.Goal(), 'no bags'),
    ('diagnosis', Diagnose.Goal(bags=['/nonexistent/x.mcap']), 'no such file'),
    ('diagnosis', Diagnose.Goal(candidates=['warp_drive']), 'unknown effect'),
], ids=['missing-bag', 'bad-model', 'no-bags', 'diagnose-missing-bag', 'unknown-effect'])
def test_bad_goal_is_aborted_with_one_line(bags, tmp_path, graph, action, goal, expect):
    if expect != 'no bags':
        graph.node.set_parameters([Parameter('bags', Parameter.Type.STRING_ARRAY,
                                             [str(bags['clean'])])])
    if action == 'identify':
        goal.out = str(tmp_path / 'p.yaml')
    res, _, _ = graph.run(action, goal)
    assert res.status == GoalStatus.STATUS_ABORTED
    assert not res.result.success and expect in res.result.message, res.result.message
    assert '\n' not in res.result.message and 'Traceback' not in res.result.message
    assert not (tmp_path / 'p.yaml').exists()


def _children(pid):
    """Return the pids of the live (not zombie) child processes of ``pid`` (Linux /proc)."""
    out = []
    for entry in os.listdir('/proc'):
        if entry.isdigit():
            try:
                stat = open(f'/proc/{entry}/stat').read().rsplit(')', 1)[1].split()
            except OSError:
                continue
            if int(stat[1]) == pid and stat[0] != 'Z':
                out.append(int(entry))
    return out


def _alive(pid):
    try:
        return open(f'/proc/{pid}/stat').read().rsplit(')', 1)[1].split()[0] != 'Z'
    except OSError:
        return False


def test_ctrl_c_during_a_goal_stops_the_worker_and_exits_cleanly(bags, tmp_path):
    out = tmp_path / 'never.yaml'
    proc = subprocess.Popen([sys.executable, '-m', 'tissue_force_ros.nodes.identify_node'],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('identify_actions_sigint', context=context)
    client = ActionClient(node, Identify, '/identify_node/identify')
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        assert client.wait_for_server(timeout_sec=30.0)
        stages = []
        client.send_goal_async(Identify.Goal(bags=[str(bags['clean'])], out=str(out),
                                             bootstrap=500),
                               feedback_callback=lambda m: stages.append(m.feedback.stage))
        deadline = time.monotonic() + 60.0
        while not stages and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert stages, 'no feedback'
        workers = _children(proc.pid)
        assert workers, 'no worker process'
        proc.send_signal(signal.SIGINT)
        output, _ = proc.communicate(timeout=30.0)
        assert proc.returncode == 0, output
        assert 'Traceback' not in output and 'Error' not in output, output
        deadline = time.monotonic() + 5.0
        while any(_alive(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not any(_alive(w) for w in workers)
        assert not out.exists() and os.listdir(tmp_path) == []
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        client.destroy()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
