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
Synthesise the recording a rig would make of simulated insertions (no ROS, no files).

``synthesize(model, motion_spec, ...)`` runs the model over a motion (each insertion at a
fresh site, time counted from the first sample of the recording), adds specimen variability
(per-insertion stiffness and fracture-depth scales) and sensor noise, and returns the pose,
twist and wrench arrays plus the truth. ``simulate`` (the CLI) writes them to an MCAP bag.
"""

from dataclasses import dataclass, field

import numpy as np

from .model.effects import effect_object
from .model.motion import build_motion


@dataclass
class Recording:
    """Arrays of one simulated recording, SI, in the pose frame."""

    t: np.ndarray             # s from the first sample
    position: np.ndarray      # (n, 3) m, tool tip
    orientation: np.ndarray   # (n, 4) quaternion x, y, z, w (tool z axis along the insertion)
    linear: np.ndarray        # (n, 3) m/s
    force: np.ndarray         # (n, 3) N, force of the tissue on the tool (= -F u)
    torque: np.ndarray        # (n, 3) N*m
    depth: np.ndarray         # m (truth)
    speed: np.ndarray         # m/s (truth)
    axial_force: np.ndarray   # N, measured axial force (truth + noise)
    insertion: np.ndarray     # insertion index of each sample
    label: np.ndarray         # motion label codes (model.motion.LABELS)
    entry_point: np.ndarray   # m
    axis: np.ndarray          # unit vector
    frame: str = 'tissue'
    truth: dict = field(default_factory=dict)

    def trials(self, bag='sim'):
        """Return one trial record per insertion: bag, index, t, x, v, f (the fitter's data)."""
        from types import SimpleNamespace
        out = []
        for k in range(int(self.insertion.max()) + 1 if self.insertion.size else 0):
            m = self.insertion == k
            out.append(SimpleNamespace(bag=bag, index=k, t=self.t[m], x=self.depth[m],
                                       v=self.speed[m], f=self.axial_force[m]))
        return out


def _perpendicular(u):
    a = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e = a - np.dot(a, u) * u
    return e / np.linalg.norm(e)


def _quat_z_to(u):
    """Quaternion (x, y, z, w) rotating the z axis onto unit vector u."""
    z = np.array([0.0, 0.0, 1.0])
    c = float(np.dot(z, u))
    if c < -0.999999:
        return np.array([1.0, 0.0, 0.0, 0.0])
    axis = np.cross(z, u)
    q = np.array([axis[0], axis[1], axis[2], 1.0 + c])
    return q / np.linalg.norm(q)


def synthesize(model, motion_spec, noise_n=0.0, stiffness_cv=0.0, fracture_cv=0.0, seed=0,
               axis=(0.0, 0.0, -1.0), entry_point=(0.0, 0.0, 0.0), spacing=0.005,
               phi_random=True, frame='tissue'):
    """
    Simulate a recording of ``model`` driven by ``motion_spec``.

    :param noise_n: standard deviation of white force noise, N (each axis)
    :param stiffness_cv: coefficient of variation of the per-insertion force scale
    :param fracture_cv: coefficient of variation of the per-insertion fracture-depth scale
    :param axis: insertion direction in the pose frame (normalised here)
    :param spacing: lateral distance between insertion sites, m
    :param phi_random: draw the per-recording phases (the tissue motion's) of this recording at
        random
    :return: a :class:`Recording`
    """
    rng = np.random.default_rng(seed)
    motion = build_motion(motion_spec)
    u = np.asarray(axis, dtype=float)
    u = u / np.linalg.norm(u)
    entry = np.asarray(entry_point, dtype=float)
    effects = model.effects.copy()
    for name in list(effects) if phi_random else ():   # each phase drawn for this recording
        for q in effect_object(name).params:
            if q.per_recording and q.period:
                effects.add(name, **{q.name: float(rng.uniform(q.lower, q.upper))})
    n_ins = motion.n_insertions
    s_scale = np.exp(rng.normal(0.0, stiffness_cv, n_ins)) if stiffness_cv else np.ones(n_ins)
    x_scale = np.exp(rng.normal(0.0, fracture_cv, n_ins)) if fracture_cv else np.ones(n_ins)
    f_axial = np.zeros_like(motion.t)
    cls = type(model)
    for k in range(n_ins):
        m = motion.insertion == k
        site = cls(model.params.scaled(s_scale[k], x_scale[k]), effects)
        sim = site.simulate(motion.t[m], motion.x[m], motion.v[m])
        f_axial[m] = sim.force
    if noise_n:
        noise = rng.normal(0.0, noise_n, (motion.t.size, 3))
    else:
        noise = np.zeros((motion.t.size, 3))
    e = _perpendicular(u)
    position = entry + motion.x[:, None] * u + (motion.insertion * spacing)[:, None] * e
    force = -f_axial[:, None] * u + noise
    measured_axial = -force @ u
    q = _quat_z_to(u)
    truth = {'model': model.name, 'params': model.params.to_dict(),
             'effects': effects.to_dict(), 'stiffness_scale': s_scale.tolist(),
             'fracture_scale': x_scale.tolist(), 'noise_n': noise_n}
    return Recording(motion.t, position, np.tile(q, (motion.t.size, 1)),
                     motion.v[:, None] * u, force, np.zeros_like(force), motion.x, motion.v,
                     measured_axial, motion.insertion, motion.label, entry, u, frame, truth)
