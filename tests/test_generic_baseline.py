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
The generic residual-regression baseline of ``bench/generic_baseline.py`` (issue 6 item 7).

One small simulated recording (three speeds, one insertion each, ~1e4 samples) with a large
sensor bias. The tests pin what was measured on it: the baseline names the bias first, but the
part of the bias the base fit absorbed leaves structured residual that it also "explains" with
other library terms at confidence ~1 (dBIC in the hundreds: the over-confidence of a dBIC-based
confidence); a linear effect (bias) is represented exactly by its linearised column, a delay is
not.
"""

import dataclasses
import importlib.util
import os

import numpy as np
import pytest

from tissue_force_ros.bag.trials import load_trials
from tissue_force_ros.cases.concealed import CASES, MOTION, write_case

HERE = os.path.dirname(os.path.abspath(__file__))
B0 = 5.0   # N


def _baseline_module():
    path = os.path.join(os.path.dirname(HERE), 'bench', 'generic_baseline.py')
    spec = importlib.util.spec_from_file_location('generic_baseline', path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


gb = _baseline_module()


@pytest.fixture(scope='module')
def bias_case(tmp_path_factory):
    """
    Return a short recording with a 5 N sensor bias.

    The baseline's doc, fit, library, trials.
    """
    clean = next(c for c in CASES if c.name == 'clean')
    case = dataclasses.replace(
        clean, name='small_bias', effects={'sensor_bias_drift': {'b0': B0, 'b1': 0.0}},
        expected=('sensor_bias_drift',), verdict='missing_physics',
        motion={**MOTION, 'repeats': 1, 'insertions': MOTION['insertions'][1:]})
    truth = write_case(case, str(tmp_path_factory.mktemp('baseline')), 1)
    trials = load_trials([truth['bag']])
    doc, fit, lib = gb.run_baseline(trials)
    return doc, fit, lib, trials


def test_gram_solves_equal_direct_least_squares():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(600, 5))
    y = X @ [1.0, 0.0, -2.0, 0.0, 0.5] + rng.normal(size=600)
    group = np.repeat(np.arange(4), 150)
    gram = gb.Gram(X, y, group)
    support = np.array([True, False, True, True, False])
    beta, rss = gram.ols(support)
    b, *_ = np.linalg.lstsq(X[:, support], y, rcond=None)
    assert np.allclose(beta[support], b) and np.all(beta[~support] == 0)
    assert rss == pytest.approx(float(np.sum((y - X[:, support] @ b) ** 2)), rel=1e-9)
    direct = 0.0
    for g in range(4):
        out = group == g
        bk, *_ = np.linalg.lstsq(X[~out][:, support], y[~out], rcond=None)
        direct += float(np.sum((y[out] - X[out][:, support] @ bk) ** 2))
    assert gram.heldout_sse(support) == pytest.approx(direct, rel=1e-9)
    # STLSQ drops the two zero coefficients at a threshold between noise and signal
    assert list(gb.stlsq(gram, 0.3)) == [True, False, True, False, True]


def test_bias_named_first_with_overconfident_false_claims(bias_case):
    doc, _, _, _ = bias_case
    assert doc['verdict'] == 'missing_physics'
    first = doc['findings'][0]
    assert first['effect'] == 'sensor_bias_drift'
    # measured 3.3 N of 5 N: the base fit (no offset term) takes up the bias inside the tissue
    # (stiffness, fracture and cutting forces), the residual regression sees only the rest
    assert 0.5 * B0 < first['parameters']['b0'] < 1.1 * B0
    false = [f for f in doc['findings'][1:] if f['confidence'] > 0.99]
    assert false, 'expected spurious terms at confidence ~1 (measured: 3, dBIC -236 to -2994)'
    assert min(f['delta_bic'] for f in false) < -100


def test_linearisation_exact_for_bias_fails_for_delay(bias_case):
    _, fit, lib, trials = bias_case
    lin = gb.linearisation_check(trials, fit, lib, {'sensor_bias_drift': {'b0': B0, 'b1': 0.02},
                                                    'sensor_delay': {'delay': 0.02}})
    assert lin['sensor_bias_drift']['r2'] > 0.9999
    assert lin['sensor_bias_drift']['parameters']['b0'] == pytest.approx(B0, rel=1e-6)
    # -dF/dt cannot represent a 20 ms (5-sample) lag of the force drops at fracture
    # (measured R^2 0.15, implied delay 5.1 ms)
    assert lin['sensor_delay']['r2'] < 0.5
    assert lin['sensor_delay']['parameters']['delay'] < 0.5 * 0.02
