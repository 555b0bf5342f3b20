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
The example bags of ``bags/``.

``bags/regenerate.py`` rebuilds them, and ``tissue-force info --json`` on each validates against
the schema and finds its insertions.

A rebuilt bag is compared with the committed one message by message after decoding, not by its
bytes: the simulation's transcendentals, dot products and the tilted bag's rotations round in
the last bits differently on another CPU (SIMD width, FMA) or numpy build, and the committed
``sheep_no_setup.mcap`` was made on a host whose last bits differ from an AMD EPYC's (up to
1.3e-15 of the force range, 4e-16 of the position range). What is an integer or a string is
compared exactly: topics, types, schemas, channels, message counts, the order of the messages,
their sequence numbers, log/publish times, header stamps and frame ids, the payload lengths,
the metadata keys and their non-numeric values. Every float field (and every number in the
metadata) is compared within :data:`FLOAT_RTOL` of the field's largest magnitude in the bag:
rounding differences are a few ulp of that magnitude (times the condition of the few
operations that make a sample), so 1e-9 leaves six orders of magnitude of margin, and it is
physically nothing: 1e-9 of a 666 N force range is 7e-7 N, under a millionth of the simulated
1 N noise (the test checks that bound for every bag's wrench), and 1e-9 of a 45 mm depth range
is 4.5e-11 m. A real change (a seed, a model, an event shifted by a sample) moves values by the
noise or more and fails.
"""

import importlib.util
import json
import math
from pathlib import Path

import jsonschema
import numpy as np
import pytest

from tissue_force_ros.bag import read_bag
from tissue_force_ros.cli.main import main as cli

REPO = Path(__file__).resolve().parents[1]
BAGS = REPO / 'bags'
_SHARED = (Path('/work/shared'), REPO.parent / 'shared')
SCHEMA = next((p / 'schemas' / 'info-1.schema.json' for p in _SHARED
               if (p / 'schemas' / 'info-1.schema.json').is_file()), None)


def _regenerate():
    spec = importlib.util.spec_from_file_location('bags_regenerate', BAGS / 'regenerate.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


REGEN = _regenerate()
NAMES = sorted(REGEN.BAGS)


def test_committed_bags_match_sha256sums():
    sums = REGEN.read_sums()
    assert sorted(sums) == NAMES
    for name in NAMES:
        assert REGEN.sha256(BAGS / name) == sums[name], name
        assert (BAGS / name).stat().st_size < 2_000_000, name


#: float fields and metadata numbers: tolerance relative to the field's largest magnitude
FLOAT_RTOL = 1e-9
#: metadata numbers: absolute floor (a computed zero; far below any SI quantity of SPEC.md)
META_ATOL = 1e-15


@pytest.fixture(scope='module')
def regenerated(tmp_path_factory):
    """Every example bag rebuilt by ``bags/regenerate.py`` into a fresh folder."""
    out = tmp_path_factory.mktemp('regenerated')
    REGEN.generate(str(out), quiet=True)
    return out


def _mcap_layout(path):
    """Return the header, schemas, channels, metadata and messages (file order) of a bag."""
    from mcap.reader import make_reader
    with open(path, 'rb') as fh:
        reader = make_reader(fh)
        header = reader.get_header()
        summary = reader.get_summary()
        schemas = {s.id: (s.name, s.encoding, s.data) for s in summary.schemas.values()}
        channels = sorted((c.topic, c.message_encoding, schemas[c.schema_id], c.metadata)
                          for c in summary.channels.values())
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        messages = [(c.topic, m.sequence, m.log_time, m.publish_time, len(m.data))
                    for _, c, m in reader.iter_messages(log_time_order=False)]
    return (header.profile, header.library), channels, metadata, messages


def _same_value(got, want, where):
    """Assert two decoded metadata values are equal: numbers within tolerance, else exactly."""
    if isinstance(want, dict):
        assert isinstance(got, dict) and sorted(got) == sorted(want), where
        for k in want:
            _same_value(got[k], want[k], f'{where}.{k}')
    elif isinstance(want, list):
        assert isinstance(got, list) and len(got) == len(want), where
        for i, (g, w) in enumerate(zip(got, want)):
            _same_value(g, w, f'{where}[{i}]')
    elif isinstance(want, float):
        assert type(got) is float, (where, got, want)
        assert math.isclose(got, want, rel_tol=FLOAT_RTOL, abs_tol=META_ATOL), (where, got, want)
    else:                  # str, int, bool, None
        assert type(got) is type(want) and got == want, (where, got, want)


def _parsed(text):
    """Return a metadata string as data: JSON, else whitespace-separated floats, else text."""
    try:
        return json.loads(text)
    except ValueError:
        pass
    try:
        return [float(w) for w in text.split()] or text
    except ValueError:
        return text


@pytest.mark.parametrize('name', NAMES)
def test_regenerated_bag_matches_the_committed_one_by_decoded_values(name, regenerated):
    fresh, committed = regenerated / name, BAGS / name
    head_f, channels_f, meta_f, messages_f = _mcap_layout(fresh)
    head_c, channels_c, meta_c, messages_c = _mcap_layout(committed)
    assert head_f == head_c
    assert channels_f == channels_c
    # message by message, in file order: topic, sequence, log and publish time, payload length
    assert len(messages_f) == len(messages_c)
    assert messages_f == messages_c
    assert sorted(meta_f) == sorted(meta_c)
    for record in meta_c:
        assert sorted(meta_f[record]) == sorted(meta_c[record]), record
        for key, text in meta_c[record].items():
            _same_value(_parsed(meta_f[record][key]), _parsed(text), f'{record}.{key}')

    a, b = read_bag(fresh), read_bag(committed)
    assert {t: (i.type, i.schema_name, i.message_encoding, i.count) for t, i in a.topics.items()} \
        == {t: (i.type, i.schema_name, i.message_encoding, i.count) for t, i in b.topics.items()}
    assert sorted(a.data) == sorted(b.data) == ['/tool/pose', '/tool/twist', '/tool/wrench']
    noise_n = json.loads(b.metadata['tissue_force_simulation']['truth'])['noise_n']
    for topic in b.data:
        got, want = a[topic], b[topic]
        assert len(got) == len(want), topic
        for attr in ('log_time', 'publish_time', 'stamp_ns'):
            np.testing.assert_array_equal(getattr(got, attr), getattr(want, attr),
                                          err_msg=f'{topic} {attr}')
        np.testing.assert_array_equal(got.frame_id, want.frame_id, err_msg=f'{topic} frame_id')
        assert sorted(got.fields) == sorted(want.fields), topic
        for field_name, w in want.fields.items():
            g = got.fields[field_name]
            assert g.shape == w.shape, (topic, field_name)
            scale = float(max(np.abs(w).max(initial=0.0), np.abs(g).max(initial=0.0)))
            atol = FLOAT_RTOL * scale        # 0 for an all-zero field: exact
            if field_name == 'force':        # the argument of the module docstring
                assert atol <= 1e-6 * noise_n, (topic, atol, noise_n)
            np.testing.assert_allclose(g, w, rtol=FLOAT_RTOL, atol=atol,
                                       err_msg=f'{name} {topic} {field_name}')


def test_check_mode(capsys):
    """``--check`` compares bytes (a DIFF on another CPU is expected; decoded values decide)."""
    rc = REGEN.main(['--check', '--only', 'layered_L1-L2-L.mcap'])
    out = capsys.readouterr().out
    assert rc in (0, 1), out
    assert out.startswith(('ok   layered_L1-L2-L.mcap ', 'DIFF layered_L1-L2-L.mcap ')[rc]), out
    assert len(out.strip().splitlines()) == 1, out


@pytest.fixture(scope='module')
def schema():
    if SCHEMA is None:
        pytest.skip('../shared/schemas/info-1.schema.json not found')
    return json.loads(SCHEMA.read_text())


@pytest.mark.parametrize('name', NAMES)
def test_info_json(name, schema, capsys):
    assert cli(['info', str(BAGS / name), '--json']) == 0
    doc = json.loads(capsys.readouterr().out)
    jsonschema.validate(doc, schema)
    (info,) = doc
    options, motion, n_insertions, effects, _ = REGEN.BAGS[name]
    assert len(info['insertions']) == n_insertions
    assert set(info['topics']) == {'/tool/pose', '/tool/twist', '/tool/wrench'}
    counts = {v['count'] for v in info['topics'].values()}
    assert len(counts) == 1
    expected_source = 'estimated' if '--no-setup' in options else 'metadata'
    assert info['setup']['source'] == expected_source
    depth = 0.045 if name.startswith('layered') else 0.020
    for ins in info['insertions']:
        assert ins['max_depth_m'] == pytest.approx(depth, rel=0.03)   # estimated entry: ~2 %
        assert ins['peak_force_n'] > 0


def test_friction_bag_differs_from_clean_by_the_friction_only():
    clean = read_bag(BAGS / 'sheep_clean_5speeds.mcap')
    friction = read_bag(BAGS / 'sheep_friction.mcap')
    np.testing.assert_array_equal(clean['/tool/pose'].position, friction['/tool/pose'].position)
    d = friction['/tool/wrench'].force[:, 2] - clean['/tool/wrench'].force[:, 2]
    assert 10.0 < np.abs(d).max() < 30.0           # c_f 2000 N/m times up to ~9 mm of shaft
    assert 0.1 < np.count_nonzero(d) / d.size < 0.5     # only past the fracture point
