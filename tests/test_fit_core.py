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
