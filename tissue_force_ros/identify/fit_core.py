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

A joint refinement estimates one dimensionless vector ``theta``, in the manner of lmfit's
``Parameters`` and ``Minimizer`` but over arrays: :class:`Layout` names its blocks (the model's
parameters, per-trial scales, global effect parameters, per-recording effect parameters) so
that no offset is kept by hand; :class:`ParameterVector` holds each column's start value,
bounds (a held column is boxed to its value), finite-difference step and scale;
:class:`Recordings` gives each trial its recording's effect values; :func:`forward_jacobian`
differentiates the residual a fitter provides, column by column, re-simulating only the
trials a column touches; :func:`solve` runs ``least_squares`` with the options both fits use;
:func:`uncertainty`, :func:`standard_errors`, :func:`correlations` and :func:`bic_of` are the
statistics at the solution. The model's residual and its parameters' meaning stay with each
fitter.
"""

from __future__ import annotations

from concurrent.futures import Executor
from dataclasses import dataclass
import math
from typing import Any, Callable, Optional, Sequence, TYPE_CHECKING

import numpy as np
from scipy.optimize import least_squares, OptimizeResult
from scipy.sparse import diags, issparse, spmatrix

from .jacobian import by_columns, forward_step, map_batched
from .per_recording import bounds_of, effect_columns, fd_step, fit_bounds, wrap_columns, x_scale_of

if TYPE_CHECKING:
    from ..model.effects import Effects

#: ``rcond`` of the pseudo-inverse of the scaled ``J^T J``
PINV_RCOND = 1e-12
#: correlations below this size are not reported
MIN_CORREL = 0.1
#: half width of the box of a held column (inside least_squares, but not moving)
HELD = 1e-12
#: a column whose box is narrower than this does not count as varied
VARIED = 1e-9
#: ``f_scale`` of the soft-L1 loss, in noise SDs
F_SCALE = 10.0


class Layout:
    """
    Named consecutive blocks of a parameter vector: each block's slice by its name.

    Blocks are added in vector order (:meth:`add`); the effect block holds one column per
    ``(effect, parameter)`` key (:meth:`add_effects`), the per-recording block, for each of
    its keys, one column per recording (:meth:`add_per_recording`).

    Attributes
    ----------
    size : int
        Columns of the vector so far.
    effect_keys : list of tuple
        ``(effect, parameter)`` of each column of the effect block.
    recording_keys : list of tuple
        ``(effect, parameter)`` of each key of the per-recording block.
    n_bag : int
        Recordings (columns per key) of the per-recording block.

    """

    def __init__(self) -> None:
        self._slices = {}
        self.size = 0
        self.effect_keys = []
        self.recording_keys = []
        self.n_bag = 0
        self._effects = self._per_recording = None

    def add(self, name: str, size: int) -> slice:
        """
        Append block ``name`` of ``size`` columns; return its slice.

        Parameters
        ----------
        name : str
            The block's name.
        size : int
            Its number of columns.

        Returns
        -------
        slice
            Its columns in the vector.

        """
        sl = slice(self.size, self.size + int(size))
        self._slices[name] = sl
        self.size += int(size)
        return sl

    def add_effects(self, name: str, keys: Sequence[tuple]) -> slice:
        """
        Append block ``name``: one column for each ``(effect, parameter)`` key.

        Parameters
        ----------
        name : str
            The block's name.
        keys : sequence of tuple
            ``(effect, parameter)`` of each column.

        Returns
        -------
        slice
            Its columns in the vector.

        """
        self.effect_keys = list(keys)
        self._effects = name
        return self.add(name, len(keys))

    def add_per_recording(self, name: str, keys: Sequence[tuple], n_bag: int) -> slice:
        """
        Append block ``name``: ``n_bag`` columns for each ``(effect, parameter)`` key.

        Parameters
        ----------
        name : str
            The block's name.
        keys : sequence of tuple
            ``(effect, parameter)`` of each key.
        n_bag : int
            Recordings: columns per key, in the recordings' order.

        Returns
        -------
        slice
            Its columns in the vector.

        """
        self.recording_keys, self.n_bag = list(keys), int(n_bag)
        self._per_recording = name
        return self.add(name, len(keys) * n_bag)

    def __getitem__(self, name: str) -> slice:
        """Return the slice of block ``name``."""
        return self._slices[name]

    def start(self, name: str) -> int:
        """
        Return the first column of block ``name``.

        Parameters
        ----------
        name : str
            The block.

        Returns
        -------
        int
            Its first column.

        """
        return self._slices[name].start

    def span(self, first: str, last: str) -> slice:
        """
        Return the slice from block ``first`` to block ``last``, both included.

        Parameters
        ----------
        first, last : str
            The first and last block.

        Returns
        -------
        slice
            Their columns and those of every block between them.

        """
        return slice(self._slices[first].start, self._slices[last].stop)

    def columns(self, name: str) -> range:
        """
        Return the columns of block ``name``.

        Parameters
        ----------
        name : str
            The block.

        Returns
        -------
        range
            Its columns.

        """
        sl = self._slices[name]
        return range(sl.start, sl.stop)

    def effects_start(self) -> int:
        """
        Return the first column of the effect block.

        Returns
        -------
        int
            The column.

        """
        return self.start(self._effects)

    def recording_column(self, j: int, b: int) -> int:
        """
        Return the column of per-recording key ``j`` in recording ``b``.

        Parameters
        ----------
        j : int
            Index of the key in :attr:`recording_keys`.
        b : int
            Index of the recording.

        Returns
        -------
        int
            The column.

        """
        return self.start(self._per_recording) + j * self.n_bag + b

    def pack(self, **parts: np.ndarray) -> np.ndarray:
        """
        Return the vector of every block's values (``parts``: block name -> values).

        Parameters
        ----------
        **parts : numpy.ndarray
            The values of each block, by its name; every block, no other.

        Returns
        -------
        numpy.ndarray
            The blocks' values in vector order.

        Raises
        ------
        ValueError
            If ``parts`` does not name exactly the blocks of the layout.

        """
        if set(parts) != set(self._slices):
            raise ValueError(f'pack needs the blocks {list(self._slices)}, got {list(parts)}')
        return np.concatenate([parts[name] for name in self._slices])

    def per_recording_values(self, theta: np.ndarray) -> dict[str, list[float]]:
        """
        Return ``{'effect.param': [one value per recording]}`` read off ``theta``.

        Parameters
        ----------
        theta : numpy.ndarray
            A parameter vector of this layout.

        Returns
        -------
        dict of str to list of float
            The per-recording values, the effect parameters' units.

        """
        return per_recording_values(theta, self.start(self._per_recording),
                                    self.recording_keys, self.n_bag)

    def effect_columns(self) -> list[tuple[int, tuple]]:
        """
        Return ``[(column, key)]`` of the global and per-recording effect parameters.

        Returns
        -------
        list of tuple
            ``(column, (effect, parameter))`` of each effect column.

        """
        return effect_columns(self.effect_keys, self.recording_keys, self.start(self._effects),
                              self.start(self._per_recording), self.n_bag)

    def effect_labels(self) -> list[str]:
        """
        Return the names of the effect columns: ``effect.param``, ``effect.param[bag]``.

        Returns
        -------
        list of str
            One name per effect column, in column order (``bag``: the recording's index).

        """
        return ([f'{n}.{k}' for n, k in self.effect_keys]
                + [f'{n}.{k}[{b}]' for n, k in self.recording_keys for b in range(self.n_bag)])

    def with_effects(self, effects: Effects, theta: np.ndarray) -> Effects:
        """
        Return a copy of ``effects`` with the global effect parameters of ``theta``.

        Parameters
        ----------
        effects : Effects
            The effects (left unchanged).
        theta : numpy.ndarray
            A parameter vector of this layout.

        Returns
        -------
        Effects
            The copy, each effect-block parameter set to its value in ``theta``.

        """
        eff = effects.copy()
        for (n, k), val in zip(self.effect_keys, theta[self._slices[self._effects]]):
            eff.add(n, **{k: val})
        return eff

    def wrap(self, theta: np.ndarray) -> np.ndarray:
        """
        Return ``theta`` with every periodic effect parameter inside its library bounds.

        Parameters
        ----------
        theta : numpy.ndarray
            A parameter vector of this layout.

        Returns
        -------
        numpy.ndarray
            ``theta`` with the periodic effect columns wrapped.

        """
        return wrap_columns(theta, self.effect_columns())


@dataclass
class ParameterVector:
    """
    Start values, bounds, forward-difference steps and scales of ``theta``'s columns.

    Attributes
    ----------
    layout : Layout
        The layout of the vector.
    value : numpy.ndarray
        Start value of each column, the fit's units.
    lower, upper : numpy.ndarray
        Bounds (a held column: its value -+ :data:`HELD`).
    step : numpy.ndarray
        Relative forward-difference step (:func:`.jacobian.forward_step`).
    scale : numpy.ndarray
        Characteristic size (``x_scale`` of ``least_squares``), the fit's units.

    """

    layout: Layout
    value: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    step: np.ndarray
    scale: np.ndarray

    @classmethod
    def unbounded(cls, layout: Layout, value: np.ndarray,
                  step: float = 1e-4) -> ParameterVector:
        """
        Return the vector of start ``value``, no bounds, one ``step``, unit scales.

        Parameters
        ----------
        layout : Layout
            The layout of the vector.
        value : numpy.ndarray
            Start value of each column.
        step : float, default 1e-4
            Relative forward-difference step of every column.

        Returns
        -------
        ParameterVector
            The vector, bounds ``-inf..inf``, scales 1.

        """
        n = value.size
        return cls(layout, value, np.full(n, -np.inf), np.full(n, np.inf), np.full(n, step),
                   np.ones(n))

    def hold(self, cols: slice | int | np.ndarray,
             at: float | np.ndarray | None = None) -> None:
        """
        Box columns ``cols`` (a slice, index or index array) to ``at`` (default: values).

        Parameters
        ----------
        cols : slice, int or numpy.ndarray
            The columns.
        at : float or numpy.ndarray, optional
            Where they are held (default: their values).

        """
        at = self.value[cols] if at is None else at
        self.lower[cols] = at - HELD
        self.upper[cols] = at + HELD

    def held_at(self, cols: slice | int | np.ndarray,
                at: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        Return copies of ``(lower, upper)`` with columns ``cols`` held at ``at``.

        Parameters
        ----------
        cols : slice, int or numpy.ndarray
            The columns.
        at : float or numpy.ndarray
            Where they are held.

        Returns
        -------
        lower, upper : numpy.ndarray
            The bounds, copies (the vector's own are unchanged).

        """
        lo, hi = self.lower.copy(), self.upper.copy()
        lo[cols] = at - HELD
        hi[cols] = at + HELD
        return lo, hi

    def set_effect_steps(self) -> None:
        """
        Set the steps of the effect columns from their values.

        0.1 % of the value (or of 1e-4 of the allowed span near 0); per-recording ones 1e-3 of
        the allowed span.
        """
        lay = self.layout
        first = lay.effects_start()
        for j, key in enumerate(lay.effect_keys):
            self.step[first + j] = fd_step(key, self.value[first + j])
        for j, key in enumerate(lay.recording_keys):
            lo, hi = bounds_of(key)
            self.step[lay.recording_column(j, 0):lay.recording_column(j, lay.n_bag)] = \
                1e-3 * (hi - lo)

    def set_effect_bounds(self) -> None:
        """Set the bounds of the effect columns (a phase: a period more on each side)."""
        for j, key in self.layout.effect_columns():
            self.lower[j], self.upper[j] = fit_bounds(key)

    def set_effect_scales(self) -> None:
        """Set the scales of the effect columns from their values."""
        for j, key in self.layout.effect_columns():
            self.scale[j] = x_scale_of(key, self.value[j])

    def bring_inside(self) -> None:
        """Wrap the periodic effect values into their bounds, then clip every value to its box."""
        self.value = np.clip(self.layout.wrap(self.value), self.lower, self.upper)

    def n_varied(self) -> int:
        """
        Return how many columns have a box wider than :data:`VARIED`.

        Returns
        -------
        int
            The number of varied columns.

        """
        return int(np.count_nonzero(self.upper - self.lower > VARIED))

    def varies(self, j: int) -> bool:
        """
        Return whether column ``j`` has a box wider than :data:`VARIED`.

        Parameters
        ----------
        j : int
            The column.

        Returns
        -------
        bool
            True when it is varied.

        """
        return bool(self.upper[j] - self.lower[j] > VARIED)


class Recordings:
    """
    The recordings (bags) of a fit's trials, in sorted order, and each trial's recording.

    Per-recording effect parameters have one column per recording (:class:`Layout`); a
    trial simulates with its own recording's values.

    Parameters
    ----------
    trials : sequence of Trial
        The fit's trials (each with its ``bag``).

    Attributes
    ----------
    names : list of str
        The recordings, sorted.
    of : numpy.ndarray
        Each trial's recording, an index into ``names``.

    """

    def __init__(self, trials: Sequence[Any]) -> None:
        self.names = sorted({str(tr.bag) for tr in trials})
        self.of = np.array([self.names.index(str(tr.bag)) for tr in trials])

    def __len__(self) -> int:
        """Return the number of recordings."""
        return len(self.names)

    def trials_of(self, b: int) -> list[int]:
        """
        Return the indices of the trials of recording ``b``.

        Parameters
        ----------
        b : int
            The recording, an index into :attr:`names`.

        Returns
        -------
        list of int
            Its trials' indices, increasing.

        """
        return list(np.flatnonzero(self.of == b))

    def start_values(self, keys: Sequence[tuple], effects: Effects,
                     start: Any = None) -> list[float]:
        """
        Return the start of a per-recording block: a previous fit's values, else ``effects``'.

        ``start`` is a previous fit (or :func:`.per_recording.scales_start`) whose
        ``per_bag`` holds one value per recording, or None.

        Parameters
        ----------
        keys : sequence of tuple
            ``(effect, parameter)`` of each key of the block.
        effects : Effects
            The effects, whose values start a key without a previous value.
        start : FitResult or namespace, optional
            A previous fit, its ``per_bag`` ``{'effect.param': [one value per recording]}``.

        Returns
        -------
        list of float
            One value per recording for each key, key after key (the effects' units).

        """
        out = []
        for n, k in keys:
            prev = (getattr(start, 'per_bag', None) or {}).get(f'{n}.{k}')
            out.extend(prev if prev is not None and len(prev) == len(self)
                       else [effects[n][k]] * len(self))
        return out

    def trial_effects(self, eff: Effects, layout: Layout, theta: np.ndarray,
                      k: int) -> Effects:
        """
        Return ``eff`` with trial ``k``'s per-recording values of ``theta`` applied.

        Parameters
        ----------
        eff : Effects
            The effects (left unchanged).
        layout : Layout
            The layout of ``theta``.
        theta : numpy.ndarray
            A parameter vector.
        k : int
            The trial.

        Returns
        -------
        Effects
            ``eff`` itself when the layout has no per-recording keys, else a copy with trial
            ``k``'s recording's values.

        """
        if not layout.recording_keys:
            return eff
        eff = eff.copy()
        for j, (n, key) in enumerate(layout.recording_keys):
            eff.add(n, **{key: theta[layout.recording_column(j, self.of[k])]})
        return eff


@dataclass
class Column:
    """
    A column of a forward-difference Jacobian.

    Attributes
    ----------
    index : int
        Its column in ``theta``.
    trials : list of int or None
        The trials it touches (None: every trial, and the extra rows are recomputed).
    extra : tuple or None
        ``(row, derivative)`` of the one extra row a local column moves, or None.

    """

    index: int
    trials: Optional[list] = None
    extra: Optional[tuple] = None


def forward_jacobian(theta: np.ndarray, base: np.ndarray, columns: Sequence[Column],
                     vec: ParameterVector, unpack: Callable, residual: Callable,
                     pool: Executor | None, starts: np.ndarray,
                     extra_rows: Optional[Callable] = None) -> spmatrix:
    """
    Return the forward-difference Jacobian (sparse, CSC) of a trial-wise residual at ``theta``.

    Parameters
    ----------
    theta : numpy.ndarray
        Where the Jacobian is taken, the fit's units.
    base : numpy.ndarray
        The residual at ``theta`` (data rows of the trials in order, then extra rows).
    columns : sequence of Column
        The :class:`Column` s to differentiate, in assembly order.
    vec : ParameterVector
        Gives each column's step and upper bound.
    unpack : callable
        ``theta -> model`` (whatever ``residual`` takes), once per column.
    residual : callable
        ``(column, trial, theta, unpack(theta)) ->`` the trial's residual rows.
    pool : concurrent.futures.Executor or None
        Thread pool of the (column, trial) simulations, all in one batch, or None.
    starts : numpy.ndarray
        First row of each trial, and the number of data rows last.
    extra_rows : callable, optional
        ``(theta, out)`` fills the rows after the data (a global column's).

    Returns
    -------
    scipy.sparse.csc_matrix
        The Jacobian, ``(base.size, theta.size)``: residual units per unit of ``theta``.

    """
    n_tr, n_rows = len(starts) - 1, base.size
    perturbed = []
    for col in columns:
        h, th = forward_step(theta, col.index, vec.step[col.index], vec.upper[col.index])
        perturbed.append((h, th, unpack(th)))
    tasks = [(c, k) for c, col in enumerate(columns)
             for k in (range(n_tr) if col.trials is None else col.trials)]
    results = map_batched(pool, lambda task: residual(
        columns[task[0]].index, task[1], perturbed[task[0]][1], perturbed[task[0]][2]), tasks)
    rows, vals = {}, {}   # column -> its row ranges (increasing) and values
    for col, (h, th, _) in zip(columns, perturbed):
        j = col.index
        if col.trials is None:
            out = np.empty(n_rows)
            for k in range(n_tr):
                out[starts[k]:starts[k + 1]] = next(results)
            if extra_rows is not None:
                extra_rows(th, out[starts[-1]:])
            rows[j], vals[j] = [np.arange(n_rows)], [(out - base) / h]
            continue
        rows[j], vals[j] = [], []
        for k in col.trials:
            rows[j].append(np.arange(starts[k], starts[k + 1]))
            vals[j].append((next(results) - base[starts[k]:starts[k + 1]]) / h)
        if col.extra is not None:
            rows[j].append(np.array([col.extra[0]]))
            vals[j].append(np.array([col.extra[1]]))
    return by_columns(rows, vals, (n_rows, theta.size))


def solve(fun: Callable, theta0: np.ndarray, jac: Callable, bounds: tuple,
          x_scale: np.ndarray, max_nfev: int, **tolerances: float) -> OptimizeResult:
    """
    Return ``least_squares`` of ``fun`` from ``theta0``: trust-region reflective, soft-L1.

    Both joint fits use these options: ``loss='soft_l1'`` with ``f_scale`` :data:`F_SCALE`
    noise SDs, ``tr_solver='lsmr'`` on the sparse Jacobian ``jac``; ``tolerances`` are
    ``ftol``, ``xtol``, ... of ``least_squares``. With one free coefficient the trust region is
    solved exactly on the dense Jacobian: scipy's bounded ``lsmr`` step takes a 2-D subspace
    of a 1-D space (``IndexError`` in ``solve_trust_region_2d``; a layered refit of one
    coefficient on bags/layered_L1-L2-L.mcap). A start outside the bounds is projected onto
    them.

    Parameters
    ----------
    fun : callable
        ``theta ->`` the residual (over the noise: dimensionless).
    theta0 : numpy.ndarray
        The start, the fit's units.
    jac : callable
        ``theta ->`` the Jacobian of ``fun`` (sparse or dense).
    bounds : tuple
        ``(lower, upper)`` arrays of ``theta``.
    x_scale : numpy.ndarray
        Characteristic size of each element of ``theta``.
    max_nfev : int
        Most evaluations of ``fun``.
    **tolerances : float
        ``ftol``, ``xtol``, ``gtol`` of ``least_squares``.

    Returns
    -------
    scipy.optimize.OptimizeResult
        What ``least_squares`` returns (``x``, ``fun``, ``jac``, ``nfev``, ``status`` ...).

    Raises
    ------
    ValueError
        On a non-finite start or bound (the columns named), or from ``least_squares``.

    """
    bad = [j for j, (v, lo, hi) in enumerate(np.broadcast(theta0, *bounds))
           if not (math.isfinite(v) and lo == lo and hi == hi)]
    if bad:
        raise ValueError(f'non-finite start or bound of parameter(s) {bad} of {np.size(theta0)}')
    # a start a rounding or a wrapped phase put past its bound is projected onto it (scipy
    # refuses it: "Initial guess is outside of provided bounds"); trf then moves it inside
    theta0 = np.clip(theta0, *bounds)
    solver = 'lsmr'
    if np.size(theta0) < 2:
        solver, sparse_jac = 'exact', jac

        def jac(theta):
            j = sparse_jac(theta)
            return j.toarray() if issparse(j) else np.asarray(j)
    return least_squares(fun, theta0, jac=jac, bounds=bounds, loss='soft_l1', f_scale=F_SCALE,
                         x_scale=x_scale, max_nfev=max_nfev, method='trf', tr_solver=solver,
                         **tolerances)


@dataclass
class Uncertainty:
    """
    Covariance of ``theta`` at a solution.

    Attributes
    ----------
    cov : numpy.ndarray
        Covariance matrix of ``theta`` (its units squared).
    sd : numpy.ndarray
        Standard deviation of each element of ``theta`` (``sqrt(diag(cov))``, at least 0).
    redchi : float
        Reduced chi-square of the residual, N^2.

    """

    cov: np.ndarray
    sd: np.ndarray
    redchi: float


def sum_of_squares(resid: np.ndarray) -> float:
    """
    Return ``resid @ resid`` (the residual in N: N^2).

    Parameters
    ----------
    resid : numpy.ndarray
        The residual, N.

    Returns
    -------
    float
        Its sum of squares, N^2.

    """
    return float(resid @ resid)


def reduced_chi_square(resid: np.ndarray, nvary: int) -> float:
    """
    Return the sum of squares of ``resid`` over ``ndata - nvary`` (at least 1), N^2.

    Parameters
    ----------
    resid : numpy.ndarray
        The residual, N.
    nvary : int
        Number of parameters the fit varied.

    Returns
    -------
    float
        The reduced chi-square, N^2.

    """
    return sum_of_squares(resid) / max(resid.size - nvary, 1)


def bic_of(resid: np.ndarray, nvary: int) -> float:
    """
    Return the Bayesian information criterion of ``resid`` (N) with ``nvary`` parameters.

    ``n log(SSE / n) + nvary log(n)`` over the ``n`` samples of ``resid``.

    Parameters
    ----------
    resid : numpy.ndarray
        The residual, N.
    nvary : int
        Number of parameters the fit varied.

    Returns
    -------
    float
        The BIC, dimensionless.

    """
    ndata = resid.size
    return ndata * math.log(max(sum_of_squares(resid) / ndata, 1e-300)) + nvary * math.log(ndata)


def covariance(jac: np.ndarray | spmatrix, redchi: float,
               sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """
    Return ``(cov, sd)`` of ``theta`` from the Jacobian ``jac`` of the residual over ``sigma``.

    ``cov = pinv(J^T J) * redchi / sigma^2``, the columns scaled to unit norm before the
    inverse; ``jac`` is a dense array or a sparse matrix (its norms and product taken sparse).

    Parameters
    ----------
    jac : numpy.ndarray or scipy.sparse matrix
        Jacobian of the residual over ``sigma``.
    redchi : float
        Reduced chi-square of the residual, N^2.
    sigma : float
        Force noise the residual was divided by, N.

    Returns
    -------
    cov : numpy.ndarray
        Covariance of ``theta`` (its units squared).
    sd : numpy.ndarray
        ``sqrt(diag(cov))``, at least 0.

    Raises
    ------
    numpy.linalg.LinAlgError
        When the pseudo-inverse does not converge.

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


def _bartlett_bandwidth(u: np.ndarray, segments: Sequence[int]) -> np.ndarray:
    """
    Return Andrews' (1991) AR(1) plug-in bandwidth of the Bartlett kernel for each column of u.

    ``L = 1.1447 (alpha n)^(1/3)``, ``alpha = 4 rho^2 / ((1 - rho)^2 (1 + rho)^2)`` with ``rho``
    the column's lag-1 autocorrelation (within segments) and ``n`` the number of samples that
    carry its influence, ``(sum |u|)^2 / sum u^2``; at most half of that and of the longest
    segment.
    """
    num = np.zeros(u.shape[1])
    lo = 0
    for m in segments:
        seg = u[lo:lo + m]
        num += np.einsum('ij,ij->j', seg[1:], seg[:-1])
        lo += m
    den = np.einsum('ij,ij->j', u, u)
    ok = den > 0
    rho = np.clip(np.where(ok, num / np.where(ok, den, 1.0), 0.0), -0.999, 0.999)
    alpha = 4.0 * rho ** 2 / ((1.0 - rho) ** 2 * (1.0 + rho) ** 2)
    n_eff = np.where(ok, np.abs(u).sum(axis=0) ** 2 / np.where(ok, den, 1.0), 1.0)
    band = 1.1447 * (alpha * n_eff) ** (1.0 / 3.0)
    return np.minimum(np.floor(band), np.floor(np.minimum(n_eff, max(segments)) / 2.0))


def robust_sd(jac: np.ndarray | spmatrix, resid: np.ndarray, sigma: float, cov: np.ndarray,
              redchi: float, cols: Sequence[int], segments: Sequence[int]) -> np.ndarray:
    """
    Return HAC standard deviations of ``theta[cols]``: residual correlation and misfit counted.

    The white covariance ``cov`` assumes independent residuals of one variance. Where the model
    leaves structure (a specimen's own shape, an effect fitted beside a base that does not quite
    fit), neighbouring residuals share it and the estimate moves with it. Each sample's
    influence on ``theta``, ``u_i = (J^T J)^-1 J_i^T r_i / sigma``, is summed with its
    neighbours' within a segment (one recording's consecutive samples) under Bartlett weights
    ``1 - |l| / (L + 1)`` (Newey and West 1987), ``L`` per parameter from Andrews' AR(1) rule
    (:func:`_bartlett_bandwidth`). White residuals give ``sd`` again (within its sampling
    error); the result is never below the white ``sd``.

    Parameters
    ----------
    jac : numpy.ndarray or scipy.sparse matrix
        Jacobian of ``resid / sigma`` (data rows, in the order of ``segments``).
    resid : numpy.ndarray
        Residual, N.
    sigma : float
        Force noise the residual was divided by, N.
    cov : numpy.ndarray
        The white covariance of :func:`covariance` (``pinv(J^T J) redchi / sigma^2``).
    redchi : float
        The reduced chi-square ``cov`` was made with, N^2.
    cols : sequence of int
        Columns of ``theta`` to report.
    segments : sequence of int
        Lengths of the consecutive recordings in ``resid``.

    Returns
    -------
    numpy.ndarray
        One standard deviation per column of ``cols``, the units of ``theta``.

    """
    cols = np.asarray(cols, dtype=int)
    white = np.sqrt(np.maximum(np.diag(cov)[cols], 0.0))
    if cols.size == 0 or redchi <= 0:
        return white
    a_inv = cov[:, cols] * (sigma ** 2 / redchi)        # (J^T J)^-1, the reported columns
    u = np.asarray(jac @ a_inv) * (resid / sigma)[:, None]
    band = _bartlett_bandwidth(u, segments).astype(int)
    var = np.zeros(cols.size)
    lo = 0
    for m in segments:
        seg = u[lo:lo + m]
        lo += m
        for j in range(cols.size):
            var[j] += _bartlett_sum(seg[:, j], int(min(band[j], m - 1)))
    return np.maximum(np.sqrt(np.maximum(var, 0.0)), white)


def _bartlett_sum(x: np.ndarray, lag: int) -> float:
    """
    Return ``sum_l (1 - |l| / (lag + 1)) sum_t x_t x_(t+l)`` over ``|l| <= lag``.

    As ``sum_i S_i^2 / (lag + 1)`` over every window sum ``S_i`` of ``lag + 1`` consecutive
    values of ``x`` padded with ``lag`` zeros on both sides: each pair ``lag + 1 - |l|`` apart
    lies in that many windows. O(n) whatever the lag.
    """
    if lag < 1:
        return float(x @ x)
    c = np.concatenate(([0.0], np.cumsum(np.concatenate((np.zeros(lag), x, np.zeros(lag))))))
    win = c[lag + 1:] - c[:-lag - 1]
    return float(win @ win) / (lag + 1)


def uncertainty(jac: np.ndarray | spmatrix, resid: np.ndarray, nvary: int,
                sigma: float) -> Optional[Uncertainty]:
    """
    Return the :class:`Uncertainty` at a solution, or None where ``J^T J`` cannot be inverted.

    Parameters
    ----------
    jac : numpy.ndarray or scipy.sparse matrix
        Jacobian of the residual over ``sigma`` (data rows only), dense or sparse.
    resid : numpy.ndarray
        Residual of the data, N.
    nvary : int
        Number of parameters the fit varied.
    sigma : float
        Force noise the residual was divided by, N.

    Returns
    -------
    Uncertainty or None
        The covariance, or None when the pseudo-inverse does not converge.

    """
    redchi = reduced_chi_square(resid, nvary)
    try:
        cov, sd = covariance(jac, redchi, sigma)
    except np.linalg.LinAlgError:  # pragma: no cover
        return None
    return Uncertainty(cov, sd, redchi)


def standard_errors(sd: np.ndarray, labels: Sequence[Optional[str]]) -> dict[str, float]:
    """
    Return ``{label: sd[j]}`` over the columns with a label (None: not reported).

    Parameters
    ----------
    sd : numpy.ndarray
        Standard deviation of each column.
    labels : sequence of str or None
        Each column's name (None: not reported).

    Returns
    -------
    dict of str to float
        The standard errors by name, the parameters' units.

    """
    return {lab: float(sd[j]) for j, lab in enumerate(labels) if lab is not None}


def correlations(unc: Uncertainty, labels: Sequence[Optional[str]],
                 least: float = MIN_CORREL) -> dict[tuple[str, str], float]:
    """
    Return ``{(label_i, label_j): correlation}`` of the labelled columns, ``|C| >= least``.

    Pairs in column order, ``i < j``; a column of zero deviation correlates with nothing.

    Parameters
    ----------
    unc : Uncertainty
        The covariance.
    labels : sequence of str or None
        Each column's name (None: not reported).
    least : float, default :data:`MIN_CORREL`
        The smallest ``|C|`` reported.

    Returns
    -------
    dict of tuple to float
        The correlations, dimensionless, ``-1..1``.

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
                         n_bag: int) -> dict[str, list[float]]:
    """
    Return ``{'effect.param': [one value per recording]}`` read off ``theta``.

    The per-recording block starts at column ``first``: for each key of ``keys``
    (``(effect, parameter)``) ``n_bag`` values, in the recordings' order.

    Parameters
    ----------
    theta : numpy.ndarray
        A parameter vector.
    first : int
        First column of the per-recording block.
    keys : sequence of tuple
        ``(effect, parameter)`` of each key.
    n_bag : int
        Recordings.

    Returns
    -------
    dict of str to list of float
        The values, the effect parameters' units.

    """
    out = {}
    for j, (n, k) in enumerate(keys):
        vals = theta[first + j * n_bag:first + (j + 1) * n_bag]
        out[f'{n}.{k}'] = [float(v) for v in vals]
    return out
