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
Identification end to end through the real force node on a live ROS graph.

``tissue-force simulate`` writes three one-insertion bags (``sheep_cof_2019`` at 100, 250 and
500 mm/min to 18 mm, 200 Hz, noise 0.5 N, no specimen variability: the node runs one set of
parameters, not a trial's scales); ``tissue-force identify`` fits all three (with
``--bootstrap``, so the file carries the extra ``bootstrap.*`` keys) into PARAMS.yaml; the force
node runs as its executable on that file unchanged
(``python -m tissue_force_ros.nodes.force_node --ros-args --params-file PARAMS.yaml
-p use_sim_time:=true``) and ``tissue-force replay`` plays the 500 mm/min bag with ``/clock``.
The recorded ``/tissue_force/wrench`` must reproduce the recorded force within the NRMSD the report
states for that insertion with the file's parameters (column ``file`` of the report,
``fit.trial_nrmsd_file`` in PARAMS.yaml: specimen scales 1, since the node runs one parameter set;
the fit's own per-trial NRMSD uses the trial's fitted scales and is lower), or, when the host
serves poses late, within the NRMSD of the same file with every pose as late as the node holds one
(``max_extrapolation``, two samples: the newest pose moved on at its speed to the tick), whichever
is larger: the node lies between the two (a run beside nothing: node 0.17 %, stated 0.07 %, bound
0.58 %; 0.33 % and 0.45 % in runs that failed a fixed 0.25-point margin). Measured: node 1.48 % and
1.52 % (two runs; 0.08 % and 0.37 % from the offline model) against 1.46 % stated (0.07 % with the
trial's own scales: with scales 1 the model fractures one sample away from the recording, and the
300 N drop of that one sample makes most of the 1.46 %). A pose late at the fracture moves the
node's FRACTURE a sample (or two) from the offline model's, and that one sample adds ~0.6 pp (2.11
% measured with the FRACTURE one sample late, forced by max_extrapolation 0): so the node's
FRACTURE must be within 2 samples of the offline model's, and the samples between the two (one
fractured, the other not) are left out of the node's NRMSD, none when they agree (as measured). A
fixed +-2-sample mask on both figures does not do: it takes the recording's own fracture sample out
of the stated figure (0.10 % left), while the node keeps its one-sample speed lag through the
deceleration (a 6 N offset through the hold): 0.40 % measured. Node settings beyond the file: the
setup of the bag (axis -z, entry 0), ``rate_hz`` 200 (the bag's rate) and ``max_extrapolation`` 11
ms (two pose periods plus 1 ms: the replay publishes ``/clock`` just before each sample, so a tick
usually holds the previous pose, and under load the one before; docs/force_node.md: one input
period plus transport).
"""

import os
import signal
import subprocess
import sys
import threading
import time

from geometry_msgs.msg import WrenchStamped
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sim_bags import one_insertion_bags
from tissue_force_ros.bag import read_bag
from tissue_force_ros.bag.trials import load_trials
from tissue_force_ros.cli.main import main as cli
from tissue_force_ros.identify.three_phase_fit import nrmsd
from tissue_force_ros.model import ThreePhaseModel
from tissue_force_ros.model.paramfile import load_params

#: a live node against the wall clock: ``make test`` runs these alone, before the rest
#: (conftest.py), so that a diagnosis beside them cannot stall the graph they time
pytestmark = pytest.mark.live_timing

SPEEDS = (100, 250, 500)
RATE = 200.0
#: the node's first-order hold of a late pose, s (the node's max_extrapolation below): a pose
#: that comes after the clock step it belongs to is the previous one held up to this long
MAX_EXTRAPOLATION = 0.011
EXE = [sys.executable, '-m', 'tissue_force_ros.cli.main']


def _held_late(trial, params, lag):
    """
    Return the offline force with each sample's pose ``lag`` samples late, held to its stamp.

    What the node computes when every pose comes ``lag`` clock steps after its stamp: the
    newest pose it has, moved on at its speed to the tick (its first-order hold).
    """
    x, v, t = trial.x.copy(), trial.v.copy(), trial.t
    x[lag:] = trial.x[:-lag] + trial.v[:-lag] * (t[lag:] - t[:-lag])
    v[lag:] = trial.v[:-lag]
    return ThreePhaseModel(params, check=False).simulate(t, x, v).force


def _ns(stamp):
    return stamp.sec * 1_000_000_000 + stamp.nanosec


@pytest.fixture(scope='module')
def fitted(tmp_path_factory):
    """Simulate the bags and identify them; return (bags, PARAMS.yaml path)."""
    folder = tmp_path_factory.mktemp('identify_force_node')
    bags = one_insertion_bags(folder, SPEEDS, RATE, 20)
    params = folder / 'PARAMS.yaml'
    assert cli(['identify', *map(str, bags), '--out', str(params), '--bootstrap', '4',
                '--bootstrap-nfev', '3', '--quiet']) == 0
    return bags, params


class Listener:
    """A node on its own context recording /tissue_force/wrench and /tissue_force/events."""

    def __init__(self):
        from tissue_force_ros import interfaces

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('identify_force_node_listener', context=self.context)
        self.got, self.events = [], []
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                         reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(WrenchStamped, '/tissue_force/wrench',
                                      self.got.append, qos)
        e = interfaces.topic('force_node', 'events')
        self.node.create_subscription(interfaces.msg_type(e), e['name'], self.events.append,
                                      interfaces.qos_profile(e))
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def wait_spinning(self, timeout=60.0):
        """Return once /force_node/reset answers: the node loaded its file and spins."""
        from std_srvs.srv import Trigger
        client = self.node.create_client(Trigger, '/force_node/reset')
        assert client.wait_for_service(timeout_sec=timeout), 'force_node did not come up'
        future = client.call_async(Trigger.Request())
        deadline = time.monotonic() + timeout
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.02)
        assert future.done(), '/force_node/reset did not answer'

    def parameters(self, names, timeout=10.0):
        """Return {name: value} of /force_node's parameters."""
        from rclpy.parameter import parameter_value_to_python
        from rclpy.parameter_client import AsyncParameterClient
        client = AsyncParameterClient(self.node, '/force_node')
        assert client.wait_for_services(timeout_sec=timeout)
        future = client.get_parameters(names)
        deadline = time.monotonic() + timeout
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.02)
        assert future.done(), 'get_parameters did not answer'
        return {n: parameter_value_to_python(v)
                for n, v in zip(names, future.result().values)}

    def close(self):
        self.executor.shutdown(timeout_sec=5.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self.thread.join(timeout=5.0)


def test_force_node_reproduces_the_recording_within_the_reported_nrmsd(fitted):
    bags, params_path = fitted
    model, params, effects, extra = load_params(str(params_path))
    k = SPEEDS.index(500)
    stated = extra['fit']['trial_nrmsd_file'][k]
    bag = bags[k]
    # the same figure computed here: the file's parameters over this recording, offline
    (trial,) = load_trials([str(bag)])
    offline = ThreePhaseModel(params, check=False).simulate(trial.t, trial.x, trial.v)
    model_f = offline.force
    assert nrmsd(trial.f, model_f) == pytest.approx(stated, rel=1e-9)

    lis = Listener()
    node = subprocess.Popen(
        [sys.executable, '-m', 'tissue_force_ros.nodes.force_node', '--ros-args',
         '--params-file', str(params_path), '-p', 'use_sim_time:=true',
         '-p', f'rate_hz:={RATE}', '-p', 'axis:=[0.0, 0.0, -1.0]',
         '-p', 'entry_point:=[0.0, 0.0, 0.0]', '-p', f'max_extrapolation:={MAX_EXTRAPOLATION}'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=dict(os.environ))
    try:
        lis.wait_spinning()
        got = lis.parameters(['model', 'three_phase.K1', 'three_phase.fs_coeffs',
                              'fit.trial_nrmsd', 'bootstrap.resamples',
                              'bootstrap.lower.fs_coeffs_0', 'bootstrap.upper.K1'])
        assert got['model'] == 'three_phase'
        assert got['three_phase.K1'] == pytest.approx(params.K1)
        assert list(got['three_phase.fs_coeffs']) == pytest.approx(params.fs_coeffs)
        assert got['bootstrap.resamples'] == 4
        assert got['bootstrap.lower.fs_coeffs_0'] == extra['bootstrap']['lower']['fs_coeffs_0']
        assert got['bootstrap.upper.K1'] == extra['bootstrap']['upper']['K1']
        proc = subprocess.run(EXE + ['replay', str(bag), '--rate', '0.5',
                                     '--wait-for-subscribers', '1', '--wait-topics',
                                     '/tool/pose', '/clock'],
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        time.sleep(0.5)
        wrenches, events = list(lis.got), list(lis.events)
    finally:
        node.send_signal(signal.SIGINT)
        try:
            node_out, _ = node.communicate(timeout=15.0)
        except subprocess.TimeoutExpired:
            node.kill()
            node_out, _ = node.communicate()
        lis.close()
    assert node.returncode == 0, node_out
    rec = read_bag(str(bag))['/tool/wrench']
    stamps = rec.stamp_ns
    measured = rec.force[:, 2]                          # axis -z: F = +force.z
    ticks = np.array([_ns(m.header.stamp) for m in wrenches])
    # about one tick per stamp; a loaded host merges ticks when two clock steps come before
    # the timer is served (test_replay's measurements), hence the loose count
    assert ticks.size > 0.3 * stamps.size, (ticks.size, node_out)
    predicted = np.array([m.wrench.force.z for m in wrenches])
    # one wrench per tick, stamped with the tick's sim time: one of the replayed stamps
    assert np.isin(ticks, stamps).all()
    idx = np.searchsorted(stamps, ticks)
    # the node fractures at the offline model's sample, or a sample or two away from it when a
    # pose came late; the samples in between are not compared (one fractured, one not)
    frac = offline.event_indices(0)
    assert frac.size == 1, frac                         # the offline model fractures once
    k_model = int(frac[0])
    fractures = [_ns(m.header.stamp) for m in events if m.kind_name == 'FRACTURE']
    assert len(fractures) == 1 and fractures[0] in stamps, \
        ([(m.kind_name, _ns(m.header.stamp)) for m in events], node_out)
    k_node = int(np.searchsorted(stamps, fractures[0]))
    assert abs(k_node - k_model) <= 2, (k_node, k_model)
    same = (idx < min(k_node, k_model)) | (idx >= max(k_node, k_model))
    span = np.ptp(measured)
    node_nrmsd = float(np.sqrt(np.mean((predicted[same] - measured[idx[same]]) ** 2)) / span)
    vs_model = float(np.sqrt(np.mean((predicted - model_f[idx]) ** 2)) / span)
    print(f'node NRMSD {node_nrmsd:.3%} over {np.count_nonzero(same)} ticks of {stamps.size} '
          f'(FRACTURE at sample {k_node}, offline {k_model}); stated {stated:.3%} (own scales '
          f'{extra["fit"]["trial_nrmsd"][k]:.3%}); node vs the offline model {vs_model:.3%}')
    # the bound: every tick served with the pose of the samples before, held to its stamp as
    # far as the node holds (MAX_EXTRAPOLATION, two samples here), the file's parameters over
    # the recording otherwise; the node lies between the on-time model and that one
    lag = round(MAX_EXTRAPOLATION * RATE)
    late = _held_late(trial, params, lag)
    bound = max(stated, float(np.sqrt(np.mean((late[idx[same]] - measured[idx[same]]) ** 2))
                              / span))
    print(f'bound (poses {lag} samples late) {bound:.3%}')
    assert node_nrmsd <= bound, (node_nrmsd, stated, bound)
