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
Scan the tissue-motion frequency by the restaged cost of a three-phase recording (a probe).

For each frequency of a grid the baseline (fitted and settled as ``diagnose`` does) gets tissue
motion with each recording's phase and the amplitude from the stiffness-weighted periodogram of
its residual (the amplitude at least ``--min-amp``), and the base is restaged with it
(``three_phase.restaged``). The table lists the cost reached (soft-L1 in units of the noise;
about n/2 at the noise) and the motion fitted. Written for the short-recording limit of
``docs/diagnose.md`` (the bench/probe_recordings.sh f01 probe: one clear basin at the truth's
0.25 Hz). Writes ``bench/results/motion_scan.json``.

Run: ``.venv/bin/python bench/motion_scan.py BAG... [--from 0.05 --to 1.0 --step 0.015]``
"""

import argparse
import json
import os
import time

import numpy as np

from tissue_force_ros.bag.trials import load_trials
from tissue_force_ros.diagnose import candidates as cand, three_phase
from tissue_force_ros.diagnose.engine import backend, noise_of

MOTION = 'tissue_motion'


def main():
    """Fit the baseline, scan the grid, print the table, write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('bags', nargs='+', help='MCAP recordings (three-phase)')
    parser.add_argument('--from', dest='f_lo', type=float, default=0.05, help='Hz')
    parser.add_argument('--to', dest='f_hi', type=float, default=1.0, help='Hz')
    parser.add_argument('--step', type=float, default=0.015, help='Hz')
    parser.add_argument('--min-amp', type=float, default=1e-4, help='start amplitude floor, m')
    args = parser.parse_args()
    trials = load_trials(args.bags)
    be = backend('three_phase')
    base = be.baseline(trials)
    sigma = noise_of(trials, base)
    base = be.settle(trials, base, [], [], sigma, 60)
    half_n = 0.5 * sum(tr.t.size for tr in trials)
    print(f'baseline cost {base.cost:.4g} (n/2 = {half_n:.4g}), noise {sigma:.3g} N')
    grid = np.arange(args.f_lo, args.f_hi + 1e-12, args.step)
    starts = cand.motion_grid(trials, base.predict(trials), grid, min_amp=args.min_amp)
    per_bag = cand.per_recording_of([MOTION])
    rows = []
    print(f'{"f start":>8} {"cost":>10} {"x n/2":>7} {"A fitted":>10} {"f fitted":>9}  s')
    for f, start in zip(grid, starts):
        t0 = time.perf_counter()
        fit = be.restage(trials, three_phase.with_motion(base, MOTION, start), [MOTION],
                         per_bag, sigma, 20)
        motion = dict(fit.effects[MOTION])
        row = {'f_start': float(f), 'cost': float(fit.cost), 'A': motion['A'], 'f': motion['f'],
               'phi': list((fit.per_bag or {}).get(f'{MOTION}.phi', [])),
               'seconds': time.perf_counter() - t0}
        rows.append(row)
        print(f'{f:8.4f} {row["cost"]:10.4g} {row["cost"] / half_n:7.1f} {row["A"]:10.3g} '
              f'{row["f"]:9.5f}  {row["seconds"]:.1f}', flush=True)
    best = min(rows, key=lambda r: r['cost'])
    print(f'best: f {best["f"]:.5f} Hz, A {best["A"]:.4g} m, cost {best["cost"] / half_n:.1f} '
          f'x n/2 (baseline {base.cost / half_n:.1f})')
    path = os.path.join(os.path.dirname(__file__), 'results', 'motion_scan.json')
    with open(path, 'w') as fh:
        json.dump({'bags': [str(b) for b in args.bags], 'baseline_cost': float(base.cost),
                   'half_n': half_n, 'rows': rows}, fh, indent=1)
    print(f'wrote {path}')


if __name__ == '__main__':
    main()
