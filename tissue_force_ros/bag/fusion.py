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
The depth the tissue sees, from a noisy pose and a recorded twist (a complementary filter).

A tracker or encoder pose carries noise of a micrometre or so. The tissue does not see it, but
the model does where the force is steep in depth: behind the cutting front the force falls by
``F_c / delta_back`` (600 N/mm for 300 N over 0.5 mm), so 1 um of pose noise is 0.6 N, and the
running maximum of a noisy pose (the front) runs ahead of the tool during a hold. When the
twist is recorded and agrees with the pose, the depth is fused from both: the twist gives the
motion between samples, the pose the position over ``FUSION_S``,

    x_hat[n] = a (x_hat[n-1] + dx_twist[n]) + (1 - a) x[n],    a = T / (T + dt),

which leaves the pose noise times about ``sqrt(dt / 2T)`` and follows the motion without lag.
A twist derived from the pose carries the pose's own noise (the fused depth is then a light
smoothing of the pose); a twist that disagrees with the pose (another frame, a scale error, a
lag) is not used.
"""

from __future__ import annotations

from numba import njit
import numpy as np
from numpy.typing import ArrayLike


@njit(cache=True, nogil=True)
def _first_order(drive: np.ndarray, a: float) -> np.ndarray:
    """
    Return ``y[i] = drive[i] + a y[i-1]`` (``y[0] = drive[0]``).

    ``scipy.signal.lfilter([1], [1, -a], drive)`` to the bit (the same sum in the same order),
    without importing ``scipy.signal`` (0.6 s of every command that reads a bag).
    """
    y = np.empty_like(drive)
    acc = 0.0
    for i in range(drive.size):
        acc = drive[i] + a * acc
        y[i] = acc
    return y


#: s, the time constant over which the pose sets the fused depth
FUSION_S = 0.5
#: m, pose noise below this is left as it is: 0.1 um moves a 300 N front with a 0.5 mm
#: delta_back by 0.06 N, under any force sensor's noise (and rounds a simulated trajectory)
RESOLUTION_M = 1e-7


def position_noise(x: ArrayLike) -> float:
    """
    Return the robust noise of a sampled position ``x`` (m) from its second differences.

    Parameters
    ----------
    x : array_like
        Sampled position, m.

    Returns
    -------
    float
        The noise's standard deviation, m (0 for fewer than 8 samples).

    """
    x = np.asarray(x, dtype=float)
    if x.size < 8:
        return 0.0
    d2 = np.diff(x, 2)
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / np.sqrt(6.0))


def fused_depth(t: ArrayLike, x: ArrayLike, v: ArrayLike,
                time_constant: float = FUSION_S) -> tuple[np.ndarray, str]:
    """
    Return ``(x_hat, note)``.

    The depth fused from the pose ``x`` (m) and the twist ``v`` (m/s) at times ``t`` (s), and a
    sentence on what was done (``x`` returned unchanged when the pose is noise-free, the sampling
    uneven or the twist disagrees with the pose).

    Parameters
    ----------
    t : array_like
        Sample times, s.
    x : array_like
        Depth from the pose, m.
    v : array_like
        Speed from the twist, m/s.
    time_constant : float, default FUSION_S
        Time constant of the fusion, s.

    Returns
    -------
    x_hat : numpy.ndarray
        The fused depth, m.
    note : str
        What was done.

    """
    t, x, v = (np.asarray(a, dtype=float) for a in (t, x, v))
    sigma = position_noise(x)
    if sigma < RESOLUTION_M or x.size < 16:
        return x, 'pose used as recorded (no position noise)'
    dt = np.diff(t)
    step = float(np.median(dt))
    if not step > 0 or np.max(np.abs(dt - step)) > 0.5 * step:
        return x, 'pose used as recorded (uneven sampling)'
    dx_twist = np.concatenate([[0.0], 0.5 * (v[1:] + v[:-1]) * dt])
    # the twist must carry the pose's motion: over the filter's window their displacements
    # agree within the pose noise (a wrong frame, scale or lag shows as a growing difference)
    n = max(2, int(round(time_constant / step)))
    if x.size > 2 * n:
        moved = x[n:] - x[:-n]
        integrated = np.cumsum(dx_twist)
        twisted = integrated[n:] - integrated[:-n]
        gap = float(np.sqrt(np.mean((moved - twisted) ** 2)))
        if gap > 3.0 * np.sqrt(2.0) * sigma:
            return x, (f'pose used as recorded: the twist disagrees with it by {gap * 1e6:.3g} '
                       f'um over {time_constant} s (pose noise {sigma * 1e6:.3g} um)')
    a = time_constant / (time_constant + step)
    drive = a * dx_twist + (1.0 - a) * x
    drive[0] = x[0]
    x_hat = _first_order(np.ascontiguousarray(drive, dtype=float), float(a))
    return x_hat, (f'depth fused from pose and twist (pose noise {sigma * 1e6:.3g} um, '
                   f'time constant {time_constant} s)')


__all__ = ['FUSION_S', 'fused_depth', 'position_noise']
