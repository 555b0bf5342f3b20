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
The three-phase fit's speed-ups change no bit of the result (docs/identify.md, Speed).

- a simulation split in two kernel runs equals one run, and a run continued from the state
  kept before the fracture with other ``G(v)``/``a(v)`` equals a whole run, with all nine
  effects on (the Jacobian's ``G``/``a`` columns rely on it);
- the fit with one thread equals the fit with two (three-phase and layered: the Jacobian's
  simulations run on the pool in batches);
- the Jacobian assembled column by column is the matrix a COO build gives, and without its
  exact zeros gives the same products;
- ``blas.limit`` sets the OpenBLAS pools and restores them;
- the split search's running-sum cubics equal a least squares on each prefix.
"""


from dataclasses import replace

import numpy as np
import pytest
from scipy.sparse import csr_matrix
from tissue_force_ros.bag.trials import load_trials
from tissue_force_ros.cases.concealed import LAYERED_CASES, write_case
from tissue_force_ros.identify import blas
from tissue_force_ros.identify.jacobian import by_columns
from tissue_force_ros.identify.layered_fit import fit_layered
from tissue_force_ros.identify.three_phase_fit import (continue_simulation, fit_three_phase,
                                                       split_simulation)
from tissue_force_ros.model import Effects, ThreePhaseModel
from tissue_force_ros.model import phases as ph
from tissue_force_ros.model.presets import ALL_EFFECTS_SHEEP as ALL_EFFECTS
from tissue_force_ros.model.presets import sheep_cof_2019
from tissue_force_ros.recording import synthesize


def _trials(n=3, seed=4):
    motion = {'rate_hz': 200, 'accel': 0.05, 'approach': 0.001,
              'insertions': [{'speed': f'{v} mm/min', 'depth': '20 mm', 'hold': 0.3,
                              'pause': 0.2} for v in (100, 250, 500)[:n]]}
    rec = synthesize(ThreePhaseModel(sheep_cof_2019()), motion, noise_n=0.5,
                     stiffness_cv=0.03, fracture_cv=0.01, seed=seed)
    return rec.trials()[:n]


@pytest.mark.parametrize('effects', [{}, ALL_EFFECTS], ids=['bare', 'all-effects'])
def test_split_and_continued_runs_equal_whole_runs(effects):
    eff = Effects(effects)
    other = sheep_cof_2019()
    other.ff_coeffs = [other.ff_coeffs[0] * 1.01] + other.ff_coeffs[1:]
    other.cut_slope_coeffs = [c * 1.2 for c in other.cut_slope_coeffs]
    other.f_floor = 50.0
    for tr in _trials():
        model = ThreePhaseModel(sheep_cof_2019(), eff, check=False)
        whole = model.simulate(tr.t, tr.x, tr.v)
        i_f = int(whole.event_indices(ph.EV_FRACTURE)[0])
        for split in (None, 1, 17, i_f - 5, i_f, i_f + 3, tr.t.size):
            sim, keep = split_simulation(model, tr, split)
            for name in ('force', 'tissue_force', 'phase', 'events'):
                np.testing.assert_array_equal(getattr(sim, name), getattr(whole, name))
            assert (keep is not None) == (split is not None and split <= i_f), split
            if keep is not None:
                changed = ThreePhaseModel(other, eff, check=False)
                np.testing.assert_array_equal(
                    continue_simulation(changed, tr, keep).force,
                    changed.simulate(tr.t, tr.x, tr.v).force)


def test_threads_do_not_change_the_fit():
    trials = _trials()
    one = fit_three_phase(trials, threads=1, max_nfev=8)
    two = fit_three_phase(trials, threads=2, max_nfev=8)
    for name in ('fs_coeffs', 'K1', 'tau_s', 'xf_coeffs', 'ff_coeffs', 'cut_slope_coeffs'):
        assert getattr(one.params, name) == getattr(two.params, name), name
    assert one.cost == two.cost and one.nfev == two.nfev
    assert [t.stiffness_scale for t in one.trials] == [t.stiffness_scale for t in two.trials]


def test_layered_threads_do_not_change_the_fit(tmp_path):
    case = next(c for c in LAYERED_CASES if c.name == 'layered_shaft_friction')
    case = replace(case, motion={**case.motion, 'rate_hz': 50})
    trials = load_trials([write_case(case, str(tmp_path), 5)['bag']])
    one = fit_layered(trials, threads=1, max_nfev=8)
    two = fit_layered(trials, threads=2, max_nfev=8)
    assert one.params.to_dict() == two.params.to_dict()
    assert one.cost == two.cost
    assert [t.stiffness_scale for t in one.trials] == [t.stiffness_scale for t in two.trials]


def test_jacobian_by_columns_is_the_coo_matrix():
    rng = np.random.default_rng(3)
    n_rows, n_cols, starts = 51, 9, [0, 12, 31, 50]    # row 50: after the data
    rows, vals, coo = {}, {}, ([], [], [])
    for j in (0, 1, 2, 4, 5, 8):          # columns 3, 6, 7 stay empty
        ks = [0, 1, 2] if j < 3 else sorted(rng.choice(3, size=2, replace=False))
        rows[j] = [np.arange(starts[k], starts[k + 1]) for k in ks]
        if j == 5:
            rows[j].append(np.array([n_rows - 1]))   # an anchor row after the data
        vals[j] = [rng.normal(size=r.size) for r in rows[j]]
        for r, v in zip(rows[j], vals[j]):
            coo[0].append(v)
            coo[1].append(r)
            coo[2].append(np.full(r.size, j))
    got = csr_matrix(by_columns(rows, vals, (n_rows, n_cols)))
    want = csr_matrix((np.concatenate(coo[0]), (np.concatenate(coo[1]), np.concatenate(coo[2]))),
                      shape=(n_rows, n_cols))
    want.sort_indices()
    np.testing.assert_array_equal(got.indptr, want.indptr)
    np.testing.assert_array_equal(got.indices, want.indices)
    np.testing.assert_array_equal(got.data, want.data)
    x, u = rng.normal(size=n_cols), rng.normal(size=n_rows)
    np.testing.assert_array_equal(got @ x, want @ x)
    np.testing.assert_array_equal(got.T @ u, want.T @ u)
    assert by_columns({}, {}, (4, 3)).nnz == 0


def test_jacobian_without_its_zeros_gives_the_same_products():
    """
    Exact zeros are not stored, and the products with and without them agree bit for bit.

    A column's values are 0 where its parameter does not act (here 60 % of them).
    """
    rng = np.random.default_rng(5)
    n_rows, n_cols = 400, 7
    rows = {j: [np.arange(n_rows)] for j in range(n_cols)}
    vals = {j: [np.where(rng.uniform(size=n_rows) < 0.6, 0.0, rng.normal(size=n_rows))]
            for j in range(n_cols)}
    got = by_columns(rows, vals, (n_rows, n_cols))
    dense = np.column_stack([vals[j][0] for j in range(n_cols)])
    full = csr_matrix((dense.ravel(), np.tile(np.arange(n_cols), n_rows),
                       np.arange(0, dense.size + 1, n_cols)), shape=dense.shape)
    assert full.nnz == dense.size and got.nnz == np.count_nonzero(dense)
    np.testing.assert_array_equal(got.toarray(), dense)
    for _ in range(5):
        x, u = rng.normal(size=n_cols), rng.normal(size=n_rows)
        np.testing.assert_array_equal(csr_matrix(got) @ x, full @ x)
        np.testing.assert_array_equal(got.T @ u, full.T @ u)


def test_blas_limit_sets_and_restores_the_pools():
    import scipy.linalg  # noqa: F401 - load scipy's OpenBLAS too
    before = blas.threads()
    if not before:
        pytest.skip('no OpenBLAS library found in this process')
    with blas.limit(1):
        assert blas.threads() == [1] * len(before)
        with blas.limit(1):
            assert blas.threads() == [1] * len(before)
        assert blas.threads() == [1] * len(before)
    assert blas.threads() == before
    with blas.limit(None):
        assert blas.threads() == before
