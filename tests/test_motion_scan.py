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
The last-resort scan of the tissue-motion frequency (three_phase.motion_scan).

Which insertions it scans, which coarse results it refines, when the engine runs it, and a short
recording whose motion only the scan finds: the short-recording probe f01 (0.25 mm at 0.25 Hz, the
four speeds once, seed 3201, the scan's tuning case) at 50 Hz, diagnosed with and without the scan,
and the scan alone on it and a second recording (seed 3202). The same short case on a seed not
looked at is in tests/test_concealed.py.
"""

from dataclasses import replace
import os
from types import SimpleNamespace

import numpy as np
from processes import outcome, run_selected
import pytest

from tissue_force_ros.bag.trials import load_trials
from tissue_force_ros.cases.concealed import score, SHORT_CASES, write_case
from tissue_force_ros.diagnose import engine, registry, run_diagnosis, three_phase
from tissue_force_ros.diagnose.backend import Backend
from tissue_force_ros.diagnose.three_phase import _lowest_minima, _scan_trials

SEED = 3201
RATE_HZ = 50


def _trial(bag, t0, speed, n=20):
    """
    Return a trial: an approach, the insertion at ``speed``, the retraction.

    The approach at 8 mm/s in free space, the insertion at ``speed``, retraction at 5 mm/s.
    """
    t = t0 + np.linspace(0.0, 5.0, n)
    x = np.concatenate([np.full(3, -1e-3), np.linspace(1e-4, 2e-2, n - 3)])
    v = np.concatenate([np.full(3, 8e-3), np.full(n - 8, speed), np.full(5, -5e-3)])
    return SimpleNamespace(bag=bag, t=t, x=x, v=v, f=np.zeros(n))


def test_the_scan_takes_the_first_insertions_of_every_speed_of_the_longest_recording():
    speeds = (1e-3, 2e-3, 4e-3)
    short = [_trial('a', 10.0 * k, v) for k, v in enumerate(speeds)]
    # recording b: 2 repeats of the three speeds, stored out of time order
    long_ = [_trial('b', 10.0 * k, speeds[k % 3] * (1.0 + 0.01 * (k // 3))) for k in range(6)]
    trials = short + long_[::-1]
    keep = _scan_trials(trials)
    assert [trials[k].t[0] for k in keep] == [0.0, 10.0, 20.0]
    assert {trials[k].bag for k in keep} == {'b'}
    # a speed first seen late: the run reaches it
    late = [_trial('c', 10.0 * k, v) for k, v in enumerate((1e-3, 1e-3, 2e-3, 1e-3, 3e-3))]
    assert [late[k].t[0] for k in _scan_trials(late)] == [0.0, 10.0, 20.0, 30.0, 40.0]
    assert _scan_trials([]) == []


def test_lowest_minima_are_local_minima_lowest_first():
    costs = [5.0, 3.0, 4.0, 9.0, 1.0, 2.0, 8.0, 7.0, np.inf, 6.0]
    assert _lowest_minima(costs, 2) == [4, 1]
    assert _lowest_minima(costs, 10) == [4, 1, 9, 7]
    assert _lowest_minima([np.inf, np.inf], 3) == []


def _backend(scan):
    """
    Return a backend whose only step is ``scan``.

    Any other step the engine took fails the test.
    """
    def fail(*args, **kwargs):
        pytest.fail('not expected')

    class ScanOnly(Backend):
        name = 'scan_only'
        baseline = refine = warm_start = settle = heldout = fit_extra = fail
        remap = starts = converge = final = restage = fail

        def scan(self, *args):
            return scan(*args)
    return ScanOnly()


@pytest.mark.parametrize('excess, runs', [(0.9 * engine.SCAN_EXCESS, False),
                                          (1.1 * engine.SCAN_EXCESS, True)])
def test_the_engine_scans_only_far_above_the_noise(excess, runs):
    trials = [SimpleNamespace(t=np.zeros(500)), SimpleNamespace(t=np.zeros(300))]
    current = SimpleNamespace(cost=excess * 0.5 * 800)
    called = []

    def scan(trials, fit, chosen, name, sigma, max_nfev, progress):
        called.append(name)
        return None                      # no fit: nothing is scored
    out = engine._last_resort(_backend(scan), trials, ['tissue_motion', 'sensor_delay'],
                              current, [], 1.0, None, None, None, False, 10, None, {}, [])
    assert out is None
    assert called == (['tissue_motion', 'sensor_delay'] if runs else [])
    # an effect already chosen is not scanned again
    called.clear()
    engine._last_resort(_backend(scan), trials, ['tissue_motion'], current, ['tissue_motion'],
                        1.0, None, None, None, False, 10, None, {}, [])
    assert called == []


def _scan_two(folder):
    """
    Run the scan alone on two short recordings (seeds 3201, 3202) from their settled baseline.

    One recording scanned, the result carried to the other (its phase read off what the
    motion-free model leaves). Return (truth, the scanned fit's motion, cost over n/2).
    """
    case, = SHORT_CASES
    case = replace(case, motion={**case.motion, 'rate_hz': RATE_HZ})
    truths = [write_case(case, folder, seed) for seed in (SEED, SEED + 1)]
    trials = load_trials([t['bag'] for t in truths])
    be = three_phase.THREE_PHASE
    base = be.baseline(trials)
    sigma = engine.noise_of(trials, base)
    base = be.settle(trials, base, [], [], sigma, 60)
    fit = three_phase.motion_scan(trials, base, [], 'tissue_motion', sigma, 20)
    return truths[0], dict(fit.effects['tissue_motion']), 2.0 * fit.cost / fit.ndata


def _diagnose(variant, folder):
    """Diagnose the short probe at 50 Hz with the backend's scan or without it."""
    folder = os.path.join(folder, variant)
    if variant == 'scan_two_recordings':
        return _scan_two(folder)
    case, = SHORT_CASES
    case = replace(case, motion={**case.motion, 'rate_hz': RATE_HZ})
    truths = [write_case(case, folder, SEED)]
    truth = truths[0]
    kept = registry.backend('three_phase')
    if variant == 'without_scan':      # this worker process only, put back below
        class WithoutScan(three_phase.ThreePhaseBackend):

            def scan(self, *args):
                return None
        registry.register_backend(WithoutScan(), replace=True)
    try:
        doc = run_diagnosis([t['bag'] for t in truths], calibration_sets=1)
    finally:
        registry.register_backend(kept, replace=True)
    return truth, doc


@pytest.fixture(scope='module')
def diagnosed(request, tmp_path_factory):
    return run_selected(request, str(tmp_path_factory.mktemp('motion_scan')), _diagnose,
                        ('test_short_recording_motion', 'test_scan_carries_the_motion'),
                        param='variant')


@pytest.mark.parametrize('variant', ['with_scan', 'without_scan'])
def test_short_recording_motion(variant, diagnosed):
    """
    The short recording's tissue motion, diagnosed with the scan and without it.

    Measured at 50 Hz: with the scan, tissue motion is named with A 1.5 % high, f 0.2 % low,
    held-out NRMSD 7.5 % -> 0.52 %. Without it, nothing else may be named: the motion is
    either left unexplained (when the baseline takes it into the specimen's scales and
    every candidate start moves away) or found from the candidates' own starts (since one
    cutting-law exponent per specimen replaced a cutting scale per trial, which took part
    of the motion).
    """
    truth, doc = outcome(diagnosed, variant)
    sc = score(truth, doc)
    assert not sc['false_claims'], sc['false_claims']
    if variant == 'without_scan':
        assert (sc['named'], doc['verdict']) in (([], 'unexplained_mismatch'),
                                                 (['tissue_motion'], 'missing_physics'))
        return
    assert doc['verdict'] == 'missing_physics' and sc['named'] == ['tissue_motion']
    found, = doc['findings']
    want = truth['effects']['tissue_motion']
    assert found['parameters']['A'] == pytest.approx(want['A'], rel=0.05)
    assert found['parameters']['f'] == pytest.approx(want['f'], rel=0.01)
    assert found['heldout_nrmsd_after'] * 3.0 < found['heldout_nrmsd_before']


@pytest.mark.parametrize('variant', ['scan_two_recordings'])
def test_scan_carries_the_motion(variant, diagnosed):
    """
    The scan's motion from the first of two recordings, carried to the second, lands at the truth.

    Two recordings: the scan's motion from the first, carried to the second, lands at the
    truth and near the noise (measured: A 0.12 % high, f 0.11 % high, 1.46 times
    the noise's cost; 45 s).
    """
    truth, motion, excess = outcome(diagnosed, variant)
    want = truth['effects']['tissue_motion']
    assert motion['A'] == pytest.approx(want['A'], rel=0.05)
    assert motion['f'] == pytest.approx(want['f'], rel=0.01)
    assert excess < 2.0


def test_the_motion_leaves_the_measured_drops_where_they_are(tmp_path):
    """
    The scan's coarse pass searches the measured drops once for every frequency.

    They are found on the measured depth with the force-side effects undone, and tissue motion (a
    depth term) undone leaves the force as it is. Checked on the probe's recording with the motion
    at two frequencies; a sensor bias drift (a force-side term) undone does move the force the
    search sees.
    """
    from tissue_force_ros.diagnose import candidates as cand
    from tissue_force_ros.diagnose.backend import without_effects

    case, = SHORT_CASES
    truth = write_case(replace(case, motion={**case.motion, 'rate_hz': RATE_HZ}),
                       str(tmp_path), SEED)
    trials = load_trials([truth['bag']])
    base = three_phase.THREE_PHASE.baseline(trials)
    plain = [d.index for d in three_phase._drops(trials, without_effects(trials, base))]
    for start in cand.motion_grid(trials, base.predict(trials), [0.1, 0.25]):
        start = {**start, 'A': 2.5e-4}
        moved = three_phase.with_motion(base, 'tissue_motion', start)
        undone = without_effects(trials, moved)
        assert [d.index for d in three_phase._drops(trials, undone)] == plain
        assert all(np.array_equal(u.f, tr.f) for u, tr in zip(undone, trials))
        assert not all(np.array_equal(u.x, tr.x) for u, tr in zip(undone, trials))
    biased = replace(base, effects=base.effects.copy().add('sensor_bias_drift', b0=0.0,
                                                           b1=0.5))
    undone = without_effects(trials, biased)
    assert not all(np.array_equal(u.f, tr.f) for u, tr in zip(undone, trials))
