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
Run the diagnosis on every concealed-effect case and print a results table (issue 6 item 6).

Writes the bags and truth into ``bags/concealed/`` (or ``--out``), the diagnosis JSON beside
them and ``bench/results/diagnose_concealed.json``. Tuning seeds and held-out seeds (never
looked at while developing) are reported separately. Slow: minutes per case.

Run: ``.venv/bin/python bench/diagnose_concealed.py [--cases shaft_friction,clean] [--quick]``
"""

import argparse
import json
import os
import time

from tissue_force_ros.diagnose import run_diagnosis
from tissue_force_ros.diagnose.concealed import (CASES, HELD_OUT_SEEDS, score, TUNING_SEEDS,
                                                 write_case)


def main():
    """Generate, diagnose and score the cases; print the table, write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--out', default='bags/concealed')
    parser.add_argument('--cases', help='comma-separated case names (default: all)')
    parser.add_argument('--held-out', action='store_true', help='run the held-out seeds too')
    parser.add_argument('--quick', action='store_true', help='no calibration sets')
    args = parser.parse_args()
    wanted = set(args.cases.split(',')) if args.cases else None
    seeds = [('tuning', s) for s in TUNING_SEEDS]
    if args.held_out:
        seeds += [('held-out', s) for s in HELD_OUT_SEEDS]
    rows = []
    for group, seed in seeds:
        for case in CASES:
            if wanted and case.name not in wanted:
                continue
            truth = write_case(case, args.out, seed)
            t0 = time.time()
            doc = run_diagnosis([truth['bag']], calibration_sets=0 if args.quick else 2)
            elapsed = time.time() - t0
            with open(truth['bag'][:-5] + '.diagnosis.json', 'w') as fh:
                json.dump(doc, fh, indent=1)
            sc = score(truth, doc)
            rows.append({'group': group, 'case': case.name, 'seed': seed, 'time_s': elapsed,
                         'verdict': doc['verdict'], **sc})
            print(f'{group:8s} {case.name:24s} {doc["verdict"]:24s} right={sc["right"]!s:5s} '
                  f'named={",".join(sc["named"]) or "-":30s} false={len(sc["false_claims"])} '
                  f'{elapsed:6.0f} s', flush=True)
    path = os.path.join(os.path.dirname(__file__), 'results', 'diagnose_concealed.json')
    with open(path, 'w') as fh:
        json.dump(rows, fh, indent=1)
    print(f'wrote {path}')


if __name__ == '__main__':
    main()
