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

"""Three-phase identification: known parameters recovered from simulated insertions."""


import numpy as np
import pytest

from tissue_force_ros.identify.fracture import find_fracture, fracture_at
from tissue_force_ros.identify.three_phase_fit import fit_three_phase
from tissue_force_ros.model import ThreePhaseModel
from tissue_force_ros.model.presets import sheep_cof_2019
from tissue_force_ros.recording import synthesize

MM_MIN = 1e-3 / 60.0
SPEEDS = (70, 100, 150, 250, 500)


def trials_of(rec):
    """Split a synthesised recording into trial records (the fitter's data contract)."""
    return rec.trials()


@pytest.fixture(scope='module')
def truth():
    return sheep_cof_2019()


@pytest.fixture(scope='module')
def fit(truth):
    motion = {'rate_hz': 500, 'accel': 0.05, 'approach': 0.002, 'insertions': [
        {'speed': f'{v} mm/min', 'depth': '20 mm', 'hold': 1.0, 'pause': 0.5} for v in SPEEDS]}
    rec = synthesize(ThreePhaseModel(truth), motion, noise_n=0.5, seed=11)
    return fit_three_phase(trials_of(rec))


def test_fracture_points_are_found_at_x_f(truth, fit):
    for tf in fit.trials:
        assert tf.fracture is not None
        assert tf.fracture.x == pytest.approx(truth.x_fracture(tf.fracture.v), abs=5e-5)


def test_fit_succeeds_and_reproduces_the_recording(fit):
    assert fit.success
    assert fit.nrmsd < 0.005          # noise 0.5 N on a ~600 N span
    assert fit.noise_n == pytest.approx(0.5, rel=0.1)
    # five speeds identify every coefficient; one insertion per speed cannot tell whether the
    # cutting law follows the stiffness scale (each speed's a(v) takes its own cut), so that
    # exponent alone is held, with its reason
    assert set(fit.held) == {'cutting_follows_stiffness'}
    assert 'do not tell' in fit.held['cutting_follows_stiffness']


def test_identified_curves_within_two_percent(truth, fit):
    p = fit.params
    x = np.linspace(2e-3, 0.95 * truth.x_fracture(100 * MM_MIN), 20)
    np.testing.assert_allclose(p.f_static(x), truth.f_static(x), rtol=0.02)
    v = np.array(SPEEDS) * MM_MIN
    np.testing.assert_allclose(p.x_fracture(v), truth.x_fracture(v), rtol=0.005)
    np.testing.assert_allclose(p.f_fracture(v), truth.f_fracture(v), rtol=0.01)
    np.testing.assert_allclose(p.cut_slope(v), truth.cut_slope(v), rtol=0.05)
    assert p.tau_s == pytest.approx(truth.tau_s, rel=0.05)
    assert p.K1 == pytest.approx(truth.K1, rel=0.05)


def test_one_speed_holds_the_speed_dependence_at_the_prior(truth):
    motion = {'rate_hz': 500, 'insertions': [{'speed': '100 mm/min', 'depth': '18 mm'}] * 2}
    rec = synthesize(ThreePhaseModel(truth), motion, noise_n=0.5, seed=2)
    res = fit_three_phase(trials_of(rec))
    assert 'xf_coeffs[1]' in res.held and 'distinct insertion speed' in res.held['xf_coeffs[1]']
    v = 100 * MM_MIN
    assert res.params.x_fracture(v) == pytest.approx(truth.x_fracture(v), rel=0.01)


def test_no_fracture_is_a_clear_error(truth):
    motion = {'rate_hz': 500, 'insertions': [{'speed': '100 mm/min', 'depth': '5 mm'}]}
    rec = synthesize(ThreePhaseModel(truth), motion, noise_n=0.5, seed=3)
    assert find_fracture(trials_of(rec)[0]) is None
    with pytest.raises(ValueError, match='no fracture found'):
        fit_three_phase(trials_of(rec))


def test_clean_recording_with_specimen_variability_fits_to_the_noise(truth):
    """Five speeds twice, 3 % force and 1 % fracture-depth spread: every phase at noise."""
    from tissue_force_ros.diagnose.regions import label_samples, locate
    motion = {'rate_hz': 250, 'accel': 0.05, 'approach': 0.003, 'repeats': 2, 'insertions': [
        {'speed': f'{v} mm/min', 'depth': '20 mm', 'hold': 2.0, 'pause': 0.5}
        for v in (70, 100, 150, 250, 500)]}   # a(v) of degree 4 needs five speeds
    rec = synthesize(ThreePhaseModel(truth), motion, noise_n=1.0, stiffness_cv=0.03,
                     fracture_cv=0.01, seed=9)
    trials = trials_of(rec)
    res = fit_three_phase(trials)
    sims = res.predict(trials)
    labels = [label_samples(tr, s) for tr, s in zip(trials, sims)]
    for region in locate(trials, sims, labels, 1.0):
        assert region.rms_ratio < 1.2, region      # the true parameters give 0.9-1.0
        assert not region.significant, region
    # specimen scales recovered relative to each other (their common factor is not
    # identifiable: it trades with the model coefficients)
    s_fit = np.array([t.stiffness_scale for t in res.trials])
    s_true = np.array(rec.truth['stiffness_scale'])
    ratio = s_fit / s_true
    assert np.ptp(ratio) < 0.01


@pytest.mark.parametrize('effects', [
    {'contact_offset': {'x0': 5e-4}},
    {'tissue_motion': {'A': 2e-4, 'f': 0.3, 'phi': 1.0}},
    {'tool_compliance': {'k_t': 1e6}},
], ids=['offset', 'motion', 'compliance'])
def test_fracture_scale_at_places_the_fracture_in_the_depth_the_tissue_sees(truth, effects):
    # the scale that puts the fracture on sample j, for effects that remap the depth: in the
    # measured depth the fracture of a slow insertion would land tens of samples away
    from tissue_force_ros.identify.three_phase_fit import fracture_scale_at
    from tissue_force_ros.model import Effects, phases as ph
    eff = Effects(effects)
    motion = {'rate_hz': 250, 'accel': 0.05, 'approach': 0.002, 'insertions': [
        {'speed': '70 mm/min', 'depth': '20 mm', 'hold': 1.0}]}
    tr = trials_of(synthesize(ThreePhaseModel(truth), motion, noise_n=0.0, seed=1))[0]
    model = ThreePhaseModel(truth, eff, check=False)
    j0 = int(model.simulate(tr.t, tr.x, tr.v).event_indices(ph.EV_FRACTURE)[0])
    # the force while loading, past j0 too (a compliance's lag is F/k_t): no fracture yet
    loading = ThreePhaseModel(truth.scaled(1.0, 2.0), eff, check=False).simulate(
        tr.t, tr.x, tr.v).tissue_force
    for j in (j0 - 40, j0 - 3, j0 + 5, j0 + 40):
        r = fracture_scale_at(truth, tr, j, eff, loading)
        moved = ThreePhaseModel(truth.scaled(1.0, r), eff, check=False)
        got = moved.simulate(tr.t, tr.x, tr.v).event_indices(ph.EV_FRACTURE)[0]
        assert got == j
        if 'contact_offset' in effects:   # the measured depth alone misses the sample
            r0 = fracture_scale_at(truth, tr, j)
            miss = ThreePhaseModel(truth.scaled(1.0, r0), eff, check=False)
            assert abs(miss.simulate(tr.t, tr.x, tr.v).event_indices(ph.EV_FRACTURE)[0]
                       - j) > 20


def test_fracture_at_the_sample_found_is_the_point_found(truth):
    motion = {'rate_hz': 250, 'insertions': [{'speed': '150 mm/min', 'depth': '20 mm'}]}
    tr = trials_of(synthesize(ThreePhaseModel(truth), motion, noise_n=0.5, seed=4))[0]
    found = find_fracture(tr)
    assert fracture_at(tr, found.index) == found
    later = fracture_at(tr, found.index + 5)
    assert later.x > found.x and later.slope == pytest.approx(found.slope, rel=0.05)
    assert fracture_at(tr, 0) is None          # out of the tissue: no inserting stroke yet


def test_known_fracture_samples_keep_the_staged_fit_on_the_drops(truth):
    """
    Recordings in the frame the tissue sees: the staged fit reaches the noise.

    Recordings in the frame the tissue sees (tissue motion undone with its true values) have
    a speed that swings by up to 30 %; the detector places some fractures a dozen samples
    off (the cutting line bends with the speed). Given the samples of the measured drops,
    the staged fit fits the recordings to the noise.
    """
    from types import SimpleNamespace
    from tissue_force_ros.cases.concealed import CASES, HELD_OUT_SEEDS
    from tissue_force_ros.model import Effects
    from tissue_force_ros.model import phases as ph
    from tissue_force_ros.model.effects import seen_kinematics
    case = {c.name: c for c in CASES}['tissue_motion']
    motion = {**case.motion, 'rate_hz': 125}
    rec = synthesize(ThreePhaseModel(truth, Effects(case.effects)), motion, noise_n=1.0,
                     stiffness_cv=0.03, fracture_cv=0.01, seed=HELD_OUT_SEEDS[0])
    effects = Effects(rec.truth['effects'])
    moved, drops = [], []
    for k, tr in enumerate(trials_of(rec)):
        x, v = seen_kinematics(effects, tr.t, tr.x, tr.v)
        moved.append(SimpleNamespace(**dict(vars(tr), x=x, v=v)))
        site = truth.scaled(rec.truth['stiffness_scale'][k], rec.truth['fracture_scale'][k])
        sim = ThreePhaseModel(site).simulate(tr.t, x, v)
        drops.append(int(sim.event_indices(ph.EV_FRACTURE)[0]))
    detected = [find_fracture(tr).index for tr in moved]
    assert max(abs(a - b) for a, b in zip(detected, drops)) >= 10   # the detector's miss
    res = fit_three_phase(moved, fracture_indices=drops)
    assert res.nrmsd < 0.003                   # 1 N noise on a ~600 N span (0.12 %)
    # at these speeds (tau_s v << X_f) the viscous branch shows as K1 tau_s; K1 and tau_s
    # trade along a valley, K1 within three of its reported standard errors
    p = res.params
    assert p.K1 * p.tau_s == pytest.approx(truth.K1 * truth.tau_s, rel=0.05)
    assert abs(p.K1 - truth.K1) < max(0.2 * truth.K1, 3.0 * res.stderr['K1'])
    assert fit_three_phase(moved).nrmsd > 3 * res.nrmsd     # detected: 0.59 %


@pytest.mark.parametrize('phi', [3.1, -3.1])
def test_a_motion_phase_near_pi_is_reached_across_the_bound_and_reported_wrapped(truth, phi):
    """
    The fit of a tissue-motion phase near +-pi crosses +-pi to the truth.

    Tissue motion at phase ``phi`` (0.04 rad from +-pi), the fit started 0.08 rad away across
    the bound (at ``-phi``): the phase is periodic, so the fit crosses +-pi to the truth
    (a fit bounded at +-pi stops on the bound, 0.04 rad off; a probe's fit did so with its
    frequency 1.7 % off) and reports it in [-pi, pi).
    """
    import math
    from tissue_force_ros.identify.per_recording import scales_start
    from tissue_force_ros.identify.three_phase_fit import refine
    from tissue_force_ros.model import Effects
    motion = {'rate_hz': 100, 'accel': 0.05, 'approach': 0.002, 'insertions': [
        {'speed': f'{v} mm/min', 'depth': '20 mm', 'hold': 1.0, 'pause': 0.5}
        for v in (150, 500)]}
    rec = synthesize(ThreePhaseModel(truth, Effects({'tissue_motion': {'A': 3e-4, 'f': 0.3,
                                                                       'phi': phi}})),
                     motion, noise_n=0.5, seed=5, phi_random=False)
    start = scales_start(rec.truth['stiffness_scale'], rec.truth['fracture_scale'],
                         {'tissue_motion.phi': [-phi]})
    fit = refine(trials_of(rec), truth, effects=Effects({'tissue_motion': {'A': 3e-4,
                                                                           'f': 0.3}}),
                 fit_effects=['tissue_motion'], per_bag=[('tissue_motion', 'phi')],
                 start=start, fit_model=False, max_nfev=60, sigma=0.5)
    (got,) = fit.per_bag['tissue_motion.phi']
    assert -math.pi <= got < math.pi
    assert abs((got - phi + math.pi) % (2 * math.pi) - math.pi) < 0.025, got
    assert fit.effects['tissue_motion']['A'] == pytest.approx(3e-4, rel=0.02)
    assert fit.effects['tissue_motion']['f'] == pytest.approx(0.3, rel=0.005)
