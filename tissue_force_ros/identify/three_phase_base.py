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
The three-phase fit's common parts: the parameter vector's names, the fit result, simulation.

:class:`ThreePhaseFit` and :class:`TrialFit` (the results), the flat parameter names of the
model coefficients (:func:`param_names`), the split simulation the Jacobian columns continue
from (:func:`split_simulation`, :func:`continue_simulation`), the noise level and NRMSD, and the
thread pool every stage maps its trials on. The stages build on this module:
:mod:`.three_phase_staged`, :mod:`.three_phase_fractures`, :mod:`.three_phase_joint`.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
import math
import threading
from typing import Iterable, TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from .per_recording import FitResult
from ..model.three_phase import ThreePhaseModel, ThreePhaseParams

if TYPE_CHECKING:
    from .fracture import FracturePoint
    from ..bag.trials import Trial
    from ..model.base import Simulation


# free-parameter names in vector order: name, kernel-params accessor
COEFF_GROUPS = (('fs_coeffs', 3), ('K1', 1), ('tau_s', 1), ('xf_coeffs', 3), ('ff_coeffs', 3),
                ('cut_slope_coeffs', 5), ('f_floor', 1), ('delta_back', 1))


def param_names() -> list[str]:
    """
    Return the flat parameter names, e.g. ``fs_coeffs[0]``, ``K1``.

    Returns
    -------
    list of str
        The 18 names of the three-phase coefficients, in vector order (:data:`COEFF_GROUPS`).

    """
    out = []
    for name, n in COEFF_GROUPS:
        out.extend([name] if n == 1 else [f'{name}[{i}]' for i in range(n)])
    return out


def _flat(p):
    return np.array(p.fs_coeffs + [p.K1, p.tau_s] + p.xf_coeffs + p.ff_coeffs
                    + p.cut_slope_coeffs + [p.f_floor, p.delta_back])


def _unflat(vec, template):
    v = list(map(float, vec))
    return ThreePhaseParams(v[0:3], v[3], v[4], v[5:8], v[8:11], v[11:16], v[16], v[17])


@dataclass
class TrialFit:
    """
    Per-trial outcome: fracture found, specimen scales, NRMSD by phase (SPEC section 6).

    Attributes
    ----------
    bag : str
        Path of the trial's source bag.
    index : int
        Insertion index within the bag (0-based).
    speed : float
        Insertion speed at fracture (or the maximum), m/s.
    fracture : FracturePoint or None
        The fracture found (None: none).
    stiffness_scale : float, default 1.0
        The trial's specimen stiffness scale, dimensionless.
    fracture_scale : float, default 1.0
        Its fracture-depth scale, dimensionless.
    nrmsd : dict
        ``{'deformation', 'cutting', 'overall': NRMSD}``, fractions of the force range.
    n_samples : int, default 0
        Samples of the trial.
    fracture_force_scale : float or None, default 1.0
        The trial's own force at rupture (times ``G(v)``), dimensionless; None for a model
        without it (layered: its fracture scale holds the strengths).
    cutting_scale : float or None, default 1.0
        Its cutting law (times ``a(v)``), dimensionless; None for a model without it.
    kind : str, default ''
        What the trial is (``bag.trials.classify``).

    """

    bag: str
    index: int
    speed: float                # m/s, insertion speed at fracture (or max)
    fracture: FracturePoint | None
    stiffness_scale: float = 1.0
    fracture_scale: float = 1.0
    nrmsd: dict = field(default_factory=dict)   # 'deformation', 'cutting', 'overall'
    n_samples: int = 0
    # the trial's own force at rupture (times G(v)) and cutting law (times a(v)); None for a
    # model without them (layered: its fracture scale holds the strengths)
    fracture_force_scale: float | None = 1.0
    cutting_scale: float | None = 1.0
    kind: str = ''                      # what the trial is (bag.trials.classify)


@dataclass(kw_only=True)
class ThreePhaseFit(FitResult):
    """
    Result of :func:`fit_three_phase` and :func:`refine`.

    The fields of :class:`FitResult` (``params`` a ThreePhaseParams) and the cutting law's
    stiffness exponent.

    Attributes
    ----------
    cutting_follows_stiffness : float
        beta: each trial's cutting law is ``a(v) s_k^beta`` (1: it follows the stiffness
        scale, 0: the specimen's whatever the trial's stiffness).

    """

    cutting_follows_stiffness: float = 1.0

    model_class = ThreePhaseModel


def _simulate(params, effects, trial):
    sim = ThreePhaseModel(params, effects, check=False).simulate(trial.t, trial.x, trial.v)
    return sim


def _kernel_run(model, st, hist, t, x, v, dt0):
    """Run ``model``'s batch kernel over ``t, x, v`` from state ``st, hist`` (updated)."""
    n = t.shape[0]
    out = (np.empty(n), np.empty(n), np.empty(n), np.empty(n))    # f, ft, phase, events
    if n:
        on, ep = model.effects.arrays()
        model._batch_kernel(st, hist, model.kernel_params(), on, ep, t, x, v, float(dt0), *out)
    return out


def _assemble(model, t, x, v, head, tail):
    """Return the Simulation made of kernel outputs ``head`` then ``tail`` (as ``simulate``)."""
    from ..model.base import Simulation
    f, ft, phase, ev = (np.concatenate([a, b]) for a, b in zip(head, tail))
    return model._with_user_terms(Simulation(t, x, v, f, ft, phase.astype(np.int8),
                                             ev.astype(np.int16)))


def split_simulation(model: ThreePhaseModel, trial: Trial,
                     split: int | None) -> tuple[Simulation, tuple | None]:
    """
    Simulate ``trial`` in two kernel runs split before sample ``split``; keep the state there.

    The kernel is a sequential state machine, so the two runs give the same samples bit for
    bit as one (``Model.simulate``). Before the fracture the kernel reads only ``F_S``, ``K1``,
    ``tau_s`` and ``X_f`` of the parameters, so when no sample before ``split`` fractured,
    :func:`continue_simulation` from the kept state gives, for parameters that differ only in
    ``G`` or ``a(v)`` (or ``f_floor``, ``delta_back``), what a whole run would give.

    Parameters
    ----------
    model : ThreePhaseModel
        The model simulated.
    trial : Trial
        The trial (``t`` s, ``x`` m, ``v`` m/s).
    split : int or None
        The first sample of the second run (None, or outside the trial: one run).

    Returns
    -------
    sim : Simulation
        The Simulation (user effect terms added, as ``simulate``).
    checkpoint : tuple or None
        ``(split, head outputs, state, history)``, or None when ``split`` is not inside the
        trial or a fracture happened before it.

    """
    from ..model import kernels as kern
    t = np.ascontiguousarray(trial.t, dtype=float)
    x = np.ascontiguousarray(trial.x, dtype=float)
    v = np.ascontiguousarray(trial.v, dtype=float)
    n = t.shape[0]
    st, hist = kern.new_state()
    if split is None or not 0 < split <= n:
        full = _kernel_run(model, st, hist, t, x, v, 0.0)
        return _assemble(model, t, x, v, full, [a[:0] for a in full]), None
    head = _kernel_run(model, st, hist, t[:split], x[:split], v[:split], 0.0)
    keep = (split, head, st.copy(), hist.copy()) if st[kern.S_FRACT] == 0.0 else None
    tail = _kernel_run(model, st, hist, t[split:], x[split:], v[split:],
                       t[split] - t[split - 1] if split < n else 0.0)
    return _assemble(model, t, x, v, head, tail), keep


def continue_simulation(model: ThreePhaseModel, trial: Trial,
                        checkpoint: tuple) -> Simulation:
    """
    Return the Simulation of ``model`` over ``trial`` from a kept pre-fracture state.

    Parameters
    ----------
    model : ThreePhaseModel
        The model simulated (its parameters may differ from the checkpoint's only after the
        fracture: ``G``, ``a(v)``, ``f_floor``, ``delta_back``).
    trial : Trial
        The trial of the checkpoint.
    checkpoint : tuple
        ``(split, head outputs, state, history)`` of :func:`split_simulation`.

    Returns
    -------
    Simulation
        The whole trial's simulation (the head's outputs, then the continued run).

    """
    split, head, st, hist = checkpoint
    t = np.ascontiguousarray(trial.t, dtype=float)
    x = np.ascontiguousarray(trial.x, dtype=float)
    v = np.ascontiguousarray(trial.v, dtype=float)
    n = t.shape[0]
    tail = _kernel_run(model, st.copy(), hist.copy(), t[split:], x[split:], v[split:],
                       t[split] - t[split - 1] if split < n else 0.0)
    return _assemble(model, t, x, v, head, tail)


def noise_level(trials: Iterable[Trial]) -> float:
    """
    Estimate the force noise (N) from the free-space samples (x < 0) of all trials.

    Consecutive differences over ``sqrt(2)`` of the samples at ``x < -0.1 mm`` (a trial with
    more than 10 of them), their robust spread (1.4826 times the median absolute deviation).

    Parameters
    ----------
    trials : iterable of Trial
        The trials (``x`` m, ``f`` N).

    Returns
    -------
    float
        The noise's standard deviation, N; NaN without free-space samples.

    """
    parts = []
    for tr in trials:
        m = tr.x < -1e-4
        if m.sum() > 10:
            f = tr.f[m]
            parts.append(np.diff(f) / math.sqrt(2.0))   # differences remove slow bias
    if not parts:
        return float('nan')
    d = np.concatenate(parts)
    return float(1.4826 * np.median(np.abs(d - np.median(d))))


def nrmsd(measured: ArrayLike, model: ArrayLike) -> float:
    """
    Return RMSD / (max - min of the measured force) over the samples given (SPEC section 6).

    Parameters
    ----------
    measured : array_like
        The measured force, N.
    model : array_like
        The model's force at the same samples, N.

    Returns
    -------
    float
        The NRMSD, a fraction of the measured range; NaN without samples, inf when the
        measured force is constant.

    """
    measured = np.asarray(measured)
    if measured.size == 0:
        return float('nan')
    span = float(np.ptp(measured))
    rmsd = float(np.sqrt(np.mean((measured - model) ** 2)))
    return rmsd / span if span > 0 else float('inf')


def soft_l1_cost(z: np.ndarray, f_scale: float = 10.0) -> float:
    """
    Return the cost least_squares minimises with ``loss='soft_l1'`` for residuals ``z``.

    ``sum f_scale^2 (sqrt(1 + (z / f_scale)^2) - 1)``, the ``cost`` ``least_squares`` reports.

    Parameters
    ----------
    z : numpy.ndarray
        The residuals, in noise SDs (dimensionless).
    f_scale : float, default 10.0
        The loss's soft margin, noise SDs.

    Returns
    -------
    float
        The cost, dimensionless.

    """
    return float(np.sum(f_scale ** 2 * (np.sqrt(1.0 + (z / f_scale) ** 2) - 1.0)))


def _polyfit(v, y, degree, prior):
    """Fit y(v) with a polynomial of ``degree`` (coeffs low to high); pad with the prior."""
    out = list(prior)
    v = np.asarray(v, dtype=float)
    y = np.asarray(y, dtype=float)
    if degree < 0 or v.size == 0:
        return out
    rest = sum(prior[k] * v ** k for k in range(degree + 1, len(prior)))
    vref = float(np.max(np.abs(v))) or 1.0       # fit in v/vref: SI powers of v span 1e-12
    a = np.column_stack([(v / vref) ** k for k in range(degree + 1)])
    coef, *_ = np.linalg.lstsq(a, y - rest, rcond=None)
    out[:degree + 1] = [float(c) / vref ** k for k, c in enumerate(coef)]
    return out


def _pool(threads, n_items):
    """Return a thread pool for ``n_items`` independent trials, or None when serial."""
    return ThreadPoolExecutor(threads) if threads > 1 and n_items > 1 else None


def _pmap(pool, fn, items, tick=None):
    """
    ``[fn(i) for i in items]``, run on ``pool`` when given (results in order).

    ``tick(done, total)`` is called as items finish (from the worker threads).
    """
    items = list(items)
    if tick is not None:
        lock = threading.Lock()
        done = [0]
        inner = fn

        def fn(item):
            out = inner(item)
            with lock:
                done[0] += 1
                tick(done[0], len(items))
            return out
    return list(pool.map(fn, items)) if pool is not None else [fn(i) for i in items]


def _ticker(tick, stage):
    """Return ``tick`` bound to ``stage`` as a callable(done, total), or None."""
    return None if tick is None else (lambda done, total: tick(stage, done, total))
