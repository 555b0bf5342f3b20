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
A periodic effect is named only with several of its periods in each recording (issue 22 item 7).

On the phantom recordings a motion at 0.057 Hz was named with confidence 1.00, one period about
one insertion: any smooth periodic term follows an insertion's own loading, rupture and hold.
"""

from types import SimpleNamespace

import numpy as np

from tissue_force_ros.diagnose.engine import MIN_PERIODS, periods_note
from tissue_force_ros.diagnose.scoring import Candidate


def _trial(bag, seconds, rate=100.0):
    """Return an insertion in contact for ``seconds`` (free space 1 s before and after)."""
    t = np.arange(0.0, seconds + 2.0, 1.0 / rate)
    x = np.where((t > 1.0) & (t < 1.0 + seconds), 1e-3, -1e-3)
    return SimpleNamespace(bag=bag, t=t, x=x)


def _motion(f):
    return Candidate('tissue_motion', None, -100.0, [], 0.9, True, 10.0,
                     params={'A': 2e-4, 'f': f, 'phi': 0.0})


def test_one_period_per_recording_is_not_named():
    trials = [_trial(f'/data/phantom_{k}.mcap', 18.0) for k in range(5)]
    note = periods_note(trials, _motion(0.057))
    assert note is not None and note['effect'] == 'tissue_motion'
    assert note['periods'] < 1.1 and 'phantom_' in note['note']


def test_the_shortest_recording_decides():
    """Periods are counted in each recording apart: a long one does not lend them."""
    trials = [_trial('/a.mcap', 60.0), _trial('/b.mcap', 8.0)]
    f = 0.25                                        # 15 periods in a, 2 in b
    assert abs(periods_note(trials, _motion(f))['periods'] - 2.0) < 0.01
    assert periods_note(trials[:1], _motion(f)) is None
    # a recording of several insertions counts their time in contact together
    many = [_trial('/c.mcap', 4.0) for _ in range(4)]
    assert periods_note(many, _motion(MIN_PERIODS / 16.0 * 1.01)) is None


def test_effects_without_a_frequency_pass():
    c = Candidate('sensor_bias_drift', None, -100.0, [], 0.9, True, 10.0,
                  params={'b0': 1.0, 'b1': 0.01})
    assert periods_note([_trial('/a.mcap', 2.0)], c) is None
