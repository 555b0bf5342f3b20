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
Bootstrap over trials for the three-phase fit: percentile intervals of every parameter.

The Jacobian standard errors of :func:`.three_phase_fit.refine` treat every sample as an
independent measurement, so with tens of thousands of samples they say how well the *noise*
pins the parameters, not how much they would change with other insertions. The insertions
(trials) are the experimental units; this module resamples them:

1. draw ``n_trials`` trials with replacement (a trial drawn twice counts twice);
2. redo the ``X_f(v)`` regression over the drawn trials' detected fracture points (the full
   fit takes ``X_f`` from that regression, not from the joint refinement), with the full
   fit's polynomial degree or, when the draw holds fewer distinct speeds, as many terms as
   it resolves (the higher terms kept at the full fit's values), and start each drawn
   trial's fracture scale where the full fit put its fracture sample;
3. refine jointly from the full fit (warm start: coefficients, specimen scales, effects) with
   a small ``max_nfev`` (default 8); the drawn trials' stiffness scales are divided by their
   geometric mean and the force coefficients multiplied by it, so the start predicts the
   full fit's forces and already meets the refinement's constraint (scales' geometric mean
   1): the level of the force curves then follows the drawn specimens. The model-driven
   fracture search runs as in the fit;
4. collect the flat parameter vector; the interval of each parameter is the
   ``(1 - level) / 2`` and ``(1 + level) / 2`` percentiles over the resamples (Efron's
   percentile interval).

Parameters held at their prior in the full fit stay held (their interval is the value).
A warm start with few evaluations stays near the full fit in directions the data barely
constrain, so intervals of weakly identified coefficients (high ``a(v)`` terms with few
speeds) are optimistic; the curves ``X_f(v)``, ``G(v)`` and ``a(v)`` at the recorded speeds,
also reported, are the better summary.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from time import monotonic
from types import SimpleNamespace
from typing import Any, Callable, Iterable, Sequence, TYPE_CHECKING

import numpy as np

from .three_phase_fit import _flat, _polyfit, fracture_scale_at, param_names, refine
from ..model import phases as ph

if TYPE_CHECKING:
    from .three_phase_fit import ThreePhaseFit
    from ..bag.trials import Trial
    from ..model.three_phase import ThreePhaseParams

MM_MIN = 1e-3 / 60.0


@dataclass
class BootstrapResult:
    """
    Outcome of :func:`bootstrap_three_phase`: the refitted parameter vectors and intervals.

    Attributes
    ----------
    names : list of str
        Flat parameter names (``param_names()``).
    fit_params : ThreePhaseParams
        The parameters of the full fit, SI.
    estimate : numpy.ndarray
        Full-fit values (flat), SI.
    samples : numpy.ndarray
        ``(resamples that succeeded, parameters)``, SI.
    params : list of ThreePhaseParams
        The parameters of each successful resample.
    level : float
        Two-sided coverage of the percentile intervals (0.95: 95 %).
    held : dict
        ``{name: reason}`` held at the prior in the full fit.
    n_requested : int
        Resamples asked for.
    n_failed : int, default 0
        Resamples whose refit failed.
    few_speeds : int, default 0
        Draws with too few distinct speeds for the full ``X_f`` degree.
    speeds : list of float
        Distinct recorded speeds, m/s.
    seed : int, default 0
        Seed of the resampling.
    elapsed_s : float, default 0.0
        Wall time of the bootstrap, s.
    failures : list of str
        Messages of failed refits.

    """

    names: list                 # flat parameter names (param_names())
    fit_params: object          # ThreePhaseParams of the full fit
    estimate: np.ndarray        # full-fit values (flat)
    samples: np.ndarray         # (resamples that succeeded, parameters)
    params: list                # ThreePhaseParams of each successful resample
    level: float
    held: dict                  # {name: reason} held at the prior in the full fit
    n_requested: int
    n_failed: int = 0
    few_speeds: int = 0         # draws with too few distinct speeds for the full X_f degree
    speeds: list = field(default_factory=list)   # distinct recorded speeds, m/s
    seed: int = 0
    elapsed_s: float = 0.0
    failures: list = field(default_factory=list)  # messages of failed refits

    @property
    def n_ok(self) -> int:
        """The number of resamples that were refitted."""
        return int(self.samples.shape[0])

    def _bounds(self, values):
        q = 100.0 * np.array([(1.0 - self.level) / 2.0, (1.0 + self.level) / 2.0])
        return np.percentile(values, q, axis=0)

    @property
    def lower(self) -> dict[str, float]:
        """``{name: lower bound}`` of the free parameters, SI."""
        lo, _ = self._bounds(self.samples)
        return {n: float(v) for n, v in zip(self.names, lo) if n not in self.held}

    @property
    def upper(self) -> dict[str, float]:
        """``{name: upper bound}`` of the free parameters, SI."""
        _, hi = self._bounds(self.samples)
        return {n: float(v) for n, v in zip(self.names, hi) if n not in self.held}

    def interval(self, name: str) -> tuple[float, float]:
        """
        Return ``(lower, upper)`` of flat parameter ``name``.

        Parameters
        ----------
        name : str
            A flat parameter name (``'fs_coeffs[0]'``, ``'K1'``).

        Returns
        -------
        lower, upper : float
            The percentile interval, the parameter's SI unit.

        Raises
        ------
        ValueError
            If ``name`` is not a flat parameter name (``list.index``).

        """
        j = self.names.index(name)
        lo, hi = self._bounds(self.samples[:, j])
        return float(lo), float(hi)

    def interval_of(self, func: Callable[[ThreePhaseParams], Any]) -> tuple[Any, Any]:
        """
        Return ``(lower, upper)`` arrays of ``func(ThreePhaseParams)`` over the resamples.

        Parameters
        ----------
        func : callable
            ``params ->`` a quantity (a float or an array), its own units.

        Returns
        -------
        lower, upper : numpy.ndarray
            The percentile interval of the quantity, its shape and units.

        """
        vals = np.array([np.asarray(func(p), dtype=float) for p in self.params])
        lo, hi = self._bounds(vals)
        return lo, hi

    def curves(self) -> list[tuple[float, str, float, float, float]]:
        """
        Return rows ``(speed m/s, quantity, value of the full fit, lower, upper)``.

        Returns
        -------
        list of tuple
            For ``X_f`` (m), ``G`` (N) and ``a`` (N/m) at each recorded speed; empty without
            resamples or speeds.

        """
        est = self.fit_params
        rows = []
        v = np.asarray(self.speeds, dtype=float)
        if not self.params or v.size == 0:
            return rows
        for label, fn in (('X_f (m)', lambda p: p.x_fracture(v)),
                          ('G (N)', lambda p: p.f_fracture(v)),
                          ('a (N/m)', lambda p: p.cut_slope(v))):
            lo, hi = self.interval_of(fn)
            val = np.asarray(fn(est), dtype=float)
            for i, s in enumerate(v):
                rows.append((float(s), label, float(val[i]), float(lo[i]), float(hi[i])))
        return rows


def _distinct_speeds(speeds):
    speeds = np.asarray(speeds, dtype=float)
    if speeds.size == 0:
        return speeds
    return np.unique(np.round(speeds / max(float(speeds.max()), 1e-12), 2)) * speeds.max()


def _resample_start(trials, fit, draw, fracs, frac_index, deg):
    """
    Return ``(params, start)`` of one resample's refinement, warm from ``fit``.

    The same model forces as the full fit, with the drawn scales' geometric mean moved into
    the coefficients (the refinement pins that mean to 1); ``X_f(v)`` of degree ``deg`` through
    the drawn ruptures (none when ``deg < 0``); each drawn trial's fracture scale placing its
    rupture on the full fit's sample (``frac_index``), its other scales and the recordings'
    per-recording values as in ``fit``.
    """
    drawn_found = [k for k in draw if fracs[k] is not None]
    g = float(np.exp(np.mean(np.log([fit.trials[k].stiffness_scale for k in draw]))))
    p_b = fit.params.scaled(g, 1.0)
    if deg >= 0:
        p_b.xf_coeffs = _polyfit([fracs[k].v for k in drawn_found],
                                 [fracs[k].x for k in drawn_found], deg,
                                 list(fit.params.xf_coeffs))
    start_trials = []
    for k in draw:
        tf = fit.trials[k]
        r = tf.fracture_scale
        j = frac_index[k]
        if j is not None and p_b.x_fracture(trials[k].v[j]) > 0:
            r = fracture_scale_at(p_b, trials[k], j)
        start_trials.append(SimpleNamespace(
            stiffness_scale=tf.stiffness_scale / g, fracture_scale=r,
            fracture_force_scale=getattr(tf, 'fracture_force_scale', 1.0),
            cutting_scale=getattr(tf, 'cutting_scale', 1.0)))
    bags = sorted({str(trials[k].bag) for k in draw})
    start_bag = {key: [vals[fit.bags.index(bg)] for bg in bags]
                 for key, vals in (fit.per_bag or {}).items()}
    return p_b, SimpleNamespace(trials=start_trials, per_bag=start_bag)


def bootstrap_three_phase(trials: Iterable[Trial], fit: ThreePhaseFit, n: int = 50,
                          level: float = 0.95, seed: int = 0, max_nfev: int = 8,
                          fit_effects: Sequence[str] = (),
                          per_bag: Sequence[tuple[str, str]] = (), threads: int = 2,
                          progress: Callable[[int, int], None] | None = None,
                          blas_threads: int | None = 1) -> BootstrapResult:
    """
    Refit ``fit`` (a :class:`.three_phase_fit.ThreePhaseFit`) on ``n`` resamples of ``trials``.

    Parameters
    ----------
    trials : iterable of Trial
        The trials ``fit`` was fitted to, in the same order.
    fit : ThreePhaseFit
        The fit to resample.
    n : int, default 50
        Number of resamples (of the trials, with replacement).
    level : float, default 0.95
        Two-sided coverage of the percentile intervals.
    seed : int, default 0
        Seed of the resampling (the result is reproducible).
    max_nfev : int, default 8
        Evaluations of each warm-started joint refinement.
    fit_effects : sequence of str, default ()
        Effects whose parameters are refitted in each resample (as in the fit).
    per_bag : sequence of (str, str), default ()
        ``(effect, parameter)`` pairs with one value per recording (as in the fit).
    threads : int, default 2
        Trials simulated in parallel inside each refinement.
    progress : callable or None
        ``progress(done, total)`` after each resample.
    blas_threads : int or None, default 1
        OpenBLAS threads during the refits (1, the fastest on a loaded machine; see
        :mod:`.blas`).

    Returns
    -------
    BootstrapResult
        The resampled parameters (SI), their intervals and the failures.

    Raises
    ------
    ValueError
        With fewer than two trials (nothing to resample), when ``fit`` has another number of
        trials than ``trials``, or when fewer than two resamples could be refitted.

    """
    t0 = monotonic()
    trials = list(trials)
    n_tr = len(trials)
    if n_tr < 2:
        raise ValueError('bootstrap over trials needs at least two insertions')
    if len(fit.trials) != n_tr:
        raise ValueError('the fit and the trials differ in number: pass the fitted trials')
    names = param_names()
    estimate = _flat(fit.params)
    rng = np.random.default_rng(seed)
    fracs = [tf.fracture for tf in fit.trials]
    xf_free = [k for k in range(3) if f'xf_coeffs[{k}]' not in fit.held]
    deg_xf = max(xf_free) if xf_free else -1
    found = [k for k, fp in enumerate(fracs) if fp is not None]
    speeds = _distinct_speeds([fracs[k].v for k in found])
    # where the full fit fractures each trial (sample index), to start the resamples there
    frac_index = []
    for sim in fit.predict(trials):
        idx = sim.event_indices(ph.EV_FRACTURE)
        frac_index.append(int(idx[0]) if idx.size else None)
    out = BootstrapResult(names, fit.params, estimate, np.zeros((0, estimate.size)), [], level,
                          dict(fit.held), n, speeds=[float(s) for s in speeds], seed=seed)
    rows = []
    for b in range(n):
        draw = np.sort(rng.integers(0, n_tr, n_tr))
        drawn_found = [k for k in draw if fracs[k] is not None]
        n_speeds = len(_distinct_speeds([fracs[k].v for k in drawn_found]))
        deg = min(deg_xf, n_speeds - 1)
        if deg < deg_xf:
            out.few_speeds += 1
        sub = [trials[k] for k in draw]
        try:
            p_b, start = _resample_start(trials, fit, draw, fracs, frac_index, deg)
            res = refine(sub, p_b, fit.held, fit.effects, fit_effects=fit_effects,
                         per_bag=per_bag, start=start, fracs=[fracs[k] for k in draw],
                         max_nfev=max_nfev, sigma=fit.noise_n, threads=threads,
                         blas_threads=blas_threads)
            out.params.append(res.params)
            rows.append(_flat(res.params))
        except (ValueError, np.linalg.LinAlgError) as exc:
            out.n_failed += 1
            out.failures.append(f'resample {b}: {exc}')
        if progress is not None:
            progress(b + 1, n)
    out.samples = np.array(rows) if rows else np.zeros((0, estimate.size))
    out.elapsed_s = monotonic() - t0
    if out.n_ok < 2:
        raise ValueError(f'bootstrap: only {out.n_ok} of {n} resamples could be refitted'
                         + (f' ({out.failures[0]})' if out.failures else ''))
    return out


def bootstrap_report(boot: BootstrapResult) -> str:
    """
    Return the text block of a :class:`BootstrapResult` for the fit report.

    Parameters
    ----------
    boot : BootstrapResult
        The bootstrap.

    Returns
    -------
    str
        The ``[[Bootstrap over trials]]`` block: each parameter's value and interval (SI),
        ``K1*tau_s`` (N s/m) and the curves at the recorded speeds (mm/min), no trailing
        newline.

    """
    pct = f'{boot.level:.0%}'
    lines = [f'[[Bootstrap over trials]] {boot.n_ok} resamples refitted '
             f'({boot.n_failed} failed, {boot.few_speeds} with too few speeds for the full '
             f'X_f(v) degree), '
             f'{pct} percentile intervals, {boot.elapsed_s:.1f} s',
             f'    {"parameter":22s} {"value":>13s} {"lower":>13s} {"upper":>13s}']
    lo, hi = boot.lower, boot.upper
    outside = []
    for j, name in enumerate(boot.names):
        if name in boot.held:
            lines.append(f'    {name:22s} {boot.estimate[j]: 13.6g} (held at prior)')
            continue
        mark = ''
        if not lo[name] <= boot.estimate[j] <= hi[name]:
            mark = ' *'
            outside.append(name)
        lines.append(f'    {name:22s} {boot.estimate[j]: 13.6g} {lo[name]: 13.6g} '
                     f'{hi[name]: 13.6g}{mark}')
    a, b = boot.interval_of(lambda p: p.K1 * p.tau_s)
    est = boot.fit_params.K1 * boot.fit_params.tau_s
    lines.append(f'    {"K1*tau_s (N s/m)":22s} {est: 13.6g} {float(a): 13.6g} {float(b): 13.6g}'
                 '   (what slow insertions identify of K1 and tau_s)')
    if outside:
        lines.append('    * the full-fit value lies outside its bootstrap interval: refits from '
                     'it move away in the same direction, so the joint fit has not converged '
                     'along this parameter (or it trades with a correlated one)')
    rows = boot.curves()
    if rows:
        lines.append(f'    curves at the recorded speeds ({pct} intervals):')
        for v, label, val, a, b in rows:
            lines.append(f'    {v / MM_MIN:7.1f} mm/min {label:8s} {val: 13.6g} [{a: .6g}, '
                         f'{b: .6g}]')
    return '\n'.join(lines)


def bootstrap_extra(boot: BootstrapResult) -> dict[str, dict[str, Any]]:
    """
    Return the extra keys of the parameter file (``bootstrap:`` namespace).

    Parameters
    ----------
    boot : BootstrapResult
        The bootstrap.

    Returns
    -------
    dict
        ``{'bootstrap': {resamples, failed, level, seed, lower, upper}}``; ``lower`` and
        ``upper`` map a key-safe parameter name (``fs_coeffs_0``) to a finite bound, SI.

    """
    def key(name):
        return name.replace('[', '_').replace(']', '')
    lo, hi = boot.lower, boot.upper
    return {'bootstrap': {
        'resamples': int(boot.n_ok), 'failed': int(boot.n_failed), 'level': float(boot.level),
        'seed': int(boot.seed),
        'lower': {key(n): v for n, v in lo.items() if np.isfinite(v)},
        'upper': {key(n): v for n, v in hi.items() if np.isfinite(v)},
    }}
