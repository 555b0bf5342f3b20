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
Draw ``docs/img/viewer_bag.png`` from a viewer MCAP (``diagnose --viewer-bag``).

Run ``python docs/make_viewer_plot.py [VIEWER.mcap]``. Without an argument it simulates the
``make demo`` recording with hidden shaft friction (sheep preset, five speeds, 200 Hz, 1 N
noise, 3 % specimen variability, seed 7, c_f 2500 N/m), diagnoses it with ``--viewer-bag`` in
a temporary folder and draws that bag. The figure reads the bag with mcap-ros2-support only (as a
viewer would): the axial force (``wrench.force.z``) of the measured, model and corrected topics,
both residuals and the phase, against the header stamps.
"""

import os
import sys
import tempfile

import matplotlib
matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402, I100
import numpy as np  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, 'img', 'viewer_bag.png')


def make_bag(folder):
    """Simulate the demo's friction recording, diagnose it with --viewer-bag; return the bag."""
    from tissue_force_ros.cli.main import main as cli
    from tissue_force_ros.demo import DEMO_MOTION
    motion = os.path.join(folder, 'motion.yaml')
    with open(motion, 'w', encoding='utf-8') as fh:
        fh.write(DEMO_MOTION)
    bag = os.path.join(folder, 'recording_friction.mcap')
    assert cli(['simulate', '--params', 'sheep_cof_2019', '--motion', motion, '--out', bag,
                '--noise', '1.0', '--stiffness-cv', '0.03', '--seed', '7', '--rate', '200',
                '--effect', 'shaft_friction=c_f=2500']) == 0
    viewer = os.path.join(folder, 'recording_friction.viewer.mcap')
    assert cli(['diagnose', bag, '--json', os.path.join(folder, 'd.json'), '--quiet',
                '--candidates', 'shaft_friction,sensor_delay', '--calibration-sets', '1',
                '--viewer-bag', viewer]) == 0
    return viewer


def read(path):
    """Return ``{topic: (stamps s, values)}``: force.z of the wrenches, the Phase messages."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    out = {}
    with open(path, 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages():
            t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            value = msg if channel.topic == '/viewer/phase' else msg.wrench.force.z
            out.setdefault(channel.topic, ([], []))
            out[channel.topic][0].append(t)
            out[channel.topic][1].append(value)
    return out


def draw(path, out=OUT):
    """Draw the figure of viewer bag ``path`` into ``out`` (PNG)."""
    data = read(path)
    t0 = min(data['/viewer/measured'][0])
    fig, (ax, ar, ap) = plt.subplots(3, 1, figsize=(9, 6.4), sharex=True,
                                     gridspec_kw={'height_ratios': [3, 1.6, 0.8]})
    styles = {'measured': ('0.35', 0.8), 'model': ('tab:blue', 1.3),
              'corrected': ('tab:red', 1.3)}
    for key, (color, lw) in styles.items():
        t, v = data[f'/viewer/{key}']
        ax.plot(np.asarray(t) - t0, v, color=color, lw=lw, label=f'/viewer/{key}')
    ax.set_ylabel('axial force F, N')
    ax.legend(loc='upper right', fontsize=8)
    for key, color in (('residual', 'tab:blue'), ('corrected_residual', 'tab:red')):
        t, v = data[f'/viewer/{key}']
        ar.plot(np.asarray(t) - t0, v, color=color, lw=0.7, label=f'/viewer/{key}')
    ar.set_ylabel('residual, N')
    ar.legend(loc='upper right', fontsize=8)
    t, msgs = data['/viewer/phase']
    codes = np.array([m.phase for m in msgs])
    names = {m.phase: m.phase_name for m in msgs}
    ap.step(np.asarray(t) - t0, codes, where='post', color='k', lw=0.8)
    ap.set_yticks(sorted(names), [names[c] for c in sorted(names)], fontsize=7)
    ap.set_ylabel('phase')
    ap.set_xlabel('header stamp - first stamp, s')
    for a in (ax, ar, ap):
        a.grid(True, alpha=0.3)
    ax.set_title(f'{os.path.basename(path)} (diagnose --viewer-bag), read with '
                 'mcap-ros2-support', fontsize=10)
    fig.tight_layout()
    os.makedirs(os.path.dirname(out), exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main(argv=None) -> int:
    """Draw from the bag given, or from a freshly made one."""
    argv = sys.argv[1:] if argv is None else argv
    if argv:
        print(draw(argv[0]))
        return 0
    with tempfile.TemporaryDirectory() as folder:
        print(draw(make_bag(folder)))
    return 0


if __name__ == '__main__':
    sys.exit(main())
