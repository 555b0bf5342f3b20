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
Benchmark the bag reader: 200 000 WrenchStamped messages, zstd chunks, three readers.

Writes the bag with :class:`tissue_force_ros.bag.BagWriter` into a temporary folder, then reads
the same file, in the same run, into numpy arrays (stamps, force, torque) with

* ``tissue_force_ros.bag.read_bag`` (this package: chunk-level, vectorised CDR decoding),
* ``rosbags`` (``AnyReader``: per-message deserialisation),
* ``mcap-ros2-support`` (``make_reader`` with its ``DecoderFactory``: per-message decoding).

Prints a table (messages/s, ratio against rosbags, peak memory) and writes
``bench/results/bag_read.json``. Time is the best of several runs (one for the slow readers);
peak memory (tracemalloc, Python and numpy allocations) is measured in a separate run.
Targets (issue): >= 1 M messages/s and >= 10x rosbags.

Run: ``.venv/bin/python bench/bag_read.py [--messages N]``
"""

import argparse
import json
import os
from pathlib import Path
import platform
import tempfile
import time
import tracemalloc

import numpy as np
from tissue_force_ros.bag import BagWriter, read_bag

TOPIC = '/tool/wrench'


def write_bag(path, n, seed=0):
    """Write n WrenchStamped messages at 1 kHz (a drifting force with noise)."""
    rng = np.random.default_rng(seed)
    t = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 1_000_000
    force = np.cumsum(rng.normal(scale=1e-3, size=(n, 3)), axis=0)
    torque = rng.normal(scale=1e-4, size=(n, 3))
    start = time.perf_counter()
    with BagWriter(path, compression='zstd') as bag:
        bag.write_wrench(TOPIC, t, force, torque, 'tissue')
    return time.perf_counter() - start, t, force, torque


def ours(path):
    """Read with this package."""
    w = read_bag(path, topics=[TOPIC])[TOPIC]
    return w.stamp_ns, w.force, w.torque


def with_rosbags(path):
    """Read with rosbags' AnyReader into the same arrays."""
    from rosbags.highlevel import AnyReader
    stamps, force, torque = [], [], []
    with AnyReader([Path(path)]) as reader:
        conns = [c for c in reader.connections if c.topic == TOPIC]
        for conn, _, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, conn.msgtype)
            stamps.append(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec)
            f, q = m.wrench.force, m.wrench.torque
            force.append((f.x, f.y, f.z))
            torque.append((q.x, q.y, q.z))
    return np.array(stamps, np.int64), np.array(force), np.array(torque)


def with_mcap_ros2(path):
    """Read with mcap + mcap-ros2-support into the same arrays."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    stamps, force, torque = [], [], []
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, _, _, m in reader.iter_decoded_messages(topics=[TOPIC]):
            stamps.append(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec)
            fo, q = m.wrench.force, m.wrench.torque
            force.append((fo.x, fo.y, fo.z))
            torque.append((q.x, q.y, q.z))
    return np.array(stamps, np.int64), np.array(force), np.array(torque)


def timed(func, path, repeat):
    best = float('inf')
    out = None
    for _ in range(repeat):
        start = time.perf_counter()
        out = func(path)
        best = min(best, time.perf_counter() - start)
    return best, out


def peak_memory(func, path):
    tracemalloc.start()
    func(path)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak


def main(argv=None):
    """Run the benchmark, print the table, write the JSON; return 0 when the targets are met."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--messages', type=int, default=200_000, help='messages in the bag')
    parser.add_argument('--out', default=str(Path(__file__).resolve().parent / 'results'
                                             / 'bag_read.json'), help='JSON result file')
    args = parser.parse_args(argv)
    n = args.messages
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, 'wrench.mcap')
        write_s, t, force, torque = write_bag(path, n)
        size = os.path.getsize(path)
        rows = []
        for name, func, repeat in (('tissue_force_ros.bag.read_bag', ours, 5),
                                   ('rosbags AnyReader', with_rosbags, 1),
                                   ('mcap-ros2-support', with_mcap_ros2, 1)):
            seconds, (st, fo, to) = timed(func, path, repeat)
            if not (np.array_equal(st, t) and np.array_equal(fo, force)
                    and np.array_equal(to, torque)):
                raise SystemExit(f'{name} read different data')
            rows.append({'reader': name, 'seconds': seconds, 'messages_per_s': n / seconds,
                         'peak_memory_mb': peak_memory(func, path) / 1e6})
    ref = next(r for r in rows if r['reader'].startswith('rosbags'))
    for r in rows:
        r['ratio_vs_rosbags'] = ref['seconds'] / r['seconds']
    result = {
        'machine': {'python': platform.python_version(), 'cpu_count': os.cpu_count(),
                    'platform': platform.platform()},
        'bag': {'messages': n, 'type': 'geometry_msgs/msg/WrenchStamped', 'compression': 'zstd',
                'bytes': size, 'write_seconds': write_s, 'write_messages_per_s': n / write_s},
        'targets': {'min_messages_per_s': 1e6, 'min_ratio_vs_rosbags': 10.0},
        'rows': rows,
    }
    fast = rows[0]
    result['targets_met'] = bool(fast['messages_per_s'] >= 1e6
                                 and fast['ratio_vs_rosbags'] >= 10.0)
    print(f'{n} WrenchStamped messages, zstd chunks, {size / 1e6:.1f} MB; written in '
          f'{write_s:.3f} s ({n / write_s / 1e6:.2f} M msg/s)')
    print(f'{"reader":34s} {"seconds":>9s} {"msg/s":>12s} {"x rosbags":>10s} {"peak MB":>9s}')
    for r in rows:
        print(f'{r["reader"]:34s} {r["seconds"]:9.3f} {r["messages_per_s"]:12,.0f} '
              f'{r["ratio_vs_rosbags"]:10.1f} {r["peak_memory_mb"]:9.1f}')
    print('targets met' if result['targets_met'] else 'TARGETS MISSED')
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + '\n')
    return 0 if result['targets_met'] else 1


if __name__ == '__main__':
    raise SystemExit(main())
