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
Benchmark the diagnosis: time and peak memory vs insertions and candidates (issue 6 item 9).

Each point runs in its own subprocess (``--point``). It writes N one-insertion bags (preset
``sheep_cof_2019``, speeds cycling through 70, 150, 250, 500 mm/min to 20 mm, 2 s hold,
250 Hz, 1 N noise, 3 % stiffness spread, shaft friction c_f = 3000 N/m hidden so that the whole
path runs: baseline, every candidate, held-out proof, calibration, final fit) and times one
``run_diagnosis`` with leave-one-insertion-out. Figures: wall-clock time, CPU time of the
process (both cores: ``cpu_s / time_s``), peak resident memory (``ru_maxrss``), the verdict.

Target (issue 6): 8 bags x the full library with leave-one-out in < 60 s on this 2-core
machine. Scaling points: insertions 2, 4, 8 with the full library (no calibration sets), and
8 insertions with 1, 3 and 9 candidates.

Run: ``.venv/bin/python bench/diagnose_speed.py [--quick]``; prints a table and writes
``bench/results/diagnose_speed.json``. ``--quick`` runs only the target point.
"""

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
SPEEDS = (70, 150, 250, 500)
LIBRARY = ('shaft_friction', 'slow_relaxation', 'secondary_fracture', 'sensor_bias_drift',
           'sensor_delay', 'tool_inertia', 'contact_offset', 'tissue_motion', 'tool_compliance')


def _write_bags(folder, n):
    from tissue_force_ros.bag.writer import BagWriter
    from tissue_force_ros.model import Effects, ThreePhaseModel
    from tissue_force_ros.model.presets import sheep_cof_2019
    from tissue_force_ros.recording import synthesize
    import numpy as np
    paths = []
    for k in range(n):
        motion = {'rate_hz': 250, 'accel': 0.05, 'approach': 0.003, 'insertions': [
            {'speed': f'{SPEEDS[k % 4]} mm/min', 'depth': '20 mm', 'hold': 2.0, 'pause': 0.5}]}
        model = ThreePhaseModel(sheep_cof_2019(), Effects({'shaft_friction': {'c_f': 3000.0}}))
        rec = synthesize(model, motion, noise_n=1.0, stiffness_cv=0.03, fracture_cv=0.01,
                         seed=100 + k)
        t_ns = np.int64(1_700_000_000_000_000_000) + np.round(rec.t * 1e9).astype(np.int64)
        path = os.path.join(folder, f'insertion_{k}.mcap')
        with BagWriter(path) as bag:
            bag.write_setup(rec.frame, rec.entry_point, rec.axis)
            bag.write_pose('/tool/pose', t_ns, rec.position, rec.orientation, rec.frame)
            bag.write_twist('/tool/twist', t_ns, rec.linear, None, rec.frame)
            bag.write_wrench('/tool/wrench', t_ns, rec.force, rec.torque, rec.frame)
        paths.append(path)
    return paths


def point(n, n_candidates, sets):
    """Run one measurement in this process; return its figures."""
    from tissue_force_ros.diagnose import run_diagnosis
    with tempfile.TemporaryDirectory() as folder:
        paths = _write_bags(folder, n)
        ru0 = resource.getrusage(resource.RUSAGE_SELF)
        t0 = time.time()
        doc = run_diagnosis(paths, candidates=list(LIBRARY[:n_candidates]),
                            calibration_sets=sets)
        wall = time.time() - t0
        ru1 = resource.getrusage(resource.RUSAGE_SELF)
    return {'insertions': n, 'candidates': n_candidates, 'calibration_sets': sets,
            'time_s': wall, 'cpu_s': (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime),
            'peak_mb': ru1.ru_maxrss / 1024.0, 'verdict': doc['verdict'],
            'named': [f['effect'] for f in doc['findings'] if f['confidence'] > 0.5]}


def _run(n, c, sets):
    cmd = [sys.executable, __file__, '--point', str(n), str(c), str(sets)]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
    if out.returncode != 0:
        return {'insertions': n, 'candidates': c, 'calibration_sets': sets,
                'error': out.stderr.strip().splitlines()[-1:]}
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    """Measure the points, print the table, write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--point', nargs=3, type=int, metavar=('N', 'CANDIDATES', 'SETS'),
                        help=argparse.SUPPRESS)
    parser.add_argument('--quick', action='store_true', help='the target point only')
    parser.add_argument('--out', default=os.path.join(HERE, 'results', 'diagnose_speed.json'))
    args = parser.parse_args()
    if args.point:
        print(json.dumps(point(*args.point)))
        return
    points = [(8, 9, 3)]
    if not args.quick:
        points += [(2, 9, 0), (4, 9, 0), (8, 9, 0), (8, 1, 0), (8, 3, 0)]
    load0 = os.getloadavg()
    rows = []
    print(f'{"insertions":>10s} {"candidates":>10s} {"cal.sets":>8s} {"time s":>8s} '
          f'{"cpu s":>8s} {"peak MB":>8s}  verdict / named')
    for n, c, sets in points:
        r = _run(n, c, sets)
        rows.append(r)
        if 'error' in r:
            print(f'{n:10d} {c:10d} {sets:8d}  error: {r["error"]}')
            continue
        print(f'{n:10d} {c:10d} {sets:8d} {r["time_s"]:8.1f} {r["cpu_s"]:8.1f} '
              f'{r["peak_mb"]:8.0f}  {r["verdict"]} {",".join(r["named"])}', flush=True)
    doc = {'machine': {'python': platform.python_version(), 'cpu_count': os.cpu_count(),
                       'load_average_start': load0, 'load_average_end': os.getloadavg()},
           'target': {'insertions': 8, 'candidates': 9, 'time_s_max': 60.0},
           'method': __doc__, 'results': rows}
    with open(args.out, 'w') as fh:
        json.dump(doc, fh, indent=1)
    print(f'wrote {args.out}')


if __name__ == '__main__':
    main()
