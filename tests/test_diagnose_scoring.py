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

"""The gates' measure of what an effect removes where it acts (diagnose/scoring.py)."""

from types import SimpleNamespace

import numpy as np

from tissue_force_ros.diagnose.engine import crossings_note
from tissue_force_ros.diagnose.scoring import (Candidate, free_worsening, heldout_z, passes_gates,
                                               proven, region_gain, unphysical)


def _case(f):
    return [SimpleNamespace(f=f)], [np.ones(f.size, dtype=bool)]


def _pred(force):
    return [SimpleNamespace(force=force)]


def test_an_effect_the_size_of_the_noise_removes_its_whole_excess():
    """A 1 N bias under 1 N noise: half the SSE at most, but all of its excess residual."""
    rng = np.random.default_rng(1)
    n, sigma = 20000, 1.0
    f = rng.normal(0.0, sigma, n) - 1.0
    trials, masks = _case(f)
    gain = region_gain(trials, _pred(np.zeros(n)), _pred(np.full(n, -1.0)), masks, sigma)
    sse_gain = 1.0 - np.sum((f + 1.0) ** 2) / np.sum(f ** 2)
    assert sse_gain < 0.55                     # half the SSE at most: b^2 / (sigma^2 + b^2)
    assert gain > 0.95


def test_a_clean_region_leaves_nothing_to_claim():
    """On noise alone a fitted term removes a few sigma^2: no share of a floored excess."""
    rng = np.random.default_rng(2)
    n, sigma = 20000, 1.0
    f = rng.normal(0.0, sigma, n)
    trials, masks = _case(f)
    fitted = np.full(n, float(np.mean(f)))    # the best constant: an overfit of one term
    gain = region_gain(trials, _pred(np.zeros(n)), _pred(fitted), masks, sigma)
    assert 0.0 <= gain < 0.05


def test_a_partial_fix_of_a_large_misfit_gives_its_share_and_a_worse_fit_a_negative_one():
    rng = np.random.default_rng(3)
    n, sigma = 10000, 1.0
    misfit = 5.0 * np.sin(np.linspace(0.0, 20.0, n))
    f = misfit + rng.normal(0.0, sigma, n)
    trials, masks = _case(f)
    half = region_gain(trials, _pred(np.zeros(n)), _pred(0.5 * misfit), masks, sigma)
    assert 0.7 < half < 0.8                    # (1 - 0.5^2) of the excess
    worse = region_gain(trials, _pred(np.zeros(n)), _pred(-misfit), masks, sigma)
    assert worse < -1.0


def _fit(tau_s, tau2):
    return SimpleNamespace(params=SimpleNamespace(tau_s=tau_s),
                           effects={'slow_relaxation': {'K2': 8.0e4, 'tau2': tau2}})


def test_a_second_branch_as_fast_as_the_first_is_no_slow_relaxation():
    """SPEC section 4: tau2 >= 10 tau_s; a candidate under it passes no gate."""
    assert unphysical('slow_relaxation', _fit(0.0089, 0.016))
    assert unphysical('slow_relaxation', _fit(0.025, 0.8)) == ''
    assert unphysical('shaft_friction', _fit(0.0089, 0.016)) == ''
    good = Candidate('slow_relaxation', _fit(0.025, 0.8), -500.0, [np.ones(3, bool)], 0.9,
                     True, 9.0, explained={'hold': 0.9})
    assert passes_gates(good)
    good.unphysical = unphysical('slow_relaxation', _fit(0.0089, 0.016))
    assert not passes_gates(good)


def test_a_branch_within_its_uncertainty_of_the_bound_keeps_to_it():
    """The SPEC bound is broken by more than TIED_Z of the effect parameter's own SEs."""
    fit = _fit(0.0303, 0.266)                          # 10 tau_s = 0.303 s
    fit.stderr = {'tau_s': 0.0006, 'slow_relaxation.tau2': 0.030}
    assert unphysical('slow_relaxation', fit) == ''    # 1.2 SE under it
    fit.stderr['slow_relaxation.tau2'] = 0.015         # 2.5 SE under it
    assert 'by 2.5 SE' in unphysical('slow_relaxation', fit)
    assert unphysical('slow_relaxation', _fit(0.0303, 0.300)) != ''   # no SE: the estimate
    # a drag's pair: the tissue's own branch unresolved beside a fast one; its SE excuses nothing
    drag = _fit(0.0047, 0.0164)
    drag.stderr = {'tau_s': 0.0021, 'slow_relaxation.tau2': 0.0017}
    assert 'SE' in unphysical('slow_relaxation', drag)


def test_a_term_that_fits_one_region_by_spoiling_another_is_refused():
    """Explaining retraction while making free space 29 times worse is no finding."""
    c = Candidate('sensor_bias_drift', None, -48697.0, [np.ones(3, bool)], 0.58, True, 124.8,
                  explained={'free': -28.7, 'retract': 0.74}, free_worse=28.7)
    assert not passes_gates(c)
    c.explained, c.free_worse = {'free': -0.11, 'retract': 0.74}, 0.11   # within its excess
    assert passes_gates(c)


def test_free_worsening_is_judged_on_a_clean_free_region_too():
    """A bias added to a clean free region: 0.3 N over 1000 samples at 1 N noise."""
    rng = np.random.default_rng(1)
    f = rng.normal(0.0, 1.0, 1000)
    f -= f.mean()                 # no cross term: the bias adds exactly 0.09 n sigma^2
    tr = SimpleNamespace(f=f)
    zero, off = SimpleNamespace(force=np.zeros(1000)), SimpleNamespace(force=np.full(1000, 0.3))
    lab = np.full(1000, 'free', dtype=object)
    w = free_worsening([tr], [zero], [off], [lab], 1.0)
    assert abs(w - 0.9) < 1e-9    # 0.09 n sigma^2 added over a floor of 0.1 n sigma^2
    assert free_worsening([tr], [zero], [zero], [lab], 1.0) == 0.0


def test_a_tissue_effect_may_reshape_the_fracture_region():
    """Friction that explains the cut, holds and retraction but moves a fracture sample."""
    c = Candidate('shaft_friction', None, -68119.0, [np.ones(3, bool)], 0.67, True, 25.0,
                  explained={'fracture': -3.0, 'cutting': 1.0, 'hold': 0.99, 'retract': 1.0})
    assert passes_gates(c)


def test_the_heldout_gain_of_a_true_correction_is_its_size_against_the_noise():
    """
    The held-out gain of a true correction is its size against the noise, in closed form.

    Closed form: predictions short of a signal s by s; the correction's gain is
    ||s||^2 +- 2 sigma ||s||, so z = ||s|| / (2 sigma) within one SD (here 5 +- 1).
    """
    rng = np.random.default_rng(7)
    n, sigma = 40_000, 1.3
    s = np.full(n, 2 * 5.0 * sigma / np.sqrt(n))             # ||s|| / (2 sigma) = 5
    zs = [heldout_z([SimpleNamespace(f=s + rng.normal(0, sigma, n))], [np.zeros(n)], [s],
                    [np.ones(n, bool)], sigma) for _ in range(200)]
    assert abs(np.mean(zs) - 5.0) < 4 / np.sqrt(200)          # 4 standard errors of the mean
    assert abs(np.std(zs) - 1.0) < 0.2                        # SD 1: 200 draws, +- 0.05 each


def test_a_heldout_change_that_fits_noise_elsewhere_loses():
    """
    A held-out change that fits noise elsewhere almost never passes.

    Under the null the gain's mean is -||d||^2: z ~ N(-||d|| / (2 sigma), 1); a change the
    size of 3 noise SDs per recording almost never passes the z of 3.
    """
    rng = np.random.default_rng(8)
    n, sigma = 5000, 0.7
    zs = []
    for _ in range(300):
        d = rng.normal(0, 1, n)
        d *= 3.0 * 2 * sigma / np.linalg.norm(d)              # ||d|| / (2 sigma) = 3
        zs.append(heldout_z([SimpleNamespace(f=rng.normal(0, sigma, n))], [np.zeros(n)], [d],
                            [np.ones(n, bool)], sigma))
    assert abs(np.mean(zs) + 3.0) < 4 / np.sqrt(300)
    assert max(zs) < 3.0


def test_a_weak_effect_found_with_no_region_significant_is_held_to_its_own_tests():
    """Blind: no region to explain; the BIC, interval and held-out z decide."""
    c = Candidate('sensor_bias_drift', None, -192.0, [np.ones(3, bool)], 0.0, True, 13.7)
    assert not passes_gates(c)          # with a region significant it explains none
    c.blind = True
    assert passes_gates(c)
    c.heldout_z = 2.4
    assert not proven(c)
    c.heldout_z = 3.1
    assert proven(c)
    c.delta_bic = -9.0
    assert not passes_gates(c)


def _depth_trials(*deepest):
    return [SimpleNamespace(x=np.linspace(-0.005, d, 50)) for d in deepest]


def test_a_fracture_where_only_one_insertion_turns_back_is_not_named():
    """A drop at 25.3 mm that one insertion of five passes (by 10 um) is that insertion's stop."""
    c = SimpleNamespace(name='secondary_fracture', params={'dF': 2.0, 'w': 1e-3, 'x2': 0.0253})
    note = crossings_note(_depth_trials(0.0192, 0.0212, 0.0232, 0.0100, 0.02531), c)
    assert note is not None and note['crossings'] == 1
    c.params['x2'] = 0.0198             # passed by four
    assert crossings_note(_depth_trials(0.0216, 0.0217, 0.0070, 0.0210, 0.0214), c) is None
    assert crossings_note(_depth_trials(0.0216), c) is None      # one insertion, passed
    assert crossings_note(_depth_trials(0.0190), c) is not None  # one insertion, short of it
    other = SimpleNamespace(name='shaft_friction', params={'c_f': 1.0})
    assert crossings_note(_depth_trials(0.001), other) is None


def test_a_region_in_no_scored_fold_is_held_out_where_the_change_is_faint():
    """faint_masks: 5 % of the largest change or more; proven then asks the paired gain."""
    from tissue_force_ros.diagnose.scoring import faint_masks, HELDOUT_Z

    def fit_of(*forces):
        sims = [SimpleNamespace(force=np.asarray(f, float)) for f in forces]
        return SimpleNamespace(predict=lambda trials: sims)

    ref = fit_of([0.0, 0.0, 0.0, 0.0], [0.0, 0.0])
    fit = fit_of([0.0, 0.04, 0.06, 1.0], [0.2, 0.0])
    masks = faint_masks([None, None], fit, ref)
    assert [m.tolist() for m in masks] == [[False, False, True, True], [True, False]]
    c = Candidate('slow_relaxation', None, -500.0, masks, 0.9, True, 9.0,
                  heldout_before=float('nan'), heldout_after=float('nan'))
    c.faint, c.heldout_z = True, HELDOUT_Z + 0.1
    assert proven(c)
    c.heldout_z = HELDOUT_Z - 0.1
    assert not proven(c)
