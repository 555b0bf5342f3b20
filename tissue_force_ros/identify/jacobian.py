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
Parts of the forward-difference Jacobians of the joint fits (three-phase and layered).

A Jacobian column re-simulates only the trials its parameter touches; all (column, trial)
simulations of one Jacobian run on a thread pool as one batch (the kernels release the GIL),
and the sparse matrix is assembled column by column.
"""

from __future__ import annotations

from concurrent.futures import Executor
from typing import Callable, Iterable, Iterator

import numpy as np
from scipy.sparse import csc_matrix


def forward_step(theta: np.ndarray, j: int, step: float,
                 upper: float) -> tuple[float, np.ndarray]:
    """
    Return ``(h, theta + h e_j)``: the forward-difference step of column ``j``.

    ``h = step * max(1, |theta_j|)``, taken backwards when forwards would pass ``upper``.

    Parameters
    ----------
    theta : numpy.ndarray
        The parameter vector, in the fit's (scaled) units.
    j : int
        The column (parameter) to step.
    step : float
        Relative step, dimensionless.
    upper : float
        Upper bound of ``theta[j]``, the units of ``theta``.

    Returns
    -------
    h : float
        The step taken, the units of ``theta`` (negative when taken backwards).
    theta_h : numpy.ndarray
        A copy of ``theta`` with ``h`` added to element ``j``.

    """
    h = step * max(1.0, abs(theta[j]))
    if theta[j] + h > upper:
        h = -h
    th = theta.copy()
    th[j] += h
    return h, th


def map_batched(pool: Executor | None, fn: Callable, items: Iterable,
                batches: int = 16) -> Iterator:
    """
    Return ``map(fn, items)`` (an iterator, in order), run on ``pool`` in ~``batches`` runs.

    A Jacobian is thousands of short simulations: one future each costs more in the executor
    than a loop over a run of them does. Without a pool, a plain ``map``.

    Parameters
    ----------
    pool : concurrent.futures.Executor or None
        Where the runs go (None: in this thread).
    fn : callable
        Applied to each item.
    items : iterable
        The arguments of ``fn``.
    batches : int, default 16
        About how many runs the items are split into.

    Returns
    -------
    iterator
        ``fn(item)`` for each item, in the order of ``items``.

    """
    if pool is None:
        return map(fn, items)
    items = list(items)
    size = max(1, -(-len(items) // batches))
    runs = pool.map(lambda run: [fn(item) for item in run],
                    [items[i:i + size] for i in range(0, len(items), size)])
    return (out for run in runs for out in run)


def by_columns(rows: dict[int, list[np.ndarray]], vals: dict[int, list[np.ndarray]],
               shape: tuple[int, int]) -> csc_matrix:
    """
    Return the sparse matrix of ``shape`` whose column j holds ``vals[j]`` at ``rows[j]``.

    ``rows`` and ``vals`` map a column to lists of arrays, the rows increasing within it;
    the matrix is built in CSC form as a forward-difference Jacobian is computed, column by
    column, with nothing to sort or sum (least_squares converts it to CSR). Exact zeros are
    not stored: three quarters of a three-phase Jacobian's entries are (a parameter acts in
    some phases only), and a product skips them to the same bits.

    Parameters
    ----------
    rows : dict of int to list of numpy.ndarray
        ``{column: [row indices, ...]}``, increasing within a column.
    vals : dict of int to list of numpy.ndarray
        ``{column: [values, ...]}``, matching ``rows`` (a Jacobian's entries: residual units
        per parameter unit).
    shape : tuple of int
        ``(rows, columns)`` of the matrix.

    Returns
    -------
    scipy.sparse.csc_matrix
        The matrix; columns not in ``rows`` are empty.

    """
    indptr = np.zeros(shape[1] + 1, dtype=np.int64)
    order = sorted(rows)
    if not order:
        return csc_matrix(shape)
    data, index = [], []
    for j in order:
        for r, v in zip(rows[j], vals[j]):
            v = np.asarray(v)
            kept = v != 0.0      # most of a column is exactly 0 (a phase the parameter
            data.append(v[kept])  # does not act in): the products are the same without them
            index.append(np.asarray(r)[kept])
            indptr[j + 1] += index[-1].size
    return csc_matrix((np.concatenate(data), np.concatenate(index), np.cumsum(indptr)),
                      shape=shape)
