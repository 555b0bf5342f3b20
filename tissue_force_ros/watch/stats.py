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
Running residual statistics of the live watcher: O(1) per sample, closed-form tests.

A region's residual ``r = F_measured - F_model`` (N) is held as running sums (:class:`Sums`)
from which the tests below are closed forms. The noise reference is the sensor's own noise out
of contact (:class:`NoiseMeter`): within each free visit the mean is removed (a tare offset is
a bias, not noise), as :func:`..diagnose.regions._noise_reference` does offline.

Tests (:func:`excess_test`): the residual left after a least-squares fit of the *specimen
terms* (a scale of the model force ``F``, and while cutting the front offset and the
off-cruise front force, see :data:`TERMS`)
has the excess variance ``e = RSS / ((n - p) sigma^2) - 1`` in units of the noise variance;
under white noise of level ``sigma`` its standard error is ``sqrt(2 / n_eff)`` (``n_eff`` the
effective sample size of the noise's lag-1 autocorrelation), widened by the noise estimate's
own standard error (as :func:`..diagnose.regions.excess_over_free` does). ``size =
sqrt(max(e, 0))`` is the residual's RMS beyond the noise, in noise units.
"""

from dataclasses import dataclass
import math

import numpy as np

#: the specimen terms a region's test fits before it judges the residual (SPEC section 4: each
#: trial its own stiffness scale, fracture depth and force, cutting law and floor scaled with
#: it: variability, not an effect). Out of contact none (the model force is 0 there; what is
#: left is the sensor's); in deformation ``'F'``, a scale of the model force (the specimen's
#: stiffness). While cutting: ``'F'`` (the specimen's scale of the front force and its floor),
#: ``'1'`` the *front offset* (a specimen that ruptured at its own depth and force cuts offset
#: by ``G' - G - a(v) dx_f``; the front holds it while the tool stops, and it releases with the
#: elastic unloading behind the front: the column is the front fraction ``w = F / F_front``,
#: 1 at the front, 0 once the tissue lets go), and ``'q'``, the part of the front force the
#: cutting law added at speeds off the insertion's cruise (the deceleration into a stop: the
#: viscous part of ``a(v)`` changes with the speed and vanishes at 0, and a specimen's own
#: law, like the node's sampling of it, need not follow the model's there; held through the
#: stop, released with ``w`` on the retraction). At the rupture also the model's slope along
#: the path ``'g'`` (a rupture point a little deeper or shallower)
TERMS = {'free': (), 'deformation': ('F',), 'rupture': ('F', 'g', '1'),
         'cutting': ('F', '1', 'q')}
#: an advance of the front slower than this fraction of the episode's fastest adds to ``'q'``
OFF_CRUISE = 0.97


class Sums:
    """
    Running sums of one region's samples: residual, model force and slope, depth, speed, accel.

    Attributes
    ----------
    n : samples added
    r, rr : sum of r (N), of r^2 (N^2)
    f, ff, fr : sums of the model force F (N), F^2, F r
    g, gg, gr, fg : sums of the model's slope along the path g = dF/dx (N/m), g^2, g r, F g
    h, hf, hg, hr : sums of w^2, w F, w g, w r; w the front fraction (the ``'1'`` column: by
        default 1 where the model force is positive, 0 elsewhere)
    q, qq, qf, qg, qh, qr : sums of the off-cruise front force q (N, the ``'q'`` column), q^2,
        q F, q g, q w, q r
    x, xx, xr : depth x (m), x^2, x r
    v, vv, vr : speed v (m/s), v^2, v r
    a, aa, ar : acceleration a (m/s^2), a^2, a r
    t0, t1 : first and last stamp, ns
    x0, x1 : smallest and largest depth, m

    """

    __slots__ = ('n', 'r', 'rr', 'f', 'ff', 'fr', 'g', 'gg', 'gr', 'fg', 'h', 'hf', 'hg', 'hr',
                 'q', 'qq', 'qf', 'qg', 'qh', 'qr', 'x', 'xx', 'xr', 'v', 'vv', 'vr', 'a', 'aa',
                 'ar', 't0', 't1', 'x0', 'x1')

    def __init__(self) -> None:
        self.clear()

    def clear(self) -> None:
        """Forget every sample."""
        self.n = 0
        self.r = self.rr = self.f = self.ff = self.fr = 0.0
        self.g = self.gg = self.gr = self.fg = 0.0
        self.h = self.hf = self.hg = self.hr = 0.0
        self.q = self.qq = self.qf = self.qg = self.qh = self.qr = 0.0
        self.x = self.xx = self.xr = self.v = self.vv = self.vr = 0.0
        self.a = self.aa = self.ar = 0.0
        self.t0 = self.t1 = 0
        self.x0, self.x1 = math.inf, -math.inf

    def add(self, t_ns: int, r: float, f: float, x: float, v: float, a: float,
            g: float = 0.0, w: float = None, q: float = 0.0) -> None:
        """
        Add one sample: stamp ns, residual N, force N, depth m, m/s, m/s^2, dF/dx N/m.

        ``w``: the front fraction (default 1 where ``f > 0``, else 0); ``q``: the off-cruise
        front force, N (:data:`TERMS`).
        """
        if not self.n:
            self.t0 = t_ns
        self.n += 1
        self.t1 = t_ns
        self.r += r
        self.rr += r * r
        self.f += f
        self.ff += f * f
        self.fr += f * r
        self.g += g
        self.gg += g * g
        self.gr += g * r
        self.fg += f * g
        if w is None:
            w = 1.0 if f > 0.0 else 0.0
        if w != 0.0:
            self.h += w * w
            self.hf += w * f
            self.hg += w * g
            self.hr += w * r
        if q != 0.0:
            self.q += q
            self.qq += q * q
            self.qf += q * f
            self.qg += q * g
            self.qh += q * w
            self.qr += q * r
        self.x += x
        self.xx += x * x
        self.xr += x * r
        self.v += v
        self.vv += v * v
        self.vr += v * r
        self.a += a
        self.aa += a * a
        self.ar += a * r
        if x < self.x0:
            self.x0 = x
        if x > self.x1:
            self.x1 = x

    @classmethod
    def of(cls, t_ns, r, f, x, v, a, g=None, w=None, q=None) -> 'Sums':
        """Return the sums of arrays of samples (the same as adding them one by one)."""
        s = cls()
        g = np.zeros(len(r)) if g is None else g
        f = np.asarray(f, dtype=float)
        w = (f > 0.0).astype(float) if w is None else w
        q = np.zeros(len(r)) if q is None else q
        for row in zip(np.asarray(t_ns).tolist(), *(np.asarray(c, dtype=float).tolist()
                                                    for c in (r, f, x, v, a, g, w, q))):
            s.add(*row)
        return s

    def mean(self) -> float:
        """Return the mean residual, N (0 without samples)."""
        return self.r / self.n if self.n else 0.0

    def corr(self, which: str) -> float:
        """Return the correlation of the residual with ``'x'``, ``'v'``, ``'a'`` or ``'f'``."""
        n = self.n
        if n < 3:
            return 0.0
        s, ss, sr = {'x': (self.x, self.xx, self.xr), 'v': (self.v, self.vv, self.vr),
                     'a': (self.a, self.aa, self.ar), 'f': (self.f, self.ff, self.fr)}[which]
        cov = sr - s * self.r / n
        var_s = ss - s * s / n
        var_r = self.rr - self.r * self.r / n
        if var_s <= 1e-300 or var_r <= 1e-300:
            return 0.0
        return float(max(-1.0, min(1.0, cov / math.sqrt(var_s * var_r))))

    def slope_over_depth(self) -> float:
        """Return the least-squares slope of the residual over depth, N/m (0: no spread)."""
        n = self.n
        var = self.xx - self.x * self.x / n if n else 0.0
        if n < 3 or var <= 1e-18 * max(self.xx, 1e-300):
            return 0.0
        return (self.xr - self.x * self.r / n) / var


def _solve(a: list, b: list) -> list:
    """
    Solve the small symmetric system ``a x = b`` by elimination; return ``x``.

    A column that is (nearly) a combination of the ones before it (relative pivot below
    1e-9 of its own diagonal) gets the coefficient 0: collinear specimen terms (a constant
    slope along the path beside the constant) do not make the fit fail.
    """
    n = len(b)
    m = [list(row) + [rhs] for row, rhs in zip(a, b)]
    diag = [abs(a[i][i]) for i in range(n)]
    used = []
    for c in range(n):
        if abs(m[c][c]) <= 1e-9 * diag[c] or diag[c] == 0.0:
            continue
        used.append(c)
        for i in range(n):
            if i != c and m[i][c] != 0.0:
                q = m[i][c] / m[c][c]
                for j in range(c, n + 1):
                    m[i][j] -= q * m[c][j]
    x = [0.0] * n
    for c in used:
        x[c] = m[c][n] / m[c][c]
    return x


def specimen_fit(s: Sums, terms: tuple) -> tuple:
    """
    Return ``(coefficients, rss)``: the least-squares fit of the residual on ``terms``.

    :param s: the region's sums
    :param terms: a subset of ``('F', 'g', '1', 'q')``: the model force (its coefficient is
        the specimen's scale minus 1), the model's slope along the path ``dF/dx`` (its
        coefficient is minus a shift of the specimen's rupture point, m), the front offset (N:
        the column is the front fraction ``w``, 1 at the front, holds included, falling to 0 as
        the force releases behind it) and the off-cruise front force ``q`` (its coefficient is
        the specimen's relative change of the cutting law off the cruise speed)
    :return: ``({'F': scale - 1, 'g': -shift m, '1': offset N, 'q': change}, residual sum of
        squares N^2)``; a term whose column is zero (a model force of 0) is left out
    """
    if s.n == 0:
        return {}, 0.0
    cols = [t for t in terms if not (t == 'F' and s.ff <= 1e-300)
            and not (t == 'g' and s.gg <= 1e-300) and not (t == '1' and s.h <= 0.0)
            and not (t == 'q' and s.qq <= 1e-300)]
    if not cols:
        return {}, max(s.rr, 0.0)
    cross = {('F', 'F'): s.ff, ('F', 'g'): s.fg, ('F', '1'): s.hf, ('g', 'g'): s.gg,
             ('g', '1'): s.hg, ('1', '1'): s.h, ('F', 'q'): s.qf, ('g', 'q'): s.qg,
             ('1', 'q'): s.qh, ('q', 'q'): s.qq}
    rhs_of = {'F': s.fr, 'g': s.gr, '1': s.hr, 'q': s.qr}
    gram = [[cross.get((a, b), cross.get((b, a))) for b in cols] for a in cols]
    rhs = [rhs_of[c] for c in cols]
    beta = _solve(gram, rhs)
    if not all(math.isfinite(b) for b in beta):
        return {}, max(s.rr, 0.0)
    rss = s.rr - sum(b * y for b, y in zip(beta, rhs))
    return dict(zip(cols, beta)), max(rss, 0.0)


@dataclass
class Test:
    """
    One test of a region's residual against the noise.

    Attributes
    ----------
    excess : variance beyond the noise's, in units of sigma^2 (0: the noise alone)
    z : excess over its standard error
    size : RMS of the residual beyond the noise, noise units, ``sqrt(max(excess, 0))``
    bias_z : the mean residual over its standard error (tested out of contact only)
    coefficients : the specimen terms fitted (``'F'``: scale - 1, ``'1'``: offset, N,
        ``'q'``: the relative change off the cruise)

    """

    excess: float
    z: float
    size: float
    bias_z: float
    coefficients: dict

    def significant(self, z_threshold: float, min_size: float, bias: bool = False) -> bool:
        """Return whether the excess (or, with ``bias``, the mean) is significant and large."""
        if self.z > z_threshold and self.size > min_size:
            return True
        return bias and abs(self.bias_z) > z_threshold and self.size > min_size


def excess_test(s: Sums, sigma: float, terms: tuple = (), n_eff_factor: float = 1.0,
                sigma_rel_var: float = 0.0) -> Test:
    """
    Test a region's residual against white noise of level ``sigma`` after ``terms``.

    :param s: the region's sums
    :param sigma: noise standard deviation, N (> 0)
    :param terms: the specimen terms fitted first (:data:`TERMS`)
    :param n_eff_factor: effective samples per sample of the noise, ``(1 - rho) / (1 + rho)``
    :param sigma_rel_var: variance of the relative error of ``sigma^2`` (``2 / n_eff`` of the
        samples it was measured on; 0 for a noise level given as a parameter)
    :return: the :class:`Test`; ``size`` is ``|mean| / sigma`` when that is larger (no
        terms: a bias is a residual beyond the noise)
    """
    coefs, rss = specimen_fit(s, terms)
    dof = s.n - len(coefs)
    if dof < 2 or sigma <= 0.0:
        return Test(0.0, 0.0, 0.0, 0.0, coefs)
    var = sigma * sigma
    excess = rss / (dof * var) - 1.0
    se = math.sqrt(2.0 / (dof * n_eff_factor) + (1.0 + max(excess, 0.0)) ** 2 * sigma_rel_var)
    bias_z = 0.0
    if not coefs:
        se_mean = sigma / math.sqrt(max(s.n * n_eff_factor, 1.0))
        bias_z = s.mean() / se_mean * (1.0 / math.sqrt(1.0 + sigma_rel_var / 4.0))
    return Test(excess, excess / se, math.sqrt(max(excess, 0.0)), bias_z, coefs)


class NoiseMeter:
    """
    The sensor's noise measured out of contact: pooled within-visit variance, lag-1 correlation.

    Each free visit's mean is removed (a tare offset or a slow drift is a bias, not noise).

    Attributes
    ----------
    n : samples measured (all visits)
    dof : degrees of freedom of the pooled variance, ``n`` minus one per visit

    """

    def __init__(self) -> None:
        self.n = 0
        self.dof = 0
        self._ss = 0.0          # pooled sum of squares about each visit's mean
        self._lag = 0.0         # pooled lag-1 products about the visit means (approx.)
        self._pairs = 0
        self._visit = None      # [n, sum, sum sq, sum lag, sum prev, sum next, last]

    def add(self, r: float) -> None:
        """Add one free sample's residual, N."""
        v = self._visit
        if v is None:
            self._visit = [1, r, r * r, 0.0, 0.0, 0.0, r]
            return
        v[0] += 1
        v[1] += r
        v[2] += r * r
        v[3] += r * v[6]
        v[4] += v[6]
        v[5] += r
        v[6] = r

    def end_visit(self) -> None:
        """Close the current free visit (the tip entered the tissue, or the site was reset)."""
        v, self._visit = self._visit, None
        if v is None or v[0] < 2:
            return
        n, s, ss, lag, sp, sn = v[:6]
        self.n += n
        self.dof += n - 1
        self._ss += ss - s * s / n
        m = n - 1
        self._lag += lag - sp * sn / m
        self._pairs += m

    def _pooled(self) -> tuple:
        """Return ``(dof, ss, lag, pairs)`` including the open visit."""
        dof, ss, lag, pairs = self.dof, self._ss, self._lag, self._pairs
        v = self._visit
        if v is not None and v[0] >= 2:
            n, s, s2, lg, sp, sn = v[:6]
            dof += n - 1
            ss += s2 - s * s / n
            lag += lg - sp * sn / (n - 1)
            pairs += n - 1
        return dof, ss, lag, pairs

    def samples(self) -> int:
        """Return the samples measured, the open visit included."""
        v = self._visit
        return self.n + (v[0] if v is not None else 0)

    def sigma(self) -> float:
        """Return the noise standard deviation, N (nan before two samples of a visit)."""
        dof, ss = self._pooled()[:2]
        return math.sqrt(max(ss, 0.0) / dof) if dof > 0 else math.nan

    def rho(self) -> float:
        """Return the lag-1 autocorrelation of the noise, clipped to [0, 0.95]."""
        dof, ss, lag, pairs = self._pooled()
        if dof <= 0 or pairs <= 0 or ss <= 0:
            return 0.0
        return float(min(0.95, max(0.0, (lag / pairs) / (ss / dof))))

    def n_eff_factor(self) -> float:
        """Return ``(1 - rho) / (1 + rho)``: effective samples per sample."""
        rho = self.rho()
        return (1.0 - rho) / (1.0 + rho)

    def rel_var(self) -> float:
        """Return the variance of the relative error of ``sigma^2``, ``2 / n_eff``."""
        dof = self._pooled()[0]
        return 2.0 / max(dof * self.n_eff_factor(), 1.0)


def period_of(y: np.ndarray, coord: np.ndarray):
    """
    Return the dominant period of ``y(coord)`` when one spectral line stands out, else None.

    The diagnosis' own test (:func:`..diagnose.regions._periodicity`: at least three cycles in
    the span, one line 12 times the median power and 30 % of the total).
    """
    from ..diagnose.regions import _periodicity
    try:
        return _periodicity(np.asarray(y, dtype=float), np.asarray(coord, dtype=float))
    except (ValueError, FloatingPointError, np.linalg.LinAlgError):
        return None
