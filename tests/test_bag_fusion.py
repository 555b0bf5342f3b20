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

"""The depth fused from a noisy pose and the recorded twist (``bag/fusion.py``)."""

from hypothesis import given, settings, strategies as st
import numpy as np

from tissue_force_ros.bag.fusion import fused_depth, FUSION_S, position_noise

DT = 0.005


def _motion(speed=2e-3, depth=0.02, accel=0.05):
    """
    Return the depth and the instantaneous speed at each sample of an insertion.

    Free space for 5 s, an insertion at ``speed`` to ``depth`` with ramps of ``accel``, a hold
    (m, m/s, m/s^2).
    """
    fine = DT / 100.0
    tf = np.arange(0.0, 20.0, fine)
    ramp = speed / accel
    cruise = depth / speed - ramp
    v = speed * np.clip(np.minimum((tf - 5.0) / ramp, (5.0 + 2 * ramp + cruise - tf) / ramp),
                        0.0, 1.0)
    x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * fine)])
    return tf[::100], x[::100], v[::100]


@settings(max_examples=15, deadline=None)
@given(noise=st.floats(0.5e-6, 5e-6), speed=st.floats(0.2e-3, 8e-3),
       seed=st.integers(0, 2 ** 16))
def test_the_fused_depth_leaves_a_fraction_of_the_pose_noise_and_no_lag(noise, speed, seed):
    t, truth, v = _motion(speed)
    x = truth + np.random.default_rng(seed).normal(0.0, noise, t.size)
    fused, note = fused_depth(t, x, v)
    assert note.startswith('depth fused')
    after = t > 4 * FUSION_S                 # past the filter's start-up
    err = fused[after] - truth[after]
    # the noise left: sqrt(dt / 2T) of it (0.07), within a factor 2 for the estimate
    assert np.std(err) < 2.0 * np.sqrt(DT / (2 * FUSION_S)) * noise
    # no lag while moving: the mean error is the noise's, not speed x time
    assert abs(np.mean(err)) < 0.1 * noise


def test_a_noise_free_pose_is_used_as_recorded():
    t, x, v = _motion()
    fused, note = fused_depth(t, x, v)
    assert fused is x or np.array_equal(fused, x)
    assert 'no position noise' in note and position_noise(x) < 1e-7


def test_a_twist_that_disagrees_with_the_pose_is_not_used():
    """A twist 10 % off (another scale or frame) would drag the depth: the pose is kept."""
    t, truth, v = _motion()
    x = truth + np.random.default_rng(3).normal(0.0, 2e-6, t.size)
    fused, note = fused_depth(t, x, 1.1 * v)
    assert np.array_equal(fused, x) and 'disagrees' in note


@settings(max_examples=50, deadline=None)
@given(n=st.integers(1, 3000), a=st.floats(0.0, 0.999999), seed=st.integers(0, 2 ** 32 - 1))
def test_the_fusion_filter_is_lfilter_to_the_bit(n, a, seed):
    """The fused depth's first-order recursion equals scipy.signal.lfilter bit for bit."""
    from scipy.signal import lfilter
    from tissue_force_ros.bag.fusion import _first_order

    drive = np.random.default_rng(seed).normal(0.01, 1e-3, n)
    np.testing.assert_array_equal(_first_order(drive, a), lfilter([1.0], [1.0, -a], drive))
