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
``identify`` / ``diagnose --viewer-bag``: the viewer MCAP read back, and the Foxglove layout.

The bags are read with mcap-ros2-support (the reader viewers build on) and with the package's
own reader: topics and types, one message per recorded sample, the recording's own header
stamps, residual = measured - model to 1e-9 N, a diagnosis's corrected force closer to the
measurement than its baseline. Bad ``--viewer-bag`` paths are one line, inputs untouched.
"""

import json
import os

import numpy as np
import pytest

from tissue_force_ros.cli.main import main as cli

import yaml

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FORCES = ('measured', 'model', 'corrected', 'residual', 'corrected_residual')


def _read(path):
    """Return ``{topic: (type, [(log_time, decoded)])}`` and the metadata, mcap-ros2-support."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out = {}
    with open(path, 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        for schema, channel, message, msg in reader.iter_decoded_messages():
            assert channel.message_encoding == 'cdr' and schema.encoding == 'ros2msg'
            out.setdefault(channel.topic, (schema.name, []))[1].append((message.log_time, msg))
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return out, meta


def _stamp(msg):
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def _recording_stamps(bag):
    """Header stamps of the recording's /tool/wrench, read with mcap-ros2-support."""
    got, _ = _read(bag)
    return np.array([_stamp(m) for _, m in got['/tool/wrench'][1]], dtype=np.int64)


def _simulate(folder, name, speeds, effect=None, seed=3):
    motion = folder / f'{name}.yaml'
    motion.write_text(yaml.safe_dump({
        'rate_hz': 200, 'accel': 0.05, 'approach': 0.001,
        'insertions': [{'speed': f'{v} mm/min', 'depth': '16 mm', 'hold': 0.3, 'pause': 0.2}
                       for v in speeds]}))
    bag = folder / f'{name}.mcap'
    argv = ['simulate', '--params', 'sheep_cof_2019', '--motion', str(motion), '--out',
            str(bag), '--noise', '0.5', '--seed', str(seed)]
    assert cli(argv + (['--effect', effect] if effect else [])) == 0
    return bag


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    folder = tmp_path_factory.mktemp('viewer')
    friction = _simulate(folder, 'friction', (100, 250, 500), 'shaft_friction=c_f=3000')
    other = _simulate(folder, 'other', (150, 400), seed=5)
    return folder, friction, other


def _check_bag(path, recording, trials_n):
    got, meta = _read(path)
    assert {t: got[t][0] for t in got} == {
        **{f'/viewer/{k}': 'geometry_msgs/msg/WrenchStamped' for k in FORCES},
        '/viewer/phase': 'tissue_force_msgs/msg/Phase'}
    stamps = _recording_stamps(recording)
    series = {}
    for key in FORCES + ('phase',):
        rows = got[f'/viewer/{key}'][1]
        assert len(rows) == trials_n                            # one per recorded sample
        t = np.array([_stamp(m) for _, m in rows], dtype=np.int64)
        assert np.array_equal(t, np.array([lt for lt, _ in rows]))   # log time = stamp
        assert np.array_equal(t, stamps[:trials_n]) or np.isin(t, stamps).all()
        assert all(m.header.frame_id == 'insertion' for _, m in rows)
        if key != 'phase':
            series[key] = np.array([m.wrench.force.z for _, m in rows])
            assert not any(m.wrench.force.x or m.wrench.force.y or m.wrench.torque.z
                           for _, m in rows)
    np.testing.assert_allclose(series['residual'], series['measured'] - series['model'],
                               rtol=0, atol=1e-9)
    np.testing.assert_allclose(series['corrected_residual'],
                               series['measured'] - series['corrected'], rtol=0, atol=1e-9)
    phases = [m for _, m in got['/viewer/phase'][1]]
    assert {p.phase_name for p in phases} >= {'FREE', 'DEFORMATION', 'CUTTING'}
    assert all(p.model == 'three_phase' and p.layer == -1 for p in phases)
    np.testing.assert_array_equal([p.force for p in phases], series['measured'])
    _check_bag.last = got
    return series, meta['tissue_force_viewer'], phases


def test_diagnose_viewer_bag_round_trip(bags, tmp_path, capsys):
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message

    from tissue_force_ros import interfaces
    from tissue_force_ros.bag.reader import read_bag
    from tissue_force_ros.bag.trials import load_trials
    from tissue_force_ros.viewer import recording_stamps

    _, friction, _ = bags
    out = tmp_path / 'diag.viewer.mcap'
    assert cli(['diagnose', str(friction), '--json', str(tmp_path / 'd.json'), '--quiet',
                '--candidates', 'shaft_friction', '--calibration-sets', '1', '--no-heldout',
                '--viewer-bag', str(out)]) == 0
    assert f'wrote {out} (viewer bag)' in capsys.readouterr().out
    trials = load_trials(friction)
    n = sum(len(tr.t) for tr in trials)
    series, meta, _ = _check_bag(out, friction, n)
    stamps = np.concatenate([recording_stamps(tr) for tr in trials])
    assert np.isin(stamps, _recording_stamps(friction)).all()
    np.testing.assert_array_equal(series['measured'], np.concatenate([tr.f for tr in trials]))
    found = [f['effect'] for f in json.loads((tmp_path / 'd.json').read_text())['findings']]
    assert meta['command'] == 'diagnose' and meta['effects'] == (','.join(found) or 'none')
    if found:        # the corrected model (baseline + effects) is the closer one
        assert np.sqrt(np.mean(series['corrected_residual'] ** 2)) < \
            np.sqrt(np.mean(series['residual'] ** 2))
    # the package's own reader, and rclpy's deserializer for the Phase payloads
    data = read_bag(out, topics=['/viewer/model', '/viewer/phase'])
    np.testing.assert_array_equal(data['/viewer/model'].stamp_ns, stamps)
    np.testing.assert_array_equal(data['/viewer/model'].force[:, 2], series['model'])
    assert len(data['/viewer/phase']) == n
    assert data.metadata['tissue_force_viewer']['frame'] == 'insertion'
    with open(out, 'rb') as fh:
        for _, channel, message in make_reader(fh).iter_messages(topics=['/viewer/phase']):
            msg = deserialize_message(message.data, interfaces.msg_type(
                'tissue_force_msgs/msg/Phase'))
            assert msg.header.frame_id == 'insertion' and msg.phase_name
            break


def test_identify_viewer_bags_one_per_recording(bags, tmp_path, capsys):
    from tissue_force_ros.bag.trials import load_trials

    _, friction, other = bags
    out = tmp_path / 'viewer'
    assert cli(['identify', str(friction), str(other), '--out', str(tmp_path / 'p.yaml'),
                '--quiet', '--viewer-bag', str(out)]) == 0
    assert sorted(os.listdir(out)) == ['friction.viewer.mcap', 'other.viewer.mcap']
    for bag in (friction, other):
        n = sum(len(tr.t) for tr in load_trials(bag))
        series, meta, _ = _check_bag(out / f'{bag.stem}.viewer.mcap', bag, n)
        np.testing.assert_array_equal(series['corrected'], series['model'])
        assert meta['command'] == 'identify' and meta['recordings'] == str(bag)


@pytest.mark.parametrize('case', ['input', 'no_folder', 'folder_for_one'])
def test_bad_viewer_bag_is_one_line(bags, tmp_path, capsys, case):
    _, friction, _ = bags
    before = friction.read_bytes()
    target = {'input': str(friction), 'no_folder': str(tmp_path / 'nope' / 'v.mcap'),
              'folder_for_one': str(tmp_path)}[case]
    rc = cli(['identify', str(friction), '--out', str(tmp_path / 'p.yaml'),
              '--viewer-bag', target])
    err = capsys.readouterr().err
    assert rc in (1, 2)
    assert 'Traceback' not in err and '--viewer-bag' in err
    assert len([ln for ln in err.splitlines() if 'error:' in ln]) == 1
    assert friction.read_bytes() == before
    assert not (tmp_path / 'p.yaml').exists()


def test_viewer_bag_of_given_models_and_the_foxglove_layout(bags, tmp_path):
    """
    The viewer bag of two given models, and the Foxglove layout's paths in it.

    The bag of two given models (preset; preset + the hidden friction) holds their forces and
    the corrected one's phases; every path of config/foxglove_viewer.json names a viewer topic
    and a field it has, by header stamp.
    """
    from tissue_force_ros.bag.trials import load_trials
    from tissue_force_ros.model.effects import Effects
    from tissue_force_ros.model.presets import sheep_cof_2019
    from tissue_force_ros.model.three_phase import ThreePhaseModel
    from tissue_force_ros.viewer import write_viewer_bag

    _, friction, _ = bags
    trials = load_trials(friction)
    p = sheep_cof_2019()
    sims = [ThreePhaseModel(p, check=False).simulate(tr.t, tr.x, tr.v) for tr in trials]
    fixed = [ThreePhaseModel(p, Effects({'shaft_friction': {'c_f': 3000.0}}), check=False)
             .simulate(tr.t, tr.x, tr.v) for tr in trials]
    out = tmp_path / 'v.mcap'
    write_viewer_bag(out, trials, sims, fixed)
    series, _, phases = _check_bag(out, friction, sum(len(tr.t) for tr in trials))
    np.testing.assert_array_equal(series['model'], np.concatenate([s.force for s in sims]))
    np.testing.assert_array_equal(series['corrected'], np.concatenate([s.force for s in fixed]))
    np.testing.assert_array_equal([m.phase for m in phases],
                                  np.concatenate([s.phase for s in fixed]))
    # the recording hides exactly this friction: corrected is the closer one
    assert np.sqrt(np.mean(series['corrected_residual'] ** 2)) < \
        0.5 * np.sqrt(np.mean(series['residual'] ** 2))
    got = _check_bag.last
    with open(os.path.join(REPO, 'config', 'foxglove_viewer.json'), encoding='utf-8') as fh:
        layout = json.load(fh)

    def panels(node):
        if isinstance(node, str):
            return [node]
        return panels(node['first']) + panels(node['second'])

    assert sorted(panels(layout['layout'])) == sorted(layout['configById'])
    paths = [p for cfg in layout['configById'].values() for p in cfg['paths']]
    assert {p['value'].split('.', 1)[0] for p in paths} == set(got)
    for p in paths:
        topic, field = p['value'].split('.', 1)
        assert p['timestampMethod'] == 'headerStamp'
        value = got[topic][1][0][1]
        for name in field.split('.'):
            value = getattr(value, name)
        assert isinstance(value, (float, str))
