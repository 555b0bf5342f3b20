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

Run: ``.venv/bin/python bench/diagnose_concealed.py [--model layered] [--cases A,B] [--quick]``
"""

import argparse
import json
import os
import time

from tissue_force_ros.cases.concealed import (CASES, HELD_OUT_SEEDS, LAYERED_CASES, score,
                                              TUNING_SEEDS, write_case)
from tissue_force_ros.diagnose import run_diagnosis

CASE_SETS = {'three_phase': CASES, 'layered': LAYERED_CASES}
ALL_CASES = {c.name: c for c in CASES + LAYERED_CASES}


def _one(job):
    """Generate, diagnose and score one case; return its row (and print it)."""
    group, seed, name, out, sets = job
    case = ALL_CASES[name]
    truth = write_case(case, out, seed)
    t0 = time.time()
    doc = run_diagnosis([truth['bag']], model=case.model, calibration_sets=sets)
    elapsed = time.time() - t0
    doc['run_time_s'] = elapsed
    with open(truth['bag'][:-5] + '.diagnosis.json', 'w') as fh:
        json.dump(doc, fh, indent=1)
    sc = score(truth, doc)
    print(f'{group:8s} {case.name:24s} {doc["verdict"]:24s} right={sc["right"]!s:5s} '
          f'named={",".join(sc["named"]) or "-":30s} false={len(sc["false_claims"])} '
          f'{elapsed:6.0f} s', flush=True)
    return {'group': group, 'case': case.name, 'seed': seed, 'time_s': elapsed,
            'verdict': doc['verdict'], **sc}


def main():
    """Generate, diagnose and score the cases; print the table, write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--model', choices=sorted(CASE_SETS), default='three_phase',
                        help='the case set: three-phase (sheep preset) or layered (L1-L2-L)')
    parser.add_argument('--out', help='folder of bags and results (default: bags/concealed, '
                                      'bags/concealed_layered for --model layered)')
    parser.add_argument('--cases', help='comma-separated case names (default: all)')
    parser.add_argument('--held-out', action='store_true', help='run the held-out seeds too')
    parser.add_argument('--only-held-out', action='store_true',
                        help='run the held-out seeds only (rows of other runs are kept)')
    parser.add_argument('--quick', action='store_true', help='no calibration sets')
    parser.add_argument('--jobs', type=int, default=1, help='cases diagnosed in parallel')
    parser.add_argument('--table-only', action='store_true',
                        help='rebuild the results from the truth and diagnosis JSON in --out')
    args = parser.parse_args()
    cases = CASE_SETS[args.model]
    args.out = args.out or ('bags/concealed' if args.model == 'three_phase'
                            else 'bags/concealed_layered')
    if args.table_only:
        rows = _rows_from_files(args.out)
        print(f'wrote {write_table(rows, args.out, cases)} ({len(rows)} cases)')
        return
    wanted = set(args.cases.split(',')) if args.cases else None
    seeds = [] if args.only_held_out else [('tuning', s) for s in TUNING_SEEDS]
    if args.held_out or args.only_held_out:
        seeds += [('held-out', s) for s in HELD_OUT_SEEDS]
    work = [(group, seed, case) for group, seed in seeds for case in cases
            if not wanted or case.name in wanted]
    jobs = [(group, seed, case.name, args.out, 0 if args.quick else 2)
            for group, seed, case in work]
    if args.jobs > 1:
        # spawned workers with one BLAS thread each: a diagnosis is no faster with two
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor
        os.environ.update(OPENBLAS_NUM_THREADS='1', OMP_NUM_THREADS='1', MKL_NUM_THREADS='1')
        with ProcessPoolExecutor(args.jobs,
                                 mp_context=multiprocessing.get_context('spawn')) as pool:
            rows = list(pool.map(_one, jobs))
    else:
        rows = [_one(job) for job in jobs]
    suffix = '' if args.model == 'three_phase' else '_layered'
    path = os.path.join(os.path.dirname(__file__), 'results', f'diagnose_concealed{suffix}.json')
    old = []
    if os.path.exists(path):          # rows of cases not run now are kept
        with open(path) as fh:
            old = json.load(fh)
    ran = {(r['group'], r['case'], r['seed']) for r in rows}
    rows = [r for r in old if (r['group'], r['case'], r['seed']) not in ran] + rows
    with open(path, 'w') as fh:
        json.dump(rows, fh, indent=1)
    print(f'wrote {path}')
    print(f'wrote {write_table(rows, args.out, cases)}')


def _rows_from_files(folder):
    """Return result rows rebuilt from ``<case>_<seed>.truth.json`` and ``.diagnosis.json``."""
    import glob
    rows = []
    for path in sorted(glob.glob(os.path.join(folder, '*.truth.json'))):
        diag = path[:-len('.truth.json')] + '.diagnosis.json'
        if not os.path.exists(diag):
            continue
        with open(path) as fh:
            truth = json.load(fh)
        with open(diag) as fh:
            doc = json.load(fh)
        group = 'held-out' if truth['seed'] in HELD_OUT_SEEDS else 'tuning'
        rows.append({'group': group, 'case': truth['case'], 'seed': truth['seed'],
                     'time_s': doc.get('run_time_s', float('nan')), 'verdict': doc['verdict'],
                     **score(truth, doc)})
    return rows


def write_table(rows, folder, cases=CASES):
    """Write ``<folder>/RESULTS.md``: one line per case and seed, then the totals per group."""
    truth = {c.name: c for c in cases}
    model = cases[0].model if cases else 'three_phase'
    title = '# Concealed-effect results' + (' (layered model)' if model == 'layered' else '')
    lines = [title, '',
             'Written by `bench/diagnose_concealed.py` (full runs: two calibration sets). The '
             'bags are regenerated bit-for-bit from the case and seed (`write_case`); the '
             'truth and each diagnosis are the JSON files beside them.', '',
             '| group | case | seed | hidden (SI) | verdict | named (conf. > 0.5) | right | '
             'false claims | parameter error | time s |', '|---' * 10 + '|']
    order = {c.name: i for i, c in enumerate(cases)}
    for r in sorted(rows, key=lambda r: (r['group'] != 'tuning', r['seed'],
                                         order.get(r['case'], 99))):
        case = truth.get(r['case'])
        hidden = '; '.join(f'{n} ' + ', '.join(f'{k}={v:g}' for k, v in p.items())
                           for n, p in (case.effects.items() if case else ()))
        if case is not None and case.outsider:
            hidden = 'depth ripple (not in the library)'
        err = ', '.join(f'{k} {v:.1%}' for k, v in r.get('param_rel_error', {}).items())
        lines.append(f'| {r["group"]} | {r["case"]} | {r["seed"]} | {hidden or "-"} | '
                     f'{r["verdict"]} | {", ".join(r["named"]) or "-"} | '
                     f'{"yes" if r["right"] else "no"} | {len(r["false_claims"])} | '
                     f'{err or "-"} | {r["time_s"]:.0f} |')
    lines.append('')
    for group in ('tuning', 'held-out'):
        g = [r for r in rows if r['group'] == group]
        if g:
            lines.append(f'- {group}: {sum(r["right"] for r in g)}/{len(g)} right, '
                         f'{sum(len(r["false_claims"]) for r in g)} false claims')
    path = os.path.join(folder, 'RESULTS.md')
    os.makedirs(folder, exist_ok=True)
    with open(path, 'w') as fh:
        fh.write('\n'.join(lines) + '\n')
    return path


if __name__ == '__main__':
    main()
