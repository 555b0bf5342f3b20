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

"""An estimated entry point refined from the whole loading (identify/entry.py)."""

import numpy as np
import pytest

from tissue_force_ros.bag.trials import load_trials
from tissue_force_ros.cli.main import main as cli
from tissue_force_ros.identify.entry import movable_bags, refine_estimated_entries

import yaml

AXIS = np.array([0.0, 0.0, -1.0])   # simulate's default axis; the true entry point is 0 0 0


def _bags(folder, plan):
    """One bag per (speeds in mm/min, setup record?) of ``plan``: sheep preset, 0.5 N noise."""
    bags = []
    for k, (speeds, setup) in enumerate(plan):
        motion = folder / f'motion_{k}.yaml'
        motion.write_text(yaml.safe_dump({
            'rate_hz': 500.0, 'accel': 0.05, 'approach': 0.002,
            'insertions': [{'speed': f'{v} mm/min', 'depth': '18 mm', 'hold': 0.2,
                            'pause': 0.1} for v in speeds]}))
        bag = folder / f'bag_{k}.mcap'
        assert cli(['simulate', '--params', 'sheep_cof_2019', '--motion', str(motion),
                    '--out', str(bag), '--noise', '0.5', '--seed', str(7 + k)] +
                   ([] if setup else ['--no-setup'])) == 0
        bags.append(str(bag))
    return bags


def _true_shift(trial):
    """Return m the depth must move by: the estimated entry point's distance past the true one."""
    return float(np.asarray(trial.setup['entry_point'], float) @ AXIS)


@pytest.fixture(scope='module')
def mixed(tmp_path_factory):
    """Two speeds in one bag without a setup, one speed without, one speed with a setup."""
    folder = tmp_path_factory.mktemp('entry')
    return load_trials(_bags(folder, (((60, 300), False), ((150,), False), ((100,), True))))


def test_estimated_surfaces_move_to_the_true_ones(mixed):
    moved, shifts = refine_estimated_entries(mixed)
    truth = {tr.bag: _true_shift(tr) for tr in mixed if tr.setup['source'] == 'estimated'}
    assert set(shifts) <= set(truth)
    worst = max(truth.values(), key=abs)
    assert abs(worst) > 1.5e-5          # the onset estimate is tens of micrometres out
    for bag, d in truth.items():
        got = shifts.get(bag, 0.0)
        # a third of the onset estimate's error, or 5 um (a tenth of a sample at 150 mm/min
        # and 500 Hz) where it was already close
        assert abs(got - d) <= max(abs(d) / 3.0, 5e-6), (bag, got, d)
    for before, after in zip(mixed, moved):
        d = shifts.get(before.bag, 0.0)
        np.testing.assert_allclose(after.x, before.x + d)
        if d:   # the entry point moves with the depth: x = (p - entry) . axis
            np.testing.assert_allclose(
                np.asarray(after.setup['entry_point']) @ AXIS,
                np.asarray(before.setup['entry_point']) @ AXIS - d, atol=1e-12)
            assert any('moved' in w for w in after.setup['warnings'])
        else:
            assert after is before


def test_single_speed_recordings_keep_their_estimates(tmp_path):
    """A shift of a one-speed recording is the viscous step's look-alike: nothing pins it."""
    trials = load_trials(_bags(tmp_path, (((60,), False), ((300,), False))))
    assert movable_bags(trials) == []
    moved, shifts = refine_estimated_entries(trials)
    assert shifts == {} and all(a is b for a, b in zip(moved, trials))


def test_known_entry_points_are_left_alone(mixed):
    known = [tr for tr in mixed if tr.setup['source'] != 'estimated']
    moved, shifts = refine_estimated_entries(known)
    assert shifts == {} and all(a is b for a, b in zip(moved, known))
