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
Damaged bags: strict reads fail with BagError only, recover mode keeps every intact message.

A seeded campaign corrupts copies of a chunked bag (random byte flips, flips inside chunks,
zeroed ranges, truncations, damage to header, summary and footer) and checks, for every copy:

* strict ``read_bag`` raises :class:`BagError` (naming the file) or returns exactly the
  original data: never another exception, never silently wrong numbers;
* ``read_bag(recover=True)`` raises nothing but BagError, returns only messages that were
  written (field for field), and returns every message of every chunk that lies wholly before
  the first damaged byte.
"""

import shutil

from mcap.reader import make_reader
import numpy as np
import pytest
from tissue_force_ros.bag import BagError, BagWriter, read_bag

N = 1500
TOPICS = ('/tool/pose', '/tool/wrench')


def _write(path, compression):
    rng = np.random.default_rng(42)
    t = 1_700_000_000_000_000_000 + np.arange(N, dtype=np.int64) * 2_000_000
    with BagWriter(path, compression=compression, chunk_size=4000) as bag:
        bag.write_setup('tissue', [0.0, 0.0, 0.001], [0.0, 0.0, 1.0])
        bag.write_pose('/tool/pose', t, rng.normal(size=(N, 3)), rng.normal(size=(N, 4)))
        bag.write_wrench('/tool/wrench', t + 1000, rng.normal(size=(N, 3)),
                         rng.normal(size=(N, 3)), 'tool')
    return path


class Original:
    """A written bag, its data, and where each message's chunk ends."""

    def __init__(self, path):
        self.path = path
        self.raw = path.read_bytes()
        self.bag = read_bag(path)
        with open(path, 'rb') as f:
            chunks = make_reader(f).get_summary().chunk_indexes
        ends = {ci.chunk_start_offset: ci.chunk_start_offset + ci.chunk_length for ci in chunks}
        self.chunk_end = {t: np.array([ends[int(o)] for o in self.bag[t].offset]) for t in TOPICS}
        self.first_chunk = min(ends)
        self.summary_start = int.from_bytes(self.raw[-8 - 20:-8 - 12], 'little')


@pytest.fixture(scope='module', params=['zstd', 'none'])
def original(request, tmp_path_factory):
    path = tmp_path_factory.mktemp(request.param) / 'bag.mcap'
    return Original(_write(path, request.param))


def _same(a, b):
    return (np.array_equal(a.log_time, b.log_time) and np.array_equal(a.stamp_ns, b.stamp_ns)
            and a.frame_id.tolist() == b.frame_id.tolist()
            and all(np.array_equal(a.fields[k], b.fields[k]) for k in a.fields))


def _first_difference(orig, damaged):
    n = min(len(orig), len(damaged))
    a = np.frombuffer(orig[:n], np.uint8)
    diff = np.flatnonzero(a != np.frombuffer(damaged[:n], np.uint8))
    return int(diff[0]) if len(diff) else n


def _check(original, damaged, path, label):
    """Return a list of problems (empty when the damaged copy is handled right)."""
    problems = []
    path.write_bytes(damaged)
    first = _first_difference(original.raw, damaged)
    try:
        got = read_bag(path)
    except BagError as exc:
        if str(path) not in str(exc):
            problems.append(f'{label}: strict error does not name the file: {exc}')
    except Exception as exc:  # noqa: B902 - the point is to catch anything undocumented
        problems.append(f'{label}: strict read raised {type(exc).__name__}: {exc}')
    else:
        for t in TOPICS:
            if t not in got.data or not _same(got[t], original.bag[t]):
                problems.append(f'{label}: strict read returned different data for {t}')
    try:
        rec = read_bag(path, recover=True)
    except BagError:
        rec = None
    except Exception as exc:  # noqa: B902
        problems.append(f'{label}: recover raised {type(exc).__name__}: {exc}')
        return problems
    for t in TOPICS:
        orig = original.bag[t]
        must = orig.log_time[original.chunk_end[t] <= first]
        if rec is None or t not in rec.data:
            if len(must):
                problems.append(f'{label}: recover lost all {len(must)} intact messages of {t}')
            continue
        r = rec[t]
        idx = np.searchsorted(orig.log_time, r.log_time)
        idx = np.clip(idx, 0, len(orig.log_time) - 1)
        if not np.array_equal(orig.log_time[idx], r.log_time):
            problems.append(f'{label}: recover invented messages on {t}')
            continue
        if not (np.array_equal(orig.stamp_ns[idx], r.stamp_ns)
                and all(np.array_equal(orig.fields[k][idx], r.fields[k]) for k in orig.fields)
                and orig.frame_id[idx].tolist() == r.frame_id.tolist()):
            problems.append(f'{label}: recover returned altered messages on {t}')
        lost = np.setdiff1d(must, r.log_time)
        if len(lost):
            problems.append(f'{label}: recover lost {len(lost)} intact messages of {t} '
                            f'(damage at byte {first})')
    return problems


def _campaign(original, rng, count):
    raw = original.raw
    size = len(raw)
    cases = []
    for k in range(count):
        kind = k % 6
        b = bytearray(raw)
        if kind == 0:      # random byte flips anywhere
            for pos in rng.integers(0, size, rng.integers(1, 6)):
                b[pos] ^= int(rng.integers(1, 256))
            cases.append((f'flip#{k}', bytes(b)))
        elif kind == 1:    # truncation
            cases.append((f'truncate#{k}', raw[:int(rng.integers(0, size))]))
        elif kind == 2:    # a flip inside the chunk area
            pos = int(rng.integers(original.first_chunk, original.summary_start))
            b[pos] ^= 1 << int(rng.integers(0, 8))
            cases.append((f'chunk-bit#{k}@{pos}', bytes(b)))
        elif kind == 3:    # a zeroed range
            pos = int(rng.integers(0, size - 1))
            length = int(rng.integers(1, 300))
            b[pos:pos + length] = bytes(len(b[pos:pos + length]))
            cases.append((f'zero#{k}@{pos}+{length}', bytes(b)))
        elif kind == 4:    # the summary, footer or header
            region = [(0, original.first_chunk), (original.summary_start, size)][k % 2]
            pos = int(rng.integers(*region))
            b[pos] ^= int(rng.integers(1, 256))
            cases.append((f'meta-flip#{k}@{pos}', bytes(b)))
        else:              # a chunk's bytes shuffled or a random slice deleted
            pos = int(rng.integers(0, size - 50))
            del b[pos:pos + int(rng.integers(1, 50))]
            cases.append((f'delete#{k}@{pos}', bytes(b)))
    return cases


def test_corruption_campaign(original, tmp_path):
    """120 seeded corrupted copies per compression (240 in all), checked both ways."""
    rng = np.random.default_rng(2026)
    problems = []
    path = tmp_path / 'damaged.mcap'
    for label, damaged in _campaign(original, rng, 120):
        problems += _check(original, damaged, path, label)
    assert not problems, '\n'.join(problems[:20])


def test_truncated_file(original, tmp_path):
    path = tmp_path / 'cut.mcap'
    cut = (original.first_chunk + original.summary_start) // 2
    path.write_bytes(original.raw[:cut])
    with pytest.raises(BagError, match='truncated') as exc:
        read_bag(path)
    assert exc.value.path == str(path) and exc.value.offset == cut
    rec = read_bag(path, recover=True)
    assert rec.damage
    for t in TOPICS:
        intact = original.chunk_end[t] <= cut
        assert intact.sum() > 100
        assert np.array_equal(rec[t].log_time[:intact.sum()], original.bag[t].log_time[intact])


def test_flipped_byte_in_chunk_names_topic_and_offset(original, tmp_path):
    offs = np.unique(original.bag['/tool/wrench'].offset)
    victim = int(offs[len(offs) // 2])
    b = bytearray(original.raw)
    b[victim + 80] ^= 0x10
    path = tmp_path / 'flip.mcap'
    path.write_bytes(bytes(b))
    with pytest.raises(BagError) as exc:
        read_bag(path)
    assert exc.value.offset == victim
    assert '/tool/wrench' in exc.value.topic
    assert 'recover=True' in str(exc.value)
    rec = read_bag(path, recover=True)
    for t in TOPICS:
        kept = original.bag[t].offset != victim
        assert np.array_equal(rec[t].log_time, original.bag[t].log_time[kept])
    assert any(o == victim for _, o, _ in rec.damage)


def test_missing_summary(original, tmp_path):
    """Summary cut away: strict says so; recover, and a footer without summary, read all."""
    path = tmp_path / 'nosummary.mcap'
    path.write_bytes(original.raw[:original.summary_start])
    with pytest.raises(BagError, match='no footer'):
        read_bag(path)
    rec = read_bag(path, recover=True)
    for t in TOPICS:
        assert _same(rec[t], original.bag[t])
    # a valid file whose footer says "no summary" is read by a linear scan, strictly
    body = original.raw[:original.summary_start]
    footer = bytes([0x02]) + (20).to_bytes(8, 'little') + bytes(20)
    path.write_bytes(body + footer + original.raw[-8:])
    got = read_bag(path)
    for t in TOPICS:
        assert _same(got[t], original.bag[t])
    assert got.setup['entry_point'] == '0.0 0.0 0.001'


def test_not_an_mcap_file(tmp_path):
    path = tmp_path / 'text.mcap'
    path.write_text('time,fx\n0,1\n')
    with pytest.raises(BagError, match='magic'):
        read_bag(path)
    with pytest.raises(BagError, match='nothing could be recovered'):
        read_bag(path, recover=True)


def test_copy_is_intact(original, tmp_path):
    """Sanity: an unmodified copy passes both ways with no damage reported."""
    path = tmp_path / 'copy.mcap'
    shutil.copy(original.path, path)
    assert _check(original, original.raw, path, 'copy') == []
    assert read_bag(path, recover=True).damage == []
