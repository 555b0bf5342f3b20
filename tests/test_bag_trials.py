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

"""Setup estimation, frames, units, time bases and segmentation of insertion trials."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from tissue_force_ros.bag import BagError, BagWriter, load_trials, read_bag, Trial
from tissue_force_ros.bag.trials import interp_quat, quat_rotate
from tissue_force_ros.cases.bags import insertion_profile, rotation_quat, write_insertion_bag

AXIS = (0.3, 0.2, 1.0)


def _angle(a, b):
    return np.degrees(np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b),
                                        -1, 1)))


@pytest.fixture(scope='module')
def three(tmp_path_factory):
    prof = insertion_profile(n_insertions=3, axis=AXIS, noise=0.003, seed=1)
    path = write_insertion_bag(tmp_path_factory.mktemp('three') / 'three.mcap', prof)
    return prof, path


def test_estimated_setup_and_segments(three):
    prof, path = three
    trials = load_trials(path)
    assert [t.index for t in trials] == [0, 1, 2]
    assert all(isinstance(t, Trial) and t.bag == str(path) for t in trials)
    s = trials[0].setup
    assert s['source'] == 'estimated' and sorted(s['estimated']) == ['axis', 'entry_point']
    assert _angle(s['axis'], prof['axis']) < 0.5          # principal direction of motion
    assert np.dot(s['axis'], prof['axis']) > 0              # depth grows while force rises
    # entry point: tip position at the force onset, within a fraction of a millimetre
    assert np.linalg.norm(np.array(s['entry_point']) - prof['entry']) < 5e-4
    # and the user is told that the onset lies past the surface, and what to give instead
    assert any('entry point estimated at the force onset' in w and '--entry' in w
               for w in s['warnings'])
    for t in trials:
        assert [seg[0] for seg in t.segments] == ['approach', 'insert', 'hold', 'retract']
        assert abs(t.x.max() - 0.02) < 5e-4
        assert abs(t.f.max() - prof['peak_force']) < 0.03
        segs = {lab: (a, b) for lab, a, b in t.segments}
        a, b = segs['insert']
        assert np.allclose(t.v[a + 5:b - 5], 0.002, rtol=1e-6)
        assert abs((t.t[b - 1] - t.t[a]) - 0.02 / 0.002) < 0.3   # 10 s in contact, inserting
        a, b = segs['hold']
        assert abs((t.t[b - 1] - t.t[a]) - 2.0) < 0.1
        assert segs['approach'][0] == 0 and t.segments[-1][2] == len(t.t)
    # the trials tile the recording; t counts from the bag's first sample
    t_all = np.concatenate([t.t for t in trials])
    assert t_all[0] == 0.0 and np.all(np.diff(t_all) > 0) and len(t_all) == len(prof['t'])
    assert np.allclose(t_all, prof['t'], atol=1e-9)
    # split points lie in the free space between insertions
    for t in trials[1:]:
        assert t.x[0] < 0 and t.f[0] < 0.05


def test_sites_spaced_apart(tmp_path):
    """Moves between insertion sites (in free space) do not tilt the estimated axis."""
    prof = insertion_profile(n_insertions=3, axis=(0, 0, -1), site_step=(0.005, 0.002, 0),
                             seed=14)
    trials = load_trials(write_insertion_bag(tmp_path / 'sites.mcap', prof))
    assert len(trials) == 3
    assert _angle(trials[0].setup['axis'], (0, 0, -1)) < 0.1
    for t in trials:
        assert abs(t.x.max() - 0.02) < 5e-4
        assert [s[0] for s in t.segments] == ['approach', 'insert', 'hold', 'retract']


def test_metadata_and_options_setup(tmp_path):
    prof = insertion_profile(axis=AXIS, seed=2)
    path = write_insertion_bag(tmp_path / 'meta.mcap', prof, setup=True)
    (t,) = load_trials(path)
    assert t.setup['source'] == 'metadata' and t.setup['estimated'] == []
    assert not any('entry point estimated' in w for w in t.setup['warnings'])
    assert np.allclose(t.setup['entry_point'], prof['entry'])
    assert np.allclose(t.setup['axis'], prof['axis'])
    assert np.allclose(t.x, prof['x'], atol=1e-12)
    assert np.allclose(t.f, prof['F'], atol=0.02)
    (o,) = load_trials(path, setup={'entry_point': prof['entry'] + 0.001 * prof['axis']})
    assert o.setup['source'] == 'options' and o.setup['estimated'] == []
    assert np.allclose(o.x, prof['x'] - 0.001, atol=1e-12)


def test_tool_frame_wrench_twist_and_slow_pose(tmp_path):
    prof = insertion_profile(axis=AXIS, seed=3)
    ref = load_trials(write_insertion_bag(tmp_path / 'ref.mcap', prof, setup=True))[0]
    q = rotation_quat((1.0, -2.0, 0.5), 1.1)
    rot = load_trials(write_insertion_bag(tmp_path / 'rot.mcap', prof, setup=True,
                                          wrench_frame='ft_sensor', tool_rotation=q,
                                          twist=True, pose_every=4))[0]
    assert any('rotated' in w for w in rot.setup['warnings'])
    n = min(len(ref.t), len(rot.t))
    assert np.allclose(rot.f[:n], ref.f[:n], atol=1e-9)        # rotated back into the pose frame
    assert np.allclose(rot.x[:n], ref.x[:n], atol=1e-9)        # 4x slower pose, interpolated
    assert rot.setup['topics']['twist'] == '/tool/twist'
    inside = (prof['phase'][:n] == 'insert') & (np.arange(n) % 4 == 0)
    assert np.allclose(rot.v[:n][inside], 0.002, rtol=1e-9)    # from the twist topic


def test_quaternion_helpers_match_scipy():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    v = rng.normal(size=(50, 3))
    assert np.allclose(quat_rotate(q, v), Rotation.from_quat(q).apply(v))
    tq = np.array([0.0, 1.0])
    qq = np.array([rotation_quat((0, 0, 1), 0.0), rotation_quat((0, 0, 1), 1.0)])
    mid = interp_quat(np.array([0.5]), tq, qq)
    assert _angle(quat_rotate(mid, np.array([[1.0, 0, 0]]))[0], [1, 0, 0]) == pytest.approx(
        np.degrees(0.5), abs=0.5)


def test_force_bias_and_wrong_sign(tmp_path):
    prof = insertion_profile(axis=(0, 0, 1), bias=(0.4, -0.1, 0.3), seed=4)
    (t,) = load_trials(write_insertion_bag(tmp_path / 'bias.mcap', prof, setup=True))
    # f is the measured axial force, bias included (sensor_bias_drift is for the fitter to see)
    assert np.allclose(t.f[:50].mean(), -0.3, atol=0.01)
    prof['wrench'] = -prof['wrench']
    (w,) = load_trials(write_insertion_bag(tmp_path / 'sign.mcap', prof, setup=True))
    assert any('force-sign' in m for m in w.setup['warnings'])


def test_millimetre_pose_is_refused_or_scaled(tmp_path):
    prof = insertion_profile(axis=(0, 0, 1), seed=5)
    path = tmp_path / 'mm.mcap'
    with BagWriter(path) as bag:
        bag.write_pose('/tool/pose', prof['t_ns'], prof['position'] * 1e3)
        bag.write_wrench('/tool/wrench', prof['t_ns'], prof['wrench'])
    with pytest.raises(BagError, match='millimetres') as exc:
        load_trials(path)
    assert exc.value.topic == '/tool/pose'
    (t,) = load_trials(path, position_unit='mm')
    assert abs(t.x.max() - 0.02) < 5e-4


def test_mixed_time_bases(tmp_path):
    prof = insertion_profile(seed=6)
    path = tmp_path / 'mixed.mcap'
    with BagWriter(path) as bag:
        bag.write_pose('/tool/pose', prof['t_ns'] - prof['t_ns'][0] + 1, prof['position'])
        bag.write_wrench('/tool/wrench', prof['t_ns'], prof['wrench'])
    with pytest.raises(BagError, match='mixed time bases') as exc:
        load_trials(path)
    assert '/tool/pose' in exc.value.topic and '/tool/wrench' in exc.value.topic


def test_non_monotonic_and_unset_stamps(tmp_path):
    prof = insertion_profile(seed=7)
    t_ns = prof['t_ns'].copy()
    t_ns[500], t_ns[501] = t_ns[501], t_ns[500]
    path = tmp_path / 'back.mcap'
    with BagWriter(path) as bag:
        bag.write_pose('/tool/pose', prof['t_ns'], prof['position'])
        # log time stays ordered, the header stamps go back once
        bag.write_wrench('/tool/wrench', t_ns, prof['wrench'], log_time_ns=prof['t_ns'])
    with pytest.raises(BagError, match='go backwards at message 501') as exc:
        load_trials(path)
    assert exc.value.topic == '/tool/wrench' and exc.value.offset > 0
    chunks = read_bag(path)['/tool/wrench'].offset
    assert exc.value.offset == chunks[501]
    path = tmp_path / 'unset.mcap'
    with BagWriter(path) as bag:
        bag.write_pose('/tool/pose', prof['t_ns'], prof['position'])
        bag.write_wrench('/tool/wrench', np.zeros(len(t_ns), np.int64), prof['wrench'],
                         log_time_ns=prof['t_ns'])
    with pytest.raises(BagError, match='not set'):
        load_trials(path)


def test_topic_choice(tmp_path):
    prof = insertion_profile(seed=8)
    path = write_insertion_bag(tmp_path / 'named.mcap', prof, setup=True,
                               topics=('/arm/tip', '/arm/tip_twist', '/ati/ft'))
    (t,) = load_trials(path)                      # the only topic of each type is taken
    assert t.setup['topics'] == {'pose': '/arm/tip', 'twist': None, 'wrench': '/ati/ft'}
    # a named twist topic that is absent: the speed comes from the pose, with a warning
    (w,) = load_trials(path, topics={'twist': '/tool/twist'})
    assert w.setup['topics']['twist'] is None and np.array_equal(w.v, t.v)
    assert any('no twist topic /tool/twist' in m for m in w.setup['warnings'])
    with pytest.raises(BagError, match='/nope'):
        load_trials(path, topics={'wrench': '/nope'})
    with pytest.raises(BagError, match='expected geometry_msgs/msg/WrenchStamped'):
        load_trials(path, topics={'wrench': '/arm/tip'})
    two = tmp_path / 'two.mcap'
    with BagWriter(two) as bag:
        bag.write_pose('/a', prof['t_ns'], prof['position'])
        bag.write_pose('/b', prof['t_ns'], prof['position'])
        bag.write_wrench('/w', prof['t_ns'], prof['wrench'])
    with pytest.raises(BagError, match='several'):
        load_trials(two)
    assert len(load_trials(two, topics={'pose': '/b'})) == 1
    only = tmp_path / 'only_wrench.mcap'
    with BagWriter(only) as bag:
        bag.write_wrench('/tool/wrench', prof['t_ns'], prof['wrench'])
    with pytest.raises(BagError, match='PoseStamped'):
        load_trials(only)


def test_no_insertion(tmp_path):
    prof = insertion_profile(seed=9)
    noise = 0.003 * np.random.default_rng(0).standard_normal((len(prof['t_ns']), 3))
    for name, setup in (('air.mcap', True), ('air_nosetup.mcap', False)):
        with BagWriter(tmp_path / name) as bag:
            if setup:
                bag.write_setup('tissue', prof['entry'] + 0.05 * prof['axis'], prof['axis'])
            bag.write_pose('/tool/pose', prof['t_ns'], prof['position'])
            bag.write_wrench('/tool/wrench', prof['t_ns'], noise)
    assert load_trials(tmp_path / 'air.mcap') == []     # never deeper than the entry point
    with pytest.raises(BagError, match='no force onset'):
        load_trials(tmp_path / 'air_nosetup.mcap', setup={'axis': prof['axis']})


def test_many_bags_one_call(tmp_path, three):
    prof, path = three
    other = write_insertion_bag(tmp_path / 'one.mcap', insertion_profile(seed=10))
    trials = load_trials([path, other])
    assert [(t.bag, t.index) for t in trials] == [(str(path), 0), (str(path), 1),
                                                  (str(path), 2), (str(other), 0)]
