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
The package's diagnosis side by side with a generic residual-regression baseline (issue 6 item 9).

The baseline (``bench/generic_baseline.py``) is the naive approach of issue 6 item 7: the joint
least-squares three-phase fit, then sparse regression (STLSQ) of the residual on linearised
candidate terms of every SPEC section 4 effect, BIC choice with leave-one-insertion-out pruning
and a dBIC-based confidence ``1 - exp(dBIC/2)``. It runs here on the concealed-effect cases
(``tissue_force_ros/cases/concealed.py``) and is scored with the same ``score()`` as the
package. The package's results are *read* from ``bench/results/diagnose_concealed.json``
(written by ``bench/diagnose_concealed.py``, minutes per case); this script does not run the
package's diagnosis. Bags are reused from ``bags/concealed/`` when that folder holds the case
with the same seed (the bags the package was scored on), else written to a temporary folder.

Besides the table, the script measures the item-7 pitfalls on the baseline:

- the false claims it makes and their dBIC (with ~4e4 samples per case), i.e. how far the
  dBIC-based confidence is from calibrated, on the clean and on the effect cases;
- where linearisation fails: each hidden effect is simulated inside the fitted base model and
  the force it adds is regressed on that effect's own linearised columns (R^2 and the implied
  parameters against the truth) - an upper bound on what the linear terms can do.

Measured (seeds 11 and 1723, ~4.25e4 samples per case; the baseline's design was fixed on seed
11; two selection fixes - the empty model on the BIC path, a BIC re-check while pruning - came
after a first held-out run and changed no count or verdict): the baseline names the hidden
effect first in 8/14 and 7/14 cases but makes 70 and 61 false claims (only the plain clean case
is right without one); 129 of the 131 false claims have confidence > 0.99, dBIC median -781 (-1
to -22581), i.e. the dBIC-based confidence is not calibrated (one BLAS thread;
with two: 64 held-out false claims, median -761). On the plain clean cases it names
nothing (the base fit reaches the noise); on the tilted clean case without setup it names 6 and
2 effects (dBIC to -700). It never says "unexplained", even with 6-60x the noise left.
Linearisation: R^2 of the effect's own columns 0.16 for a 20 ms delay (implied 5.4 ms), 0.03
compliance, 0.38 contact offset, 0.002 tissue motion, against 1.00 bias, 0.996 friction, 0.95
inertia; the relaxation filters fit the force (R^2 1.00) but give tau2 1.34 s for 1 s.
Parameters of the "right" findings are often 15-50 % off (package: mostly < 1 %).

Run: ``.venv/bin/python bench/diagnose_vs_baseline.py [--cases clean,sensor_delay] [--held-out]``
(about 5-20 s per case, one process). Writes ``bench/results/diagnose_vs_baseline.json``.
"""

import argparse
import json
import math
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

# after the sys.path line that finds bench/generic_baseline.py (E402), so not before numpy (I100)
from generic_baseline import linearisation_check, run_baseline  # noqa: E402, I100
from tissue_force_ros.bag.trials import load_trials  # noqa: E402
from tissue_force_ros.cases.concealed import (CASES, HELD_OUT_SEEDS, score,  # noqa: E402
                                              TUNING_SEEDS, write_case)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RESULTS = os.path.join(ROOT, 'bench', 'results')
PACKAGE_JSON = os.path.join(RESULTS, 'diagnose_concealed.json')
OUT_JSON = os.path.join(RESULTS, 'diagnose_vs_baseline.json')
STORED = os.path.join(ROOT, 'bags', 'concealed')


def case_bag(case, seed, tmp):
    """Return the truth of ``case`` at ``seed``: the stored bag if there, else a new one."""
    truth_path = os.path.join(STORED, f'{case.name}_{seed}.truth.json')
    bag = truth_path[:-len('.truth.json')] + '.mcap'
    if os.path.isfile(truth_path) and os.path.isfile(bag):
        try:
            with open(truth_path) as fh:
                truth = json.load(fh)
            if truth.get('seed') == seed and truth.get('case') == case.name:
                truth['bag'] = bag
                truth['reused'] = True
                return truth
        except (OSError, ValueError):
            pass
    truth = write_case(case, tmp, seed)
    truth['reused'] = False
    return truth


def package_rows():
    """Return the package's rows of diagnose_concealed.json by (group, case, seed)."""
    try:
        with open(PACKAGE_JSON) as fh:
            rows = json.load(fh)
    except (OSError, ValueError):
        return {}
    return {(r['group'], r['case'], r['seed']): r for r in rows}


def fmt_errors(errors):
    """``{'effect.param': rel}`` -> ``'c_f 0.2 %, v_s 2.8 %'`` (phases are not compared)."""
    parts = [f'{k.split(".")[1]} {100 * v:.3g} %' for k, v in errors.items()
             if not k.endswith('.phi') and math.isfinite(v)]
    return ', '.join(parts) or '-'


def fmt_named(named, short=False):
    """Named effects; ``short``: the first and how many more."""
    if not named:
        return '-'
    if short and len(named) > 1:
        return f'{named[0]} (+{len(named) - 1})'
    return ', '.join(named)


def yes(flag):
    """Return yes / no / blank (a missing result) for ``flag``."""
    return '' if flag is None else ('yes' if flag else 'no')


def run_case(case, group, seed, tmp, pkg):
    """Run the baseline on one case; return the result row."""
    truth = case_bag(case, seed, tmp)
    t0 = time.perf_counter()
    trials = load_trials([truth['bag']])
    doc, fit, lib = run_baseline(trials)
    elapsed = time.perf_counter() - t0
    sc = score(truth, doc)
    det = doc['baseline_details']
    lin = linearisation_check(trials, fit, lib, truth['effects']) if truth['effects'] else {}
    spurious = [{'effect': f['effect'], 'delta_bic': f['delta_bic'],
                 'confidence': f['confidence']}
                for f in doc['findings'] if f['effect'] not in truth['expected']
                and f['confidence'] > 0.5]
    p = pkg.get((group, case.name, seed))
    row = {'group': group, 'case': case.name, 'seed': seed, 'bag_reused': truth['reused'],
           'truth': {'expected': truth['expected'], 'verdict': truth['verdict'],
                     'effects': truth['effects']},
           # the case as generated here, to tell when the package's row came from another one
           'case_definition': {'noise_n': case.noise_n, 'axis': list(case.axis),
                               'setup': case.setup, 'rate_hz': case.motion.get('rate_hz'),
                               'accel': case.motion.get('accel'),
                               'n_samples': det['n_samples']},
           'package': None if p is None else {
               k: p[k] for k in ('verdict', 'right', 'named', 'false_claims',
                                 'param_rel_error', 'time_s') if k in p},
           'baseline': {'verdict': doc['verdict'], **sc, 'time_s': elapsed,
                        'findings': [{k: f[k] for k in ('effect', 'confidence', 'delta_bic',
                                                        'parameters', 'terms')}
                                     for f in doc['findings']],
                        'spurious': spurious, 'details': det},
           'linearisation': lin}
    return row


def print_table(rows):
    """Print the side-by-side table and the totals per seed group."""
    head = (f'{"group":8s} {"case":24s} {"truth":30s} | {"package named":30s} {"right":5s} '
            f'{"false":5s} {"param err":22s} | {"baseline named":28s} {"right":5s} {"false":5s} '
            f'{"param err":22s}')
    print(head)
    print('-' * len(head))
    for r in rows:
        p, b = r['package'], r['baseline']
        truth = fmt_named(r['truth']['expected']) if r['truth']['expected'] else \
            r['truth']['verdict']
        if p is None:
            pk = f'{"(not run)":30s} {"":5s} {"":5s} {"":22s}'
        else:
            pk = (f'{fmt_named(p["named"]):30s} {yes(p["right"]):5s} '
                  f'{len(p["false_claims"]):<5d} {fmt_errors(p["param_rel_error"]):22s}')
        print(f'{r["group"]:8s} {r["case"]:24s} {truth:30s} | {pk} | '
              f'{fmt_named(b["named"], True):28s} {yes(b["right"]):5s} '
              f'{len(b["false_claims"]):<5d} {fmt_errors(b["param_rel_error"]):22s}')
    for group in dict.fromkeys(r['group'] for r in rows):
        g = [r for r in rows if r['group'] == group]
        done = [r for r in g if r['package'] is not None]
        for who, rs in (('baseline', g), ('package', done)):
            side = [r[who] for r in rs]
            print(f'{group} {who:8s}: {sum(x["right"] for x in side)}/{len(rs)} right, '
                  f'{sum(x["right"] and not x["false_claims"] for x in side)}/{len(rs)} right '
                  f'with no false claim, {sum(len(x["false_claims"]) for x in side)} false '
                  f'claims in {sum(bool(x["false_claims"]) for x in side)} cases'
                  + (f' ({len(g) - len(rs)} cases not run)' if len(rs) < len(g) else ''))


def pitfalls(rows):
    """Return (and print) what the rows show about the item-7 pitfalls."""
    out = {}
    clean = [r for r in rows if not r['truth']['effects'] and r['truth']['verdict']
             == 'no_significant_mismatch']
    spur = [s for r in rows for s in r['baseline']['spurious']]
    spur_clean = [s for r in clean for s in r['baseline']['spurious']]
    dbic = np.array([s['delta_bic'] for s in spur]) if spur else np.zeros(0)
    out['n_cases'] = len(rows)
    out['n_samples'] = sorted({r['baseline']['details']['n_samples'] for r in rows})
    out['clean_cases'] = [{'case': r['case'], 'seed': r['seed'],
                           'spurious': r['baseline']['spurious'],
                           'min_delta_bic_alone': min(r['baseline']['details']
                                                      ['delta_bic_alone'].values()),
                           'rms_after_over_noise': r['baseline']['details']
                           ['rms_residual_after'] / r['baseline']['details']['noise_n']}
                          for r in clean]
    out['spurious_total'] = len(spur)
    out['spurious_on_clean'] = len(spur_clean)
    if dbic.size:
        out['spurious_delta_bic'] = {'median': float(np.median(dbic)),
                                     'max': float(np.max(dbic)), 'min': float(np.min(dbic))}
        out['spurious_confidence_over_0.99'] = int(sum(s['confidence'] > 0.99 for s in spur))
    out['rms_after_over_noise'] = {f'{r["case"]}_{r["seed"]}': r['baseline']['details']
                                   ['rms_residual_after'] / r['baseline']['details']['noise_n']
                                   for r in rows}
    lin = {}
    for r in rows:
        for name, v in r['linearisation'].items():
            lin.setdefault(name, []).append({'case': r['case'], 'seed': r['seed'], **v})
    out['linearisation'] = lin
    print('\nPitfalls of the generic baseline (issue 6 item 7), measured:')
    print(f'- samples per case: {", ".join(map(str, out["n_samples"]))}')
    for c in out['clean_cases']:
        claims = ', '.join(f'{s["effect"]} dBIC {s["delta_bic"]:.0f}' for s in c['spurious'])
        print(f'- clean case {c["case"]} (seed {c["seed"]}): {len(c["spurious"])} false claims'
              + (f' ({claims})' if claims else '')
              + f'; best single effect alone dBIC {c["min_delta_bic_alone"]:.0f}; residual '
              f'after / noise {c["rms_after_over_noise"]:.3f}')
    if dbic.size:
        print(f'- false claims in all: {len(spur)} over {len(rows)} cases, dBIC median '
              f'{np.median(dbic):.0f} (from {np.min(dbic):.0f} to {np.max(dbic):.0f}); '
              f'{out["spurious_confidence_over_0.99"]} of them with confidence > 0.99')
    print('- linearisation (the hidden effect simulated inside the fitted base model, its force '
          'regressed on its own linear columns):')
    for name, items in lin.items():
        for it in items:
            par = ', '.join(f'{k} {v:.3g}' for k, v in it['parameters'].items()
                            if k not in ('inv_k_t', 'w'))
            print(f'    {name:20s} {it["case"]:18s} seed {it["seed"]:<5d} R^2 {it["r2"]:7.3f} '
                  f'(effect rms {it["rms_n"]:.3g} N)  implied {par}')
    return out


def finite(obj):
    """Return ``obj`` with non-finite floats as None (strict JSON)."""
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def main():
    """Run the baseline on the cases, print the side-by-side table, write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--cases', help='comma-separated case names (default: all)')
    parser.add_argument('--held-out', action='store_true', help='run the held-out seeds too')
    parser.add_argument('--out', default=OUT_JSON, help='results JSON')
    args = parser.parse_args()
    wanted = set(args.cases.split(',')) if args.cases else None
    if wanted:
        unknown = wanted - {c.name for c in CASES}
        if unknown:
            parser.error(f'unknown case(s): {", ".join(sorted(unknown))}')
    seeds = [('tuning', s) for s in TUNING_SEEDS]
    if args.held_out:
        seeds += [('held-out', s) for s in HELD_OUT_SEEDS]
    pkg = package_rows()
    rows = []
    with tempfile.TemporaryDirectory(prefix='concealed_') as tmp:
        for group, seed in seeds:
            for case in CASES:
                if wanted and case.name not in wanted:
                    continue
                row = run_case(case, group, seed, tmp, pkg)
                b = row['baseline']
                print(f'  {group:8s} {case.name:24s} baseline {b["verdict"]:24s} '
                      f'named {len(b["named"])}  {b["time_s"]:.1f} s', flush=True)
                rows.append(row)
    print()
    print_table(rows)
    pit = pitfalls(rows)
    with open(args.out, 'w') as fh:
        json.dump(finite({'rows': rows, 'pitfalls': pit,
                          'package_results': os.path.relpath(PACKAGE_JSON, ROOT)}), fh,
                  indent=1, allow_nan=False)
    print(f'wrote {args.out}')


if __name__ == '__main__':
    main()
