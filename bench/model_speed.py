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
Benchmark the physics core: microseconds per streaming step and batch samples per second.

Prints a table and writes ``bench/results/model_speed.json``. The peer is a bare pure-Python
three-phase deformation step (math module, attributes on an object), measured in the same run.
Targets (issue 2): streaming step <= 10 us with all effects on; batch >= 5 M samples/s for the
three-phase model.

Run: ``.venv/bin/python bench/model_speed.py``
"""

import json
import math
import os
import platform
import time

import numpy as np

from tissue_force_ros.model import Effects, ThreePhaseModel
from tissue_force_ros.model.presets import ALL_EFFECTS_SHEEP as ALL_EFFECTS
from tissue_force_ros.model.presets import load_preset, sheep_cof_2019


def trajectory(n, rate=1000.0, speed=4e-3, depth=0.025):
    """Return a triangle insert/retract trajectory of n samples."""
    t = np.arange(n) / rate
    period = 2 * (depth + 0.002) / speed
    phase = (t % period) / period
    x = -0.002 + (depth + 0.002) * (1 - np.abs(2 * phase - 1))
    v = np.where(phase < 0.5, speed, -speed)
    return t, x, v


class PurePythonPeer:
    """A bare three-phase deformation step in plain Python (the issue's ~1 us reference)."""

    def __init__(self, p):
        self.a1, self.a2, self.a3 = p.fs_coeffs
        self.k1, self.tau = p.K1, p.tau_s
        self.fd = 0.0

    def step(self, x, v, dt):
        """Advance by one sample and return the force, N."""
        if x <= 0.0:
            self.fd = 0.0
            return 0.0
        a = math.exp(-dt / self.tau)
        self.fd = self.fd * a + self.k1 * self.tau * v * (1.0 - a)
        f = x * (self.a1 + x * (self.a2 + x * self.a3)) + self.fd
        return f if f > 0.0 else 0.0


def time_stepper(step, t, x, v, repeat=3):
    """Return the best microseconds per call of step(x, v, dt) over the trajectory."""
    best = float('inf')
    xs, vs = x.tolist(), v.tolist()
    dt = float(t[1] - t[0])
    for _ in range(repeat):
        t0 = time.perf_counter()
        for xi, vi in zip(xs, vs):
            step(xi, vi, dt)
        best = min(best, (time.perf_counter() - t0) / len(xs))
    return best * 1e6


def time_batch(model, n, repeat=3):
    """Return the best samples per second of model.simulate over n samples."""
    t, x, v = trajectory(n)
    model.simulate(t[:100], x[:100], v[:100])   # compile / warm up
    best = float('inf')
    for _ in range(repeat):
        t0 = time.perf_counter()
        model.simulate(t, x, v)
        best = min(best, time.perf_counter() - t0)
    return n / best


def main():
    """Run the benchmark, print the table and write the JSON."""
    n_step, n_batch = 100_000, 2_000_000
    t, x, v = trajectory(n_step)
    rows = []
    peer = PurePythonPeer(sheep_cof_2019())
    rows.append(('pure-Python peer (bare deformation)', time_stepper(peer.step, t, x, v), None))
    models = [('three_phase', sheep_cof_2019())]
    try:
        models.append(('layered', load_preset('L1-L2-L')[1]))
    except ValueError:
        pass
    for name, params in models:
        for label, eff in (('bare', {}), ('all 9 effects', ALL_EFFECTS)):
            if name == 'three_phase':
                model = ThreePhaseModel(params, Effects(eff))
            else:
                from tissue_force_ros.model.layered import LayeredModel
                model = LayeredModel(params, Effects(eff))
            stepper = model.stepper()
            stepper.step(0.0, 0.0, 1e-3)
            us = time_stepper(stepper.step, t, x, v)
            sps = time_batch(model, n_batch)
            rows.append((f'{name}, {label}', us, sps))
    print(f'{"model":40s} {"stream us/step":>15s} {"batch M samples/s":>18s} '
          f'{"batch ns/sample":>16s}')
    for label, us, sps in rows:
        batch = f'{sps / 1e6:18.2f} {1e9 / sps:16.1f}' if sps else f'{"-":>18s} {"-":>16s}'
        print(f'{label:40s} {us:15.3f} {batch}')
    peer_us = rows[0][1]
    print(f'\nratio three_phase bare stepper / pure-Python peer: {rows[1][1] / peer_us:.2f}')
    print('technique: one numba-compiled step kernel; the streaming stepper calls it per tick, '
          'the batch runs it in a compiled loop (same code, so both agree to rounding).')
    out = {
        'machine': {'python': platform.python_version(), 'cpu_count': os.cpu_count(),
                    'platform': platform.platform()},
        'targets': {'stream_us_all_effects_max': 10.0, 'batch_three_phase_min_sps': 5e6},
        'rows': [{'case': label, 'stream_us_per_step': us, 'batch_samples_per_s': sps,
                  'batch_ns_per_sample': 1e9 / sps if sps else None}
                 for label, us, sps in rows],
    }
    path = os.path.join(os.path.dirname(__file__), 'results', 'model_speed.json')
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, 'w') as fh:
        json.dump(out, fh, indent=2)
    print(f'wrote {path}')


if __name__ == '__main__':
    main()
