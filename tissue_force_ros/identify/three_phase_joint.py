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
The joint refinement of the three-phase fit: model, specimen scales and effects at once.

One ``scipy.optimize.least_squares`` problem (:class:`_JointProblem`: bounds, robust soft-L1
loss, a sparse forward-difference Jacobian by block) of the free model coefficients, per trial
the specimen scales (stiffness ``s_k``, fracture depth ``r_k``, rupture force, cutting law;
geometric means anchored at 1), the effect parameters and the per-recording ones; then the
fracture search (:mod:`.three_phase_fractures`), a second shorter solve where it moved a
rupture, and the statistics (white and HAC standard errors, correlations, BIC).
"""

from __future__ import annotations

import math
from typing import Callable, Mapping, Sequence, TYPE_CHECKING

import numpy as np
from scipy.sparse import csr_matrix

from . import blas
from .fit_core import (bic_of, Column, correlations, covariance, forward_jacobian, Layout,
                       ParameterVector, Recordings, robust_sd, solve, standard_errors, uncertainty)
from .per_recording import effect_keys
from .population import population_term
from .three_phase_base import (_flat, _pmap, _pool, _simulate, _ticker, _unflat,
                               continue_simulation, noise_level, nrmsd, param_names,
                               split_simulation, ThreePhaseFit, TrialFit)
from .three_phase_fractures import (_rupturing, fracture_scale_at, loading_force,
                                    polish_fracture_scales, SPECIMEN_SPREAD, speed_groups)
from ..bag.trials import insertion_speed
from ..model import phases as ph
from ..model.effects import BUILTIN_EFFECTS, effect_object, Effects, seen_kinematics
from ..model.three_phase import ThreePhaseModel

if TYPE_CHECKING:
    from .fracture import FracturePoint
    from ..bag.trials import Trial
    from ..model.three_phase import ThreePhaseParams


def _start_beta(start, log_s, log_c):
    """
    Return the starting exponent of the cutting law's stiffness scaling.

    The start's own (a fit), else read off its trials' scales (``c_k = s_k^(beta - 1)``), else 1.
    """
    beta = getattr(start, 'cutting_follows_stiffness', None)
    if beta is not None and math.isfinite(beta):
        return float(beta)
    ss = float(log_s @ log_s)
    if ss > 1e-8 and np.any(log_c != 0):
        return float(np.clip(1.0 + float(log_s @ log_c) / ss, -1.0, 2.0))
    return 1.0


def natural_units(trials: Sequence[Trial]) -> np.ndarray:
    """
    Return the natural scale of every flat coefficient, from the data's force, depth and speed.

    The joint fit optimises coefficients divided by these scales, so each is O(1) whether its
    starting value is 8.8e3 N/m or 0 (an a(v) term the staged fit could not see).

    Parameters
    ----------
    trials : sequence of Trial
        The trials (``x`` m, ``v`` m/s, ``f`` N); their largest ``|f|``, ``x`` and ``|v|``
        set the scales.

    Returns
    -------
    numpy.ndarray
        One scale per flat coefficient (:func:`param_names` order), each in its
        coefficient's SI unit (``tau_s``: 0.1 s, ``delta_back``: 1 mm).

    """
    f_ref = max(max(float(np.max(np.abs(tr.f))) for tr in trials), 1e-9)
    x_ref = max(max(float(np.max(tr.x)) for tr in trials), 1e-6)
    v_ref = max(max(float(np.max(np.abs(tr.v))) for tr in trials), 1e-9)
    units = [f_ref / x_ref ** (k + 1) for k in range(3)]          # fs_coeffs
    units += [f_ref / x_ref, 0.1]                                  # K1, tau_s
    units += [x_ref / v_ref ** k for k in range(3)]                # xf_coeffs
    units += [f_ref / v_ref ** k for k in range(3)]                # ff_coeffs
    units += [f_ref / x_ref / v_ref ** k for k in range(5)]        # cut_slope_coeffs
    units += [f_ref, 1e-3]                                         # f_floor, delta_back
    return np.array(units)


def fracture_shift(effects: Effects, t: float, x: float, v: float, f: float) -> float:
    """
    Return how far, m, the depth the tissue sees at a measured drop lies short of ``x``.

    At a drop measured at time ``t``, depth ``x`` and speed ``v``, with ``f`` the tissue force
    the tissue was loaded with at that sample: a contact offset, tissue motion and a tool
    compliance remap the depth the tissue sees (``x0``, ``A sin(2 pi f t + phi)``, ``f / k_t``:
    the implicit lag of the sample's own force, which for a fracture is the intact tip's, as
    the kernels decide it); a sensor delay shows a fracture that happened ``delay`` earlier,
    ``v delay`` shallower.

    Parameters
    ----------
    effects : Effects
        The effects in the model.
    t : float
        Time of the drop, s.
    x : float
        Measured depth, m.
    v : float
        Speed, m/s.
    f : float
        Loading tissue force at the drop's sample (the fracture postponed), N.

    Returns
    -------
    float
        The shift, m (positive: the tissue sees a shallower depth).

    """
    shift = x - float(seen_kinematics(effects, t, x, v, f)[0])
    return shift + v * sum(effect_object(n).time_shift(effects[n]) for n in effects)


# the effects fracture_shift knows
DROP_MOVERS = tuple(e.name for e in BUILTIN_EFFECTS if e.moves_fracture)


def refine(trials: Sequence[Trial], params: ThreePhaseParams,
           held: Mapping[str, str] | None = None, effects: Effects | None = None,
           fit_effects: Sequence[str] = (), per_bag: Sequence[tuple[str, str]] = (),
           start: ThreePhaseFit | None = None,
           fracs: Sequence[FracturePoint | None] | None = None,
           progress: Callable[[str], None] | None = None, max_nfev: int = 60,
           sigma: float | None = None, fit_model: bool = True, threads: int = 2,
           anchor_scales: bool = True, tether: float = 0.0,
           tick: Callable[[str, int, int], None] | None = None,
           blas_threads: int | None = None) -> ThreePhaseFit:
    """
    Jointly refine three-phase parameters, per-trial specimen scales and effect parameters.

    Parameters
    ----------
    trials : sequence of Trial
        The trials (``t, x, v, f`` arrays, SI; ``bag``, ``index``).
    params : ThreePhaseParams
        Starting ThreePhaseParams.
    held : dict of str to str, optional
        ``{flat name: reason}`` of model coefficients kept fixed.
    effects : Effects, optional
        Effects in the model (values used as starting values; default none).
    fit_effects : sequence of str, default ()
        Names of effects whose parameters are estimated.
    per_bag : sequence of tuple, default ()
        ``(effect, parameter)`` pairs with one value per recording (bag), e.g.
        ``('tissue_motion', 'phi')``; starting values from ``effects``.
    start : ThreePhaseFit, optional
        A previous ThreePhaseFit to warm-start the scales (and per-bag values).
    fracs : sequence of FracturePoint or None, optional
        Each trial's fracture found in the data (None: not seen; default none for every
        trial).
    progress : callable, optional
        ``progress(stage: str)`` for progress reporting.
    max_nfev : int, default 60
        Most residual evaluations of the solve.
    sigma : float, optional
        Force noise the residual is divided by, N (default: :func:`noise_level` of the
        trials, or 1e-3 of the force range where that is not positive).
    fit_model : bool, default True
        False keeps the model coefficients at ``params`` (fit only the rest).
    threads : int, default 2
        Trials simulated in parallel (numba kernels release the GIL).
    anchor_scales : bool, default True
        Pin the geometric means of the specimen scales to 1 (False to fit the scales of
        held-out trials against fixed model coefficients).
    tether : float, default 0.0
        Weight of residual rows pulling the model coefficients (in natural units) towards
        their starting values; a leave-one-out fold uses it so that directions the remaining
        insertions cannot see keep the full-data values instead of drifting.
    tick : callable, optional
        ``tick(stage, done, total)`` told the model evaluations of the joint refinement and
        the trials of the fracture search as they finish.
    blas_threads : int, optional
        Limit the OpenBLAS pools during the refinement (None: as they are; see
        :func:`fit_three_phase`).

    Returns
    -------
    ThreePhaseFit
        The refined fit.

    """
    with blas.limit(blas_threads):
        return _refine(trials, params, held, effects, fit_effects, per_bag, start, fracs,
                       progress, max_nfev, sigma, fit_model, threads, anchor_scales, tether,
                       tick)


#: the model coefficients that act from the fracture on (their Jacobian columns simulate from
#: the state kept just before each trial's fracture)
POST_FRACTURE = ('ff_coeffs', 'cut_slope_coeffs', 'f_floor', 'delta_back')


class _JointProblem:
    """
    The three-phase joint fit's residual over ``theta`` and its Jacobian.

    theta (blocks of :attr:`layout`): free model coefficients (``model``, multipliers of
    :func:`natural_units`) | per trial: log stiffness scale, log fracture scale, log
    fracture-force scale, log cutting scale (``stiffness``, ``fracture``, ``fracture_force``,
    ``cutting``) | effect parameters (``effects``) | per-recording effects (``per_recording``)
    | ``beta`` last: the exponent of the cutting law's stiffness scaling. Fitting the model, a
    trial's cutting law is a(v) s_k^beta (its scale c_k = s_k^(beta - 1)): beta 1 when the
    whole force follows the stiffness, 0 when the cutting law is the specimen's whatever the
    trial's stiffness (both readings of SPEC section 4 are met in recordings made elsewhere);
    one coefficient where a scale per trial would trade with a(v) and with the effects.
    Against fixed coefficients (a left-out insertion) c_k is the trial's own (not ``tied``).

    The residual: the data over ``sigma``, then the extra rows (:meth:`extra_rows`).
    """

    def __init__(self, trials, params, held, effects, fit_effects, per_bag, sigma, fit_model,
                 anchor_scales, tether, pool):
        self.trials, self.p, self.effects, self.tether = trials, params, effects, tether
        self.names = param_names()
        self.base = _flat(params)
        # X_f(v) and the fracture scales set which sample fractures: a step function that
        # gradients cannot move. They come from the fracture regression and the discrete
        # search (polish_fracture_scales), and stay fixed inside least_squares.
        self.free_idx = [i for i, n in enumerate(self.names)
                         if n not in held and not n.startswith('xf_coeffs')] if fit_model else []
        # optimise dimensionless multipliers of the starting values: the SI coefficients span
        # 1e-2 to 1e15, which would make the step-size tests of least_squares meaningless
        self.unit = natural_units(trials)[self.free_idx]
        self.n_tr = n_tr = len(trials)
        self.rec = Recordings(trials)
        self.eff_keys, bag_keys = effect_keys(fit_effects, set(per_bag))
        self.tied = bool(fit_model)
        self.layout = lay = Layout()
        for name, size in (('model', len(self.free_idx)), ('stiffness', n_tr),
                           ('fracture', n_tr), ('fracture_force', n_tr), ('cutting', n_tr)):
            lay.add(name, size)
        lay.add_effects('effects', self.eff_keys)
        lay.add_per_recording('per_recording', bag_keys, len(self.rec))
        self.o_beta = lay.add('beta', 1).start
        # each trial's fracture is pinned to the measured drop: while an effect that moves the
        # drop (offset, motion, compliance, delay: fracture_shift) changes, the fracture scale
        # follows so the drop stays on its sample; otherwise a finite-difference step in x0
        # that crosses a sample boundary gives a derivative of a whole drop and stalls the fit
        self.pins = [None] * n_tr   # (t, x, v, f at the drop, shift at the pin) per trial
        self.starts = np.concatenate([[0], np.cumsum([tr.t.size for tr in trials])]).astype(int)
        self.sigma = sigma
        self.n_data = int(self.starts[-1])
        # weight pinning the geometric means of the scales
        self.anchor = 10.0 * math.sqrt(self.n_data) if anchor_scales else 0.0
        self.pool = pool
        # a trial's own cutting law: among the trials of one speed their cutting scales have a
        # geometric mean of 1 (a(v) takes the speed's mean); a trial alone at its speed has the
        # weak prior of the rupture force instead (a(v) takes what it can, the scale what a
        # polynomial through the speeds cannot: a cutting law that does not follow the
        # stiffness)
        self.groups = speed_groups([insertion_speed(tr) for tr in trials])
        self.n_grp = int(self.groups.max()) + 1 if self.groups.size else 0
        self.o_t = 2 + n_tr + self.n_grp                    # first tether row after the data
        self.n_rows = self.n_data + self.o_t + (len(self.free_idx) if tether > 0 else 0)
        self.post_fracture = {j for j, i in enumerate(self.free_idx)
                              if self.names[i].startswith(POST_FRACTURE)}
        self.post_fracture |= set(lay.columns('fracture_force')) | set(lay.columns('cutting'))
        self.post_fracture |= {self.o_beta}
        self.split_at = [None] * n_tr   # fracture sample of each trial at the last Jacobian
        self.theta0 = None              # the start, which the tether rows pull towards
        self.evals = 0

    def unpack(self, theta):
        """Return ``(params, s, r, effects, [fracture-force; cutting] scales)`` at ``theta``."""
        lay = self.layout
        vec = self.base.copy()
        vec[self.free_idx] = theta[lay['model']] * self.unit
        q = _unflat(vec, self.p)
        q.tau_s = abs(q.tau_s) + 1e-6
        eff = lay.with_effects(self.effects, theta)
        r = np.exp(theta[lay['fracture']])
        for k, pin in enumerate(self.pins):
            if pin is not None:
                t_d, x_d, v_d, f_d, shift0 = pin
                now = fracture_shift(self.trial_effects(eff, theta, k), t_d, x_d, v_d, f_d)
                r[k] *= max(x_d - now, 0.1 * (x_d - shift0)) / (x_d - shift0)
        # the fracture-force and cutting scales of each trial: row 0 and row 1
        sp = theta[lay.span('fracture_force', 'cutting')].reshape(2, self.n_tr)
        if self.tied:
            sp = np.vstack([sp[0], sp[1] + (theta[self.o_beta] - 1.0) * theta[lay['stiffness']]])
        return q, np.exp(theta[lay['stiffness']]), r, eff, np.exp(sp)

    def pin_at(self, theta):
        """Pin every trial's fracture to the drop of the model at ``theta``."""
        self.pins[:] = [None] * self.n_tr
        q, s, r, eff, _ = self.unpack(theta)
        for k, tr in enumerate(self.trials):
            eff_k = self.trial_effects(eff, theta, k)
            if not any(n in eff_k for n in DROP_MOVERS):
                continue
            sim = _simulate(q.scaled(s[k], r[k]), eff_k, tr)
            idx = sim.event_indices(ph.EV_FRACTURE)
            if idx.size == 0:
                continue
            j = int(idx[0])
            # a compliance's lag at the drop: the loading force of that sample itself
            load = loading_force(q, s[k], r[k], eff_k, tr)
            f_j = sim.tissue_force[max(j - 1, 0)] if load is None else load[j]
            drop = (tr.t[j], tr.x[j], tr.v[j], float(f_j))
            shift0 = fracture_shift(eff_k, *drop)
            if tr.x[j] - shift0 > 0:
                self.pins[k] = drop + (shift0,)

    def trial_effects(self, eff, theta, k):
        """Return ``eff`` with trial ``k``'s per-recording values at ``theta``."""
        return self.rec.trial_effects(eff, self.layout, theta, k)

    def trial_residual(self, k, q, s_k, r_k, sp_k, eff):
        """Return trial ``k``'s residual over ``sigma``."""
        tr = self.trials[k]
        return (_simulate(q.scaled(s_k, r_k, *sp_k), eff, tr).force - tr.f) / self.sigma

    def data_residuals(self, theta):
        """Return ``{trial: residual over sigma}`` at ``theta``."""
        q, s, r, eff, sp = self.unpack(theta)

        def one(k):
            return k, self.trial_residual(k, q, s[k], r[k], sp[:, k],
                                          self.trial_effects(eff, theta, k))
        ks = range(self.n_tr)
        return dict(self.pool.map(one, ks) if self.pool is not None else map(one, ks))

    def group_weight(self, grp):
        """Return the weight of the cutting-scale anchor row of speed group ``grp``."""
        return (self.anchor if np.count_nonzero(self.groups == grp) >= 2
                else 1.0 / SPECIMEN_SPREAD)

    def extra_rows(self, theta, out):
        """
        Fill the rows after the data.

        Scale anchor, fixed zero, fracture-force prior, cutting scale anchors per speed, tether.
        """
        lay, n_tr = self.layout, self.n_tr
        out[0] = self.anchor * theta[lay['stiffness']].mean()
        out[1] = 0.0   # fracture scales are placed by the discrete search
        out[2:2 + n_tr] = theta[lay['fracture_force']] / SPECIMEN_SPREAD
        for grp in range(self.n_grp):
            members = self.groups == grp           # the rupturing trials of that speed
            out[2 + n_tr + grp] = (self.group_weight(grp) * theta[lay['cutting']][members].mean()
                                   if members.any() else 0.0)
        if self.tether > 0:
            nf = len(self.free_idx)
            out[self.o_t:] = self.tether * (theta[:nf] - self.theta0[:nf])
        return out

    def residuals(self, theta):
        """Return the residual at ``theta``: the data's, then the extra rows."""
        out = np.empty(self.n_rows)
        for k, rk in self.data_residuals(theta).items():
            out[self.starts[k]:self.starts[k + 1]] = rk
        self.extra_rows(theta, out[self.n_data:])
        return out

    def counted(self, tick, total, stage):
        """Return :meth:`residuals` that tells ``tick`` how many evaluations it has made."""
        if tick is None:
            return self.residuals
        self.evals = 0

        def fun(theta):
            out = self.residuals(theta)
            self.evals += 1
            tick(stage, min(self.evals, total), total)
            return out
        return fun

    def _base_one(self, k, unpacked, theta):
        q, s, r, eff, sp = unpacked
        trials = self.trials
        model = ThreePhaseModel(q.scaled(s[k], r[k], *sp[:, k]),
                                self.trial_effects(eff, theta, k), check=False)
        sim, keep = split_simulation(model, trials[k], self.split_at[k])
        idx = sim.event_indices(ph.EV_FRACTURE)
        # no fracture: G(v) and a(v) act nowhere, the whole trial is the kept head
        return ((sim.force - trials[k].f) / self.sigma, keep,
                int(idx[0]) if idx.size else trials[k].t.size)

    def jacobian(self, theta, vec, columns):
        """
        Forward differences that re-simulate only the trials a parameter touches.

        Every (column, trial) simulation of one Jacobian goes to the pool as one batch, so
        both cores stay busy; the columns are assembled in a fixed order, so the matrix is the
        same whatever the number of threads. The base point is simulated in two runs split at
        each trial's fracture sample of the previous Jacobian; the G(v) and a(v) columns then
        simulate from the kept state only (the same bits as whole runs).
        """
        unpacked = self.unpack(theta)
        based = _pmap(self.pool, lambda k: self._base_one(k, unpacked, theta), range(self.n_tr))
        base_r = np.empty(self.n_rows)
        keeps = []
        for k, (rk, keep, frac) in enumerate(based):
            base_r[self.starts[k]:self.starts[k + 1]] = rk
            keeps.append(keep)
            self.split_at[k] = frac      # where the next Jacobian splits this trial
        self.extra_rows(theta, base_r[self.n_data:])

        def one(j, k, th, unpacked):
            q, s, r, eff, sp = unpacked
            if j in self.post_fracture and keeps[k] is not None:
                model = ThreePhaseModel(q.scaled(s[k], r[k], *sp[:, k]),
                                        self.trial_effects(eff, th, k), check=False)
                return ((continue_simulation(model, self.trials[k], keeps[k]).force
                         - self.trials[k].f) / self.sigma)
            return self.trial_residual(k, q, s[k], r[k], sp[:, k],
                                       self.trial_effects(eff, th, k))
        return forward_jacobian(theta, base_r, columns, vec, self.unpack, one, self.pool,
                                self.starts, self.extra_rows)


def _start_scales(prob, start, fracs):
    """Return the start log scales ``(z0, w0, g0, c0)`` and ``beta0``."""
    n_tr, p, trials = prob.n_tr, prob.p, prob.trials
    z0, w0, g0, c0 = np.zeros(n_tr), np.zeros(n_tr), np.zeros(n_tr), np.zeros(n_tr)
    for k, fp in enumerate(fracs):   # without a warm start, fracture where it was detected
        if fp is not None and p.x_fracture(trials[k].v[fp.index]) > 0:
            w0[k] = math.log(fracture_scale_at(p, trials[k], fp.index))
    if start is not None and len(start.trials) == n_tr:
        z0 = np.log([tf.stiffness_scale for tf in start.trials])
        w0 = np.log([tf.fracture_scale for tf in start.trials])
        g0 = np.log([getattr(tf, 'fracture_force_scale', 1.0) for tf in start.trials])
        c0 = np.log([getattr(tf, 'cutting_scale', 1.0) for tf in start.trials])
    beta0 = _start_beta(start, z0, c0)
    if prob.tied:
        c0 = np.zeros(n_tr)      # the cutting scales follow from beta and the stiffness
    return z0, w0, g0, c0, beta0


def _start_vector(prob, start, fracs, held, fit_model):
    """
    Return the :class:`.fit_core.ParameterVector` of ``prob`` and the rupturing trials.

    A trial's own force at rupture is free where two or more trials rupture (one alone is the
    scale of G itself); a trial without rupture has no cut to scale: its scales are held.
    """
    lay, trials, n_tr = prob.layout, prob.trials, prob.n_tr
    z0, w0, g0, c0, beta0 = _start_scales(prob, start, fracs)
    eff0 = np.array([prob.effects[n][k] for n, k in prob.eff_keys]) if prob.eff_keys \
        else np.zeros(0)
    bag0 = np.array(prob.rec.start_values(lay.recording_keys, prob.effects, start))
    vec = ParameterVector.unbounded(lay, lay.pack(
        model=prob.base[prob.free_idx] / prob.unit, stiffness=z0, fracture=w0,
        fracture_force=g0, cutting=c0, effects=eff0, per_recording=bag0, beta=[beta0]))
    base_q = _unflat(prob.base, prob.p)
    g_free = _rupturing(trials, fracs, lambda k: _simulate(
        base_q.scaled(math.exp(z0[k]), math.exp(w0[k])), prob.effects, trials[k]),
        least=2 if fit_model else 1)
    prob.groups[np.setdiff1d(np.arange(n_tr), g_free)] = -1   # no cut: no cutting scale
    _bounds(prob, vec, g_free, held)
    vec.bring_inside()
    prob.theta0 = vec.value
    prob.pin_at(vec.value)
    _steps_and_scales(prob, vec)
    return vec, g_free


def _bounds(prob, vec, g_free, held):
    """Set the bounds of ``vec``; hold the columns that do not vary in this fit."""
    lay, lower, upper, unit = prob.layout, vec.lower, vec.upper, prob.unit
    for j, i in enumerate(prob.free_idx):
        name = prob.names[i]
        if name in ('K1', 'fs_coeffs[0]'):   # F_S rises from the surface: a1 >= 0
            lower[j] = 0.0
        if name == 'tau_s':
            lower[j], upper[j] = 1e-4 / unit[j], 100.0 / unit[j]
        if name == 'f_floor':
            lower[j] = 0.0
        if name == 'delta_back':
            lower[j], upper[j] = 1e-5 / unit[j], 0.05 / unit[j]
    lower[lay['stiffness']] = -3.0
    upper[lay['stiffness']] = 3.0
    own = lay.span('fracture_force', 'cutting')
    lower[own] = -1.0
    upper[own] = 1.0
    for k in np.setdiff1d(np.arange(prob.n_tr), g_free):   # no rupture, no cut to scale: held
        for j in (lay.start('fracture_force') + k, lay.start('cutting') + k):
            vec.hold(j)
    if prob.tied:
        vec.hold(lay['cutting'], 0.0)
        lower[prob.o_beta], upper[prob.o_beta] = -1.0, 2.0
    if not prob.tied or 'cutting_follows_stiffness' in held:
        vec.hold(prob.o_beta)
    vec.set_effect_bounds()
    vec.hold(lay['fracture'])


def _steps_and_scales(prob, vec):
    """Set the forward-difference steps and the ``x_scale`` of ``vec``."""
    lay, steps = prob.layout, vec.step
    for j, i in enumerate(prob.free_idx):
        if prob.names[i].startswith('xf_coeffs'):
            steps[j] = 1e-2
    steps[lay['fracture']] = 1e-2
    vec.set_effect_steps()
    steps[prob.o_beta] = 1e-2
    vec.scale[lay.span('stiffness', 'cutting')] = 0.05   # typical specimen variability
    vec.set_effect_scales()


def _columns(prob, vec, g_free):
    """
    Return the Jacobian's :class:`.fit_core.Column` s: global first, then local.

    A local column moves the trials it touches and at most one extra row (a scale's anchor
    or prior), by a known derivative.
    """
    lay, n_tr, n_data = prob.layout, prob.n_tr, prob.n_data
    beta_free = vec.varies(prob.o_beta) and g_free.size > 0
    glob_idx = list(lay.columns('model')) + list(lay.columns('effects'))
    cols = [Column(j, None) for j in glob_idx + ([prob.o_beta] if beta_free else [])]
    for k in range(n_tr):
        cols.append(Column(lay.start('stiffness') + k, [k], (n_data, prob.anchor / n_tr)))
    for k in g_free:
        cols.append(Column(lay.start('fracture_force') + k, [k],
                           (n_data + 2 + k, 1.0 / SPECIMEN_SPREAD)))
        if not prob.tied:
            grp = prob.groups[k]
            cols.append(Column(lay.start('cutting') + k, [k],
                               (n_data + 2 + n_tr + grp, prob.group_weight(grp)
                                / np.count_nonzero(prob.groups == grp))))
    for j in range(len(lay.recording_keys)):
        for b in range(len(prob.rec)):
            cols.append(Column(lay.recording_column(j, b), prob.rec.trials_of(b)))
    return cols


def _solve(prob, vec, g_free, fracs, max_nfev, say, tick):
    """
    Return the ``least_squares`` result of the joint fit, with the fracture search.

    After the first solve, each trial's fracture sample is placed by a discrete search
    (:func:`polish_fracture_scales`); where it moved, the rest follows in a second, shorter
    solve with the fracture samples held, kept when it lowers the cost.
    """
    lay = prob.layout
    columns = _columns(prob, vec, g_free)

    def jac(theta):
        return prob.jacobian(theta, vec, columns)
    res = solve(prob.counted(tick, max_nfev, 'joint refinement'), vec.value, jac,
                (vec.lower, vec.upper), vec.scale, max_nfev)
    res.x = lay.wrap(res.x)
    q, s, r, eff, sp = prob.unpack(res.x)
    say('fracture search')
    r_new = polish_fracture_scales(prob.trials, q, s, r,
                                   lambda k: prob.trial_effects(eff, res.x, k), prob.sigma,
                                   fracs=fracs, pool=prob.pool,
                                   tick=_ticker(tick, 'fracture search'), specimen=sp)
    if not np.any(r_new != r):
        return res
    theta1 = res.x.copy()
    theta1[lay['fracture']] = np.log(r_new)
    pins_first = list(prob.pins)
    prob.pin_at(theta1)
    # the fracture samples stay where the search put them while the rest follows
    bounds = vec.held_at(lay['fracture'], theta1[lay['fracture']])
    nfev2 = max(5, max_nfev // 3)
    stage = 'joint refinement after fracture search'
    say(stage)
    res2 = solve(prob.counted(tick, nfev2, stage), theta1, jac, bounds, vec.scale, nfev2)
    res2.x = lay.wrap(res2.x)
    if res2.cost < res.cost:
        res2.nfev += res.nfev
        return res2
    prob.pins[:] = pins_first
    return res


def _population(prob, theta, g_free):
    """
    Return ``(params, s, r, effects, sp, geometric means)`` at ``theta``, at scale 1.

    The parameters at scale 1 are the population's (what the parameter file holds): the
    geometric means of the scales go into the coefficients (the same model output; the soft
    L1 loss makes the anchor rows pull only weakly).
    """
    q, s, r, eff, sp = prob.unpack(theta)
    gm_s = float(np.exp(np.mean(np.log(s))))
    gm_g, gm_c = (np.exp(np.mean(np.log(sp[:, g_free]), axis=1)) if g_free.size
                  else np.ones(2))
    q = q.scaled(gm_s, 1.0, gm_g, gm_c)
    s = s / gm_s
    sp[:, g_free] /= np.array([[gm_g], [gm_c]])
    return q, s, r, eff, sp, (gm_s, gm_g, gm_c)


def _statistics(prob, res, vec, resid, means):
    """Return ``(nvary, stderr, correl, robust stderr)`` of the model and effect parameters."""
    lay, names, free_idx = prob.layout, prob.names, prob.free_idx
    gm_s, gm_g, gm_c = means
    # J^T J from the sparse Jacobian: a dense copy would take n_data x (parameters + 2 scales
    # per trial) doubles (2.9 GB for 64 trials of 40 k samples)
    rows = csr_matrix(res.jac)
    jac = rows[:prob.n_data]
    n_anchored = 0 if prob.tied else sum(np.count_nonzero(prob.groups == grp) >= 2
                                         for grp in range(prob.n_grp))
    # the stiffness and cutting scale means are fixed; held columns do not vary
    nvary = vec.n_varied() - 1 - n_anchored
    # the per-trial scales are not reported (they are the trials' own)
    labels = [names[i] for i in free_idx] + [None] * (4 * prob.n_tr)
    labels += lay.effect_labels() + ['cutting_follows_stiffness']
    unc = uncertainty(jac, resid, nvary, prob.sigma)
    if unc is None:
        return nvary, {}, {}, {}
    cols = [j for j, lab in enumerate(labels) if lab is not None]
    sd_rob = unc.sd.copy()
    sd_rob[cols] = _reported_sd(prob, rows, res.x, resid, unc.redchi, cols)
    out = []
    for sd in (unc.sd.copy(), sd_rob):
        sd[lay['model']] *= prob.unit
        for j, i in enumerate(free_idx):   # the force coefficients took the scales' means
            if names[i].startswith(('fs_coeffs', 'K1')):
                sd[j] *= gm_s
            elif names[i].startswith(('cut_slope_coeffs', 'f_floor')):
                sd[j] *= gm_s * gm_c
            elif names[i].startswith('ff_coeffs'):
                sd[j] *= gm_s * gm_g
        out.append(standard_errors(sd, labels))
    return nvary, out[0], correlations(unc, labels), out[1]


def _reported_sd(prob, rows, theta, resid, redchi, cols):
    """
    Return the reported (HAC) deviations of ``theta[cols]``, the fit's own priors counted.

    The estimate minimises the data's residual and the rows after it: the geometric means of
    the specimen scales held at 1, the priors of the fracture-force and cutting scales of a
    speed seen once (``SPECIMEN_SPREAD``). Its covariance takes them in (a tether, a device
    of the diagnosis, is left out): without them a direction only a prior fixes, such as a
    floor seen on one trial against that trial's own cutting scale, reads as a standard error
    of several times the value. The white ``stderr`` (the data alone) stays the tests'.

    :param rows: the solution's Jacobian over every row (sparse), ``theta`` the solution
    """
    n_cov = prob.n_data + prob.o_t
    jac = rows[:n_cov]
    extra = prob.extra_rows(theta, np.empty(prob.n_rows - prob.n_data))[:prob.o_t] * prob.sigma
    try:
        cov, _ = covariance(jac, redchi, prob.sigma)
    except np.linalg.LinAlgError:  # pragma: no cover
        return np.full(len(cols), np.nan)
    segments = list(np.diff(prob.starts)) + [1] * (n_cov - prob.n_data)
    return robust_sd(jac, np.concatenate([resid, extra]), prob.sigma, cov, redchi, cols,
                     segments)


def _trial_fits(prob, fracs, model_f, q, s, r, eff, sp, theta):
    """Return the :class:`TrialFit` of every trial at the solution ``theta``."""
    tfits = []
    for k, tr in enumerate(prob.trials):
        fk = model_f[prob.starts[k]:prob.starts[k + 1]]
        sim_phase = _simulate(q.scaled(s[k], r[k], *sp[:, k]),
                              prob.trial_effects(eff, theta, k), tr).phase
        pre = sim_phase == ph.DEFORMATION
        post = np.isin(sim_phase, (ph.CUTTING, ph.BEHIND_FRONT))
        fp = fracs[k] if k < len(fracs) else None
        kind = ('insertion with rupture' if fp is not None else
                'insertion stopped before rupture')
        tfits.append(TrialFit(tr.bag, tr.index, fp.v if fp else insertion_speed(tr), fp,
                              float(s[k]), float(r[k]),
                              {'deformation': nrmsd(tr.f[pre], fk[pre]),
                               'cutting': nrmsd(tr.f[post], fk[post]),
                               'overall': nrmsd(tr.f, fk)}, tr.t.size,
                              fracture_force_scale=float(sp[0, k]),
                              cutting_scale=float(sp[1, k]),
                              kind=kind))
    return tfits


def _refine(trials, params, held, effects, fit_effects, per_bag, start, fracs, progress,
            max_nfev, sigma, fit_model, threads, anchor_scales, tether, tick):
    say = progress or (lambda msg: None)
    held = dict(held or {})
    effects = effects.copy() if effects is not None else Effects()
    fracs = fracs if fracs is not None else [None] * len(trials)
    say('joint refinement')
    if sigma is None:
        sigma = noise_level(trials)
    if not math.isfinite(sigma) or sigma <= 0:
        sigma = 1e-3 * max(float(np.ptp(np.concatenate([tr.f for tr in trials]))), 1e-9)
    pool = _pool(threads, len(trials))
    prob = _JointProblem(trials, params, held, effects, fit_effects, per_bag, sigma, fit_model,
                         anchor_scales, tether, pool)
    vec, g_free = _start_vector(prob, start, fracs, held, fit_model)
    try:
        res = _solve(prob, vec, g_free, fracs, max_nfev, say, tick)
    finally:
        if pool is not None:
            pool.shutdown()
    q, s, r, eff, sp, means = _population(prob, res.x, g_free)
    say('uncertainty')
    prob.pool = None
    resid = prob.residuals(res.x)[:prob.n_data] * sigma
    nvary, stderr, correl, robust = _statistics(prob, res, vec, resid, means)
    all_f = np.concatenate([tr.f for tr in trials])
    model_f = resid + all_f
    tfits = _trial_fits(prob, fracs, model_f, q, s, r, eff, sp, res.x)
    flat = dict(zip(param_names(), _flat(q)))
    robust = {k: math.hypot(v, population_term(tfits, 'three_phase', k, flat[k]))
              if k in flat else v for k, v in robust.items()}
    return ThreePhaseFit(params=q, effects=eff, free=[prob.names[i] for i in prob.free_idx],
                         held=held, stderr=stderr, correl=correl, trials=tfits,
                         nrmsd=nrmsd(all_f, model_f), noise_n=sigma, success=bool(res.success),
                         message=str(res.message), nfev=int(res.nfev), cost=float(res.cost),
                         ndata=resid.size, bic=bic_of(resid, nvary),
                         per_bag=prob.layout.per_recording_values(res.x), bags=prob.rec.names,
                         cutting_follows_stiffness=float(res.x[prob.o_beta]),
                         stderr_robust=robust)
