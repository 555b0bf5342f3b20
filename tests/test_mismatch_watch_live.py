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
The force node's mismatch watch on a live graph (issue 26 item 2), real rclpy.

Two one-insertion recordings of the sheep preset (``cases.concealed``'s cases on a shorter
motion: 8 mm of air, 250 mm/min to 20 mm, a 1 s hold, the retraction, 250 Hz, 1 N noise,
specimen spread 3 % in stiffness and 1 % in the rupture point) are replayed with
``tissue-force replay`` (a subprocess, /clock from the stamps) onto one force node in sim time
(in-process, its own namespace): first the clean one, then the one hiding shaft friction
(c_f 3000 N/m), stamped from the same instant, so the node's clock goes back and it resets the
site between them. Then ``~/diagnose_recent`` runs the offline diagnosis of the kept insertion
in a worker process, the node's own model the given one.

- clean: no mismatch event above WARN, /diagnostics never above WARN for the watch, residuals
  published at the measured stamps, the noise measured out of contact near 1 N;
- friction: an ERROR event in the cutting region whose screen names shaft_friction among the
  first two (first in most runs);
- the action: success, a verdict, the ``given_model`` of the node's file in the document.
"""

import dataclasses
import json
import subprocess
import sys
import time

import numpy as np
import pytest

from test_force_node import Graph, wait_for   # noqa: I100 - sibling test module

#: a live node against the wall clock: ``make test`` runs these alone, before the rest
#: (conftest.py), so that a diagnosis beside them cannot stall the graph they time
pytestmark = pytest.mark.live_timing

MOTION = {'rate_hz': 250, 'accel': 0.05, 'approach': 0.008, 'repeats': 1, 'insertions': [
    {'speed': '250 mm/min', 'depth': '20 mm', 'hold': 1.0, 'pause': 0.5}]}
RATE = 3.0


def _bags(folder):
    from tissue_force_ros.cases.concealed import CASES, write_case
    cases = {c.name: c for c in CASES}
    out = {}
    for name in ('clean', 'shaft_friction'):
        case = dataclasses.replace(cases[name], motion=dict(MOTION))
        out[name] = write_case(case, str(folder), seed=5)
    return out


def _replay(bag, ns):
    remaps = []
    for topic in ('/tool/pose', '/tool/twist', '/tool/wrench', '/clock'):
        remaps += ['-r', f'{topic}:={ns}{topic}']
    cmd = [sys.executable, '-m', 'tissue_force_ros.cli.replay', str(bag), '--rate',
           str(RATE), '--quiet', '--wait-for-subscribers', '1', '--wait-topics',
           f'{ns}/tool/pose', '--ros-args', *remaps]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr


@pytest.fixture(scope='module')
def watched(tmp_path_factory):
    """Replay both recordings onto one node; return what it published, by recording."""
    from tissue_force_msgs.msg import Mismatch
    from geometry_msgs.msg import WrenchStamped

    from tissue_force_ros import interfaces

    truth = _bags(tmp_path_factory.mktemp('watch'))
    axis = truth['clean']['axis']
    u = np.asarray(axis) / np.linalg.norm(axis)
    graph = Graph({'rate_hz': 250.0, 'axis': [float(c) for c in u],
                   'entry_point': [0.0, 0.0, 0.0], 'workspace_radius': 1.0,
                   'stale_timeout': 0.5}, sim_time=True)
    got = {'mismatch': [], 'residual': []}
    for key, store in (('mismatch', got['mismatch']), ('residual', got['residual'])):
        e = interfaces.topic('force_node', key)
        graph.drv.create_subscription(Mismatch if key == 'mismatch' else WrenchStamped,
                                      f'{graph.ns}/{e["name"]}', store.append,
                                      interfaces.qos_profile(e))
    out = {}
    try:
        assert wait_for(lambda: graph.drv.count_subscribers(f'{graph.ns}/tool/wrench') > 0,
                        10.0)
        for name in ('clean', 'shaft_friction'):
            marks = {k: len(v) for k, v in got.items()}
            n_diag = len(graph.diags)
            t0 = time.monotonic()
            _replay(truth[name]['bag'], graph.ns)
            _advance_clock(graph, 1.5)   # the last screen and one more /diagnostics
            out[name] = {k: v[marks[k]:] for k, v in got.items()}
            out[name]['diags'] = graph.diags[n_diag:]
            out[name]['seconds'] = time.monotonic() - t0
            out[name]['noise'] = graph.node._watcher.sigma()
        out['action'] = _diagnose_recent(graph)
    finally:
        graph.close()
    return out


def _advance_clock(graph, seconds, step=0.05):
    """
    Publish /clock from the node's time on by ``seconds``, paced by the wall clock.

    The node runs on the replay's /clock, which stops with the bag: its /diagnostics timer
    (1 s of that clock) fires again only when the clock moves, so a level reached in the last
    second of a recording is published only then (a fresh clone's run saw an ERROR event and
    no /diagnostics after it).
    """
    clock = graph.clock_type()
    now = graph.node.get_clock().now().nanoseconds
    for k in range(1, int(seconds / step) + 1):
        t = now + int(k * step * 1e9)
        clock.clock.sec, clock.clock.nanosec = t // 1_000_000_000, t % 1_000_000_000
        graph.clock_pub.publish(clock)
        time.sleep(step)


def _diagnose_recent(graph):
    from rclpy.action import ActionClient
    from tissue_force_msgs.action import Diagnose
    client = ActionClient(graph.drv, Diagnose, f'{graph.fqn}/diagnose_recent')
    assert client.wait_for_server(timeout_sec=10.0), 'no ~/diagnose_recent'
    goal = Diagnose.Goal(candidates=['shaft_friction', 'sensor_bias_drift'], max_effects=1,
                         calibration_sets=0, no_heldout=True)
    feedback = []
    t0 = time.monotonic()
    sent = client.send_goal_async(goal, feedback_callback=feedback.append)
    assert wait_for(sent.done, 10.0)
    handle = sent.result()
    assert handle.accepted
    res = handle.get_result_async()
    assert wait_for(res.done, 120.0), 'the diagnosis did not return'
    client.destroy()
    return res.result().result, feedback, time.monotonic() - t0


def _stamp(s):
    return s.sec * 1_000_000_000 + s.nanosec


def _watch_level(diag):
    values = {kv.key: kv.value for kv in diag.status[0].values}
    return values.get('watch_level'), values


def test_clean_recording_raises_nothing_above_warn(watched):
    clean = watched['clean']
    levels = [m.level_name for m in clean['mismatch']]
    print(f'clean: {len(clean["residual"])} residuals in {clean["seconds"]:.1f} s, events '
          f'{levels}, noise {clean["noise"]}')
    assert all(m.level < 2 for m in clean['mismatch']), [m.detail for m in clean['mismatch']]
    watch = [_watch_level(d) for d in clean['diags']]
    assert watch and all(lv in ('OK', 'WARN') for lv, _ in watch), [lv for lv, _ in watch]
    assert any(v.get('watch_state') == 'watching' for _, v in watch), [
        (v.get('watch_state'), v.get('watch_noise_source')) for _, v in watch]
    assert clean['noise'] is not None and clean['noise'][0] == pytest.approx(1.0, rel=0.25)
    # residuals at the measured stamps, axial along -u: the measured minus the prediction
    stamps = np.array([_stamp(m.header.stamp) for m in clean['residual']])
    assert stamps.size > 1000 and np.all(np.diff(stamps) >= 0)
    assert stamps.size < 4000


def test_hidden_friction_raises_an_error_event_naming_it(watched):
    fric = watched['shaft_friction']
    errors = [m for m in fric['mismatch'] if m.level == 2]
    for m in fric['mismatch']:
        print(m.detail)
    assert errors, [m.detail for m in fric['mismatch']]
    cutting = [m for m in errors if m.region_name == 'cutting']
    assert cutting
    # inwards at a constant speed the friction c_f (x - x_f*) is a ramp in time that a bias
    # drift b0 + b1 t follows as well; only where the speed reverses (the retraction, where
    # the friction pulls) do they differ: the friction among the first two of some event
    # (the screen's ranking moves with the host's load: ticks merged by a late /clock)
    named = [m for m in cutting if 'shaft_friction' in list(m.effects)[:2]]
    assert named, [m.detail for m in cutting]
    m = max(named, key=lambda m: m.size)
    assert m.size > 1.5 and m.z > 5 and m.depth_to > m.depth_from > 0.0
    assert _stamp(m.time_to) >= _stamp(m.time_from)
    assert any(_watch_level(d)[0] == 'ERROR' for d in fric['diags'])


def test_diagnose_recent_returns_the_diagnosis_of_the_kept_insertion(watched):
    result, feedback, seconds = watched['action']
    print(f'diagnose_recent: {result.message} ({seconds:.1f} s, {len(feedback)} feedback)')
    assert result.success, result.message
    assert result.verdict in ('missing_physics', 'no_significant_mismatch',
                              'unexplained_mismatch')
    doc = json.loads(result.result_json)
    assert doc['recent']['insertions'] == 1
    assert doc['given_model']['cause'] in ('parameters_off', 'physics_missing', 'both', 'none',
                                           'unexplained')
    assert feedback
