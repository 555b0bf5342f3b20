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
The mismatch watch's pure core (``tissue_force_ros.watch``), without ROS: closed forms.

- the running sums' specimen fit equals numpy's least squares (hypothesis);
- the noise meter ignores each free visit's offset (hypothesis) and finds the level;
- a constant bias out of contact: an ERROR in ``free`` shaped ``bias``, screened as
  ``sensor_bias_drift``, its size the bias in noise units;
- a residual proportional to speed times the shaft past the rupture screens as
  ``shaft_friction`` (its viscous part), with ``b_f`` recovered;
- a residual that is a specimen scale of the model force: no ERROR; WARN only beyond
  ``specimen_tolerance``;
- a specimen of its own (stiffness, fracture depth and force, cutting law) through the stop,
  hold and retraction of a fast insertion, predicted with the speed a few input periods off
  (the node's sampling): no ERROR; the same insertion with a hidden shaft friction: an ERROR
  while cutting;
- each insertion its own specimen terms, also when the tip enters the cut site again without a
  reset (the cutting episode ends at EXIT);
- white noise alone: nothing; the monitor shows residual and mismatch.
"""

import math

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

from tissue_force_ros.model import phases as ph
from tissue_force_ros.model import ThreePhaseModel
from tissue_force_ros.model.presets import sheep_cof_2019
from tissue_force_ros.watch import MismatchWatcher, WatchConfig
from tissue_force_ros.watch.screen import screen
from tissue_force_ros.watch.stats import excess_test, NoiseMeter, specimen_fit, Sums
from tissue_force_ros.watch.watcher import CUTTING, DEFORMATION, ERROR, FREE, WARN

T0 = 1_700_000_000_000_000_000


@settings(max_examples=40, deadline=None)
@given(st.integers(min_value=5, max_value=300), st.floats(-2.0, 2.0), st.floats(-50, 50),
       st.integers(0, 2 ** 31 - 1))
def test_specimen_fit_is_least_squares(n, scale, offset, seed):
    rng = np.random.default_rng(seed)
    f = rng.uniform(0.0, 500.0, n)
    g = rng.normal(0.0, 1e4, n)
    r = scale * f + offset * (f > 0) + rng.normal(0.0, 1.0, n)
    s = Sums.of(np.arange(n), r, f, np.zeros(n), np.zeros(n), np.zeros(n), g)
    for terms in (('F',), ('F', '1'), ('F', 'g', '1')):
        coefs, rss = specimen_fit(s, terms)
        cols = {'F': f, 'g': g, '1': (f > 0).astype(float)}
        X = np.column_stack([cols[t] for t in terms])
        beta, *_ = np.linalg.lstsq(X, r, rcond=None)
        ref = float(np.sum((r - X @ beta) ** 2))
        assert rss == pytest.approx(ref, rel=1e-6, abs=1e-6 * float(r @ r))


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-100.0, 100.0), min_size=2, max_size=6), st.floats(0.1, 5.0),
       st.integers(0, 2 ** 31 - 1))
def test_noise_meter_ignores_each_visits_offset(offsets, sigma, seed):
    rng = np.random.default_rng(seed)
    meter = NoiseMeter()
    for off in offsets:
        for r in off + sigma * rng.standard_normal(400):
            meter.add(float(r))
        meter.end_visit()
    assert meter.sigma() == pytest.approx(sigma, rel=0.15)
    assert meter.rho() < 0.2


def test_excess_of_a_constant_bias_over_white_noise_is_its_square():
    """For r = b + white noise of level sigma: excess b^2 / sigma^2, size b / sigma, bias z."""
    n, sigma, b = 20000, 1.0, 2.0
    rng = np.random.default_rng(0)
    r = b + sigma * rng.standard_normal(n)
    z = np.zeros(n)
    t = excess_test(Sums.of(np.arange(n), r, z, z, z, z), sigma)
    se = math.sqrt(2.0 / n) + 2 * b / math.sqrt(n)          # the noise's and the cross term's
    assert t.excess == pytest.approx(b * b / sigma ** 2, abs=4 * se)
    assert t.size == pytest.approx(b / sigma, rel=0.02)
    assert t.bias_z == pytest.approx(b / sigma * math.sqrt(n), rel=0.02)
    assert t.significant(5.0, 1.5, bias=True)
    assert not excess_test(Sums.of(np.arange(n), r - b, z, z, z, z), sigma).significant(
        5.0, 1.5, bias=True)


def _feed(w, t_ns, x, v, f, phase, events, measured):
    for k in range(t_ns.size):
        w.predict(int(t_ns[k]), float(x[k]), float(v[k]), float(f[k]), int(phase[k]),
                  int(events[k]))
        w.measured(int(t_ns[k]), float(measured[k]))
    w.site_reset()
    return w.poll()


def test_a_constant_bias_out_of_contact_is_an_error_shaped_bias():
    rng = np.random.default_rng(1)
    n = 1500                             # 6 s at 250 Hz, the tip held 5 mm above the tissue
    t_ns = T0 + np.arange(n) * 4_000_000
    x = np.full(n, -0.005)
    zeros = np.zeros(n)
    measured = 2.0 + rng.normal(0.0, 1.0, n)     # a sensor offset of 2 noise units
    w = MismatchWatcher(WatchConfig(noise_n=1.0), model=ThreePhaseModel(sheep_cof_2019()))
    events = _feed(w, t_ns, x, zeros, zeros, np.full(n, ph.FREE), np.zeros(n, int), measured)
    assert events and all(e.region == FREE and e.level == ERROR for e in events)
    e = events[0]
    assert 'bias' in e.shape
    assert e.bias_n == pytest.approx(2.0, abs=0.3) and e.bias_noise == pytest.approx(2.0, abs=0.3)
    assert e.size == pytest.approx(2.0, abs=0.3)
    assert (e.t_to_ns - T0) * 1e-9 < 1.0            # found within a second
    assert e.effects and e.effects[0].effect == 'sensor_bias_drift', e.detail


def test_a_residual_with_speed_past_the_rupture_screens_as_friction():
    model = ThreePhaseModel(sheep_cof_2019())
    dt = 0.004
    t = np.arange(0.0, 14.0, dt)
    # in to 20 mm at 8 mm/s, back and forth at 2-8 mm/s past the rupture: the speed varies
    v = np.where(t < 2.5, 0.008, 0.005 * np.sin(2 * np.pi * 0.4 * (t - 2.5)) + 0.003 *
                 np.sign(np.sin(2 * np.pi * 0.4 * (t - 2.5))))
    x = np.cumsum(v) * dt - 0.002
    sim = model.simulate(t, x, v)
    i_f = int(sim.event_indices(ph.EV_FRACTURE)[0])
    ell = np.maximum(x - x[i_f], 0.0)
    b_f = 2.0e5                            # N s / m^2: 1.6 N at 8 mm/s past 1 mm of shaft
    r = b_f * v * ell
    mask = (np.arange(t.size) > i_f + 100) & (sim.phase != ph.FREE)
    found = screen(model, t, x, v, r, mask)
    assert found and found[0].effect == 'shaft_friction', found
    assert found[0].score > 0.9
    assert found[0].strengths['b_f'] == pytest.approx(b_f, rel=0.3)


@pytest.mark.parametrize('b_share, seed', [(0.0, s) for s in range(4)] + [(0.5, 4)])
def test_friction_inwards_at_one_speed_screens_as_friction(b_share, seed):
    """
    The bounded fit keeps both strengths of a friction at one speed >= 0.

    At one speed, up to a 2 % jitter (ticks on a loaded host), c_f ell and b_f |v| ell
    are nearly one column: the bounded fit keeps both strengths >= 0 (an unbounded split
    gave one a negative value and the friction a score of 0).
    """
    model = ThreePhaseModel(sheep_cof_2019())
    dt = 0.004
    t = np.arange(0.0, 4.0, dt)
    rng = np.random.default_rng(seed)
    v = 0.005 * (1.0 + 0.02 * rng.standard_normal(t.size))   # in to 18 mm at 5 mm/s
    x = np.cumsum(v) * dt - 0.002
    sim = model.simulate(t, x, v)
    i_f = int(sim.event_indices(ph.EV_FRACTURE)[0])
    ell = np.maximum(x - x[i_f], 0.0)
    c_f = 2000.0                               # N/m: 16 N over 8 mm of shaft
    r = c_f * ell * (1.0 - b_share) + c_f * b_share * ell * np.abs(v) / 0.005
    r += rng.normal(0.0, 0.3, t.size)
    mask = (np.arange(t.size) > i_f + 50) & (sim.phase != ph.FREE)
    found = {m.effect: m for m in screen(model, t, x, v, r, mask, top=9)}
    assert found['shaft_friction'].score > 0.9, found
    assert all(val >= 0.0 for val in found['shaft_friction'].strengths.values())


def test_a_specimen_scale_is_no_error_and_warns_only_beyond_the_tolerance():
    model = ThreePhaseModel(sheep_cof_2019())
    dt = 0.004
    t = np.arange(0.0, 2.0, dt)
    x = -0.004 + 0.004 * t                 # 4 mm of air at 4 mm/s, then 4 mm of deformation
    v = np.full(t.size, 0.004)
    sim = model.simulate(t, x, v)
    assert not sim.event_indices(ph.EV_FRACTURE).size
    rng = np.random.default_rng(3)
    t_ns = T0 + np.round(t * 1e9).astype(np.int64)
    for scale, want in ((1.05, set()), (1.3, {WARN})):
        measured = scale * sim.force + rng.normal(0.0, 1.0, t.size)
        w = MismatchWatcher(WatchConfig(noise_n=1.0, specimen_tolerance=0.1), model=model)
        events = _feed(w, t_ns, x, v, sim.force, sim.phase, sim.events, measured)
        assert {e.level for e in events if e.region == DEFORMATION} == want, \
            [e.detail for e in events]
        if want:
            e = [e for e in events if e.region == DEFORMATION][0]
            assert e.specimen_scale == pytest.approx(scale, rel=0.02)


FAST = {'rate_hz': 250, 'accel': 0.05, 'approach': 0.005, 'repeats': 1, 'insertions': [
    {'speed': '500 mm/min', 'depth': '20 mm', 'hold': 2.0, 'pause': 0.5}]}


def _fast_insertion(specimen, effects=None, seed=5):
    """
    Return the measured force of a specimen and the nominal model's prediction.

    The speed is as given.
    """
    from tissue_force_ros.model import Effects
    from tissue_force_ros.recording import synthesize
    p = sheep_cof_2019()
    rec = synthesize(ThreePhaseModel(p.scaled(*specimen), Effects(effects or {})), FAST,
                     noise_n=1.0, seed=seed)
    return rec, p


@pytest.mark.parametrize('specimen', [(1.03, 1.01, 1.02, 0.97), (0.97, 0.99, 0.98, 1.05)])
@pytest.mark.parametrize('lag', [-3, 0, 2])
def test_a_specimen_through_the_stop_hold_and_retraction_is_no_error(specimen, lag):
    rec, p = _fast_insertion(specimen)
    v = rec.speed.copy()            # the node's speed may be a few input periods off its depth
    if lag > 0:
        v[lag:] = rec.speed[:-lag]
    elif lag < 0:
        v[:lag] = rec.speed[-lag:]
    model = ThreePhaseModel(p)
    sim = model.simulate(rec.t, rec.depth, v)
    assert sim.event_indices(ph.EV_FRACTURE).size == 1
    t_ns = T0 + np.round(rec.t * 1e9).astype(np.int64)
    w = MismatchWatcher(WatchConfig(noise_n=1.0, screen=False), model=model)
    events = _feed(w, t_ns, rec.depth, v, sim.force, sim.phase, sim.events, rec.axial_force)
    assert not [e for e in events if e.level == ERROR], [e.detail for e in events]
    # the front offset and the off-cruise force released behind the front: none left there
    assert w.regions[CUTTING].n > 500


def test_a_hidden_shaft_friction_on_the_same_insertion_is_an_error_while_cutting():
    rec, p = _fast_insertion((1.03, 1.01, 1.02, 0.97),
                             {'shaft_friction': {'c_f': 3000.0}})
    model = ThreePhaseModel(p)
    sim = model.simulate(rec.t, rec.depth, rec.speed)
    t_ns = T0 + np.round(rec.t * 1e9).astype(np.int64)
    w = MismatchWatcher(WatchConfig(noise_n=1.0, screen=False), model=model)
    events = _feed(w, t_ns, rec.depth, rec.speed, sim.force, sim.phase, sim.events,
                   rec.axial_force)
    assert [e for e in events if e.level == ERROR and e.region == CUTTING], \
        [e.detail for e in events]


def test_each_insertion_has_its_own_specimen_terms_even_without_a_reset():
    # two passes through a cut site, no reset between: the second is another trial (SPEC 4),
    # its front offset its own (+8 N, then -8 N: one offset for both would be an ERROR)
    rng = np.random.default_rng(6)
    rows = []                                   # (phase, model force, measured offset, event)
    for offset in (8.0, -8.0):
        rows += [(ph.FREE if not rows else ph.EXITED, 0.0, 0.0, 0)] * 500
        rows += [(ph.CUTTING, 200.0, offset, 0)] * 750
        rows.append((ph.EXITED, 0.0, 0.0, 1 << ph.EV_EXIT))
    phase, f, off, events = (np.array(c) for c in zip(*rows))
    n = phase.size
    t_ns = T0 + np.arange(n) * 4_000_000
    x = np.where(f > 0, 0.015, -0.003)
    w = MismatchWatcher(WatchConfig(noise_n=1.0, screen=False))
    found = _feed(w, t_ns, x, np.zeros(n), f, phase, events, f + off + rng.normal(0, 1.0, n))
    assert not [e for e in found if e.level == ERROR], [e.detail for e in found]


def test_white_noise_alone_raises_nothing_and_the_noise_is_measured():
    rng = np.random.default_rng(4)
    n = 3000
    t_ns = T0 + np.arange(n) * 4_000_000
    phase = np.where(np.arange(n) < 1000, ph.FREE, ph.CUTTING)
    f = np.where(phase == ph.CUTTING, 200.0, 0.0)
    x = np.where(phase == ph.CUTTING, 0.015, -0.003)
    w = MismatchWatcher(WatchConfig())
    events = _feed(w, t_ns, x, np.zeros(n), f, phase, np.zeros(n, int),
                   f + rng.normal(0.0, 0.7, n))
    assert events == []
    assert w.sigma()[0] == pytest.approx(0.7, rel=0.1)
    assert w.regions[CUTTING].n == 2000 and w.counts['aligned'] == n


def test_samples_are_aligned_by_stamp_between_ticks():
    w = MismatchWatcher(WatchConfig(noise_n=1.0, rupture_window=0.0))
    w.predict(T0, 0.001, 0.0, 10.0, ph.DEFORMATION)
    w.measured(T0 + 2_500_000, 15.0)             # between the ticks: waits
    assert w.take_aligned() == []
    w.predict(T0 + 10_000_000, 0.002, 0.0, 20.0, ph.DEFORMATION)
    (t_ns, r, f, _), = w.take_aligned()
    assert t_ns == T0 + 2_500_000 and f == pytest.approx(12.5) and r == pytest.approx(2.5)
    w.measured(T0 - 10 ** 9, 1.0)                # older than the history: dropped
    assert w.counts['too_old'] == 1


def test_monitor_shows_residual_and_mismatch():
    from tissue_force_ros.cli.monitor import MonitorState
    state = MonitorState()
    state.add_residual(0.0, 0.0, -2.0)
    state.add_mismatch('ERROR', 'ERROR cutting: residual 11 x the noise')
    text = state.text()
    assert 'residual : |r' in text and '(measured - model)' in text
    assert 'mismatch : 1 received, latest ERROR: ERROR cutting' in text
