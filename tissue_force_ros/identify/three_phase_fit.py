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
Fit the three-phase model to recorded insertions: staged like paper 000, then jointly.

Stages: (1) fracture point per trial (:mod:`.fracture`); (2) deformation ``a1..a3, K1,
tau_s`` from the pre-fracture parts of all trials (linear least squares for each ``tau_s``,
then a 1-D search); (3) ``X_f(v)`` and ``G(v)`` regressions across speeds, (4) the cutting
slope ``a(v)`` per trial and across speeds, with polynomial degrees limited by the number of
distinct speeds (coefficients the data cannot pin down are held at their prior and flagged);
(5) a joint ``scipy.optimize.least_squares`` refinement (bounds, robust soft-L1 loss, sparse
finite-difference Jacobian) of the free model parameters and per-trial specimen scales
(force scale ``s_k`` and fracture-depth scale ``r_k``, geometric means fixed to 1), so specimen
variability is neither averaged into bias nor mistaken for missing physics.

The stages live in :mod:`.three_phase_staged` (1-4), :mod:`.three_phase_joint` (5) and
:mod:`.three_phase_fractures` (each trial's rupture sample), on :mod:`.three_phase_base`
(results, parameter names, simulation); their public names are importable from here as
before.
"""

from __future__ import annotations

from typing import Callable, Iterable, Sequence, TYPE_CHECKING

import numpy as np

from . import blas
from .three_phase_base import (_flat, _polyfit, _pool, continue_simulation,  # noqa: F401
                               noise_level, nrmsd, param_names, soft_l1_cost, split_simulation,
                               ThreePhaseFit, TrialFit)
from .three_phase_fractures import (FRACTURE_REACH, fracture_scale_at,  # noqa: F401
                                    polish_fracture_scales, SPECIMEN_SPREAD, speed_groups)
from .three_phase_joint import DROP_MOVERS, fracture_shift, natural_units, refine  # noqa: F401
from .three_phase_staged import _fit_staged, deformation_stage, unit_viscous_force  # noqa: F401
from ..model.effects import Effects
from ..model.three_phase import ThreePhaseParams

if TYPE_CHECKING:
    from ..bag.trials import Trial


#: Model evaluations of :func:`fit_three_phase`'s joint refinement after the staged estimates.
STAGED_NFEV = 30


def fit_three_phase(trials: Iterable[Trial], prior: ThreePhaseParams | None = None,
                    effects: Effects | None = None, fit_effects: Sequence[str] = (),
                    progress: Callable[[str], None] | None = None,
                    max_nfev: int = STAGED_NFEV, threads: int = 2,
                    tick: Callable[[str, int, int], None] | None = None,
                    blas_threads: int | None = None,
                    fracture_indices: Sequence[int | None] | None = None) -> ThreePhaseFit:
    """
    Fit the three-phase model (and optionally effect parameters) to ``trials``.

    Parameters
    ----------
    trials : iterable of Trial
        Objects with ``t, x, v, f`` arrays (SI: s, m, m/s, N) and ``bag``, ``index``.
    prior : ThreePhaseParams, optional
        Used for starting values and for coefficients the data cannot identify (default:
        speed-independent X_f, G and a(v)).
    effects : Effects, optional
        Effects held in the model (their parameters fitted if in ``fit_effects``).
    fit_effects : sequence of str, default ()
        Names of effects whose parameters are fitted jointly.
    progress : callable, optional
        ``progress(stage: str)`` for progress reporting.
    max_nfev : int, default :data:`STAGED_NFEV`
        Model evaluations of the joint refinement after the staged estimates.
    threads : int, default 2
        Trials processed in parallel in every stage (results do not depend on it).
    tick : callable, optional
        ``tick(stage, done, total)`` told the trials (or, in the joint refinement, the model
        evaluations) done within a stage; may be called from worker threads.
    blas_threads : int, optional
        Limit numpy's and scipy's OpenBLAS pools to this many threads during the fit (None:
        leave them as they are). Faster on a loaded machine, but the fitted values depend on
        the BLAS thread count (see :mod:`.blas` and docs/identify.md).
    fracture_indices : sequence of int or None, optional
        Each trial's fracture sample, when known (an entry None: found from the data, as
        without the option); the staged estimates start from these.

    Returns
    -------
    ThreePhaseFit
        The fit: parameters (SI), specimen scales, effects, standard errors, statistics.

    Raises
    ------
    ValueError
        With the reason when the data cannot be fitted (no trials; a trial without contact,
        its depth never > 0).

    """
    say = progress or (lambda msg: None)
    trials = list(trials)
    if not trials:
        raise ValueError('no trials to fit: no insertion found in the bags')
    effects = effects.copy() if effects is not None else Effects()
    prior = prior or ThreePhaseParams([0, 0, 0], 0.0, 0.02, [0.01, 0, 0], [1.0, 0, 0],
                                      [0] * 5, 0.0, 1e-3)
    for tr in trials:
        if not np.any(tr.x > 0):
            raise ValueError(f'{tr.bag} insertion {tr.index}: no contact found (depth never > 0)')
    pool = _pool(threads, len(trials))
    try:
        with blas.limit(blas_threads):
            return _fit_staged(trials, prior, effects, fit_effects, say, max_nfev, threads,
                               pool, tick, fracture_indices)
    finally:
        if pool is not None:
            pool.shutdown()
