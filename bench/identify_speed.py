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
Benchmark identification: fit time and peak memory vs number of trials and samples per trial.

Each point runs in its own subprocess (``--point``): it synthesises the trials with
``tissue_force_ros.recording.synthesize`` (three-phase: preset ``sheep_cof_2019``, speeds
cycling through 70, 100, 150, 250, 500 mm/min to 20 mm, hold 1 s, retraction at 500 mm/min,
noise 0.5 N, specimen variability 3 % force and 1 % fracture depth; layered: case L1-L2-L at
0.5 mm/s to 45 mm, noise 0.05 N), sets the sample rate so that the trials average the asked
number of samples, warms the numba kernels up with a small fit, then times one
``fit_three_phase`` (or ``fit_layered``) with the defaults (two threads). Figures per point:

- ``fit_s``: wall-clock time of the fit; ``cpu_s``: user + system time of the process over
  the fit (all threads), so ``cpu_s / fit_s`` shows how much of both cores the fit used;
- ``peak_mb``: peak resident memory during the fit (Linux ``VmHWM``, reset just before the
  fit through ``/proc/self/clear_refs``), ``added_mb``: that peak minus the resident memory
  before the fit (the trials, the interpreter and the compiled kernels);
- ``nfev``, ``nrmsd``: evaluations used and the fit's NRMSD (a sanity check).

Targets (issue 5): 8 trials x 10 k samples in < 10 s on this 2-core machine, and time growing
no worse than linearly in samples. The growth exponent is the least-squares slope of
log(time) over log(samples per trial) at a fixed number of trials; the time per model
evaluation (``fit_s / nfev``) is given too, since the number of evaluations the optimiser
takes varies from point to point.

The target point is measured ``--repeat`` times (best and median reported: the machine is
shared, and other processes' load shows up as spread), each time also with
``blas_threads=1`` (OpenBLAS limited to one thread during the fit: faster on a loaded
machine, but the fitted values differ, see ``tissue_force_ros/identify/blas.py``).
``--compare DIR`` also times the target point with the package found in DIR (e.g. an older
tree from ``git archive <rev> tissue_force_ros | tar -x -C DIR``), interleaved with the
current one.

Run: ``.venv/bin/python bench/identify_speed.py [--quick] [--repeat 3] [--models three_phase]``;
prints a table and writes ``bench/results/identify_speed.json``.
"""

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, 'results', 'identify_speed.json')
TARGET = {'model': 'three_phase', 'trials': 8, 'samples': 10000, 'max_fit_s': 10.0,
          'max_growth_exponent': 1.0}
GRID = {'three_phase': ([1, 4, 16, 64], [2500, 10000, 40000]),
        'layered': ([1, 4], [2500, 10000])}
QUICK = {'three_phase': ([1, 4, 16], [2500, 10000]), 'layered': ([1], [2500])}
SPEEDS_MM_MIN = (70, 100, 150, 250, 500)


def three_phase_motion(n_trials, rate_hz):
    """Return the motion spec of ``n_trials`` three-phase insertions at ``rate_hz``."""
    ins = [{'speed': f'{SPEEDS_MM_MIN[k % len(SPEEDS_MM_MIN)]} mm/min', 'depth': '20 mm',
            'hold': 1.0, 'pause': 0.5, 'retract_speed': '500 mm/min'} for k in range(n_trials)]
    return {'rate_hz': rate_hz, 'accel': 0.05, 'approach': 0.002, 'insertions': ins}


def layered_motion(n_trials, rate_hz):
    """Return the motion spec of ``n_trials`` layered insertions (paper 001) at ``rate_hz``."""
    ins = {'speed': '0.5 mm/s', 'depth': '45 mm', 'retract_speed': '1 mm/s', 'pause': 0.5}
    return {'rate_hz': rate_hz, 'accel': 0.05, 'approach': 0.002, 'insertions': [ins] * n_trials}


def make_trials(model_name, n_trials, samples, seed=1):
    """Synthesise ``n_trials`` insertions averaging ``samples`` samples; return trial records."""
    from types import SimpleNamespace

    from tissue_force_ros.model.motion import build_motion
    from tissue_force_ros.recording import synthesize
    if model_name == 'three_phase':
        from tissue_force_ros.model import ThreePhaseModel
        from tissue_force_ros.model.presets import sheep_cof_2019
        motion, model = three_phase_motion, ThreePhaseModel(sheep_cof_2019())
        noise, cv_s, cv_x = 0.5, 0.03, 0.01
    else:
        from tissue_force_ros.model.layered import layered_preset, LayeredModel
        motion, model = layered_motion, LayeredModel(layered_preset('L1-L2-L'))
        noise, cv_s, cv_x = 0.05, 0.03, 0.03
    probe = 10.0
    n_probe = build_motion(motion(n_trials, probe)).t.size
    rate = probe * samples * n_trials / n_probe
    rec = synthesize(model, motion(n_trials, rate), noise_n=noise, stiffness_cv=cv_s,
                     fracture_cv=cv_x, seed=seed)
    out = []
    for k in range(int(rec.insertion.max()) + 1):
        m = rec.insertion == k
        out.append(SimpleNamespace(bag='sim', index=k, t=rec.t[m].copy(), x=rec.depth[m].copy(),
                                   v=rec.speed[m].copy(), f=rec.axial_force[m].copy()))
    return out, rate


def _fit(model_name, trials, blas_threads=None):
    if model_name == 'three_phase':
        from tissue_force_ros.identify.three_phase_fit import fit_three_phase
        if blas_threads is None:       # also works with trees that predate blas_threads=
            return fit_three_phase(trials)
        return fit_three_phase(trials, blas_threads=blas_threads)
    from tissue_force_ros.identify.layered_fit import fit_layered
    return fit_layered(trials)


def _status_kb(field):
    with open('/proc/self/status') as fh:
        return int(re.search(field + r':\s+(\d+)', fh.read()).group(1))


def run_point(model_name, n_trials, samples, seed, blas_threads=None):
    """Measure one point in this process; return its figures."""
    import gc
    import resource
    warm, _ = make_trials(model_name, 1, 2000, seed=seed + 100)
    _fit(model_name, warm)                       # numba kernels loaded, scipy imported
    trials, rate = make_trials(model_name, n_trials, samples, seed=seed)
    gc.collect()
    rss0 = _status_kb('VmRSS')
    try:
        with open('/proc/self/clear_refs', 'w') as fh:   # reset VmHWM to the current RSS
            fh.write('5')
        hwm_reset = True
    except OSError:
        hwm_reset = False
    ru0 = resource.getrusage(resource.RUSAGE_SELF)
    t0 = time.perf_counter()
    fit = _fit(model_name, trials, blas_threads)
    wall = time.perf_counter() - t0
    ru1 = resource.getrusage(resource.RUSAGE_SELF)
    peak = _status_kb('VmHWM') if hwm_reset else ru1.ru_maxrss
    n = [tr.t.size for tr in trials]
    return {'model': model_name, 'trials': n_trials, 'samples_asked': samples,
            'samples_mean': float(np.mean(n)), 'samples_total': int(np.sum(n)),
            'rate_hz': rate, 'fit_s': wall,
            'cpu_s': (ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime),
            'peak_mb': peak / 1024.0, 'added_mb': (peak - rss0) / 1024.0,
            'rss_before_mb': rss0 / 1024.0, 'peak_is_fit_only': hwm_reset,
            'nfev': int(fit.nfev), 'nrmsd': float(fit.nrmsd), 'success': bool(fit.success),
            'blas_threads': blas_threads}


def spawn(model_name, n_trials, samples, seed=1, pythonpath=None, timeout=3600,
          blas_threads=None):
    """Run one point in a fresh interpreter; return its figures (or an error row)."""
    env = dict(os.environ)
    if pythonpath:
        env['PYTHONPATH'] = pythonpath + os.pathsep + env.get('PYTHONPATH', '')
    cmd = [sys.executable, os.path.abspath(__file__), '--point', model_name, str(n_trials),
           str(samples), str(seed)] + ([] if blas_threads is None else
                                       ['--blas-threads', str(blas_threads)])
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {'model': model_name, 'trials': n_trials, 'samples_asked': samples,
                'error': f'timeout after {timeout} s'}
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith('{')]
    if out.returncode != 0 or not lines:
        return {'model': model_name, 'trials': n_trials, 'samples_asked': samples,
                'error': (out.stderr.strip().splitlines() or ['failed'])[-1]}
    return json.loads(lines[-1])


def growth_exponents(rows):
    """Return {model: {trials: slope of log(fit_s) and of log(fit_s/nfev) over log(samples)}}."""
    out = {}
    for model_name in sorted({r['model'] for r in rows}):
        per = {}
        for n_tr in sorted({r['trials'] for r in rows if r['model'] == model_name}):
            pts = [r for r in rows if r['model'] == model_name and r['trials'] == n_tr
                   and 'fit_s' in r]
            if len(pts) < 2:
                continue
            ls = np.log([r['samples_mean'] for r in pts])
            per[n_tr] = {'time': float(np.polyfit(ls, np.log([r['fit_s'] for r in pts]), 1)[0]),
                         'time_per_eval': float(np.polyfit(
                             ls, np.log([r['fit_s'] / max(r['nfev'], 1) for r in pts]), 1)[0])}
        out[model_name] = per
    return out


def print_table(rows, header=True):
    """Print the grid as a table."""
    if header:
        print(f'{"model":11s} {"trials":>6s} {"samples":>8s} {"total":>9s} {"fit s":>7s} '
              f'{"cpu s":>7s} {"s/eval":>7s} {"peak MB":>8s} {"+MB":>7s} {"nfev":>5s} '
              f'{"NRMSD":>7s}')
    for r in rows:
        if 'error' in r:
            print(f'{r["model"]:11s} {r["trials"]:6d} {r["samples_asked"]:8d}  error: '
                  f'{r["error"]}')
            continue
        print(f'{r["model"]:11s} {r["trials"]:6d} {r["samples_mean"]:8.0f} '
              f'{r["samples_total"]:9d} {r["fit_s"]:7.2f} {r["cpu_s"]:7.2f} '
              f'{r["fit_s"] / max(r["nfev"], 1):7.3f} {r["peak_mb"]:8.0f} {r["added_mb"]:7.0f} '
              f'{r["nfev"]:5d} {r["nrmsd"]:7.2%}')


def main(argv=None):
    """Run the grid (or one ``--point``), print the table and write the JSON."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--point', nargs=4, metavar=('MODEL', 'TRIALS', 'SAMPLES', 'SEED'),
                    help='measure one point in this process and print its JSON line')
    ap.add_argument('--quick', action='store_true', help='a small grid (no 40 k, no 64 trials)')
    ap.add_argument('--repeat', type=int, default=3, help='runs of the target point')
    ap.add_argument('--models', default='three_phase,layered',
                    help='comma-separated: three_phase, layered')
    ap.add_argument('--compare', metavar='DIR',
                    help='also time the target point with the package in DIR (interleaved)')
    ap.add_argument('--blas-threads', type=int, default=None,
                    help='with --point: fit with blas_threads=N')
    ap.add_argument('--out', default=RESULTS, help='JSON file to write')
    args = ap.parse_args(argv)
    if args.point:
        model_name, n_tr, ns, seed = args.point
        print(json.dumps(run_point(model_name, int(n_tr), int(ns), int(seed),
                                   args.blas_threads)))
        return 0
    load_start = os.getloadavg()
    grid = QUICK if args.quick else GRID
    rows = []
    for model_name in args.models.split(','):
        trials_list, samples_list = grid[model_name]
        for ns in samples_list:
            for n_tr in trials_list:
                r = spawn(model_name, n_tr, ns)
                rows.append(r)
                print_table([r], header=len(rows) == 1)
                sys.stdout.flush()
    target_runs, compare_runs, blas1_runs = [], [], []
    for i in range(max(1, args.repeat)):
        target_runs.append(spawn(TARGET['model'], TARGET['trials'], TARGET['samples'],
                                 seed=1))
        blas1_runs.append(spawn(TARGET['model'], TARGET['trials'], TARGET['samples'],
                                seed=1, blas_threads=1))
        if args.compare:
            compare_runs.append(spawn(TARGET['model'], TARGET['trials'], TARGET['samples'],
                                      seed=1, pythonpath=os.path.abspath(args.compare)))
    times = [r['fit_s'] for r in target_runs if 'fit_s' in r]
    target = {'runs': target_runs, 'best_s': min(times) if times else None,
              'median_s': float(np.median(times)) if times else None}
    target['met'] = bool(times) and target['median_s'] < TARGET['max_fit_s']
    growth = growth_exponents(rows)
    print()
    print('all points:')
    print_table(rows)
    print()
    print(f'target {TARGET["trials"]} trials x {TARGET["samples"]} samples: '
          + ', '.join(f'{t:.2f} s' for t in times)
          + f' (best {target["best_s"]:.2f} s, median {target["median_s"]:.2f} s; '
          f'target < {TARGET["max_fit_s"]:.0f} s: {"met" if target["met"] else "MISSED"})')
    bt = [r['fit_s'] for r in blas1_runs if 'fit_s' in r]
    target['blas_threads_1'] = {'runs': blas1_runs, 'best_s': min(bt) if bt else None,
                                'median_s': float(np.median(bt)) if bt else None}
    if bt:
        print('  with blas_threads=1 (other fitted values): ' + ', '.join(f'{t:.2f} s' for t in bt)
              + f' (best {min(bt):.2f} s, median {np.median(bt):.2f} s)')
    if compare_runs:
        ct = [r['fit_s'] for r in compare_runs if 'fit_s' in r]
        target['compare'] = {'dir': args.compare, 'runs': compare_runs,
                             'best_s': min(ct) if ct else None,
                             'median_s': float(np.median(ct)) if ct else None}
        if ct:
            print(f'  with {args.compare}: ' + ', '.join(f'{t:.2f} s' for t in ct)
                  + f' (best {min(ct):.2f} s, median {np.median(ct):.2f} s)')
    for model_name, per in growth.items():
        txt = ', '.join(f'{n} trials {g["time"]:.2f} ({g["time_per_eval"]:.2f} per eval)'
                        for n, g in per.items())
        print(f'growth exponent of time in samples, {model_name}: {txt}')
    result = {
        'machine': {'python': platform.python_version(), 'cpu_count': os.cpu_count(),
                    'platform': platform.platform(), 'load_average_start': load_start,
                    'load_average_end': os.getloadavg()},
        'method': __doc__, 'targets': TARGET, 'rows': rows, 'target_point': target,
        'growth_exponent': {m: {str(k): v for k, v in per.items()} for m, per in growth.items()},
    }
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, 'w') as fh:
        json.dump(result, fh, indent=2)
    print(f'wrote {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
