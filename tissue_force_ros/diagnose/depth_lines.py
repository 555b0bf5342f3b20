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
A structure fixed in the tissue: one spectral line of the residual over depth, in every insertion.

The region tests (:mod:`.regions`) compare a residual's bias and variance with the noise; a
ripple of a quarter of the noise adds 3 % to the variance and passes them, though over 10^5
samples it is a line hundreds of times the noise's spectral level. Here the residual of every
insertion's loading and cutting (each insertion's own quadratic in depth removed: a smooth
misfit is not a line) is summed into depth bins and Fourier transformed, so the insertions at
one depth add (Schuster's periodogram against the sensor noise ``sigma``: for white noise each
ordinate is exponential with mean 1).

A line is reported when

- it stands out over the frequencies searched: its power over the larger of the white level
  and its neighbours' median (``/ ln 2``: a coloured residual raises the level, not a line)
  exceeds ``ln(M / ALPHA)`` for ``M`` frequencies, a false alarm of :data:`ALPHA`;
- it is a property of depth, not of one insertion nor of time: insertions at two speeds or more
  carry it in phase (a time-periodic motion maps to a different depth period at each speed,
  and one insertion's own structure is in one insertion), the coherent sum holding at least
  :data:`COHERENCE` of the insertions' powers added;
- its period repeats :data:`MIN_CYCLES` times within the median insertion and spans
  :data:`SAMPLES_PER_CYCLE` depth steps.

No effect of SPEC section 4 is periodic in depth, so a line left in the final residual is
reported as unexplained (with its period and amplitude), never named.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Optional, Sequence

import numpy as np

#: false-alarm probability of a line over all the frequencies searched
ALPHA = 1e-6
#: periods a line must repeat within the median insertion's depth span
MIN_CYCLES = 3.0
#: depth steps (the median between moving samples) a period must span
SAMPLES_PER_CYCLE = 8.0
#: ordinates either side whose median is a line's local level
NEIGHBOURS = 16
#: the coherent sum's power over the insertions' powers added: 1 for phases at random
COHERENCE = 1.5
#: an insertion carries the line when its own power at it exceeds this (p = 0.05 each)
CARRIES = 3.0
#: the regions whose residual is searched
REGIONS = ('deformation', 'cutting')


@dataclass(frozen=True)
class DepthLine:
    """
    A line of the residual over depth (see the module docstring).

    Attributes
    ----------
    period_m : float
        Its period in depth, m.
    amplitude_n : float
        Its amplitude (half the peak-to-peak), N.
    power : float
        Its periodogram ordinate over the noise's (white noise: 1).
    threshold : float
        The ordinate it had to exceed (``ln(M / ALPHA)``, M frequencies).
    insertions : int
        Insertions that carry it in phase.
    speeds : int
        Distinct insertion speeds among them.
    depth_m : tuple of float
        The depth range searched, m.

    """

    period_m: float
    amplitude_n: float
    power: float
    threshold: float
    insertions: int
    speeds: int
    depth_m: tuple

    def describe(self, sigma: float) -> str:
        """
        Return one sentence: period, amplitude against the noise ``sigma`` (N), extent.

        Parameters
        ----------
        sigma : float
            The noise SD the amplitude is set against, N.

        Returns
        -------
        str
            The period (mm), amplitude (N and noise SDs), power against the noise's spectral
            level and its threshold, and the insertions and speeds it is in phase in.

        """
        return (f"periodic in depth in every speed's loading and cutting: a line at period "
                f'{self.period_m * 1e3:.3g} mm, amplitude {self.amplitude_n:.3g} N '
                f'({self.amplitude_n / sigma:.2f} noise SDs), {self.power:.0f} times the '
                f"noise's spectral level (threshold {self.threshold:.0f}), in phase in "
                f'{self.insertions} insertions at {self.speeds} speeds: a structure fixed in '
                'the tissue, which no effect of the library has')


def _parts(trials, sims, labels):
    """Return ``(depth, residual, speed)`` of each insertion's searched samples (>= 64)."""
    out = []
    for tr, sim, lab in zip(trials, sims, labels):
        m = np.isin(lab, REGIONS)
        if m.sum() < 64:
            continue
        x = np.asarray(tr.x, dtype=float)[m]
        r = (np.asarray(tr.f, dtype=float) - sim.force)[m]
        u = (x - x.mean()) / max(float(np.ptp(x)), 1e-12)
        r = r - np.polyval(np.polyfit(u, r, 2), u)     # a smooth misfit is not a line
        out.append((x, r, float(np.median(np.abs(np.asarray(tr.v, dtype=float)[m])))))
    return out


def _local_level(power: np.ndarray, k: int) -> float:
    """Return the median of the ordinates around ``k`` (its two neighbours left out)."""
    lo, hi = max(0, k - NEIGHBOURS), min(power.size, k + NEIGHBOURS + 1)
    near = np.concatenate([power[lo:max(lo, k - 1)], power[min(hi, k + 2):hi]])
    return float(np.median(near)) if near.size else 0.0


def depth_line(trials: Sequence, sims: Sequence, labels: Sequence,
               sigma: float) -> Optional[DepthLine]:
    """
    Return the residual's :class:`DepthLine` when one passes every test, else None.

    Parameters
    ----------
    trials : sequence of Trial
        The insertions (``t``, ``x``, ``v``, ``f``: s, m, m/s, N).
    sims : sequence of Simulation
        The fitted model's simulation of each trial.
    labels : sequence of numpy.ndarray
        Each trial's region labels (:func:`.regions.label_samples`).
    sigma : float
        The sensor noise, N.

    Returns
    -------
    DepthLine or None
        The line, or None when none stands out, is carried in phase at two speeds or more,
        or fits the insertions (see the module docstring).

    """
    parts = _parts(trials, sims, labels)
    if len(parts) < 2 or not sigma > 0:
        return None
    steps = np.concatenate([np.abs(np.diff(x)) for x, _, _ in parts])
    steps = steps[steps > 0]
    if steps.size == 0:
        return None
    shortest = SAMPLES_PER_CYCLE * float(np.median(steps))
    longest = float(np.median([np.ptp(x) for x, _, _ in parts])) / MIN_CYCLES
    lo = min(float(x.min()) for x, _, _ in parts)
    span = max(float(x.max()) for x, _, _ in parts) - lo
    if not shortest < longest or span <= 0:
        return None
    n_bins = int(min(2 ** 16, 2 ** math.ceil(math.log2(max(64.0, 4.0 * span / shortest)))))
    width = span / (n_bins - 1)
    spectra = []
    for x, r, _ in parts:
        idx = np.minimum(((x - lo) / width + 0.5).astype(int), n_bins - 1)
        spectra.append(np.fft.rfft(np.bincount(idx, weights=r, minlength=n_bins)))
    spectra = np.array(spectra)
    n = sum(r.size for _, r, _ in parts)
    power = np.abs(spectra.sum(axis=0)) ** 2 / (sigma ** 2 * n)
    freq = np.fft.rfftfreq(n_bins, width)
    with np.errstate(divide='ignore'):
        period = np.where(freq > 0, 1.0 / freq, math.inf)
    ok = np.flatnonzero((period >= shortest) & (period <= longest))
    if ok.size == 0:
        return None
    threshold = math.log(ok.size / ALPHA)
    level = np.array([max(1.0, _local_level(power, k) / math.log(2.0)) for k in ok])
    best = int(np.argmax(power[ok] / level))
    k = int(ok[best])
    if power[k] / level[best] <= threshold:
        return None
    own = np.abs(spectra[:, k]) ** 2 / (sigma ** 2 * np.array([r.size for _, r, _ in parts]))
    if power[k] * n < COHERENCE * float(np.sum(own * [r.size for _, r, _ in parts])):
        return None
    total = spectra[:, k].sum()
    aligned = np.real(spectra[:, k] * np.conj(total)) > 0
    carriers = [i for i in range(len(parts)) if own[i] > CARRIES and aligned[i]]
    speeds = len({round(math.log(max(parts[i][2], 1e-12)), 1) for i in carriers})
    if speeds < 2:
        return None
    return DepthLine(float(period[k]), float(2.0 * abs(total) / n), float(power[k]),
                     float(threshold), len(carriers), speeds, (lo, lo + span))
