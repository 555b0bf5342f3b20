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
The fit-problem core that both joint refinements (three-phase and layered) share.

A joint refinement estimates one dimensionless vector ``theta``. This module holds what does
not depend on the model: the statistics at the solution (:func:`uncertainty`: covariance from
the Jacobian, standard errors, correlations; :func:`bic_of`), in the manner of lmfit's
``Minimizer`` tail. The model's residual, its parameter blocks and their bounds stay with
each fitter.
"""

from dataclasses import dataclass
import math
from typing import Optional, Sequence

import numpy as np
from scipy.sparse import diags, issparse

#: ``rcond`` of the pseudo-inverse of the scaled ``J^T J``
PINV_RCOND = 1e-12
#: correlations below this size are not reported
MIN_CORREL = 0.1


@dataclass
class Uncertainty:
    """
    Covariance of ``theta`` at a solution.

    Attributes
    ----------
    cov : covariance matrix of ``theta`` (its units squared)
    sd : standard deviation of each element of ``theta`` (``sqrt(diag(cov))``, at least 0)
    redchi : reduced chi-square of the residual, N^2

    """

    cov: np.ndarray
    sd: np.ndarray
    redchi: float


def sum_of_squares(resid: np.ndarray) -> float:
    """Return ``resid @ resid`` (the residual in N: N^2)."""
    return float(resid @ resid)


def reduced_chi_square(resid: np.ndarray, nvary: int) -> float:
    """Return the sum of squares of ``resid`` over ``ndata - nvary`` (at least 1), N^2."""
    return sum_of_squares(resid) / max(resid.size - nvary, 1)


def bic_of(resid: np.ndarray, nvary: int) -> float:
    """Return the Bayesian information criterion of ``resid`` (N) with ``nvary`` parameters."""
    ndata = resid.size
    return ndata * math.log(max(sum_of_squares(resid) / ndata, 1e-300)) + nvary * math.log(ndata)


def covariance(jac, redchi: float, sigma: float) -> tuple:
    """
    Return ``(cov, sd)`` of ``theta`` from the Jacobian ``jac`` of the residual over ``sigma``.

    ``cov = pinv(J^T J) * redchi / sigma^2``, the columns scaled to unit norm before the
    inverse; ``jac`` is a dense array or a sparse matrix (its norms and product taken sparse).
    :raises numpy.linalg.LinAlgError: when the pseudo-inverse does not converge
    """
    if issparse(jac):
        d = np.sqrt(np.asarray(jac.multiply(jac).sum(axis=0)).ravel())
        d[d == 0] = 1.0
        jn = jac @ diags(1.0 / d)
        jtj = (jn.T @ jn).toarray()
    else:
        d = np.linalg.norm(jac, axis=0)
        d[d == 0] = 1.0
        jn = jac / d
        jtj = jn.T @ jn
    cov = np.linalg.pinv(jtj, rcond=PINV_RCOND) / np.outer(d, d) * redchi / sigma ** 2
    return cov, np.sqrt(np.maximum(np.diag(cov), 0.0))


def uncertainty(jac, resid: np.ndarray, nvary: int, sigma: float) -> Optional[Uncertainty]:
    """
    Return the :class:`Uncertainty` at a solution, or None where ``J^T J`` cannot be inverted.

    :param jac: Jacobian of the residual over ``sigma`` (data rows only), dense or sparse
    :param resid: residual of the data, N
    :param nvary: number of parameters the fit varied
    :param sigma: force noise the residual was divided by, N
    """
    redchi = reduced_chi_square(resid, nvary)
    try:
        cov, sd = covariance(jac, redchi, sigma)
    except np.linalg.LinAlgError:  # pragma: no cover
        return None
    return Uncertainty(cov, sd, redchi)


def standard_errors(sd: np.ndarray, labels: Sequence[Optional[str]]) -> dict:
    """Return ``{label: sd[j]}`` over the columns with a label (None: not reported)."""
    return {lab: float(sd[j]) for j, lab in enumerate(labels) if lab is not None}


def correlations(unc: Uncertainty, labels: Sequence[Optional[str]],
                 least: float = MIN_CORREL) -> dict:
    """
    Return ``{(label_i, label_j): correlation}`` of the labelled columns, ``|C| >= least``.

    Pairs in column order, ``i < j``; a column of zero deviation correlates with nothing.
    """
    cov, sd = unc.cov, unc.sd
    named = [j for j, lab in enumerate(labels) if lab is not None]
    out = {}
    for a, ja in enumerate(named):
        for jb in named[a + 1:]:
            if sd[ja] > 0 and sd[jb] > 0:
                c = cov[ja, jb] / (sd[ja] * sd[jb])
                if abs(c) >= least:
                    out[(labels[ja], labels[jb])] = float(c)
    return out


def per_recording_values(theta: np.ndarray, first: int, keys: Sequence[tuple],
                         n_bag: int) -> dict:
    """
    Return ``{'effect.param': [one value per recording]}`` read off ``theta``.

    The per-recording block starts at column ``first``: for each key of ``keys``
    (``(effect, parameter)``) ``n_bag`` values, in the recordings' order.
    """
    out = {}
    for j, (n, k) in enumerate(keys):
        vals = theta[first + j * n_bag:first + (j + 1) * n_bag]
        out[f'{n}.{k}'] = [float(v) for v in vals]
    return out
