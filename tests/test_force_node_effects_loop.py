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
The force node streams every effect, and the loop closes: diagnosis -> file -> live node.

``test_every_effect_streams_with_the_batch_equations``: a live force node (in-process, own
Context, EventsExecutor) with all nine effects of SPEC section 4 enabled,
``apply_sensor_effects: true`` and a user effect loaded from a module file through the
``effects_modules`` parameter (registered with ``stream_window=2``: its term reads ``ctx.a``)
runs an insertion to fracture and back at 1 kHz; the model force of each of its ticks equals
``model.simulate`` of the node's own depths, speeds and tick times to 1e-9 N, with the
effects' time counted from the stamp of the first accepted pose (``tissue_motion`` and
``sensor_bias_drift`` depend on it).

``test_diagnosed_file_on_the_live_node_lowers_the_nrmsd_as_stated``: two one-insertion
recordings (sheep preset, 150 and 500 mm/min to 18 mm, 1 s holds, retraction, 100 Hz, 1 N
noise, no specimen spread; 2489 samples) hide shaft friction (``c_f`` 3000 N/m).
``tissue-force diagnose --params GIVEN --params-out FIXED`` (GIVEN: the preset as a parameter
file) names the friction and writes FIXED. A live force node is loaded with each file
(``--params-file``, unchanged; sim time) and the recordings are played onto it sample by sample
(:func:`_lockstep_replay`; the second recording starts from the first one's stamps, so the
clock goes back and the node resets the site as in a looped replay). Over every sample:

- the node's force equals the offline run of its file (``model.simulate`` of the file over the
  recordings, what ``diagnose`` computes) to ``NODE_VS_FILE_N`` = 1e-9 N RMS (measured
  6e-16 and 2e-15 N): the same kernel on the same depth and speed;
- so the measured-vs-node NRMSD is the diagnosis' own in-sample figure for that file: for
  GIVEN ``given_model.nrmsd.given`` (0.5675 %), for FIXED the figure of its parameters alone,
  which the file states per insertion as ``fit.trial_nrmsd_file`` (combined over all samples:
  0.1545 %);
- and the fall follows the diagnosis' headline figures, ``given`` -> ``corrected`` (0.5675 % ->
  0.1508 %), within the difference between ``corrected`` and the file's figure: the corrected
  model's in-sample figure fits each insertion's four specimen scales, the file carries scales
  1. That difference must be >= 0 and at most ``SCALES_OF_FALL`` = 2 % of the stated fall
  (measured 0.0037 pp, 0.9 %). From the noise alone it would be at most ``(k + 3 sqrt(2k))
  (sigma / span)^2 / (2 n N_c)`` = 0.0005 pp (``k`` = 8 scales fitting noise, chi-square at
  three standard deviations, ``n`` samples, ``N_c`` the corrected figure; printed): the rest is
  the fitted friction's misfit (``v_s`` 1.7 um/s and ``b_f`` 73 kN s/m^2 against the truth's
  500 um/s and 0), which the scales take up in-sample.

Why sample by sample and not ``tissue-force replay``: the replay publishes /clock before each
sample, and on a loaded host (load average 12 when measured) the node's timer merges two clock
steps or holds a late pose at the fracture; a fracture one or two samples late leaves a lasting
offset of the front force (``|a(v)| v T``, 10-25 N through the cut here) and the node departed
from its file's offline run by 0.23-0.39 % NRMSD, as much as the fall itself. Sample by sample,
each tick holds exactly its own pose whatever the load (tests/test_identify_force_node.py runs
the replay path, with a timing allowance). About 15-20 s.

``test_a_user_effect_found_by_diagnose_streams_from_its_params_out_file``: the same loop for a
user effect (``--effects-module``; the file carries ``effects_modules``).
``test_the_node_refuses_what_it_cannot_stream``: a missing or failing module, a user effect
registered without a ``stream_window``: ValueError at start (the executable's exit code 1).
"""

import json
import math
import sys
import time

import numpy as np
import pytest

from test_force_node import Graph, NS, wait_for   # noqa: I100 - sibling test module

#: a live node against the wall clock: ``make test`` runs these alone, before the rest
#: (conftest.py), so that a diagnosis beside them cannot stall the graph they time
pytestmark = pytest.mark.live_timing

RATE = 100.0
MOTION = {'rate_hz': RATE, 'accel': 0.05, 'approach': 0.003, 'insertions': [
    {'speed': f'{v} mm/min', 'depth': '18 mm', 'hold': 1.0, 'pause': 0.3} for v in (150, 500)]}
HIDDEN = {'shaft_friction': {'c_f': 3000.0}}
NOISE = 1.0
#: the node's force against the offline run of its file, N RMS (the same kernel on the same
#: depths and speeds: the depth from the pose, (p - e) . u, against the bag's, rounding only)
NODE_VS_FILE_N = 1e-9
#: the diagnosis' corrected figure (per-insertion specimen scales fitted) against the one of
#: the file it writes (scales 1), as a fraction of the fall the diagnosis states
SCALES_OF_FALL = 0.02
SCALES_PER_INSERTION = 4        # stiffness, fracture depth, rupture force, cutting

USER_MODULE = '''
import numpy as np
from tissue_force_ros.model.effects import EffectSpec, ParamSpec, register_effect

SPEC = EffectSpec(
    'loop_test_drag',
    (ParamSpec('k', 300.0, 0.0, 1.0e5, 'N/m', 'drag per metre of depth in contact'),
     ParamSpec('m_a', 0.05, 0.0, 10.0, 'kg', 'mass term on the measured acceleration')),
    ('deformation', 'cutting'), False,
    'A drag of {k:.3g} N/m and a mass term of {m_a:.3g} kg.', {'k': 0.0, 'm_a': 0.0})


def term(ctx, k, m_a):
    """N: k x in contact, plus m_a a (ctx.a: the previous sample's speed is needed)."""
    return np.where(ctx.x > 0, k * ctx.x, 0.0) + m_a * ctx.a


register_effect(SPEC, term, stream_window=2)
'''

#: every effect of the library at a value it shows at, SI
ALL_NINE = {
    'shaft_friction': {'c_f': 2000.0, 'v_s': 5e-4},
    'slow_relaxation': {'K2': 1.0e4, 'tau2': 1.0},
    'secondary_fracture': {'dF': 50.0, 'w': 1e-3, 'x2': 0.0125},
    'sensor_bias_drift': {'b0': 1.5, 'b1': 0.8},
    'sensor_delay': {'delay': 0.004},
    'tool_inertia': {'m': 0.5},
    'contact_offset': {'x0': 0.0005},
    'tissue_motion': {'A': 3e-4, 'f': 2.0, 'phi': 0.7},
    'tool_compliance': {'k_t': 1.0e6},
}


def test_every_effect_streams_with_the_batch_equations(tmp_path):
    from tissue_force_ros.model import Effects, ThreePhaseModel
    from tissue_force_ros.model.effects import unregister_effect
    from tissue_force_ros.model.motion import build_motion
    from tissue_force_ros.model.presets import sheep_cof_2019

    module = tmp_path / 'loop_test_effects.py'
    module.write_text(USER_MODULE)
    overrides = {'effects_modules': str(module), 'apply_sensor_effects': True,
                 'stale_timeout': 0.25, 'max_extrapolation': 0.1}
    for name, values in ALL_NINE.items():
        overrides[f'effects.{name}.enabled'] = True
        overrides.update({f'effects.{name}.{k}': v for k, v in values.items()})
    user = {'k': 400.0, 'm_a': 0.05}
    motion = build_motion({'rate_hz': 1000, 'accel': 0.5, 'approach': 0.001, 'insertions': [
        {'speed': '400 mm/min', 'depth': '13 mm', 'hold': 0.2, 'pause': 0.1}]})
    overrides.update({'effects.loop_test_drag.enabled': True,
                      **{f'effects.loop_test_drag.{k}': v for k, v in user.items()}})
    graph = None
    try:
        # the user effect's parameters exist once the node imported effects_modules (first)
        graph = Graph(overrides, trace=20000)
        node = graph.node
        assert list(node._model.effects) == list(ALL_NINE) + ['loop_test_drag']
        assert wait_for(lambda: graph.phases, 3.0), 'no latched phase from the node'
        time.sleep(0.3)
        start, stamps, _, _ = graph.stream(motion.t[-1],
                                           lambda t: np.interp(t, motion.t, motion.x),
                                           lambda t: np.interp(t, motion.t, motion.v))
        wait_for(lambda: any(m.kind_name == 'STALE' for m in graph.events), 3.0)
        time.sleep(0.05)
        closing, graph = graph, None
        closing.close()
        trace, t0_ns = list(node.trace), node._t0_ns
        # the effects' time origin is the stamp of the first accepted pose
        assert t0_ns == stamps[0]
        first = next(i for i, r in enumerate(trace) if r[6] != 6)
        rows = trace[first:]
        # the steps' instants (the last column: what each step's depth stands for) never go
        # back; a reset would have set the time origin to a later stamp (checked above)
        tick = np.array([r[8] for r in rows], dtype=np.int64)
        assert np.all(np.diff(tick) >= 0)
        x = np.array([r[1] for r in rows])
        v = np.array([r[2] for r in rows])
        f_node = np.array([r[4] for r in rows])
        t = (tick - t0_ns) / NS
        # the same effects built here, run by the batch simulator over the node's own inputs
        sim = ThreePhaseModel(sheep_cof_2019(), Effects({**ALL_NINE, 'loop_test_drag': user})) \
            .simulate(t, x, v, dt0=rows[0][3])
        base = ThreePhaseModel(sheep_cof_2019(), Effects(ALL_NINE)).simulate(
            t, x, v, dt0=rows[0][3]).force
    finally:
        if graph is not None:
            graph.close()
        unregister_effect('loop_test_drag')
        sys.modules.pop('tissue_force_user_effects_loop_test_effects', None)
    assert sim.event_indices(0).size == 1          # it reached the fracture (and cutting)
    # to 1e-9 N or 1e-11 of the force: the node's time steps and the batch's differ by
    # rounding, and tool compliance solves the tip at each tick; the fracture laws read the
    # tip's speed, resolved from its depth over dt, so X_f(v) and the force of a tip resting
    # on it, k_t (x - X_f), are resolved to k_t X_f' (depth's spacing)/dt, ~2e-9 N here
    np.testing.assert_allclose(f_node, sim.force, rtol=1e-11, atol=1e-9)
    assert np.all(np.isfinite([r[5] for r in rows]))
    assert np.max(np.abs(sim.force - base)[x > 0]) > 1.0      # the user term acted, N
    assert np.max(np.abs(base)) > 200.0


# --- the closed loop ---------------------------------------------------------------------------
def _write_bags(folder, seed, hidden=None):
    """
    Write one bag per insertion of :data:`MOTION`, all stamped from the same instant.

    Replayed one after the other, each next bag takes the node's clock back: the node resets
    the site (a new recording, as a looped replay) and counts the effects' time from its first
    pose, as the batch counts it from the bag's first sample.
    """
    from tissue_force_ros.bag.writer import BagWriter
    from tissue_force_ros.model import Effects, ThreePhaseModel
    from tissue_force_ros.model.presets import sheep_cof_2019
    from tissue_force_ros.recording import synthesize
    model = ThreePhaseModel(sheep_cof_2019(), Effects(HIDDEN if hidden is None else hidden))
    bags, recs = [], []
    for k, ins in enumerate(MOTION['insertions']):
        rec = synthesize(model, {**MOTION, 'insertions': [ins]}, noise_n=NOISE,
                         stiffness_cv=0.0, fracture_cv=0.0, seed=seed + k)
        t_ns = np.int64(1_700_000_000_000_000_000) + np.round(rec.t * 1e9).astype(np.int64)
        path = folder / f'hidden_friction_{k}.mcap'
        with BagWriter(str(path)) as bag:
            bag.write_setup(rec.frame, rec.entry_point, rec.axis)
            bag.write_pose('/tool/pose', t_ns, rec.position, rec.orientation, rec.frame)
            bag.write_twist('/tool/twist', t_ns, rec.linear, None, rec.frame)
            bag.write_wrench('/tool/wrench', t_ns, rec.force, rec.torque, rec.frame)
        bags.append(path)
        recs.append(rec)
    return bags, recs


def _lockstep_replay(params_file, recs, settings, timeout=5.0):
    """
    Play recordings onto a live force node loaded with ``params_file``, sample by sample.

    The node runs in sim time on the graph's own /clock (``Graph(sim_time=True)``, the file
    given as ``--params-file``, ``settings`` as parameter overrides). Per recorded sample: its
    pose and twist at its stamp, a wait until the node has accepted both, /clock at the stamp,
    a wait for the wrench of that tick (the first /clock one period before the first sample:
    its tick publishes 0 N while the node waits for a pose). So every sample gets exactly one
    tick holding exactly its own pose, whatever the host load (``tissue-force replay``
    publishes /clock first and lets a loaded host merge ticks). Each next recording starts
    from the same stamp: the clock goes back, and the node resets the site (RESET) as for a
    looped replay.

    :return: ``(wrenches, cuts)``: the Graph's wrench tuples ``(stamp ns, fx, fy, fz, ...)``
        and, per recording, the count of wrenches received by its end
    """
    from builtin_interfaces.msg import Time
    graph = Graph(settings, cli_args=['--ros-args', '--params-file', str(params_file)],
                  sim_time=True)
    clock = graph.clock_type()
    node = graph.node
    cuts = []
    try:
        assert wait_for(lambda: graph.drv.count_subscribers(graph.pose_pub.topic_name) > 0
                        and graph.drv.count_subscribers(graph.clock_pub.topic_name) > 0, 10.0)
        time.sleep(0.2)
        period = int(round(NS / settings['rate_hz']))
        for rec in recs:
            t_ns = np.int64(1_700_000_000_000_000_000) + np.round(rec.t * 1e9).astype(np.int64)
            # the clock one period before the first sample (its pose would be far ahead of a
            # clock at 0: future_stamp); for a later recording this is the jump back
            before = int(t_ns[0]) - period
            clock.clock = Time(sec=before // NS, nanosec=before % NS)
            graph.clock_pub.publish(clock)
            if not cuts:     # a tick there (0 N, waiting for a pose)
                assert wait_for(lambda: graph.wrenches and graph.wrenches[-1][0] == before,
                                timeout, step=1e-4), 'no tick before the first sample'
            else:            # the jump back: the node forgets the input (rcl restarts the
                # timer one period on, at the first sample)
                assert wait_for(lambda: node._pose_ns is None, timeout, step=1e-4), 'no jump'
            for k in range(rec.t.size):
                stamp = int(t_ns[k])
                p, lin = rec.position[k], rec.linear[k]
                graph.pose_pub.publish(graph.pose_msg(stamp, p[2], x=p[0], y=p[1],
                                                      q=rec.orientation[k]))
                graph.twist_pub.publish(graph.twist_msg(stamp, lin[2], vx=lin[0]))
                assert wait_for(lambda: node._pose_ns == stamp
                                and node._gate.last_ns['twist'] == stamp, timeout,
                                step=1e-4), ('pose not taken', k)
                clock.clock = Time(sec=stamp // NS, nanosec=stamp % NS)
                graph.clock_pub.publish(clock)
                assert wait_for(lambda: graph.wrenches and graph.wrenches[-1][0] == stamp,
                                timeout, step=1e-4), ('no wrench', k)
            cuts.append(len(graph.wrenches))
        assert sum(m.kind_name == 'RESET' for m in graph.events) == len(recs) - 1
        assert not any(m.kind_name in ('FAULT', 'STALE') for m in graph.events)
    finally:
        graph.close()
    return list(graph.wrenches), cuts


def _file_figure(trials, per_trial):
    """Return the NRMSD over all samples from per-trial NRMSDs (each over its own span)."""
    f = np.concatenate([tr.f for tr in trials])
    sse = sum((r * np.ptp(tr.f)) ** 2 * tr.f.size for r, tr in zip(per_trial, trials))
    return float(np.sqrt(sse / f.size) / np.ptp(f))


def test_diagnosed_file_on_the_live_node_lowers_the_nrmsd_as_stated(tmp_path):
    from tissue_force_ros.bag import read_bag
    from tissue_force_ros.bag.trials import load_trials
    from tissue_force_ros.cli.main import main
    from tissue_force_ros.diagnose.given_model import given_predictions, load_given
    from tissue_force_ros.identify.three_phase_fit import nrmsd
    from tissue_force_ros.model.paramfile import load_params, write_params
    from tissue_force_ros.model.presets import sheep_cof_2019

    t_start = time.monotonic()
    bags, recs = _write_bags(tmp_path, seed=7)
    given, fixed = tmp_path / 'given.yaml', tmp_path / 'fixed.yaml'
    write_params(str(given), 'three_phase', sheep_cof_2019())
    js = tmp_path / 'diagnosis.json'
    assert main(['diagnose', *map(str, bags), '--params', str(given), '--json', str(js),
                 '--params-out', str(fixed), '--candidates',
                 'shaft_friction,sensor_bias_drift,tissue_motion', '--no-heldout',
                 '--calibration-sets', '0', '--quiet']) == 0
    doc = json.loads(js.read_text())
    g = doc['given_model']
    assert g['missing_effects'] == ['shaft_friction'], g['sentence']
    stated_given, stated_corrected = g['nrmsd']['given'], g['nrmsd']['corrected']
    assert stated_corrected < 0.5 * stated_given
    t_diagnosed = time.monotonic() - t_start

    # the diagnosis' figures against the offline run of each file over the recordings
    trials = load_trials(list(map(str, bags)))
    assert len(trials) == len(bags)
    f_all = np.concatenate([tr.f for tr in trials])
    offline = {key: [s.force for s in given_predictions(load_given(str(path)), trials)]
               for key, path in (('given', given), ('fixed', fixed))}
    assert nrmsd(f_all, np.concatenate(offline['given'])) == pytest.approx(stated_given,
                                                                           rel=1e-9)
    extra = load_params(str(fixed))[3]
    stated_file = _file_figure(trials, extra['fit']['trial_nrmsd_file'])
    assert nrmsd(f_all, np.concatenate(offline['fixed'])) == pytest.approx(stated_file,
                                                                           rel=1e-9)
    # per bag: the recorded stamps, the measured axial force, each file's offline force
    per_bag = []
    for bag, rec, tr in zip(bags, recs, trials):
        w = read_bag(str(bag))['/tool/wrench']
        k_of = np.searchsorted((w.stamp_ns - w.stamp_ns[0]) * 1e-9, tr.t - 1e-7)
        measured = -(w.force @ np.asarray(rec.axis, dtype=float))     # + resisting
        assert np.allclose(measured[k_of], tr.f, atol=1e-9)
        pred = {}
        for key in offline:
            pred[key] = np.full(w.stamp_ns.size, np.nan)
            pred[key][k_of] = offline[key][len(per_bag)]
        per_bag.append((w.stamp_ns, measured, pred))

    rec = recs[0]
    got, cuts = {}, []
    for key, path in (('given', given), ('fixed', fixed)):
        got[key], cut = _lockstep_replay(path, recs, {
            'rate_hz': RATE, 'axis': [float(c) for c in rec.axis],
            'entry_point': [float(c) for c in rec.entry_point], 'workspace_radius': 1.0})
        cuts.append(cut)
    cuts = [{'given': cg, 'fixed': cf} for cg, cf in zip(*cuts)]

    n_total = sum(b[0].size for b in per_bag)
    figures = {}
    for key, stated in (('given', stated_given), ('fixed', stated_file)):
        f, node_f, off_f = [], [], []
        lo = 0
        for (stamps, measured, pred), cut in zip(per_bag, cuts):
            rows = got[key][lo:cut[key]]
            lo = cut[key]
            rows = [r for r in rows if r[0] != stamps[0] - round(NS / RATE)]   # the pre-tick
            ticks = np.array([r[0] for r in rows], dtype=np.int64)
            # one wrench per tick, at a replayed stamp (the next bag takes the clock back: the
            # node resets the site, RESET, and counts the effects' time from its first pose)
            assert np.isin(ticks, stamps).all(), key
            idx = np.searchsorted(stamps, ticks)
            forces = np.array([r[1] * rec.axis[0] + r[2] * rec.axis[1] + r[3] * rec.axis[2]
                               for r in rows])
            keep = np.isfinite(pred[key][idx])
            f.append(measured[idx[keep]])
            node_f.append(-forces[keep])
            off_f.append(pred[key][idx[keep]])
        f, node_f, off_f = map(np.concatenate, (f, node_f, off_f))
        # a loaded host merges ticks when two /clock steps come before the timer is served
        assert f.size == n_total, (key, f.size, n_total)     # lock-step: every sample
        span = float(np.ptp(f_all))
        n_node = float(np.sqrt(np.mean((f - node_f) ** 2)) / span)
        n_off = float(np.sqrt(np.mean((f - off_f) ** 2)) / span)
        dev_n = float(np.sqrt(np.mean((node_f - off_f) ** 2)))
        figures[key] = n_node
        print(f'{key}: node NRMSD {n_node:.4%} over {f.size} of {n_total} samples, offline '
              f'{n_off:.4%}, node vs offline {dev_n:.3g} N RMS; stated {stated:.4%}')
        assert np.all(np.isfinite(node_f))
        assert dev_n <= NODE_VS_FILE_N, (key, dev_n)
        assert abs(n_node - stated) <= NODE_VS_FILE_N / span, (key, n_node, stated)
    sigma = float(doc['noise_n'])
    k = SCALES_PER_INSERTION * len(trials)
    noise_part = (k + 3.0 * math.sqrt(2.0 * k)) * (sigma / span) ** 2 / (
        2.0 * n_total * stated_corrected)
    scales = stated_file - stated_corrected
    fall = stated_given - stated_corrected
    print(f'fall: node {figures["given"]:.4%} -> {figures["fixed"]:.4%}, diagnosis '
          f'{stated_given:.4%} -> {stated_corrected:.4%} with the per-insertion scales '
          f'({stated_file:.4%} without them: {scales * 100:+.4f} pp, {scales / fall:.2%} of '
          f'the fall; noise alone would give up to {noise_part * 100:.4f} pp); diagnose '
          f'{t_diagnosed:.1f} s, total {time.monotonic() - t_start:.1f} s')
    assert 0.0 <= scales <= SCALES_OF_FALL * fall
    assert abs(figures['fixed'] - stated_corrected) <= SCALES_OF_FALL * fall \
        + NODE_VS_FILE_N / span
    assert figures['fixed'] / figures['given'] == pytest.approx(
        stated_corrected / stated_given, abs=SCALES_OF_FALL * fall / stated_given + 1e-9)


CABLE_MODULE = '''
import numpy as np
from tissue_force_ros.model.effects import EffectSpec, ParamSpec, register_effect

SPEC = EffectSpec(
    'loop_cable_drag',
    (ParamSpec('k_c', 500.0, 0.0, 1.0e5, 'N/m', 'drag of a cable per metre of depth'),),
    ('retract',), False,
    'A cable pulls back with {k_c:.3g} N per metre of depth while the tool retracts.',
    {'k_c': 0.0})


def term(ctx, k_c):
    """N: -k_c x while retracting in the tissue (pointwise: one sample)."""
    return np.where((ctx.v < 0) & (ctx.x > 0), -k_c * ctx.x, 0.0)


register_effect(SPEC, term, stream_window=1)
'''


def test_a_user_effect_found_by_diagnose_streams_from_its_params_out_file(tmp_path):
    """
    The loop for a user effect.

    ``diagnose --effects-module M.py --params-out FIXED`` names a hidden cable drag
    (``k_c`` 1500 N/m), FIXED carries it and ``effects_modules: M.py`` (absolute), and a live
    node loaded with FIXED (it imports M.py itself) streams it: over every sample its force is
    the offline run of FIXED, to 1e-9 N.
    """
    from tissue_force_ros.bag.trials import load_trials
    from tissue_force_ros.cli.main import main
    from tissue_force_ros.diagnose.given_model import given_predictions, load_given
    from tissue_force_ros.model.effects import unregister_effect
    from tissue_force_ros.model.paramfile import load_params, write_params
    from tissue_force_ros.model.presets import sheep_cof_2019

    module = tmp_path / 'loop_cable.py'
    module.write_text(CABLE_MODULE)
    from tissue_force_ros.model.effects import load_effects_module
    try:
        load_effects_module(str(module))     # to simulate the recordings with it
        bags, recs = _write_bags(tmp_path, seed=11, hidden={'loop_cable_drag': {'k_c': 1500.0}})
        given, fixed = tmp_path / 'given.yaml', tmp_path / 'fixed.yaml'
        write_params(str(given), 'three_phase', sheep_cof_2019())
        js = tmp_path / 'diagnosis.json'
        assert main(['diagnose', *map(str, bags), '--params', str(given), '--json', str(js),
                     '--params-out', str(fixed), '--effects-module', str(module),
                     '--candidates', 'loop_cable_drag,shaft_friction', '--no-heldout',
                     '--calibration-sets', '0', '--quiet']) == 0
        doc = json.loads(js.read_text())
        assert doc['given_model']['missing_effects'] == ['loop_cable_drag'], \
            doc['given_model']['sentence']
        _, _, effects, extra = load_params(str(fixed))
        assert 'loop_cable_drag' in effects and extra['effects_modules'] == str(module)
        assert effects['loop_cable_drag']['k_c'] == pytest.approx(1500.0, rel=0.1)
        trials = load_trials(list(map(str, bags)))
        offline = given_predictions(load_given(str(fixed)), trials)
        rec = recs[0]
        wrenches, cuts = _lockstep_replay(fixed, recs, {
            'rate_hz': RATE, 'axis': [float(c) for c in rec.axis],
            'entry_point': [float(c) for c in rec.entry_point], 'workspace_radius': 1.0})
    finally:
        unregister_effect('loop_cable_drag')
        sys.modules.pop('tissue_force_user_effects_loop_cable', None)
    lo = 0
    for rec, tr, sim, cut in zip(recs, trials, offline, cuts):
        rows = [w for w in wrenches[lo:cut] if w[0] >= 1_700_000_000_000_000_000]
        lo = cut
        node_f = -np.array([w[1] * rec.axis[0] + w[2] * rec.axis[1] + w[3] * rec.axis[2]
                            for w in rows])
        assert node_f.size == rec.t.size
        k_of = np.round(tr.t / (1.0 / RATE)).astype(int)    # the trial's samples in the bag
        assert float(np.sqrt(np.mean((node_f[k_of] - sim.force) ** 2))) <= NODE_VS_FILE_N
        assert np.max(np.abs(sim.force - sim.tissue_force)) > 5.0     # the drag acted, N


BATCH_ONLY_MODULE = """
import numpy as np
from tissue_force_ros.model.effects import EffectSpec, ParamSpec, register_effect

register_effect(EffectSpec(
    'loop_cumulative', (ParamSpec('c', 1.0, 0.0, 10.0, 'N/m', 'drag on the path so far'),),
    ('cutting',), False, 'Drag of {c:.3g} N/m on the path.', {'c': 0.0}),
    lambda ctx, c: c * np.cumsum(np.abs(np.diff(ctx.x, prepend=ctx.x[:1]))))
"""


@pytest.mark.parametrize('case', ['missing module', 'module raises', 'batch-only effect'])
def test_the_node_refuses_what_it_cannot_stream(tmp_path, case):
    """A module that cannot be imported, or a user effect without a stream window: no node."""
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter
    from tissue_force_ros.model.effects import unregister_effect
    from tissue_force_ros.nodes.force_node import ForceNode

    module = tmp_path / 'loop_refused.py'
    overrides = [Parameter('effects_modules', value=str(module))]
    if case == 'missing module':
        words = 'no such file'
    elif case == 'module raises':
        module.write_text('raise RuntimeError("broken rig module")\n')
        words = 'RuntimeError: broken rig module'
    else:
        module.write_text(BATCH_ONLY_MODULE)
        overrides.append(Parameter('effects.loop_cumulative.enabled', value=True))
        words = 'loop_cumulative cannot stream'
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        with pytest.raises(ValueError, match=words):
            ForceNode(context=ctx, parameter_overrides=overrides,
                      cli_args=['--ros-args', '-r', f'__ns:=/refused{abs(hash(case)) % 10**6}'])
    finally:
        rclpy.try_shutdown(context=ctx)
        unregister_effect('loop_cumulative')
        sys.modules.pop('tissue_force_user_effects_loop_refused', None)
