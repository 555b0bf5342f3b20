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
Recordings with a concealed effect, to prove the diagnosis (issue 6 item 6).

Each case hides physics in the "real" recording that the model does not have: one of the nine
library effects, two combinations, two clean cases and one effect outside the library (a force
ripple periodic in depth after fracture). All use the sheep_cof_2019 preset, several speeds,
relaxation holds, noise and specimen variability; one case has a tilted axis and no setup
record. ``write_case(case, folder)`` writes the bag and returns the truth; the seeds of
``HELD_OUT_SEEDS`` are kept out of any tuning and reported separately.
"""

from dataclasses import dataclass, field
import json
import os

import numpy as np

MOTION = {'rate_hz': 250, 'accel': 0.05, 'approach': 0.003, 'repeats': 2, 'insertions': [
    {'speed': f'{v} mm/min', 'depth': '20 mm', 'hold': 2.0, 'pause': 0.5}
    for v in (70, 150, 250, 500)]}

TUNING_SEEDS = (11,)
HELD_OUT_SEEDS = (1723,)


@dataclass
class Case:
    """A concealed-effect case: hidden effects (SPEC names) and how the recording is made."""

    name: str
    effects: dict
    expected: tuple                  # effect names a correct diagnosis reports
    verdict: str
    noise_n: float = 1.0
    motion: dict = field(default_factory=lambda: dict(MOTION))
    axis: tuple = (0.0, 0.0, -1.0)
    setup: bool = True
    outsider: bool = False
    model: str = 'three_phase'      # the model the case is diagnosed with (and made from)


CASES = (
    Case('shaft_friction', {'shaft_friction': {'c_f': 3000.0}}, ('shaft_friction',),
         'missing_physics'),
    Case('slow_relaxation', {'slow_relaxation': {'K2': 2.0e4, 'tau2': 1.0}},
         ('slow_relaxation',), 'missing_physics'),
    Case('secondary_fracture', {'secondary_fracture': {'dF': 40.0, 'w': 1.5e-3, 'x2': 0.018}},
         ('secondary_fracture',), 'missing_physics'),
    Case('sensor_bias_drift', {'sensor_bias_drift': {'b0': 2.0, 'b1': 0.02}},
         ('sensor_bias_drift',), 'missing_physics'),
    Case('sensor_delay', {'sensor_delay': {'delay': 0.02}}, ('sensor_delay',),
         'missing_physics'),
    # a heavy instrument (2 kg beyond the sensor) on a stage accelerating at 0.25 m/s^2:
    # 0.5 N pulses of 5-30 ms at every start and stop, sampled at 500 Hz
    Case('tool_inertia', {'tool_inertia': {'m': 2.0}}, ('tool_inertia',), 'missing_physics',
         noise_n=0.2, motion={**MOTION, 'accel': 0.25, 'rate_hz': 500}),
    Case('contact_offset', {'contact_offset': {'x0': 5e-4}}, ('contact_offset',),
         'missing_physics'),
    Case('tissue_motion', {'tissue_motion': {'A': 2e-4, 'f': 0.3}}, ('tissue_motion',),
         'missing_physics'),
    Case('tool_compliance', {'tool_compliance': {'k_t': 1e6}}, ('tool_compliance',),
         'missing_physics', axis=(0.3, 0.0, -1.0), setup=False),
    Case('friction+bias', {'shaft_friction': {'c_f': 3000.0},
                           'sensor_bias_drift': {'b0': 2.0, 'b1': 0.02}},
         ('shaft_friction', 'sensor_bias_drift'), 'missing_physics'),
    Case('delay+relaxation', {'sensor_delay': {'delay': 0.02},
                              'slow_relaxation': {'K2': 2.0e4, 'tau2': 1.0}},
         ('sensor_delay', 'slow_relaxation'), 'missing_physics'),
    Case('clean', {}, (), 'no_significant_mismatch'),
    Case('clean_tilted_no_setup', {}, (), 'no_significant_mismatch', axis=(0.2, 0.1, -1.0),
         setup=False),
    Case('outsider_depth_ripple', {}, (), 'unexplained_mismatch', outsider=True),
)


# the layered cases (paper 001): preset L1-L2-L (three fascia punctures at 16, 22 and 30 mm),
# insertions to 40 mm at 0.5, 1 and 2 mm/s with a 5 s hold and a retraction, 100 Hz, noise
# 0.05 N; forces of 10-25 N, so the effect sizes are those of this range. Tool inertia is not
# among them: at these speeds m a is a few mN, far below any sensor's noise. Two combinations
# and a clean case with a tilted axis and no setup record (the axis and entry estimated).
LAYERED_PRESET = 'L1-L2-L'
LAYERED_MOTION = {'rate_hz': 100, 'accel': 0.05, 'approach': 0.002, 'insertions': [
    {'speed': f'{v} mm/s', 'depth': '40 mm', 'hold': 5.0, 'retract_speed': '2 mm/s',
     'pause': 0.5} for v in (0.5, 1.0, 2.0)]}


def _layered(name, effects, expected, verdict, **kw):
    return Case(name, effects, expected, verdict, noise_n=0.05, motion=dict(LAYERED_MOTION),
                model='layered', **kw)


LAYERED_CASES = (
    _layered('layered_shaft_friction', {'shaft_friction': {'c_f': 40.0}}, ('shaft_friction',),
             'missing_physics'),
    _layered('layered_slow_relaxation', {'slow_relaxation': {'K2': 2000.0, 'tau2': 2.0}},
             ('slow_relaxation',), 'missing_physics'),
    _layered('layered_secondary_fracture',
             {'secondary_fracture': {'dF': 1.5, 'w': 1.5e-3, 'x2': 0.027}},
             ('secondary_fracture',), 'missing_physics'),
    _layered('layered_sensor_bias_drift', {'sensor_bias_drift': {'b0': 0.3, 'b1': 0.002}},
             ('sensor_bias_drift',), 'missing_physics'),
    _layered('layered_sensor_delay', {'sensor_delay': {'delay': 0.05}}, ('sensor_delay',),
             'missing_physics'),
    _layered('layered_contact_offset', {'contact_offset': {'x0': 5e-4}}, ('contact_offset',),
             'missing_physics'),
    _layered('layered_tissue_motion', {'tissue_motion': {'A': 2e-4, 'f': 0.3}},
             ('tissue_motion',), 'missing_physics'),
    _layered('layered_tool_compliance', {'tool_compliance': {'k_t': 1e5}}, ('tool_compliance',),
             'missing_physics'),
    _layered('layered_friction+bias', {'shaft_friction': {'c_f': 40.0},
                                       'sensor_bias_drift': {'b0': 0.3, 'b1': 0.002}},
             ('shaft_friction', 'sensor_bias_drift'), 'missing_physics'),
    _layered('layered_delay+relaxation', {'sensor_delay': {'delay': 0.05},
                                          'slow_relaxation': {'K2': 2000.0, 'tau2': 2.0}},
             ('sensor_delay', 'slow_relaxation'), 'missing_physics'),
    _layered('layered_clean', {}, (), 'no_significant_mismatch'),
    _layered('layered_clean_tilted_no_setup', {}, (), 'no_significant_mismatch',
             axis=(0.2, 0.1, -1.0), setup=False),
    _layered('layered_outsider_depth_ripple', {}, (), 'unexplained_mismatch', outsider=True),
)


#: An outside-style probe's motion (``bench/probe_recordings.sh``): holds of
#: 1.5-3 s, retraction at 500 mm/min; once through the four speeds (56 s at 200 Hz).
SHORT_MOTION = {'rate_hz': 200, 'accel': 0.05, 'approach': 0.002, 'repeats': 1, 'insertions': [
    {'speed': f'{v} mm/min', 'depth': '20 mm', 'hold': hold, 'retract_speed': '500 mm/min',
     'pause': 0.5} for v, hold in ((70, 1.5), (150, 2.0), (300, 1.0), (500, 3.0))]}

#: Beyond the bench's set: tissue motion in a short recording, where the baseline takes much
#: of the motion into its stiffness and relaxation (docs/diagnose.md, known limits).
SHORT_CASES = (
    Case('tissue_motion_short', {'tissue_motion': {'A': 2.5e-4, 'f': 0.25}},
         ('tissue_motion',), 'missing_physics', motion=SHORT_MOTION),
)


def ripple(depth, start=0.012, amplitude=15.0, period=1.5e-3):
    """
    Return the outsider: a force ripple periodic in depth past ``start``.

    It is not a library term.
    """
    past = np.maximum(depth - start, 0.0)
    return np.where(past > 0, amplitude * np.sin(2 * np.pi * past / period), 0.0)


def write_case(case, folder, seed):
    """Write ``<folder>/<case>_<seed>.mcap`` and its truth JSON; return the truth dict."""
    from ..bag.writer import BagWriter
    from ..model import Effects, ThreePhaseModel
    from ..model.layered import layered_preset, LayeredModel
    from ..model.presets import sheep_cof_2019
    from ..recording import synthesize
    os.makedirs(folder, exist_ok=True)
    if case.model == 'layered':
        model = LayeredModel(layered_preset(LAYERED_PRESET), Effects(case.effects))
        rec = synthesize(model, case.motion, noise_n=case.noise_n, stiffness_cv=0.03,
                         fracture_cv=0.03, seed=seed, axis=case.axis)
        outsider = ripple(rec.depth, amplitude=0.5)
    else:
        model = ThreePhaseModel(sheep_cof_2019(), Effects(case.effects))
        rec = synthesize(model, case.motion, noise_n=case.noise_n, stiffness_cv=0.03,
                         fracture_cv=0.01, seed=seed, axis=case.axis)
        outsider = ripple(rec.depth)
    force = rec.force
    if case.outsider:
        force = force - outsider[:, None] * rec.axis
    t_ns = np.int64(1_700_000_000_000_000_000) + np.round(rec.t * 1e9).astype(np.int64)
    path = os.path.join(folder, f'{case.name}_{seed}.mcap')
    with BagWriter(path) as bag:
        if case.setup:
            bag.write_setup(rec.frame, rec.entry_point, rec.axis)
        bag.write_pose('/tool/pose', t_ns, rec.position, rec.orientation, rec.frame)
        bag.write_twist('/tool/twist', t_ns, rec.linear, None, rec.frame)
        bag.write_wrench('/tool/wrench', t_ns, force, rec.torque, rec.frame)
    truth = {'case': case.name, 'seed': seed, 'bag': path, 'effects': rec.truth['effects'],
             'expected': list(case.expected), 'verdict': case.verdict,
             'outsider': case.outsider, 'setup': case.setup, 'axis': list(case.axis),
             'model': case.model}
    with open(path[:-5] + '.truth.json', 'w') as fh:
        json.dump(truth, fh, indent=1)
    return truth


def score(truth, doc):
    """Return right/wrong/false-claim flags and parameter errors of a diagnosis."""
    named = [f['effect'] for f in doc['findings'] if f['confidence'] > 0.5]
    expected = truth['expected']
    right = set(expected) <= set(named) and (not expected or named[0] in expected)
    false_claims = [n for n in named if n not in expected]
    errors = {}
    for f in doc['findings']:
        if f['effect'] in truth['effects']:
            for k, v in truth['effects'][f['effect']].items():
                if k in f['parameters'] and v:
                    errors[f'{f["effect"]}.{k}'] = abs(f['parameters'][k] - v) / abs(v)
    return {'right': bool(right and doc['verdict'] == truth['verdict']),
            'verdict_ok': doc['verdict'] == truth['verdict'], 'named': named,
            'false_claims': false_claims, 'param_rel_error': errors}
