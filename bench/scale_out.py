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
Benchmark ``tissue-force batch`` on Dask (issue 27 item 5): measured here, projected past it.

(a) Measured: a 20-group archive (each group one folder of three short one-insertion bags,
sheep preset, 50, 100 and 200 mm/min to 18 mm, 250 Hz, 0.5 N noise; every fourth group hides
a sensor bias drift), identify + diagnose per group (``--candidates
shaft_friction,sensor_bias_drift``), on a LocalCluster of 1 and of 2 worker processes (one
thread each). Figures: wall time of the batch (cluster start-up apart), CPU (sum of the tasks'
process CPU, and the client's), speed-up, and the per-task overhead: a task's wall time on the
client minus its time on the worker, measured for tasks submitted one at a time (no queue), and
in the batch the idle gap on a worker between the end of one task and the start of the next.

(a') One diagnosis spread over workers (issue 27 item 2): ``bags/sheep_friction.mcap`` (five
insertions, shaft friction hidden) against the whole library, in one process (no client) and
on a LocalCluster of 1 and of 2 workers (``diagnose_trials(mapper=DaskMapper(client))``):
wall time, speed-up, the tasks and their median time on the worker, and the share of the
wall time in the parts that stay on the client (baseline, null refits, final fit).
``--diagnosis-only`` runs this part alone and updates its key of an existing JSON.

(b) Projected: 1000 groups on 8, 32 and 128 workers, by list-scheduling 2000 task durations
drawn (seeded) from the measured ones, each plus the measured per-task overhead, on W workers
(diagnoses first, as the batch submits them). Assumptions are written into the JSON.

Run: ``.venv/bin/python bench/scale_out.py [--groups 20] [--repeats 2]``; prints a table,
writes ``bench/results/scale_out.json`` and the last 2-worker run's ``params.png`` to
``docs/img/batch_params.png``. Each worker count runs ``--repeats`` times, interleaved, and
the fastest run of each counts: the host is shared.
"""

import argparse
import heapq
import importlib
import json
import os
import platform
import random
import statistics
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
CANDIDATES = 'shaft_friction,sensor_bias_drift'
SPEEDS = (50, 100, 200)      # mm/min, one bag each per group
RATE_HZ = 250


def _archive(root, n_groups):
    """Write ``n_groups`` folders of three bags each with ``tissue-force simulate``."""
    import yaml
    from tissue_force_ros.cli.main import main as cli
    for v in SPEEDS:
        with open(os.path.join(root, f'motion_{v}.yaml'), 'w') as fh:
            yaml.safe_dump({'rate_hz': RATE_HZ, 'accel': 0.05, 'approach': 0.001, 'insertions': [
                {'speed': f'{v} mm/min', 'depth': '18 mm', 'hold': 0.2, 'pause': 0.1}]}, fh)
    arch = os.path.join(root, 'archive')
    for g in range(n_groups):
        folder = os.path.join(arch, f'g{g:02d}')
        os.makedirs(folder)
        for k, v in enumerate(SPEEDS):
            argv = ['simulate', '--params', 'sheep_cof_2019', '--motion',
                    os.path.join(root, f'motion_{v}.yaml'), '--out',
                    os.path.join(folder, f'run_{v}.mcap'), '--noise', '0.5',
                    '--seed', str(100 + len(SPEEDS) * g + k), '--specimen', f'g{g:02d}']
            if g % 4 == 3:
                argv += ['--effect', 'sensor_bias_drift=b0=-2,b1=0.04']
            assert cli(argv) == 0
    return arch


def _batch(arch, out, workers, options, figure=None):
    """Run identify + diagnose on every group with ``workers`` processes; return the figures."""
    from tissue_force_ros.batch.archive import find_bags, group_bags
    from tissue_force_ros.batch.runner import dask_client, run_groups
    groups = group_bags(find_bags([arch]), 'folder')
    load0 = os.getloadavg()[0]
    t0 = time.time()
    with dask_client(None, workers, quiet=True) as client:
        t_up = time.time() - t0
        c0, t1 = time.process_time(), time.time()
        results = run_groups(client, groups, ['identify', 'diagnose'], out, options,
                             progress='none')
        wall, client_cpu = time.time() - t1, time.process_time() - c0
        probe = _round_trips(client, groups, out, options) if workers == 1 else None
    if figure:
        import shutil
        from tissue_force_ros.batch.summary import summarize, write_summary
        write_summary(out, summarize(groups, results, {'workers': workers}))
        shutil.copyfile(os.path.join(out, 'params.png'), figure)
    tasks = [d for r in results.values() for d in r.values()]
    bad = [d for d in tasks if d['status'] != 'ok']
    gaps = []
    by_worker = {}
    for d in tasks:
        by_worker.setdefault(d['worker'], []).append(d)
    for ds in by_worker.values():
        ds.sort(key=lambda d: d['task_started'])
        gaps += [b['task_started'] - (a['task_started'] + a['task_s'])
                 for a, b in zip(ds, ds[1:])]
    busy = sum(d['task_s'] for d in tasks)
    return {'workers': workers, 'groups': len(groups), 'tasks': len(tasks), 'failed': len(bad),
            'load_avg_1min': [load0, os.getloadavg()[0]],
            'cluster_start_s': t_up, 'wall_s': wall,
            'task_cpu_s': sum(d['cpu_s'] for d in tasks), 'client_cpu_s': client_cpu,
            'cores_used': sum(d['cpu_s'] for d in tasks) / wall,
            'task_wall_s': {s: sorted(d['task_s'] for d in tasks if d['step'] == s)
                            for s in ('identify', 'diagnose')},
            'median_task_s': statistics.median(d['task_s'] for d in tasks),
            'busy_fraction': busy / (workers * wall),
            'gap_median_s': statistics.median(gaps) if gaps else None,
            'gap_mean_s': statistics.mean(gaps) if gaps else None,
            'round_trip': probe,
            'verdicts': sorted({(d['group'], (d['result'] or {}).get('verdict'))
                                for d in tasks if d['step'] == 'diagnose'})}


def _round_trips(client, groups, out, options, n=6):
    """Submit ``n`` identify tasks one at a time; return client wall minus worker task time."""
    from tissue_force_ros.batch.tasks import run_step
    over = []
    for g in groups[:n]:
        t0 = time.time()
        doc = client.submit(run_step, g.name, list(g.bags), 'identify', out, options,
                            pure=False).result()
        over.append((time.time() - t0) - doc['task_s'])
    return {'n': n, 'overhead_s': over, 'median_overhead_s': statistics.median(over)}


DIAGNOSIS_BAG = os.path.join(os.path.dirname(HERE), 'bags', 'sheep_friction.mcap')


def _one_diagnosis(workers, calibration_sets=2):
    """Diagnose :data:`DIAGNOSIS_BAG` in one process (``workers`` 0) or on a LocalCluster."""
    from tissue_force_ros.bag.trials import load_trials
    from tissue_force_ros.batch.runner import dask_client
    from tissue_force_ros.diagnose.engine import diagnose_trials
    from tissue_force_ros.diagnose.mapping import DaskMapper
    trials = load_trials([DIAGNOSIS_BAG])
    load0 = os.getloadavg()[0]
    if not workers:
        c0, t0 = time.process_time(), time.time()
        doc = diagnose_trials(trials, calibration_sets=calibration_sets)
        wall, mapper = time.time() - t0, None
    else:
        with dask_client(None, workers, quiet=True) as client:
            # the workers' imports before the clock (a long-lived cluster has them)
            client.run(importlib.import_module, 'tissue_force_ros.diagnose.engine')
            mapper = DaskMapper(client)
            c0, t0 = time.process_time(), time.time()
            doc = diagnose_trials(trials, calibration_sets=calibration_sets, mapper=mapper)
            wall = time.time() - t0
    row = {'workers': workers, 'wall_s': wall, 'client_cpu_s': time.process_time() - c0,
           'load_avg_1min': [load0, os.getloadavg()[0]], 'verdict': doc['verdict'],
           'findings': {f['effect']: f['parameters'] for f in doc['findings']}}
    if mapper is not None:
        row.update(tasks=mapper.tasks, task_s_total=sum(mapper.task_s),
                   task_cpu_s=sum(mapper.task_cpu_s),
                   median_task_s=statistics.median(mapper.task_s) if mapper.task_s else None)
    # what the host gave the diagnosis: its CPU time (client and tasks) per second of wall time
    row['cores_used'] = (row['client_cpu_s'] + row.get('task_cpu_s', 0.0)) / wall
    return row


def _diagnosis_rows(repeats):
    """Return the one-diagnosis figures: runs in one process and on 1 and 2 workers."""
    runs = [_one_diagnosis(w) for _ in range(repeats) for w in (0, 1, 2)]
    best = {w: min((r for r in runs if r['workers'] == w), key=lambda r: r['wall_s'])
            for w in (0, 1, 2)}
    return {'bag': os.path.relpath(DIAGNOSIS_BAG, os.path.dirname(HERE)),
            'candidates': 'the whole library', 'calibration_sets': 2, 'runs': runs,
            'speedup_2_vs_1': best[1]['wall_s'] / best[2]['wall_s'],
            'speedup_2_vs_one_process': best[0]['wall_s'] / best[2]['wall_s'],
            'same_conclusions': len({(r['verdict'], tuple(r['findings'])) for r in runs}) == 1,
            'rule': 'fastest run of each; workers 0 = one process, no client'}


def _print_diagnosis(rows):
    print('one diagnosis (' + rows['bag'] + ', whole library):')
    print('| workers | wall s | client CPU s | tasks | task s (sum) | task CPU s | cores used '
          '| median task s | verdict |')
    print('|---:|---:|---:|---:|---:|---:|---:|---:|---|')
    for r in rows['runs']:
        print(f'| {r["workers"] or "one process"} | {r["wall_s"]:.1f} | '
              f'{r["client_cpu_s"]:.1f} | {r.get("tasks", "")} | '
              f'{r.get("task_s_total") or 0:.1f} | {r.get("task_cpu_s") or 0:.1f} | '
              f'{r["cores_used"]:.2f} | {r.get("median_task_s") or 0:.2f} | '
              f'{r["verdict"]} {",".join(r["findings"])} |')
    print(f'speed-up 2 vs 1 worker {rows["speedup_2_vs_1"]:.2f}, 2 workers vs one process '
          f'{rows["speedup_2_vs_one_process"]:.2f}; same conclusions: '
          f'{rows["same_conclusions"]}')


def _makespan(durations, workers):
    """Return the wall time of list-scheduling ``durations`` (in order) on ``workers``."""
    free = [0.0] * workers
    heapq.heapify(free)
    for d in durations:
        heapq.heappush(free, heapq.heappop(free) + d)
    return max(free)


def _project(measured, overhead_s, start_s, groups=1000, workers=(8, 32, 128), seed=27):
    rng = random.Random(seed)
    ident, diag = measured['identify'], measured['diagnose']
    # diagnoses first (the batch gives them priority), then the identifications
    tasks = ([rng.choice(diag) + overhead_s for _ in range(groups)]
             + [rng.choice(ident) + overhead_s for _ in range(groups)])
    total = sum(tasks)
    rows = []
    for w in workers:
        span = _makespan(tasks, w)
        rows.append({'workers': w, 'wall_s': start_s + span, 'lower_bound_s': total / w,
                     'efficiency': total / (w * span)})
    return {'groups': groups, 'tasks': len(tasks), 'task_s_total': total,
            'overhead_per_task_s': overhead_s, 'cluster_start_s': start_s, 'rows': rows}


def _assumptions(one):
    """Return the projection's assumptions, with the share of a core the 1-worker run got."""
    return [
        'task durations are those of the fastest 1-worker run on this loaded host, where the '
        f'worker got {one["cores_used"]:.2f} of a core (task CPU / wall); on dedicated cores '
        'the durations, and the projected times, shrink by about that factor',
        'each of 1000 groups is drawn (seed 27) from the measured groups: the same '
        'mixture of clean and bias-drift groups, three short bags each',
        'per-task overhead = median client round trip minus worker time (tasks one at a '
        'time) + median idle gap between tasks on a worker in the 2-worker batch; '
        'constant, independent of the number of workers',
        'diagnoses are scheduled first, then identifications, each to the first free '
        'worker (greedy list scheduling, as the Dask scheduler does with priorities)',
        'the bags and --out are on a file system every worker reads and writes at local '
        'speed (no I/O contention); the scheduler handles 2000 tasks (~1 ms each in Dask '
        'terms) without becoming the bottleneck; no worker fails',
        'cluster start-up as measured for the 2-process LocalCluster; a remote cluster is '
        'started beforehand and costs nothing here']


def _load_note(runs):
    """Return the note on the host's load during ``runs`` (what the speed-up can say)."""
    lo = min(x for r in runs for x in r['load_avg_1min'])
    hi = max(x for r in runs for x in r['load_avg_1min'])
    cpus = os.cpu_count() or 1
    # the runs' own processes load it up to the workers plus the client and scheduler
    verdict = ('the workers had the cores to themselves' if hi <= cpus + 1.0 else
               'other work competed with the workers for the cores; wall times and the '
               'speed-up follow that load')
    return (f'1-minute load average {lo:.1f}-{hi:.1f} on {cpus} cores during the runs '
            f'(the runs themselves included): {verdict}. cores_used = the tasks\N{APOSTROPHE} '
            'CPU time / wall time: what the workers actually got.')


def main(argv=None):
    """Run the benchmark; print the table; write bench/results/scale_out.json."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--groups', type=int, default=20)
    parser.add_argument('--out', default=os.path.join(HERE, 'results', 'scale_out.json'))
    parser.add_argument('--repeats', type=int, default=2,
                        help='runs of each worker count, interleaved (1, 2, 1, 2, ...); the '
                             'fastest of each counts (the host is shared)')
    parser.add_argument('--figure', default=os.path.join(os.path.dirname(HERE), 'docs', 'img',
                                                         'batch_params.png'),
                        help="copy the last 2-worker run's params.png here")
    parser.add_argument('--diagnosis-only', action='store_true',
                        help='run only the one-diagnosis rows; update them in --out')
    args = parser.parse_args(argv)
    if args.diagnosis_only:
        rows = _diagnosis_rows(args.repeats)
        doc = {}
        if os.path.exists(args.out):
            with open(args.out) as fh:
                doc = json.load(fh)
        doc['one_diagnosis'] = rows
        doc.pop('not_measured', None)
        with open(args.out, 'w') as fh:
            json.dump(doc, fh, indent=1)
            fh.write('\n')
        _print_diagnosis(rows)
        return 0 if rows['same_conclusions'] else 1
    options = {'model': 'three_phase', 'candidates': CANDIDATES, 'max_effects': 3,
               'calibration_sets': 3}
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix='scale_out_') as root:
        arch = _archive(root, args.groups)
        runs = [_batch(arch, os.path.join(root, f'out{w}_{k}'), w, options,
                       args.figure if (w, k) == (2, args.repeats - 1) else None)
                for k in range(args.repeats) for w in (1, 2)]
    one = min((r for r in runs if r['workers'] == 1), key=lambda r: r['wall_s'])
    two = min((r for r in runs if r['workers'] == 2), key=lambda r: r['wall_s'])
    probe = next(r['round_trip'] for r in runs if r['round_trip'])
    speedup = one['wall_s'] / two['wall_s']
    overhead = probe['median_overhead_s']
    gap = two['gap_median_s'] or 0.0
    per_task = overhead + max(gap, 0.0)
    projection = _project(one['task_wall_s'], per_task, two['cluster_start_s'])
    doc = {
        'bench': 'bench/scale_out.py', 'issue': 27,
        'host': {'cpus': os.cpu_count(), 'python': platform.python_version(),
                 'load_avg_before': load0, 'load_avg_after': os.getloadavg()},
        'notes': _load_note(runs),
        'archive': {'groups': args.groups, 'bags_per_group': len(SPEEDS), 'rate_hz': RATE_HZ,
                    'candidates': CANDIDATES, 'steps': ['identify', 'diagnose']},
        'measured': runs, 'repeats': args.repeats,
        'speedup_2_vs_1': speedup, 'speedup_rule': 'fastest 1-worker run / fastest 2-worker run',
        'speedups_by_repeat': [a['wall_s'] / b['wall_s'] for a, b in zip(runs[::2], runs[1::2])],
        'overhead': {'round_trip_median_s': overhead, 'batch_gap_median_s': gap,
                     'per_task_s': per_task,
                     'fraction_of_median_task': per_task / one['median_task_s']},
        'targets': {'speedup_2_vs_1': 1.7, 'overhead_fraction_of_median_task': 0.05},
        'projection': projection,
        'assumptions': _assumptions(one),
        'one_diagnosis': _diagnosis_rows(1),
    }
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, 'w') as fh:
        json.dump(doc, fh, indent=1)
        fh.write('\n')
    print('| workers | wall s | task CPU s | cores used | client CPU s | busy | median task s '
          '| idle gap s | load (1 min) |')
    print('|---:|---:|---:|---:|---:|---:|---:|---:|---|')
    for r in runs:
        print(f'| {r["workers"]} | {r["wall_s"]:.1f} | {r["task_cpu_s"]:.1f} | '
              f'{r["cores_used"]:.2f} | '
              f'{r["client_cpu_s"]:.1f} | {100 * r["busy_fraction"]:.0f} % | '
              f'{r["median_task_s"]:.2f} | {r["gap_median_s"] or 0:.3f} | '
              f'{r["load_avg_1min"][0]:.1f} -> {r["load_avg_1min"][1]:.1f} |')
    print(f'speed-up 2 vs 1 worker: {speedup:.2f} (target 1.7); overhead per task '
          f'{1e3 * per_task:.0f} ms = {100 * per_task / one["median_task_s"]:.1f} % of the '
          f'median task (target < 5 %)')
    print('projection, 1000 groups (2000 tasks):')
    for r in projection['rows']:
        print(f'  {r["workers"]:4d} workers: {r["wall_s"] / 60:6.1f} min '
              f'(lower bound {r["lower_bound_s"] / 60:.1f} min, efficiency '
              f'{100 * r["efficiency"]:.0f} %)')
    _print_diagnosis(doc['one_diagnosis'])
    print(f'wrote {args.out}')
    return 0 if all(r['failed'] == 0 for r in runs) else 1


if __name__ == '__main__':
    sys.path.insert(0, os.path.dirname(HERE))
    sys.exit(main())
