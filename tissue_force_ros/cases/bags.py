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
Synthetic insertion recordings with known truth, for tests, benchmarks and examples.

The force law here is a plain stand-in (quadratic stiffness, relaxation while holding, friction
pull while retracting), not the package's physics models: it only has to look like an insertion
so that setup estimation and segmentation can be checked against known values.
"""

import numpy as np

from ..bag.writer import BagWriter


def insertion_profile(n_insertions=1, depth=0.02, speed=0.002, hold_s=2.0, gap_s=1.0,
                      approach=0.004, rate_hz=200.0, axis=(0.0, 0.0, 1.0),
                      entry=(0.01, -0.02, 0.003), k1=100.0, k2=5000.0, friction=0.3,
                      relax=0.4, tau=1.0, noise=0.003, bias=(0.0, 0.0, 0.0), seed=0,
                      t0_ns=1_700_000_000_000_000_000, site_step=(0.0, 0.0, 0.0)):
    """
    Return the truth and the samples of ``n_insertions`` insertions along one axis.

    Each insertion: from depth ``-approach`` in at ``speed`` to ``depth``, hold ``hold_s``,
    back out to ``-approach``, wait ``gap_s``. Force while inserting ``k1 x + k2 x^2``; while
    holding it relaxes by the fraction ``relax`` with time constant ``tau``; while retracting
    in contact ``-friction`` N (the tissue pulls). Insertion k happens at a site moved by
    ``k * site_step`` (the move is made in free space, during the gap before it). All SI.

    :return: dict with ``t_ns`` (n,), ``x``, ``v``, ``F`` (n,), ``position`` (n, 3),
        ``wrench`` (n, 3; the force of the tissue on the tool in the pose frame, ``-F u``
        plus noise and bias), ``axis``, ``entry``, ``phase`` (n,) labels, ``peak_force``,
        ``starts`` (sample index where each insertion's approach begins)
    """
    rng = np.random.default_rng(seed)
    u = np.asarray(axis, dtype=np.float64)
    u = u / np.linalg.norm(u)
    e = np.asarray(entry, dtype=np.float64)
    dt = 1.0 / rate_hz
    t_in = (depth + approach) / speed
    legs = []
    for _ in range(n_insertions):
        legs += [('insert', t_in), ('hold', hold_s), ('retract', t_in), ('gap', gap_s)]
    total = sum(d for _, d in legs)
    t = np.arange(0.0, total, dt)
    x = np.empty_like(t)
    v = np.zeros_like(t)
    F = np.zeros_like(t)
    phase = np.empty(len(t), dtype=object)
    starts = []
    t_leg = 0.0
    for name, dur in legs:
        m = (t >= t_leg) & (t < t_leg + dur)
        s = t[m] - t_leg
        if name == 'insert':
            starts.append(int(np.flatnonzero(m)[0]))
            x[m] = -approach + speed * s
            v[m] = speed
            xm = np.clip(x[m], 0.0, None)
            F[m] = k1 * xm + k2 * xm ** 2
        elif name == 'hold':
            x[m] = depth
            f_end = k1 * depth + k2 * depth ** 2
            F[m] = f_end * (1.0 - relax * (1.0 - np.exp(-s / tau)))
        elif name == 'retract':
            x[m] = depth - speed * s
            v[m] = -speed
            F[m] = np.where(x[m] > 0, -friction, 0.0)
        else:
            x[m] = -approach
        phase[m] = name
        t_leg += dur
    site = np.zeros(len(t))
    for k, start in enumerate(starts):
        site[start:] = k
    position = e + x[:, None] * u + site[:, None] * np.asarray(site_step, dtype=np.float64)
    wrench = -F[:, None] * u + np.asarray(bias) + noise * rng.standard_normal((len(t), 3))
    return {'t_ns': t0_ns + np.rint(t * 1e9).astype(np.int64), 't': t, 'x': x, 'v': v, 'F': F,
            'position': position, 'wrench': wrench, 'axis': u, 'entry': e, 'phase': phase,
            'peak_force': float(F.max()), 'starts': starts}


def rotation_quat(axis, angle):
    """Return the unit quaternion (xyzw) of a rotation by ``angle`` rad about ``axis``."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    return np.concatenate([a * np.sin(angle / 2.0), [np.cos(angle / 2.0)]])


def write_insertion_bag(path, profile, setup=False, wrench_frame='tissue', twist=False,
                        compression='zstd', tool_rotation=None, pose_every=1, chunk_size=None,
                        topics=('/tool/pose', '/tool/twist', '/tool/wrench')):
    """
    Write a profile from :func:`insertion_profile` as a bag.

    :param setup: write the ``tissue_force_setup`` record with the true entry point and axis
    :param wrench_frame: ``'tissue'`` (the pose frame) or a tool frame name; in a tool frame
        the forces are expressed in the tool frame given by ``tool_rotation``
    :param tool_rotation: constant orientation (xyzw) of the tool in the pose frame
    :param pose_every: write the pose at every k-th wrench stamp (a slower pose rate)
    """
    q = np.asarray(tool_rotation if tool_rotation is not None else (0.0, 0.0, 0.0, 1.0),
                   dtype=np.float64)
    kwargs = {'compression': compression}
    if chunk_size:
        kwargs['chunk_size'] = chunk_size
    wrench = profile['wrench']
    if wrench_frame != 'tissue':
        # express the pose-frame vector in the tool frame: rotate by the inverse quaternion
        qi = np.tile(np.concatenate([-q[:3], q[3:]]), (len(wrench), 1))
        qv, w = qi[:, :3], qi[:, 3:4]
        tt = 2.0 * np.cross(qv, wrench)
        wrench = wrench + w * tt + np.cross(qv, tt)
    with BagWriter(path, **kwargs) as bag:
        if setup:
            bag.write_setup('tissue', profile['entry'], profile['axis'])
        sl = slice(None, None, pose_every)
        bag.write_pose(topics[0], profile['t_ns'][sl], profile['position'][sl],
                       np.tile(q, (len(profile['t_ns'][sl]), 1)), 'tissue')
        if twist:
            bag.write_twist(topics[1], profile['t_ns'][sl],
                            profile['v'][sl, None] * profile['axis'], None, 'tissue')
        bag.write_wrench(topics[2], profile['t_ns'], wrench, None, wrench_frame)
    return path
