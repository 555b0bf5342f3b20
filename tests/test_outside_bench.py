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
The outside-style bench: its reference simulator and its scorer (bench/refsim.py, outside.py).

refsim is the bench's ground truth, so it is checked here against the SPEC's closed forms and
against the independent recordings of ``../shared/outside``; the scorer's verdict logic is
checked on hand-made diagnosis JSONs. Nothing here runs the package's fit.
"""

import copy
import json
import math
import os
import sys

import numpy as np
import pytest

BENCH = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'bench')
sys.path.insert(0, BENCH)

import outside  # noqa: E402, I100 - after the sys.path line that finds bench/
import refsim  # noqa: E402

OUTSIDE = os.path.join(BENCH, '..', '..', 'shared', 'outside')

#: A specimen with a cutting floor, as ../shared/outside's (SI).
SPEC = {'fs_coeffs': [7889.4, 1878300.0, 7200000.0], 'K1': 60000.0, 'tau_s': 0.025,
        'xf_coeffs': [0.01921, -3.45, 360.0], 'ff_coeffs': [636.5, -170900.0, 17940000.0],
        'cut_slope_coeffs': [-40000.0, -3000000.0, 0.0, 0.0, 0.0], 'f_floor': 25.0,
        'delta_back': 0.0005}


def eq11(spec, v, x):
    """SPEC eq. 11: F_S(x) + K1 v tau (1 - exp(-x/(v tau)))."""
    tau = spec['tau_s']
    return refsim.fs_of(spec, x) + spec['K1'] * v * tau * (1.0 - np.exp(-x / (v * tau)))


def drive(spec, t, x, v, effects=None, trial=None):
    """Drive one site through analytic samples; return (force, site)."""
    site = refsim.Site(spec, trial or {}, effects or {})
    F = np.array([site.step(x[i], t[i] - t[i - 1] if i else 0.0, t[i], v[i])
                  for i in range(len(t))])
    return F, site


def insert_hold_retract(v_in, depth, hold, v_out, rate=1000.0):
    """Constant-speed insertion from x = 0, a hold, a constant-speed retraction to -1 mm."""
    t1 = depth / v_in
    t2 = t1 + hold
    t3 = t2 + (depth + 1e-3) / v_out
    t = np.arange(int(t3 * rate) + 1) / rate
    x = np.where(t <= t1, v_in * t, np.where(t <= t2, depth, depth - v_out * (t - t2)))
    v = np.where(t <= t1, v_in, np.where(t <= t2, 0.0, -v_out))
    return t, x, v, (t1, t2)


# ---------------------------------------------------------------------------------------------
# SPEC section 2

@pytest.mark.parametrize('spec', [SPEC, refsim.SHEEP_COF_2019], ids=['outside', 'sheep'])
@pytest.mark.parametrize('v_mm_min', [10.0, 100.0, 500.0])
@pytest.mark.parametrize('rate', [100.0, 1000.0])
def test_deformation_at_constant_speed_is_eq11(spec, v_mm_min, rate):
    v = v_mm_min * refsim.MM_MIN
    xf = refsim.poly(spec['xf_coeffs'], v)
    t = np.arange(int(0.95 * xf / v * rate)) / rate
    F, site = refsim.constant_speed_force(spec, v, t)
    assert not site.fractured
    np.testing.assert_allclose(F, eq11(spec, v, v * t), rtol=1e-11, atol=1e-9)


def test_fracture_point_and_cutting_law_with_floor():
    v = 200.0 * refsim.MM_MIN
    t = np.arange(int(0.030 / v * 1000.0)) / 1000.0
    F, site = refsim.constant_speed_force(SPEC, v, t)
    assert site.fractured and len(site.events) == 1
    xf = refsim.poly(SPEC['xf_coeffs'], v)
    i_f = int(np.argmax(v * t >= xf))                 # first sample at or past X_f(v)
    assert site.x_f == pytest.approx(v * t[i_f], abs=1e-15)
    assert site.F_f == pytest.approx(refsim.poly(SPEC['ff_coeffs'], v), rel=1e-14)
    a = refsim.poly(SPEC['cut_slope_coeffs'], v)
    assert a < 0.0
    law = np.maximum(SPEC['f_floor'], site.F_f + a * (v * t[i_f:] - site.x_f))   # eq. 29
    np.testing.assert_allclose(F[i_f:], law, rtol=1e-10, atol=1e-9)
    assert F[-1] == SPEC['f_floor']                  # the floor is reached and held
    assert np.all(F[:i_f] == pytest.approx(eq11(SPEC, v, v * t[:i_f]), rel=1e-11))


def test_hold_keeps_the_front_force_and_unloading_is_linear_over_delta_back():
    v = 400.0 * refsim.MM_MIN
    xf = refsim.poly(SPEC['xf_coeffs'], v)
    depth = xf + 2e-3
    t, x, vv, (t1, t2) = insert_hold_retract(v, depth, 1.0, 2e-3)
    F, site = drive(SPEC, t, x, vv)
    fc = site.F_c
    hold = (t > t1 + 1e-9) & (t <= t2)
    assert np.all(F[hold] == fc)                     # a stopped tool holds F_c
    back = t > t2
    expect = fc * np.maximum(0.0, 1.0 - (site.x_c - x[back]) / SPEC['delta_back'])
    expect[x[back] <= 0.0] = 0.0
    np.testing.assert_allclose(F[back], expect, rtol=1e-12, atol=1e-12)
    assert site.x_c == pytest.approx(depth, abs=1e-12)
    assert np.all(F[back & (x < depth - SPEC['delta_back'])] == 0.0)


def test_speed_change_keeps_the_front_force_continuous():
    v1, v2 = 400.0 * refsim.MM_MIN, 50.0 * refsim.MM_MIN
    xf = refsim.poly(SPEC['xf_coeffs'], v1)
    x1 = xf + 0.5e-3
    rate = 1000.0
    ta = x1 / v1
    tb = ta + 2e-3 / v2
    t = np.arange(int(tb * rate)) / rate
    x = np.where(t <= ta, v1 * t, x1 + v2 * (t - ta))
    vv = np.where(t <= ta, v1, v2)
    F, site = drive(SPEC, t, x, vv)
    after = t > ta + 2.0 / rate
    jump = np.max(np.abs(np.diff(F[after])))
    assert jump < abs(refsim.poly(SPEC['cut_slope_coeffs'], v2)) * v2 / rate * 1.01 + 1e-9


# ---------------------------------------------------------------------------------------------
# SPEC section 4

def test_bias_drift_is_exactly_b0_plus_b1_t():
    t = np.arange(0.0, 10.0, 0.004) + 3.0            # t counts from the first sample
    F = np.sin(t)
    y = refsim.sensor(t, F, np.zeros_like(t), {'sensor_bias_drift': {'b0': -2.0, 'b1': 0.04}})
    np.testing.assert_allclose(y - F, -2.0 + 0.04 * (t - t[0]), rtol=0, atol=1e-13)


def test_delay_and_inertia():
    t = np.arange(0.0, 2.0, 0.001)
    F = np.where(t > 1.0, 100.0, 0.0)
    a = np.cos(t)
    y = refsim.sensor(t, F, a, {'sensor_delay': {'delay': 0.05}})
    assert np.all(y[t <= 1.05 - 1e-9] == 0.0) and np.all(y[t > 1.051] == 100.0)
    y = refsim.sensor(t, F, a, {'tool_inertia': {'m': 0.3}})
    np.testing.assert_allclose(y - F, 0.3 * a, atol=1e-13)


def test_friction_is_zero_before_fracture_and_the_formula_after():
    v = 100.0 * refsim.MM_MIN
    xf = refsim.poly(SPEC['xf_coeffs'], v)
    t, x, vv, (t1, t2) = insert_hold_retract(v, xf + 4e-3, 1.0, 2e-3)
    fr = {'c_f': 2200.0, 'b_f': 1e5, 'v_s': 1e-4}
    F0, s0 = drive(SPEC, t, x, vv)
    F1, s1 = drive(SPEC, t, x, vv, {'shaft_friction': fr})
    pre = t < s0.events[0][1]
    assert np.all(F1[pre] == F0[pre])
    ell = np.maximum(0.0, x - s1.x_f)
    ell[~(t >= s0.events[0][1]) | (x <= 0.0)] = 0.0
    expect = np.tanh(vv / fr['v_s']) * (fr['c_f'] + fr['b_f'] * np.abs(vv)) * ell
    np.testing.assert_allclose(F1 - F0, expect, rtol=1e-9, atol=1e-9)
    assert np.min(F1 - F0) < -5.0                    # it resists the retraction: F < 0


def test_slow_relaxation_adds_a_second_eq11_branch_and_is_not_clipped_after_fracture():
    v = 100.0 * refsim.MM_MIN
    xf = refsim.poly(SPEC['xf_coeffs'], v)
    K2, tau2 = 8000.0, 0.8
    t, x, vv, (t1, t2) = insert_hold_retract(v, xf + 3e-3, 2.0, 2e-3)
    F0, s0 = drive(SPEC, t, x, vv)
    F1, s1 = drive(SPEC, t, x, vv, {'slow_relaxation': {'K2': K2, 'tau2': tau2}})
    pre = t < s0.events[0][1]
    branch = K2 * v * tau2 * (1.0 - np.exp(-x[pre] / (v * tau2)))
    np.testing.assert_allclose(F1[pre] - F0[pre], branch, rtol=1e-9, atol=1e-9)
    # during the hold it decays with tau2
    h = (t > t1 + 0.1) & (t < t2)
    d = (F1 - F0)[h]
    np.testing.assert_allclose(d[1:] / d[:-1], math.exp(-1e-3 / tau2), rtol=1e-9)
    # a retraction behind the front pulls: F -> -K2 tau2 |v| once F_c is unloaded
    late = (t > t2 + 1.5) & (x > 1e-3)
    assert np.all(F0[late] == 0.0)
    i2 = int(np.nonzero(t <= t2)[0][-1])
    f2 = F1[i2] - F0[i2]
    e = np.exp(-(t[late] - t[i2]) / tau2)
    # (the retraction begins inside a sample step: 3 mN at most of the first late samples)
    np.testing.assert_allclose(F1[late], f2 * e - K2 * tau2 * 2e-3 * (1.0 - e), atol=5e-3)
    assert F1[late].min() < -12.0
    assert np.all(F1[x <= 0.0] == 0.0)


def test_secondary_fracture_rises_over_w_and_is_gone_past_x2():
    v = 200.0 * refsim.MM_MIN
    xf = refsim.poly(SPEC['xf_coeffs'], v)
    p = {'dF': 30.0, 'w': 1.5e-3, 'x2': xf + 4e-3}
    t = np.arange(int((xf + 7e-3) / v * 1000.0)) / 1000.0
    F0, _ = refsim.constant_speed_force(SPEC, v, t)
    F1, s1 = refsim.constant_speed_force(SPEC, v, t, effects={'secondary_fracture': p})
    x = v * t
    d = F1 - F0
    ramp = np.clip((x - (p['x2'] - p['w'])) / p['w'], 0.0, 1.0)
    before = x < p['x2']
    np.testing.assert_allclose(d[before], p['dF'] * ramp[before], atol=1e-9)
    assert np.all(d[x >= p['x2']] == 0.0)
    assert d[before].max() > 0.95 * p['dF']


def test_contact_offset_moves_the_onset():
    v = 100.0 * refsim.MM_MIN
    t = np.arange(3000) / 1000.0
    x = v * t - 1e-3
    sites = {0: refsim.Site(SPEC, {}, {})}
    F = refsim.physical_force(t, x, np.zeros(len(t), int), sites,
                              {'contact_offset': {'x0': 0.5e-3}}, 0.0, np.full(len(t), v))
    onset = x[np.argmax(F > 0)]
    assert onset == pytest.approx(0.5e-3, abs=v / 1000.0 * 1.01)


# ---------------------------------------------------------------------------------------------
# against the independent recordings

def _outside_truth(case):
    path = os.path.join(OUTSIDE, case, 'truth.json')
    if not os.path.exists(path):
        pytest.skip(f'{path} not present')
    with open(path) as fh:
        return json.load(fh)


@pytest.mark.parametrize('case,bag,kind', [
    ('p02_friction', 'p02_friction_03_insert_400.mcap', 'insert'),
    ('p03_relaxation', 'p03_relaxation_03_insert_400.mcap', 'insert'),
])
def test_refsim_agrees_with_the_independent_recordings_to_the_noise(case, bag, kind):
    truth = _outside_truth(case)
    row = outside.check_bag(os.path.join(OUTSIDE, case, bag), outside._spec_of(truth),
                            truth['effects'], kind, truth['noise_n'])
    assert row['fracture'] is not None
    # the residual is the recording's white noise: rms within 5 %, every region too
    assert row['rms_n'] == pytest.approx(truth['noise_n'], rel=0.05)
    for region, rms in row['rms_by_region_n'].items():
        if rms is not None:
            assert rms < 1.15 * truth['noise_n'], region
    assert row['max_abs_n'] < 5.0 * truth['noise_n']
    assert abs(row['fs_scale'] - 1.0) < 0.08 and abs(row['g_scale'] - 1.0) < 0.08


# ---------------------------------------------------------------------------------------------
# cases: specimens, seeds, bags

def test_specimens_are_drawn_within_the_issue_ranges():
    rng = np.random.default_rng(5)
    for _ in range(20):
        sp = refsim.draw_specimen(rng)
        assert 0.0 <= sp['f_floor'] <= 60.0
        assert 0.1e-3 <= sp['delta_back'] <= 1.0e-3
        for k in ('K1', 'tau_s'):
            assert 0.6 <= sp[k] / refsim.SHEEP_COF_2019[k] <= 1.4
        for k in ('fs_coeffs', 'xf_coeffs', 'ff_coeffs'):
            r = np.array(sp[k]) / np.array(refsim.SHEEP_COF_2019[k])
            assert np.all((r >= 0.6) & (r <= 1.4)), k


def test_case_kinds_and_splits():
    kinds = [refsim.case_kind(i)[0] for i in range(200)]
    for e in refsim.EFFECTS + refsim.UNKNOWN_EFFECTS + ('clean', 'pair'):
        assert kinds[:50].count(e) >= 2 and e in kinds[50:], e
    assert outside.selected('tuning', 200, 0, '') == list(range(50))
    assert outside.selected('unseen', 200, 3, '') == [50, 51, 52]


@pytest.fixture(scope='module')
def quick_cases(tmp_path_factory):
    root = tmp_path_factory.mktemp('outside_cases')
    a = refsim.make_case(7, str(root / 'a'), quick=True, kind='shaft_friction', chi2_level=2000)
    b = refsim.make_case(7, str(root / 'b'), quick=True, kind='shaft_friction', chi2_level=2000)
    return root, a, b


def test_a_seed_gives_the_same_case(quick_cases):
    root, a, b = quick_cases
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    for row in a['bags']:
        ra = refsim.read_bag(str(root / 'a' / a['case'] / row['bag']))
        rb = refsim.read_bag(str(root / 'b' / b['case'] / row['bag']))
        for k in ('t', 'pos', 'vel', 'force'):
            assert np.array_equal(ra[k], rb[k]), k
    c = refsim.make_case(8, str(root / 'c'), quick=True, kind='shaft_friction', chi2_level=2000)
    assert c['effects'] != a['effects'] or c['specimen'] != a['specimen']


def test_case_truth_and_bags_are_consistent(quick_cases):
    root, a, _ = quick_cases
    assert a['expect'] == ['shaft_friction'] and a['verdict'] == 'missing_physics'
    # the effect is sized to its chi^2 target
    assert a['chi2']['shaft_friction']['achieved'] == pytest.approx(2000.0, rel=0.15)
    for row in a['bags']:
        bag = refsim.read_bag(str(root / 'a' / a['case'] / row['bag']))
        assert len(bag['t']) == row['samples']
        if row['setup']:
            assert np.allclose(bag['u'], row['axis'], atol=1e-8)
            # the twist is the derivative of the pose along the axis
            xi = np.concatenate([[0.0], np.cumsum(0.5 * (bag['v'][1:] + bag['v'][:-1]) *
                                                  np.diff(bag['t']))])
            assert np.max(np.abs(bag['x'] - bag['x'][0] - xi)) < 2e-5
            # the lateral force is the noise
            lat = bag['force'] - np.outer(bag['force'] @ bag['u'], bag['u'])
            assert np.std(lat) * math.sqrt(1.5) == pytest.approx(a['noise_n'], rel=0.1)


# ---------------------------------------------------------------------------------------------
# the scorer

TRUTH = {'case': 'c000_x', 'index': 0, 'split': 'tuning', 'kind': 'shaft_friction',
         'expect': ['shaft_friction'], 'verdict': 'missing_physics',
         'effects': {'shaft_friction': {'c_f': 2000.0, 'b_f': 0.0, 'v_s': 1e-4}},
         'chi2': {'shaft_friction': {'target': 2000.0, 'achieved': 2000.0}},
         'protocol': {'free_motion': True}, 'noise_n': 1.0, 'rate_hz': 200.0,
         'bags': [{'samples': 100}],
         'trials': [{'kind': 'insert', 'speed_mm_min': 100.0, 'depth_m': 0.02},
                    {'kind': 'insert', 'speed_mm_min': 300.0, 'depth_m': 0.02}],
         'specimen': SPEC}
OK = {'rc': 0, 'time_s': 1.0, 'stderr_tail': ''}


def finding(effect, confidence=0.9, **params):
    return {'effect': effect, 'confidence': confidence, 'where': {}, 'parameters': params,
            'heldout_nrmsd_before': 0.02, 'heldout_nrmsd_after': 0.01, 'delta_bic': -100.0,
            'explanation': '.'}


def score(doc, truth=TRUTH, tmp_path=None, dg=OK):
    path = os.path.join(str(tmp_path), 'OUT.json')
    full = {'schema': 'tissue_force.diagnosis/1', 'model': 'three_phase',
            'baseline': {'nrmsd': 0.01, 'heldout_nrmsd': 0.01}, 'findings': [],
            'unexplained': []}
    full.update(doc)
    with open(path, 'w') as fh:
        json.dump(full, fh)
    return outside.score_case(copy.deepcopy(truth), None, path, OK, dict(dg))


def test_score_right_and_strict(tmp_path):
    r = score({'verdict': 'missing_physics',
               'findings': [finding('shaft_friction', c_f=2300.0, b_f=0.0, v_s=3e-3)]},
              tmp_path=tmp_path)
    # v_s is far below every speed here, so it is not scored
    assert r['right'] and r['strict'] and not r['false_claims']
    assert r['params']['shaft_friction']['rel_err']['v_s'] is None
    r = score({'verdict': 'missing_physics',
               'findings': [finding('shaft_friction', c_f=2600.0, b_f=0.0)]},
              tmp_path=tmp_path)
    assert r['right'] and not r['strict']            # c_f 30 % off


def test_score_false_claims_missed_and_low_confidence(tmp_path):
    r = score({'verdict': 'missing_physics',
               'findings': [finding('shaft_friction', c_f=2000.0, b_f=0.0),
                            finding('tool_inertia', m=0.1)]}, tmp_path=tmp_path)
    assert not r['right'] and r['false_claims'] == ['tool_inertia']
    r = score({'verdict': 'missing_physics',
               'findings': [finding('shaft_friction', c_f=2000.0, b_f=0.0),
                            finding('tool_inertia', 0.3, m=0.1)]}, tmp_path=tmp_path)
    assert r['right'] and r['listed_low_confidence'] == ['tool_inertia']
    r = score({'verdict': 'no_significant_mismatch'}, tmp_path=tmp_path)
    assert not r['right'] and r['missed'] == ['shaft_friction']
    r = score({'verdict': 'unexplained_mismatch'}, tmp_path=tmp_path)
    assert not r['right']


def test_score_clean_and_unknown_cases(tmp_path):
    clean = dict(TRUTH, kind='clean', expect=[], verdict='no_significant_mismatch', effects={},
                 chi2={})
    assert score({'verdict': 'no_significant_mismatch',
                  'findings': [finding('tool_inertia', 0.2, m=0.01)]}, clean, tmp_path)['right']
    r = score({'verdict': 'missing_physics', 'findings': [finding('tool_inertia', m=0.01)]},
              clean, tmp_path)
    assert not r['right'] and r['false_claims'] == ['tool_inertia']
    unk = dict(clean, kind='stick_slip', verdict='unexplained_mismatch',
               effects={'stick_slip': {'A': 5.0, 'lam': 1e-3}}, unknown_effects=['stick_slip'])
    assert score({'verdict': 'unexplained_mismatch',
                  'unexplained': [{'where': {}, 'description': 'x'}]}, unk, tmp_path)['right']
    r = score({'verdict': 'missing_physics', 'findings': [finding('shaft_friction', c_f=1.0)]},
              unk, tmp_path)
    assert not r['right'] and r['false_claims'] == ['shaft_friction']


def test_an_effect_whose_sizing_missed_its_chi2_is_not_expected(tmp_path):
    """A 2 pm offset at chi^2 1.5e6 for 2000 aimed at is one sample's timing: unsized."""
    pair = dict(TRUTH, kind='pair', expect=['secondary_fracture', 'contact_offset'],
                effects={'secondary_fracture': {'dF': 1.0, 'w': 1e-3, 'x2': 0.03},
                         'contact_offset': {'x0': 2e-12}},
                chi2={'secondary_fracture': {'target': 1e4, 'achieved': 1e4},
                      'contact_offset': {'target': 2000.0, 'achieved': 1.5e6}})
    assert outside.unsized(pair) == {'contact_offset'}
    one = {'verdict': 'missing_physics', 'findings': [finding('secondary_fracture', dF=1.0)]}
    r = score(one, pair, tmp_path)
    assert r['right'] and not r['right_as_generated'] and r['unsized'] == ['contact_offset']
    one['findings'].append(finding('contact_offset', x0=1e-6))      # named: no false claim
    r = score(one, pair, tmp_path)
    assert r['right'] and r['right_as_generated'] and not r['false_claims']
    alone = dict(pair, expect=['contact_offset'], chi2={'contact_offset': {
        'target': 2000.0, 'achieved': 0.02}})
    assert score({'verdict': 'no_significant_mismatch'}, alone, tmp_path)['right']
    assert not score({'verdict': 'unexplained_mismatch'}, alone, tmp_path)['right']


def test_score_crash_timeout_and_summary(tmp_path):
    rows = []
    for dg in ({'rc': 1, 'time_s': 5.0, 'stderr_tail': 'error: boom'},
               {'rc': 'timeout', 'time_s': 900.0, 'stderr_tail': ''}):
        r = outside.score_case(copy.deepcopy(TRUTH), None, None, dict(OK), dg)
        rows.append(r)
    assert [r['verdict'] for r in rows] == ['crash', 'timeout']
    assert not any(r['right'] for r in rows)
    killed = outside.score_case(copy.deepcopy(TRUTH), None, None, dict(OK),
                                {'rc': -15, 'time_s': 50.0, 'stderr_tail': ''})
    assert killed['verdict'] == 'killed'     # a signal from outside the bench: run again
    rows.append(score({'verdict': 'missing_physics',
                       'findings': [finding('shaft_friction', c_f=2000.0, b_f=0.0)]},
                      tmp_path=tmp_path))
    s = outside.summarize(rows + [killed])
    assert s['right']['k'] == 1 and s['right']['n'] == 3 and s['killed_from_outside'] == 1
    assert s['crash']['k'] == 2
    assert s['per_effect']['shaft_friction']['named_when_hidden']['k'] == 1
    assert s['per_kind']['shaft_friction']['right']['n'] == 3
    assert s['per_kind']['shaft_friction']['crash']['k'] == 1
    outside.print_table({'tuning': s, 'unseen': outside.summarize([])}, rows)
