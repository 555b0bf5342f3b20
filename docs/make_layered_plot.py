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
Plot the six puncture cases of paper 001 (force vs depth) and print the measured figures.

Run ``python docs/make_layered_plot.py``: writes ``docs/img/layered_cases.png`` and prints the
markdown tables of ``docs/layered_model.md`` (peak force, drop per interface, step time).
"""

import os
import time

import matplotlib
matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402, I100
import numpy as np  # noqa: E402

from tissue_force_ros.model.effects import Effects  # noqa: E402
from tissue_force_ros.model.layered import (  # noqa: E402
    layered_preset, LAYERED_PRESETS, LayeredModel)
from tissue_force_ros.model.presets_layered import experiment_si  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, 'img', 'layered_cases.png')
DT = 1.0e-3
ALL_EFFECTS = {
    'shaft_friction': {}, 'slow_relaxation': {}, 'secondary_fracture': {'dF': 3.0},
    'sensor_bias_drift': {'b0': 0.1}, 'sensor_delay': {}, 'tool_inertia': {},
    'contact_offset': {}, 'tissue_motion': {}, 'tool_compliance': {},
}


def insertion(depth, speed):
    """Return ``t, x`` of a constant-speed insertion from the surface to ``depth``."""
    t = np.arange(0.0, depth / speed + 0.5 * DT, DT)
    return t, speed * t


def drops(p, x, f):
    """Return ``[(peak, trough, drop)]`` per interface (N), as measured in the tests."""
    out = []
    for j, z in enumerate(p.interface_depths):
        d0 = p.kernel_delta0(j)
        before = (x > z - 1e-3) & (x <= z + d0 + 1e-6)
        after = (x > z + d0) & (x <= z + p.kernel_delta_f(j) + 0.5e-3)
        hi, lo = f[before].max(), f[after].min()
        out.append((hi, lo, hi - lo))
    return out


def timing():
    """Return (us per streaming step, batch samples/s) without and with all nine effects."""
    rows = []
    for label, eff in (('bare', {}), ('all 9 effects', ALL_EFFECTS)):
        model = LayeredModel(layered_preset('L1-L2-L'), Effects(eff))
        t, x = insertion(40e-3, 0.5e-3)
        v = np.full_like(x, 0.5e-3)
        model.simulate(t[:10], x[:10])
        best_b = min(_timed(lambda: model.simulate(t, x, v)) for _ in range(5))
        stepper = model.stepper()
        stepper.step(0.0, 0.0, DT)
        n = 50000

        def stream():
            for i in range(n):
                stepper.step(x[i], v[i], DT)
        best_s = min(_timed(stream) for _ in range(3))
        rows.append((label, best_s / n * 1e6, len(x) / best_b))
    return rows


def _timed(fn):
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main():
    """Simulate, plot, print the tables."""
    exp = experiment_si()
    speed, depth, cutoff = exp['probe_speed'], exp['model_depth'], exp['force_cutoff']
    fig, axes = plt.subplots(2, 3, figsize=(13, 7), sharex=True)
    print('| case | peak force (N) at depth (mm) | interface 1: peak -> trough (drop) N '
          '| interface 2 | interface 3 | largest drop / peak |')
    print('|---|---|---|---|---|---|')
    for ax, name in zip(axes.ravel(), LAYERED_PRESETS):
        p = layered_preset(name)
        t, x = insertion(depth, speed)
        sim, terms = LayeredModel(p).simulate_terms(t, x)
        f = sim.force
        xm = x * 1e3
        ax.fill_between(xm, 0, terms['front'], color='tab:blue', alpha=0.25,
                        label='stiffness + cutting')
        ax.plot(xm, terms['cohesive'], color='tab:red', lw=0.8, label='cohesive (fascia)')
        ax.plot(xm, terms['wedge'] + terms['friction'], color='tab:green', lw=0.8,
                label='cavity: wedge + friction')
        ax.plot(xm, f, color='k', lw=1.2, label='total')
        for z in p.interface_depths:
            ax.axvspan(z * 1e3, z * 1e3 + 1.0, color='0.85', zorder=0)
        i_pk = int(np.argmax(f))
        ax.plot(xm[i_pk], f[i_pk], 'kv')
        ax.set_title(f'{name}: peak {f[i_pk]:.1f} N at {xm[i_pk]:.1f} mm', fontsize=10)
        ax.grid(alpha=0.3)
        ax.set_ylim(bottom=min(0.0, f.min()) - 0.5)
        dd = drops(p, x, f)
        cells = ' | '.join(f'{hi:.2f} -> {lo:.2f} ({d:.2f})' for hi, lo, d in dd)
        ratio = max(d / hi for hi, lo, d in dd)
        print(f'| {name} | {f[i_pk]:.2f} at {xm[i_pk]:.2f} | {cells} | {ratio * 100:.0f} % |')
        assert f.max() < cutoff
    for ax in axes[1]:
        ax.set_xlabel('depth x (mm)')
    for ax in axes[:, 0]:
        ax.set_ylabel('axial force F (N)')
    axes[0, 0].legend(fontsize=8, loc='upper left')
    fig.suptitle('Layered cohesive-derived model, six puncture cases of paper 001 '
                 '(0.5 mm/s; grey: 1 mm fascia)', fontsize=11)
    fig.tight_layout()
    os.makedirs(os.path.dirname(OUT), exist_ok=True)
    fig.savefig(OUT, dpi=110)
    print(f'\nwrote {OUT}\n')
    print('| effects | streaming us/step | batch samples/s |')
    print('|---|---|---|')
    for label, us, sps in timing():
        print(f'| {label} | {us:.2f} | {sps / 1e6:.2f} M |')


if __name__ == '__main__':
    main()
