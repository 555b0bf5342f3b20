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

"""The excess-variance test of a region (diagnose/regions.excess_variance, excess_over_free)."""

from hypothesis import given, settings, strategies as st
import numpy as np

from tissue_force_ros.diagnose.regions import _trim, excess_over_free, excess_variance


def _parts(rng, sizes, sigma, extra_sd=0.0):
    return [rng.normal(0.0, sigma, n) + extra_sd * np.sin(np.linspace(0, 3, n)) * np.sqrt(2)
            for n in sizes]


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), sigma=st.floats(0.05, 5.0),
       sizes=st.lists(st.integers(100, 4000), min_size=1, max_size=6))
def test_white_noise_is_no_excess(seed, sigma, sizes):
    """Trimmed white noise at the stated level: the z score is a standard normal's."""
    parts = _parts(np.random.default_rng(seed), sizes, sigma)
    excess, se = excess_variance(parts, _trim(parts), sigma)
    assert abs(excess / se) < 5.0          # 5 sigma: one false alarm in 1.7 million
    assert se < 2.0 * np.sqrt(2.0 / sum(sizes))


def test_z_scores_of_white_noise_are_standard():
    rng = np.random.default_rng(3)
    zs = [(lambda e: e[0] / e[1])(excess_variance(p, _trim(p), 1.0)) for p in
          (_parts(rng, (2000, 500, 1200), 1.0) for _ in range(300))]
    assert abs(np.mean(zs)) < 0.25 and 0.75 < np.std(zs) < 1.3


def test_a_small_residual_over_many_samples_is_found():
    """0.2 of the noise's variance over 50 000 samples (a compliance over a loading)."""
    rng = np.random.default_rng(5)
    free = _parts(rng, (6000, 7000), 1.0)
    ref = excess_variance(free, _trim(free), 0.93)   # the noise estimate 7 % low
    parts = _parts(rng, (20000, 30000), 1.0, extra_sd=np.sqrt(0.2))
    excess, z = excess_over_free(excess_variance(parts, _trim(parts), 0.93), ref)
    assert 0.12 < excess < 0.3 and z > 8.0
    # the same residual over 500 samples stays within what chance gives
    few = _parts(rng, (500,), 1.0, extra_sd=np.sqrt(0.2))
    assert excess_over_free(excess_variance(few, _trim(few), 0.93), ref)[1] < 8.0


def test_a_low_noise_estimate_makes_no_region_significant():
    """Against sigma alone, white noise read with a 7 % low sigma shows 15 % excess."""
    rng = np.random.default_rng(8)
    free, region = _parts(rng, (1156,), 0.5), _parts(rng, (9464,), 0.5)
    alone, se = excess_variance(region, _trim(region), 0.465)
    assert alone > 0.1 and alone / se > 8.0           # the old test's false alarm
    excess, z = excess_over_free(excess_variance(region, _trim(region), 0.465),
                                 excess_variance(free, _trim(free), 0.465))
    assert abs(excess) < 0.1 and abs(z) < 5.0


def test_parts_too_short_for_the_moments_are_left_out():
    parts = _parts(np.random.default_rng(2), (40, 60), 1.0)
    assert excess_variance(parts, _trim(parts), 1.0)[1] == np.inf
