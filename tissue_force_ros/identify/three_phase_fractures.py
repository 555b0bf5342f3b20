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
Each trial's own fracture point in the three-phase fit: where the model ruptures.

X_f(v) and the per-trial fracture scales decide which sample ruptures: a step that gradients
cannot move. :func:`fracture_scale_at` gives the scale that puts a trial's rupture on a chosen
sample; :func:`polish_fracture_scales` searches the samples around the model's and the data's
break for the least cost, under a weak prior on the trial's rupture force
(:data:`SPECIMEN_SPREAD`).
"""

from __future__ import annotations

from concurrent.futures import Executor
import math
from typing import Callable, Sequence, TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from .three_phase_base import _pmap, _simulate
from ..model import phases as ph
from ..model.effects import effect_object, seen_kinematics

if TYPE_CHECKING:
    from .fracture import FracturePoint
    from ..bag.trials import Trial
    from ..model.effects import Effects
    from ..model.three_phase import ThreePhaseParams


def _rupturing(trials, fracs, simulate, least=2):
    """
    Return the indices of the trials whose own force at rupture is fitted.

    The trials found to rupture (``fracs``; without them, those the model ruptures at the
    start, ``simulate(k)``), when ``least`` or more do: where the model is fitted too, one
    rupture alone is the scale of ``G`` (``least`` 2); against fixed coefficients (a
    left-out insertion's own scales) it is that trial's own (``least`` 1).
    """
    if any(fp is not None for fp in fracs):
        ks = [k for k, fp in enumerate(fracs) if fp is not None]
    else:
        ks = [k for k in range(len(trials))
              if simulate(k).event_indices(ph.EV_FRACTURE).size]
    return np.array(ks if len(ks) >= least else [], dtype=int)


def fracture_scale_at(params: ThreePhaseParams, trial: Trial, j: int,
                      effects: Effects | None = None,
                      tissue_force: ArrayLike | None = None) -> float:
    """
    Return the fracture scale that makes the model fracture exactly at sample ``j``.

    The threshold sits halfway between sample ``j`` and the deepest of the samples just before
    it (in depth over X_f(v); a measured pose with noise steps back and forth), so that a
    small shift of the depth the model sees (a contact offset, tissue motion, tool
    compliance, a finite-difference step) does not move the fracture by one sample; the
    simulated force is the same for any threshold in that interval. With ``effects`` the
    depth and speed are those the tissue sees (:func:`..model.effects.seen_kinematics`;
    ``tissue_force``, N per sample, the model's force while loading, for a compliance:
    :func:`loading_force`): a 0.5 mm offset is a hundred samples of a slow insertion. A
    compliance's lag is each sample's own loading force over ``k_t``, as the kernels decide a
    fracture on the intact tip's depth and speed; where ``G`` is above the force the tool's
    spring then carries, the tip rests on the fracture depth from sample ``j`` on and the
    fracture event follows once the spring reaches ``G``.

    Parameters
    ----------
    params : ThreePhaseParams
        The specimen's model (its ``X_f(v)``).
    trial : Trial
        The trial (``t`` s, ``x`` m, ``v`` m/s).
    j : int
        The sample to fracture on.
    effects : Effects, optional
        The effects, when the tissue sees other kinematics than the tool's.
    tissue_force : array_like, optional
        The model's force while loading, N per sample (for a tool compliance).

    Returns
    -------
    float
        The fracture scale ``r_k``, dimensionless.

    """
    lo_j = max(j - FRACTURE_LOOKBACK, 0)
    x, v = trial.x[lo_j:j + 1], trial.v[lo_j:j + 1]
    if effects is not None:
        # the remap from one sample earlier, for the tip's speed (the rate of its lag) at lo_j
        w0 = max(lo_j - 1, 0)
        force = 0.0
        if tissue_force is not None:     # each sample's own force: x_tip = x - F/k_t
            force = np.asarray(tissue_force, dtype=float)[w0:j + 1]
        x, v = seen_kinematics(effects, trial.t[w0:j + 1], trial.x[w0:j + 1],
                               trial.v[w0:j + 1], force)
        x, v = x[lo_j - w0:], v[lo_j - w0:]
    hi = x[-1] / params.x_fracture(v[-1])
    if j > 0:
        xf_prev = params.x_fracture(np.asarray(v[:-1], dtype=float))
        ok = (v[:-1] > 0) & (xf_prev > 0)
        if ok.any():
            lo = float(np.max(x[:-1][ok] / xf_prev[ok]))
            if lo < hi:
                return 0.5 * (lo + hi)
    return hi * (1.0 - 1e-12)


#: samples before a fracture whose depth the threshold of :func:`fracture_scale_at` clears
FRACTURE_LOOKBACK = 20


def loading_force(params: ThreePhaseParams, s_k: float, r_k: float, effects: Effects,
                  trial: Trial) -> np.ndarray | None:
    """
    Return the tissue force, N per sample, of the loading continued past the fracture.

    What :func:`fracture_scale_at` needs for a tool compliance (``x - F/k_t``) at samples past
    the model's fracture at scale ``r_k``: the same trial with the fracture postponed. None
    when ``effects`` hold no compliance (the force is then not needed).

    Parameters
    ----------
    params : ThreePhaseParams
        The specimen's model.
    s_k : float
        The trial's stiffness scale, dimensionless.
    r_k : float
        Its fracture scale, dimensionless (the simulation runs at twice it).
    effects : Effects
        The effects in the model.
    trial : Trial
        The trial (``t`` s, ``x`` m, ``v`` m/s).

    Returns
    -------
    numpy.ndarray or None
        The tissue force, N per sample, or None when no effect's depth remap reads it (a
        tool compliance's does).

    """
    if not any(effect_object(n).remap_needs_force for n in effects):
        return None
    return _simulate(params.scaled(s_k, 2.0 * r_k), effects, trial).tissue_force


def l1_cost(z: np.ndarray) -> float:
    """
    Return the sum of absolute residuals ``z`` (the fracture search's default score).

    Parameters
    ----------
    z : numpy.ndarray
        The residuals, in noise SDs (dimensionless).

    Returns
    -------
    float
        ``sum |z|``, dimensionless.

    """
    return float(np.sum(np.abs(z)))


#: samples either way of the model's fracture (and of the data's break) the search tries
FRACTURE_REACH = 8


#: relative spread of a trial's rupture force about the specimen's, a weak Gaussian prior that
#: decides only what the data leave open: with three speeds or fewer G(v) passes through
#: every rupture and trades with the trials' own scales
SPECIMEN_SPREAD = 0.02


def speed_groups(speeds: ArrayLike, rel: float = 0.01) -> np.ndarray:
    """
    Return the index of each trial's distinct speed, numbered from 0 in order of speed.

    Speeds within ``rel`` of the fastest are one.

    Parameters
    ----------
    speeds : array_like
        Each trial's speed, m/s.
    rel : float, default 0.01
        Width of a group, a fraction of the fastest speed.

    Returns
    -------
    numpy.ndarray
        Each trial's group (int), 0 the slowest.

    """
    v = np.asarray(speeds, dtype=float)
    if v.size == 0:
        return np.zeros(0, dtype=int)
    key = np.round(v / max(float(np.max(np.abs(v))), 1e-12) / rel).astype(int)
    return np.unique(key, return_inverse=True)[1].astype(int)


def polish_fracture_scales(trials: Sequence[Trial], params: ThreePhaseParams, s: ArrayLike,
                           r: ArrayLike, effects_of: Callable[[int], Effects], sigma: float,
                           reach: int = FRACTURE_REACH,
                           fracs: Sequence[FracturePoint | None] | None = None,
                           pool: Executor | None = None,
                           tick: Callable[[int, int], None] | None = None,
                           cost: Callable[[np.ndarray], float] = l1_cost,
                           specimen: ArrayLike | None = None) -> np.ndarray:
    """
    Move each trial's fracture to the neighbouring sample that fits best.

    The fracture sample is a step function of the fracture scale, so gradients cannot place
    it; this discrete search over the samples around the model's fracture does, with the
    model (not a detector) deciding. Returns the new scales. ``cost`` scores the residuals
    over ``sigma`` (the diagnosis passes the soft-L1 loss its least_squares minimises: an L1
    score prefers leaving a two-sample misplaced drop to shifting the small residuals of the
    whole cut). Trials are searched in parallel on ``pool`` when given; ``tick(done, total)``
    is told as each finishes. ``specimen``: the trials' fracture-force and cutting scales
    (rows 0 and 1; default 1).

    Parameters
    ----------
    trials : sequence of Trial
        The trials (``t`` s, ``x`` m, ``v`` m/s, ``f`` N).
    params : ThreePhaseParams
        The specimen's model.
    s : array_like
        Each trial's stiffness scale, dimensionless.
    r : array_like
        Each trial's fracture scale, dimensionless (the search's start).
    effects_of : callable
        ``k ->`` the effects of trial ``k``.
    sigma : float
        The force noise the residuals are divided by, N.
    reach : int, default :data:`FRACTURE_REACH`
        Samples either way of the model's fracture (and of the data's break) tried.
    fracs : sequence of FracturePoint or None, optional
        The data's fracture of each trial (None in it: the data show no rupture, and a
        fracture past the deepest sample is tried too).
    pool : concurrent.futures.Executor, optional
        Where the trials are searched (None: in this thread).
    tick : callable, optional
        ``tick(done, total)``, told as each trial finishes (from the worker threads).
    cost : callable, default :func:`l1_cost`
        Scores the residuals over ``sigma`` (lower is better).
    specimen : array_like, optional
        The trials' fracture-force and cutting scales, shape ``(2, n)`` (default 1).

    Returns
    -------
    numpy.ndarray
        Each trial's new fracture scale, dimensionless.

    """
    r = np.array(r, dtype=float)
    sp = (np.ones((2, len(trials))) if specimen is None
          else np.asarray(specimen, dtype=float).reshape(2, len(trials)))

    def search(k):
        tr = trials[k]
        eff = effects_of(k)
        sim = _simulate(params.scaled(s[k], r[k], *sp[:, k]), eff, tr)
        idx = sim.event_indices(ph.EV_FRACTURE)
        if idx.size == 0:
            return r[k]
        j0 = int(idx[0])
        best = (cost((sim.force - tr.f) / sigma), r[k])
        f_load = loading_force(params, s[k], r[k], eff, tr)
        centres = {j0}
        if fracs is not None and k < len(fracs) and fracs[k] is not None:
            centres.add(int(fracs[k].index))   # also look where the data break is
        cands = sorted({j for c in centres
                        for j in range(max(1, c - reach), min(tr.x.size, c + reach + 1))})
        scales = [fracture_scale_at(params, tr, j, eff, f_load) for j in cands
                  if j != j0 and tr.v[j] > 0 and tr.x[j] > 0
                  and params.x_fracture(tr.v[j]) > 0]
        if fracs is not None and k < len(fracs) and fracs[k] is None and tr.x[j0] > 0:
            # the data show no rupture: also a fracture point past the deepest sample
            scales.append(r[k] * NO_RUPTURE_MARGIN * float(np.max(tr.x)) / float(tr.x[j0]))
        # a fracture scale is a positive factor on X_f(v): where the depth or speed the tissue
        # sees (an offset, a motion, a compliance remaps them) puts no rupture ahead, the
        # sample is no candidate (a negative scale's log stopped the joint fit)
        for rk in (rk for rk in scales if math.isfinite(rk) and rk > 0):
            c = cost((_simulate(params.scaled(s[k], rk, *sp[:, k]), eff, tr).force - tr.f)
                     / sigma)
            if c < best[0]:
                best = (c, rk)
        return best[1]

    return np.array(_pmap(pool, search, range(len(trials)), tick), dtype=float)


#: a trial that does not rupture gets its fracture point this factor past its deepest sample
NO_RUPTURE_MARGIN = 1.05
