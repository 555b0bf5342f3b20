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
``make demo``: the main job end to end on a bundled example, as far as it is built.

Stages: (1) simulate the ``sheep_cof_2019`` preset at the speeds of paper 000 and print the
phase/peak table with a force-depth plot; (2) simulate a noisy recording into an MCAP bag;
(3) identify the model from the bag; (4) start the force node with the fitted parameter file,
drive it by replaying a simulated insertion and watch it with the monitor; (5) diagnose a
recording with concealed shaft friction. Everything is written under ``--out``.
"""

import argparse
import os
import sys

import numpy as np

from .model import phases as ph
from .model import ThreePhaseModel
from .model.motion import build_motion
from .model.presets import sheep_cof_2019, TABLE3_PEAK_FORCES

SPEEDS_MM_MIN = (10, 70, 100, 150, 250, 500)


def stage_core(out):
    """Simulate the preset at six speeds; print phases and peaks; save a plot."""
    params = sheep_cof_2019()
    model = ThreePhaseModel(params)
    print('== 1. three-phase model, preset sheep_cof_2019 (paper 000), insert 22 mm, hold 1 s')
    print(f'{"speed":>10s} {"X_f":>8s} {"peak F":>8s} {"Table 3":>14s} {"F at 22 mm":>10s}  '
          'phases')
    print(f'{"mm/min":>10s} {"mm":>8s} {"N":>8s} {"mean +/- SD N":>14s} {"N":>10s}')
    curves = []
    for vmm in SPEEDS_MM_MIN:
        motion = build_motion({'rate_hz': 1000, 'accel': 0.05, 'approach': 0.001,
                               'insertions': [{'speed': f'{vmm} mm/min', 'depth': '22 mm',
                                               'hold': 1.0, 'pause': 0.2}]})
        sim = model.simulate(motion.t, motion.x, motion.v)
        i_f = sim.event_indices(ph.EV_FRACTURE)
        xf = sim.x[i_f[0]] * 1e3 if i_f.size else float('nan')
        seen = []
        for code in sim.phase:
            name = ph.PHASE_NAMES[int(code)]
            if not seen or seen[-1] != name:
                seen.append(name)
        _, mean, sd = TABLE3_PEAK_FORCES[vmm]
        at_depth = sim.force[np.argmax(sim.x)]
        print(f'{vmm:10d} {xf:8.2f} {sim.force.max():8.1f} {mean:8.1f} +/- {sd:4.1f} '
              f'{at_depth:10.1f}  {" > ".join(seen)}')
        curves.append((vmm, sim))
    path = os.path.join(out, 'three_phase_speeds.png')
    _plot_speeds(curves, path)
    print(f'plot: {path}')


def _plot_speeds(curves, path):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    for vmm, sim in curves:
        ins = sim.v > 0
        ax1.plot(sim.x[ins] * 1e3, sim.force[ins], label=f'{vmm} mm/min')
        if vmm == 100:
            ax2.plot(sim.t, sim.force, color='C2')
            for code, color in ((ph.DEFORMATION, 'C0'), (ph.CUTTING, 'C1'),
                                (ph.BEHIND_FRONT, 'C3')):
                m = sim.phase == code
                if m.any():
                    ax2.axvspan(sim.t[m][0], sim.t[m][-1], color=color, alpha=0.12,
                                label=ph.PHASE_NAMES[code])
    ax1.set(xlabel='depth x (mm)', ylabel='axial force F (N)',
            title='sheep_cof_2019: force over depth while inserting')
    ax2.set(xlabel='time (s)', ylabel='F (N)', title='100 mm/min: insert, hold 1 s, retract')
    ax2.legend(fontsize=8)
    ax1.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


DEMO_MOTION = """\
# five speeds of paper 000, 20 mm deep, 1 s hold, at 500 Hz
rate_hz: 500
accel: 0.05
approach: 0.002
insertions:
  - {speed: '70 mm/min', depth: '20 mm', hold: 1.0, pause: 0.5}
  - {speed: '100 mm/min', depth: '20 mm', hold: 1.0, pause: 0.5}
  - {speed: '150 mm/min', depth: '20 mm', hold: 1.0, pause: 0.5}
  - {speed: '250 mm/min', depth: '20 mm', hold: 1.0, pause: 0.5}
  - {speed: '500 mm/min', depth: '20 mm', hold: 1.0, pause: 0.5}
"""


def stage_bag_identify(out):
    """Simulate a noisy recording into a bag, then identify the model from the bag."""
    from .cli.main import main as cli
    print('\n== 2. simulate -> bag: sheep_cof_2019 with 1 N noise and 3 % specimen variability')
    motion = os.path.join(out, 'motion.yaml')
    with open(motion, 'w') as fh:
        fh.write(DEMO_MOTION)
    bag = os.path.join(out, 'recording.mcap')
    rc = cli(['simulate', '--params', 'sheep_cof_2019', '--motion', motion, '--out', bag,
              '--noise', '1.0', '--stiffness-cv', '0.03', '--seed', '1'])
    if rc:
        return rc
    try:
        import tissue_force_ros.bag.trials  # noqa: F401
    except ImportError:
        print('   (identify from bags needs tissue_force_ros.bag.trials: not built yet)')
        return 0
    print('\n== 3. identify from the bag (three-phase, staged + joint fit)')
    return cli(['identify', bag, '--model', 'three_phase',
                '--out', os.path.join(out, 'fitted_params.yaml'),
                '--report', os.path.join(out, 'identify_report')])


def stage_diagnose(out):
    """Hide shaft friction in a 'real' recording and let diagnose find it."""
    from .cli.main import main as cli
    print('\n== 5. diagnose: a recording with shaft friction the model does not have')
    motion = os.path.join(out, 'motion.yaml')
    bag = os.path.join(out, 'recording_friction.mcap')
    rc = cli(['simulate', '--params', 'sheep_cof_2019', '--motion', motion, '--out', bag,
              '--noise', '1.0', '--stiffness-cv', '0.03', '--seed', '7', '--rate', '200',
              '--effect', 'shaft_friction=c_f=2500'])
    if rc:
        return rc
    return cli(['diagnose', bag, '--model', 'three_phase',
                '--json', os.path.join(out, 'diagnosis.json'),
                '--report', os.path.join(out, 'diagnosis_report'), '--calibration-sets', '2'])


NODE_MOTION = """\
# one insertion at 250 mm/min, 18 mm, 0.5 s hold, at 1 kHz (the node's rate)
rate_hz: 1000
accel: 0.05
approach: 0.002
insertions:
  - {speed: '250 mm/min', depth: '18 mm', hold: 0.5, pause: 0.3}
"""


def stage_node(out):
    """Start the force node with the fitted parameters, drive it by replay, watch the monitor."""
    import random
    import subprocess
    from .cli.main import main as cli
    print('\n== 4. force node: fitted parameters, driven by a replayed insertion, monitor')
    motion = os.path.join(out, 'node_motion.yaml')
    with open(motion, 'w') as fh:
        fh.write(NODE_MOTION)
    bag = os.path.join(out, 'node_drive.mcap')
    if cli(['simulate', '--params', 'sheep_cof_2019', '--motion', motion, '--out', bag,
            '--noise', '0.5', '--seed', '3']):
        return 1
    env = dict(os.environ, ROS_DOMAIN_ID=str(random.randint(1, 100)),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    py = sys.executable
    params = os.path.join(out, 'fitted_params.yaml')
    node_args = [py, '-m', 'tissue_force_ros.nodes.force_node', '--ros-args',
                 '-p', 'use_sim_time:=true', '-p', 'entry_point:=[0.0, 0.0, 0.0]',
                 '-p', 'axis:=[0.0, 0.0, -1.0]']
    if os.path.exists(params):
        node_args += ['--params-file', params]
    node = subprocess.Popen(node_args, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    view = open(os.path.join(out, 'node_monitor.txt'), 'w')
    monitor = subprocess.Popen([py, '-m', 'tissue_force_ros.cli.main', 'monitor', '--plain',
                                '--duration', '16', '--plot',
                                os.path.join(out, 'node_monitor.png')], env=env, stdout=view)
    try:
        # the node listens on /tool/pose and the monitor on /tool/wrench: wait for both
        subprocess.run([py, '-m', 'tissue_force_ros.cli.main', 'replay', bag, '--rate', '1',
                        '--wait-for-subscribers', '1', '--wait-topics', '/tool/pose',
                        '/tool/wrench', '--wait-timeout', '20', '--delay', '1.0', '--quiet'],
                       env=env, timeout=60, check=False)
        monitor.wait(timeout=60)
    finally:
        for proc in (monitor, node):
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
        view.close()
    with open(os.path.join(out, 'node_monitor.txt')) as fh:
        screens = fh.read().rstrip().split('\n\n')
    print('\n\n'.join(screens[-2:]))      # the monitor's last screen
    print(f'plot: {os.path.join(out, "node_monitor.png")}')
    return 0


def main(argv=None):
    """Run every stage that is built; return 0 on success."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--out', default='demo_out', help='output folder')
    args = parser.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    stage_core(args.out)
    return (stage_bag_identify(args.out) or stage_node(args.out)
            or stage_diagnose(args.out))


if __name__ == '__main__':
    sys.exit(main())
