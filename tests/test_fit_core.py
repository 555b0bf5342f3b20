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

"""The fit-problem core of the joint refinements: statistics at a solution, on small problems."""

import math

import numpy as np
import pytest
from scipy.sparse import csr_matrix
from tissue_force_ros.identify import fit_core


def _line_problem(seed=3, n=200, sigma=0.5):
    """Return ``(jac, resid, sigma)`` of the straight line ``a + b t`` fitted to noisy data."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n)
    y = 2.0 + 3.0 * t + rng.normal(0.0, sigma, n)
    design = np.column_stack([np.ones(n), t])
    coef, *_ = np.linalg.lstsq(design, y, rcond=None)
    return design / sigma, design @ coef - y, sigma


def test_covariance_is_the_least_squares_one_dense_and_sparse():
    jac, resid, sigma = _line_problem()
    unc = fit_core.uncertainty(jac, resid, 2, sigma)
    redchi = float(resid @ resid) / (resid.size - 2)
    expect = np.linalg.inv((jac * sigma).T @ (jac * sigma)) * redchi
    assert unc.redchi == pytest.approx(redchi)
    assert np.allclose(unc.cov, expect, rtol=1e-10)
    assert np.allclose(unc.sd, np.sqrt(np.diag(expect)), rtol=1e-10)
    sparse = fit_core.uncertainty(csr_matrix(jac), resid, 2, sigma)
    assert np.allclose(sparse.cov, unc.cov, rtol=1e-10)


def test_a_column_the_data_do_not_see_has_zero_deviation_and_no_correlation():
    jac, resid, sigma = _line_problem()
    jac = np.column_stack([jac, np.zeros(jac.shape[0])])
    unc = fit_core.uncertainty(jac, resid, 3, sigma)
    assert unc.sd[2] == 0.0 and np.all(unc.sd[:2] > 0)
    correl = fit_core.correlations(unc, ['a', 'b', 'c'])
    assert set(correl) == {('a', 'b')}            # the line's intercept and slope: -0.87
    assert correl[('a', 'b')] == pytest.approx(-math.sqrt(3.0) / 2.0, abs=0.01)


def test_unlabelled_columns_are_not_reported():
    jac, resid, sigma = _line_problem()
    unc = fit_core.uncertainty(jac, resid, 2, sigma)
    assert fit_core.standard_errors(unc.sd, [None, 'b']) == {'b': float(unc.sd[1])}
    assert fit_core.correlations(unc, [None, 'b']) == {}
    assert fit_core.correlations(unc, ['a', 'b'], least=0.9) == {}


def test_bic_of_the_residual():
    resid = np.array([1.0, -1.0, 2.0, 0.0])
    assert fit_core.bic_of(resid, 2) == pytest.approx(4 * math.log(6.0 / 4) + 2 * math.log(4))
    assert math.isfinite(fit_core.bic_of(np.zeros(3), 1))    # a perfect fit: floored, finite


def test_per_recording_values_read_each_key_block():
    theta = np.arange(10.0)
    keys = [('tissue_motion', 'phi'), ('sensor_bias_drift', 'b0')]
    got = fit_core.per_recording_values(theta, 4, keys, 3)
    assert got == {'tissue_motion.phi': [4.0, 5.0, 6.0], 'sensor_bias_drift.b0': [7.0, 8.0, 9.0]}
    assert fit_core.per_recording_values(theta, 4, [], 3) == {}


def test_layout_names_consecutive_blocks_and_packs_them():
    lay = fit_core.Layout()
    assert lay.add('model', 3) == slice(0, 3)
    lay.add('scales', 2)
    lay.add_per_recording('per_recording', [('tissue_motion', 'phi')], 2)
    lay.add('beta', 1)
    assert lay.size == 8 and lay.start('beta') == 7
    assert lay.span('scales', 'per_recording') == slice(3, 7)
    assert list(lay.columns('per_recording')) == [5, 6] and lay.recording_column(0, 1) == 6
    theta = lay.pack(model=[1.0, 2.0, 3.0], scales=np.zeros(2), per_recording=[0.1, 0.2],
                     beta=[1.0])
    assert theta.tolist() == [1.0, 2.0, 3.0, 0.0, 0.0, 0.1, 0.2, 1.0]
    assert lay.per_recording_values(theta) == {'tissue_motion.phi': [0.1, 0.2]}
    with pytest.raises(ValueError):
        lay.pack(model=[1.0, 2.0, 3.0])


def test_parameter_vector_holds_columns_in_a_box_that_does_not_vary():
    lay = fit_core.Layout()
    lay.add('a', 2)
    lay.add('b', 2)
    vec = fit_core.ParameterVector.unbounded(lay, np.array([1.0, 2.0, 3.0, 4.0]))
    assert vec.n_varied() == 4 and vec.step.tolist() == [1e-4] * 4
    vec.hold(lay['b'])
    assert vec.n_varied() == 2 and not vec.varies(2) and vec.varies(0)
    assert vec.lower[3] == 4.0 - fit_core.HELD and vec.upper[3] == 4.0 + fit_core.HELD
    lo, hi = vec.held_at(lay['a'], np.array([0.5, 0.5]))
    assert lo[0] == 0.5 - fit_core.HELD and vec.lower[0] == -np.inf   # a copy


class _Trial:

    def __init__(self, bag):
        self.bag = bag


def test_recordings_give_each_trial_its_recording_and_start_values():
    from tissue_force_ros.model import Effects
    rec = fit_core.Recordings([_Trial('b'), _Trial('a'), _Trial('b')])
    assert rec.names == ['a', 'b'] and rec.of.tolist() == [1, 0, 1] and len(rec) == 2
    assert rec.trials_of(1) == [0, 2]
    eff = Effects().add('tissue_motion', A=1e-3, f=0.25, phi=0.0)
    keys = [('tissue_motion', 'phi')]
    assert rec.start_values(keys, eff) == [0.0, 0.0]
    prev = type('Fit', (), {'per_bag': {'tissue_motion.phi': [0.5, 1.5]}})()
    assert rec.start_values(keys, eff, prev) == [0.5, 1.5]
    lay = fit_core.Layout()
    lay.add_per_recording('per_recording', keys, 2)
    theta = np.array([0.5, 1.5])
    assert rec.trial_effects(eff, lay, theta, 0)['tissue_motion']['phi'] == 1.5
    assert rec.trial_effects(eff, lay, theta, 1)['tissue_motion']['phi'] == 0.5
    assert eff['tissue_motion']['phi'] == 0.0                          # not changed


def test_forward_jacobian_of_trial_wise_residuals():
    """Two trials, r_k = theta_0 t + theta_(1+k) (a shared slope, an own offset), one extra row."""
    t = [np.linspace(0.0, 1.0, 5), np.linspace(0.0, 2.0, 4)]
    starts = np.array([0, 5, 9])
    lay = fit_core.Layout()
    lay.add('slope', 1)
    lay.add('offsets', 2)
    vec = fit_core.ParameterVector.unbounded(lay, np.array([1.0, 0.5, -0.5]))

    def residual(j, k, theta, unpacked):
        return unpacked[0] * t[k] + unpacked[1 + k]

    def extra(theta, out):
        out[0] = 3.0 * theta[0]
    base = np.concatenate([residual(0, k, vec.value, vec.value) for k in range(2)] + [[3.0]])
    cols = [fit_core.Column(0), fit_core.Column(1, [0], (9, 0.0)), fit_core.Column(2, [1])]
    jac = fit_core.forward_jacobian(vec.value, base, cols, vec, lambda th: th, residual, None,
                                    starts, extra).toarray()
    expect = np.zeros((10, 3))
    expect[:9, 0] = np.concatenate(t)
    expect[9, 0] = 3.0
    expect[:5, 1] = 1.0
    expect[5:9, 2] = 1.0
    assert np.allclose(jac, expect, atol=1e-6)


def test_effect_columns_get_library_bounds_steps_and_a_wrapped_phase():
    from tissue_force_ros.model import Effects
    from tissue_force_ros.identify.per_recording import bounds_of, fit_bounds
    lay = fit_core.Layout()
    lay.add('model', 1)
    lay.add_effects('effects', [('shaft_friction', 'c_f')])
    lay.add_per_recording('per_recording', [('tissue_motion', 'phi')], 2)
    assert lay.effect_columns() == [(1, ('shaft_friction', 'c_f')), (2, ('tissue_motion', 'phi')),
                                    (3, ('tissue_motion', 'phi'))]
    assert lay.effect_labels() == ['shaft_friction.c_f', 'tissue_motion.phi[0]',
                                   'tissue_motion.phi[1]']
    lo, hi = bounds_of(('tissue_motion', 'phi'))
    vec = fit_core.ParameterVector.unbounded(lay, np.array([1.0, 500.0, hi + 0.5, lo]))
    vec.set_effect_steps()
    vec.set_effect_bounds()
    vec.bring_inside()
    assert vec.step[0] == 1e-4 and vec.step[2] == pytest.approx(1e-3 * (hi - lo))
    assert (vec.lower[2], vec.upper[2]) == fit_bounds(('tissue_motion', 'phi'))
    assert lo <= vec.value[2] < hi and vec.value[2] == pytest.approx(lo + 0.5)
    eff = lay.with_effects(Effects(), vec.value)
    assert eff['shaft_friction']['c_f'] == 500.0


def test_one_free_coefficient_is_solved_on_the_dense_jacobian():
    """Solve one free coefficient on the dense Jacobian (scipy's bounded lsmr step fails)."""
    x = np.linspace(0.0, 1.0, 50)
    y = 2.5 * x

    def fun(th):
        return th[0] * x - y

    res = fit_core.solve(fun, np.array([1.0]), lambda th: csr_matrix(x[:, None]),
                         (np.array([0.0]), np.array([10.0])), np.array([1.0]), 50)
    assert res.success and abs(res.x[0] - 2.5) < 1e-8
    two = fit_core.solve(lambda th: th[0] * x + th[1] - y, np.array([1.0, 0.5]),
                         lambda th: csr_matrix(np.column_stack([x, np.ones_like(x)])),
                         (np.array([0.0, -1.0]), np.array([10.0, 1.0])), np.ones(2), 50)
    assert np.allclose(two.x, [2.5, 0.0], atol=1e-6)


def test_a_start_past_its_bound_is_projected_onto_it():
    """A start a rounding put past a bound is solved from the bound, not refused by scipy."""
    x = np.linspace(0.0, 1.0, 50)
    y = 2.5 * x + 0.2
    jac = csr_matrix(np.column_stack([x, np.ones_like(x)]))
    lower, upper = np.array([0.0, -1.0]), np.array([10.0, 1.0])
    start = np.array([1.0, 1.0 + 1e-12])          # the offset's start just past its bound
    res = fit_core.solve(lambda th: th[0] * x + th[1] - y, start, lambda th: jac,
                         (lower, upper), np.ones(2), 50)
    assert np.allclose(res.x, [2.5, 0.2], atol=1e-6)
    with pytest.raises(ValueError, match=r'non-finite start or bound of parameter\(s\) \[1\]'):
        fit_core.solve(lambda th: th[0] * x + th[1] - y, np.array([1.0, np.nan]),
                       lambda th: jac, (lower, upper), np.ones(2), 50)


def _line_fit(noise, sigma):
    """Fit ``a + b t`` to ``noise`` on t in [0, 1] in two segments; return (theta, J, r)."""
    n = noise.size
    t = np.linspace(0.0, 1.0, n)
    design = np.column_stack([np.ones(n), t])
    theta, *_ = np.linalg.lstsq(design, noise, rcond=None)
    return theta, design / sigma, noise - design @ theta


def _robust_and_white(noise, sigma):
    theta, jac, resid = _line_fit(noise, sigma)
    redchi = fit_core.reduced_chi_square(resid, 2)
    cov, sd = fit_core.covariance(jac, redchi, sigma)
    n = noise.size
    rob = fit_core.robust_sd(jac, resid, sigma, cov, redchi, [0, 1], [n // 2, n - n // 2])
    return theta, sd, rob


def _ar1(rng, n, rho, sigma):
    """AR(1) noise of standard deviation ``sigma`` and lag-1 correlation ``rho``."""
    e = rng.normal(0.0, sigma * math.sqrt(1.0 - rho ** 2), n)
    out = np.empty(n)
    out[0] = rng.normal(0.0, sigma)
    for i in range(1, n):
        out[i] = rho * out[i - 1] + e[i]
    return out


def test_robust_sd_is_the_white_one_for_white_residuals():
    """Independent residuals: the HAC error equals the white one within its sampling error."""
    rng = np.random.default_rng(11)
    ratios = []
    for _ in range(20):
        _, sd, rob = _robust_and_white(rng.normal(0.0, 0.5, 4000), 0.5)
        assert np.all(rob >= sd)
        ratios.append(rob / sd)
    # Andrews' bandwidth of white noise is a few lags: a few per cent above, at most
    assert np.median(ratios) < 1.06 and np.max(ratios) < 1.2


def test_robust_sd_covers_the_truth_under_correlated_residuals():
    """
    AR(1) residuals (rho = 0.9): the white error is too small by sqrt((1 + rho)/(1 - rho)).

    The intercept's spread over 200 draws is that factor (4.4) over the white error; the HAC
    error follows it (within 30 %; 0.86 measured), and |a_hat| <= 2 SE holds for >= 80 % of
    the draws (88.5 % measured, binomial SE 2 %; 95 % asymptotically, Bartlett HAC covers less
    in finite samples) against 37 % with the white error.
    """
    rng = np.random.default_rng(5)
    rho, sigma, n = 0.9, 1.0, 3000
    est, white, robust = [], [], []
    for _ in range(200):
        theta, sd, rob = _robust_and_white(_ar1(rng, n, rho, sigma), sigma)
        est.append(theta[0])
        white.append(sd[0])
        robust.append(rob[0])
    est, white, robust = map(np.asarray, (est, white, robust))
    factor = math.sqrt((1 + rho) / (1 - rho))
    assert np.std(est) / np.median(white) == pytest.approx(factor, rel=0.2)
    assert np.median(robust) / np.std(est) == pytest.approx(1.0, abs=0.3)
    assert np.mean(np.abs(est) <= 2 * robust) >= 0.8
    assert np.mean(np.abs(est) <= 2 * white) < 0.5


def test_bartlett_sum_is_the_weighted_lag_sum():
    rng = np.random.default_rng(2)
    x = rng.normal(size=300)
    for lag in (0, 1, 7, 299):
        direct = x @ x + 2.0 * sum((1.0 - k / (lag + 1)) * (x[k:] @ x[:-k])
                                   for k in range(1, lag + 1))
        assert fit_core._bartlett_sum(x, lag) == pytest.approx(direct, rel=1e-12)
