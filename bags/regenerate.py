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
Rebuild the example bags of ``bags/`` bit for bit with ``tissue-force simulate``.

Each bag comes from a preset, a motion file in ``bags/motions/`` and a fixed seed; the writer
puts no wall-clock time, host name or path into a bag (header stamps start at 1.7e9 s, the
library string is ``tissue_force_ros <version> (numpy MCAP writer)``), so the same inputs give
the same bytes. ``SHA256SUMS`` holds the digests of the committed bags.

usage::

    python bags/regenerate.py                 # rewrite bags/*.mcap and bags/SHA256SUMS
    python bags/regenerate.py --check         # rebuild in a temporary folder, compare digests
    python bags/regenerate.py --out DIR       # rebuild into DIR (SHA256SUMS not touched)
    python bags/regenerate.py --table         # print the README table (from tissue-force info)
"""

import argparse
import contextlib
import hashlib
import io
import json
import os
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
MOTIONS = os.path.join(HERE, 'motions')
SUMS = 'SHA256SUMS'

_SHEEP = ['--params', 'sheep_cof_2019', '--noise', '1.0', '--stiffness-cv', '0.03',
          '--fracture-cv', '0.03']

#: name -> (simulate options, motion file, expected insertions, effects, what it is for)
BAGS = {
    'sheep_clean_5speeds.mcap': (
        _SHEEP + ['--seed', '2019'], 'sheep_5speeds.yaml', 5, 'none',
        'clean three-phase recording: five speeds 70-500 mm/min, setup record'),
    'sheep_friction.mcap': (
        _SHEEP + ['--seed', '2019', '--effect', 'shaft_friction=c_f=2000,b_f=0,v_s=0.0005'],
        'sheep_5speeds.yaml', 5, 'shaft_friction (c_f 2000 N/m, b_f 0, v_s 0.5 mm/s)',
        'sheep_clean_5speeds plus shaft friction past the fracture point (same seed, so the '
        'same noise and specimen scales: the difference is the friction force alone)'),
    'sheep_no_setup.mcap': (
        _SHEEP + ['--seed', '2021', '--no-setup', '--axis', '0.2 -0.3 -0.933',
                  '--entry', '0.012 -0.004 0.03', '--wrench-frame', 'tool'],
        'sheep_5speeds.yaml', 5, 'none',
        'tilted axis, wrench in the tool frame, no setup record: entry and axis estimated'),
    'layered_L1-L2-L.mcap': (
        ['--params', 'L1-L2-L', '--noise', '0.1', '--seed', '2022'],
        'layered_0p5mm_s.yaml', 1, 'none',
        'layered model L1-L2-L: probe at 0.5 mm/s to 45 mm through three punctures'),
}


def sha256(path):
    """Return the hex SHA-256 of a file."""
    h = hashlib.sha256()
    with open(path, 'rb') as fh:
        for block in iter(lambda: fh.read(1 << 20), b''):
            h.update(block)
    return h.hexdigest()


def generate(out_dir, names=None, quiet=False):
    """
    Write the example bags into ``out_dir``.

    :param out_dir: folder to write to (created if missing)
    :param names: bag names to build (default: all of :data:`BAGS`)
    :return: ``{name: sha256}``
    """
    from tissue_force_ros.cli.main import main as cli

    os.makedirs(out_dir, exist_ok=True)
    digests = {}
    for name in names or BAGS:
        options, motion, _, _, _ = BAGS[name]
        path = os.path.join(out_dir, name)
        args = ['simulate', *options, '--motion', os.path.join(MOTIONS, motion), '--out', path]
        log = io.StringIO()
        with contextlib.redirect_stdout(log):
            rc = cli(args)
        if rc != 0:
            raise RuntimeError(f'simulate failed for {name} (rc {rc}): {log.getvalue()}')
        if not quiet:
            print(log.getvalue().strip())
        digests[name] = sha256(path)
    return digests


def read_sums(folder=HERE):
    """Return ``{name: sha256}`` from ``SHA256SUMS`` in ``folder``."""
    sums = {}
    with open(os.path.join(folder, SUMS)) as fh:
        for line in fh:
            if line.strip():
                digest, name = line.split(None, 1)
                sums[name.strip().lstrip('*')] = digest
    return sums


def write_sums(digests, folder=HERE):
    """Write ``SHA256SUMS`` (``sha256sum -c`` format) into ``folder``."""
    with open(os.path.join(folder, SUMS), 'w') as fh:
        for name in sorted(digests):
            fh.write(f'{digests[name]}  {name}\n')


def info_json(path):
    """Return ``tissue-force info --json`` of one bag (the first list element)."""
    from tissue_force_ros.cli.main import main as cli

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = cli(['info', path, '--json'])
    if rc != 0:
        raise RuntimeError(f'info failed for {path}')
    return json.loads(out.getvalue())[0]


def table(folder=HERE):
    """Return the Markdown table of the bags in ``folder`` (facts from ``info --json``)."""
    rows = ['| bag | topics (messages each) | insertions: peak force N | duration s | '
            'effects | seed | setup | size |',
            '|---|---|---|---:|---|---:|---|---:|']
    for name, (options, motion, _, effects, _) in BAGS.items():
        path = os.path.join(folder, name)
        info = info_json(path)
        topics = ', '.join(f'`{t}` {v["count"]}' for t, v in info['topics'].items())
        peaks = ', '.join(f'{ins["peak_force_n"]:.0f}' for ins in info['insertions'])
        seed = options[options.index('--seed') + 1]
        size = os.path.getsize(path)
        rows.append(f'| `{name}` | {topics} | {len(info["insertions"])}: {peaks} | '
                    f'{info["duration_s"]:.2f} | {effects} | {seed} | '
                    f'{info["setup"]["source"]} | {size / 1e6:.2f} MB |')
    return '\n'.join(rows)


def main(argv=None):
    """Run the script; return the exit code (1 when ``--check`` finds a difference)."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument('--out', help='folder to write to (default: bags/ itself)')
    parser.add_argument('--check', action='store_true',
                        help='rebuild in a temporary folder and compare with SHA256SUMS and '
                             'the committed bags')
    parser.add_argument('--table', action='store_true',
                        help='print the README table of the bags in bags/ and exit')
    parser.add_argument('--only', nargs='+', choices=sorted(BAGS), metavar='NAME',
                        help='build only these bags')
    args = parser.parse_args(argv)
    if args.table:
        print(table())
        return 0
    if args.check:
        with tempfile.TemporaryDirectory() as tmp:
            fresh = generate(tmp, args.only, quiet=True)
        want = read_sums()
        bad = 0
        for name, digest in fresh.items():
            committed = os.path.join(HERE, name)
            on_disk = sha256(committed) if os.path.isfile(committed) else None
            same = digest == want.get(name) == on_disk
            bad += not same
            print(f'{"ok  " if same else "DIFF"} {name} {digest}' +
                  ('' if same else f' (SHA256SUMS {want.get(name)}, file {on_disk})'))
        return 1 if bad else 0
    out = args.out or HERE
    digests = generate(out, args.only)
    if args.out is None:
        if args.only:
            sums = read_sums()
            sums.update(digests)
            digests = sums
        write_sums(digests)
        print(f'wrote {os.path.join(HERE, SUMS)}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
