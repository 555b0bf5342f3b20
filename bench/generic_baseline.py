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
A generic residual-regression baseline for the diagnosis (issue 6 items 7 and 9).

This is deliberately the naive approach the issue warns about, built so that the package's
diagnosis can be compared against it (``bench/diagnose_vs_baseline.py``):

1. **Base fit**: the joint least-squares three-phase fit of the package
   (:func:`tissue_force_ros.identify.three_phase_fit.fit_three_phase`), no effect in it.
2. **Library**: linearised candidate terms built from the base model's force ``F``, phase and
   the measured motion, one or more columns per SPEC section 4 effect:

   ==================== ======================================================= ============
   effect               column(s)                                               parameter
   ==================== ======================================================= ============
   sensor_bias_drift    ``1``, ``t`` (everywhere)                               b0, b1
   sensor_delay         ``-dF/dt`` (everywhere)                                 delay
   tool_inertia         ``a = dv/dt`` (everywhere)                              m
   contact_offset       ``-dF/dx`` (deformation)                                x0
   tool_compliance      ``-F dF/dx`` (in contact)                               1/k_t
   shaft_friction       ``sign(v) l``, ``v l``, ``l = max(0, x - x_f*)``        c_f, b_f
   slow_relaxation      ``v`` filtered by ``1/(s + 1/tau)``, tau in TAU_GRID    K2 (tau2)
                        (in contact, reset out of contact)
   secondary_fracture   ramp-and-drop atoms of the crack front ``x_c``, width   dF, x2 (w)
                        ATOM_WIDTH, ends every ATOM_STEP (cutting)
   tissue_motion        ``-sin(2 pi f t) dF/dx``, ``-cos(2 pi f t) dF/dx`` at   A, phi (f)
                        the FFT peak ``f`` of the residual (in contact)
   ==================== ======================================================= ============

   ``dF/dx`` is the slope of the model force along the trajectory, ``(dF/dt)/v`` where
   ``|v| > V_MIN`` and no phase change is within ``EDGE`` samples (0 elsewhere, e.g. in holds);
   ``x_f*`` and ``x_c`` are the base model's fracture depth and crack front.
3. **Sparse regression** of the residual ``f - F`` on the library: sequentially thresholded
   least squares (STLSQ, as pysindy's) on unit-RMS columns over a path of thresholds (0 and
   1e-3 to 30 times the noise); the support with the lowest BIC ``n ln(RSS/n) + k ln n`` wins,
   the empty support (no term) included.
4. **Leave-one-insertion-out check**: terms whose removal does not raise the held-out residual
   (coefficients fitted on the other insertions), or lowers the BIC, are removed one at a time.
5. **Confidence** of an effect: ``1 - exp(dBIC/2)`` clipped to [0, 1], with ``dBIC`` the BIC
   with the effect's terms minus the BIC without them (negative = the effect helps).
   The verdict is ``missing_physics`` when a finding has confidence > 0.5, else
   ``no_significant_mismatch``. The baseline has no ``unexplained_mismatch``.

:func:`linearisation_check` measures, for a known hidden effect, how well its linearised
columns can represent the effect itself: the true effect is simulated inside the fitted base
model, and the difference it makes is regressed on the effect's columns (R^2 and the implied
parameters). Run as a script, this module diagnoses one small clean simulated case.
"""

from dataclasses import dataclass, field, replace
import math
import time

import numpy as np
from scipy.signal import lfilter

from tissue_force_ros.identify.three_phase_fit import fit_three_phase
from tissue_force_ros.model import Effects
from tissue_force_ros.model import phases as ph

TAU_GRID = (0.2, 0.5, 2.0, 5.0)     # s, slow-relaxation filter time constants
ATOM_WIDTH = 2.0e-3                 # m, width of a secondary-fracture ramp atom
ATOM_STEP = 1.0e-3                  # m, spacing of the atom ends
V_MIN = 2.0e-4                      # m/s, below this dF/dx is not formed from dF/dt / v
EDGE = 3                            # samples around a phase change where dF/dx is set to 0
FREQ_BAND = (0.05, 5.0)             # Hz, where the tissue-motion frequency is looked for
CONTACT = (ph.DEFORMATION, ph.CUTTING, ph.BEHIND_FRONT)

WHERE = {'sensor_bias_drift': ['free', 'deformation', 'cutting', 'hold', 'retract'],
         'sensor_delay': ['deformation', 'fracture'],
         'tool_inertia': ['free', 'deformation', 'cutting', 'hold', 'retract'],
         'contact_offset': ['deformation'],
         'tool_compliance': ['deformation', 'cutting'],
         'shaft_friction': ['cutting', 'hold', 'retract'],
         'slow_relaxation': ['deformation', 'hold', 'cutting', 'retract'],
         'secondary_fracture': ['cutting'],
         'tissue_motion': ['deformation', 'cutting', 'hold', 'retract']}


@dataclass
class Library:
    """Candidate columns over all samples (trials concatenated) and what they mean."""

    names: list                      # column names, e.g. 'sensor_delay:-dF/dt'
    effects: list                    # effect of each column
    X: np.ndarray                    # (n, p) SI columns
    r: np.ndarray                    # residual f - F, N
    group: np.ndarray                # insertion number of each sample
    freq: float                      # Hz, FFT peak of the residual, used for tissue motion
    atom_ends: dict = field(default_factory=dict)   # column name -> x2 of the atom


def _runs(mask):
    """Return (start, stop) of the runs of True in ``mask``."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _relax_filter(t, x, v, tau):
    """Exact zero-order-hold response of ``dy/dt = v - y/tau`` while ``x > 0``; 0 outside."""
    y = np.zeros_like(v)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    e = math.exp(-dt / tau)
    for a, b in _runs(x > 0):
        y[a:b] = lfilter([tau * (1.0 - e)], [1.0, -e], v[a:b])
    return y


def _slope(t, v, force, phase):
    """dF/dx along the trajectory: (dF/dt)/v away from stops and phase changes."""
    dfdt = np.gradient(force, t)
    ok = np.abs(v) > V_MIN
    change = np.flatnonzero(np.diff(phase) != 0)
    for j in change:
        ok[max(0, j - EDGE + 1):j + EDGE + 1] = False
    out = np.zeros_like(force)
    out[ok] = dfdt[ok] / v[ok]
    return out, dfdt


def _peak_frequency(t, r, mask):
    """
    Frequency (Hz) of the largest FFT peak of ``r`` (0 outside ``mask``) in FREQ_BAND.

    The residual is put on a uniform time grid (the recording's median step), the contact
    samples' mean removed, and zero-padded to 4x for a finer frequency grid.
    """
    if mask.sum() < 100:
        return 0.5 * sum(FREQ_BAND)
    order = np.argsort(t)
    t, r, mask = t[order], r[order], mask[order]
    dt = float(np.median(np.diff(t)))
    grid = np.arange(t[0], t[-1], dt)
    rr = np.where(mask, r - r[mask].mean(), 0.0)
    y = np.interp(grid, t, rr)
    nfft = 4 * grid.size
    power = np.abs(np.fft.rfft(y, nfft)) ** 2
    freqs = np.fft.rfftfreq(nfft, dt)
    band = (freqs >= FREQ_BAND[0]) & (freqs <= FREQ_BAND[1])
    return float(freqs[band][int(np.argmax(power[band]))])


def build_library(trials, sims):
    """Return the :class:`Library` of linearised candidate terms for ``trials``."""
    cols = {}
    order = []

    def put(name, effect, k, values):
        if name not in cols:
            cols[name] = (effect, [None] * len(trials))
            order.append(name)
        cols[name][1][k] = values

    t_all = np.concatenate([tr.t for tr in trials])
    r_all = np.concatenate([tr.f - s.force for tr, s in zip(trials, sims)])
    contact_all = np.concatenate([np.isin(s.phase, CONTACT) for s in sims])
    # several bags: their time axes overlap (each starts at 0); the longest bag is used
    bag_all = np.concatenate([np.full(tr.t.size, str(tr.bag), dtype=object) for tr in trials])
    longest = max(set(bag_all), key=lambda b: int(np.sum(bag_all == b)))
    one = bag_all == longest
    freq = _peak_frequency(t_all[one], r_all[one], contact_all[one])
    xf_all = []
    for s in sims:
        i = s.event_indices(ph.EV_FRACTURE)
        if i.size:
            xf_all.append(float(s.x[int(i[0])]))
    x_lo = min(xf_all) if xf_all else 0.0
    x_hi = max(float(np.max(tr.x)) for tr in trials)
    ends = np.arange(x_lo + ATOM_STEP, x_hi + 0.5 * ATOM_STEP, ATOM_STEP)
    atom_ends = {}
    for k, (tr, s) in enumerate(zip(trials, sims)):
        n = tr.t.size
        F, phase = s.force, s.phase
        contact = np.isin(phase, CONTACT)
        slope, dfdt = _slope(tr.t, tr.v, F, phase)
        put('sensor_bias_drift:1', 'sensor_bias_drift', k, np.ones(n))
        put('sensor_bias_drift:t', 'sensor_bias_drift', k, tr.t.copy())
        put('sensor_delay:-dF/dt', 'sensor_delay', k, -dfdt)
        put('tool_inertia:a', 'tool_inertia', k, np.gradient(tr.v, tr.t))
        put('contact_offset:-dF/dx', 'contact_offset', k,
            np.where(phase == ph.DEFORMATION, -slope, 0.0))
        put('tool_compliance:-F dF/dx', 'tool_compliance', k, np.where(contact, -F * slope, 0.0))
        fi = s.event_indices(ph.EV_FRACTURE)
        ell = np.zeros(n)
        xc = np.zeros(n)
        if fi.size:
            i0 = int(fi[0])
            ell[i0:] = np.maximum(0.0, tr.x[i0:] - tr.x[i0])
            xc[i0:] = np.maximum.accumulate(tr.x[i0:])
        sgn = np.where(np.abs(tr.v) > 1e-6, np.sign(tr.v), 0.0)
        put('shaft_friction:sign(v) l', 'shaft_friction', k, sgn * ell)
        put('shaft_friction:v l', 'shaft_friction', k, tr.v * ell)
        for tau in TAU_GRID:
            put(f'slow_relaxation:v*exp(-t/{tau:g})', 'slow_relaxation', k,
                _relax_filter(tr.t, tr.x, tr.v, tau))
        cut = phase == ph.CUTTING
        for c in ends:
            name = f'secondary_fracture:ramp@{c * 1e3:.0f}mm'
            atom_ends[name] = float(c)
            atom = np.clip((xc - c + ATOM_WIDTH) / ATOM_WIDTH, 0.0, 1.0) * (xc <= c)
            put(name, 'secondary_fracture', k, np.where(cut, atom, 0.0))
        w = 2 * np.pi * freq * tr.t
        put('tissue_motion:-sin dF/dx', 'tissue_motion', k,
            np.where(contact, -np.sin(w) * slope, 0.0))
        put('tissue_motion:-cos dF/dx', 'tissue_motion', k,
            np.where(contact, -np.cos(w) * slope, 0.0))
    X = np.column_stack([np.concatenate(cols[nm][1]) for nm in order])
    keep = np.linalg.norm(X, axis=0) > 0
    names = [nm for nm, kp in zip(order, keep) if kp]
    group = np.concatenate([np.full(tr.t.size, k) for k, tr in enumerate(trials)])
    return Library(names, [cols[nm][0] for nm in names], X[:, keep], r_all, group, freq,
                   {nm: atom_ends[nm] for nm in names if nm in atom_ends})


# ---------------------------------------------------------------------------------------------
# regression


class Gram:
    """
    Normal equations of the residual regression, in total and per insertion.

    Every least-squares fit of the selection (thresholding path, BIC, leave-one-insertion-out
    folds) is then a small solve on the columns in use; ``X`` is never touched again.
    """

    def __init__(self, X, y, group):
        self.n = y.size
        self.groups = np.unique(group)
        self.G_k, self.c_k, self.yy_k, self.n_k = [], [], [], []
        for g in self.groups:
            m = group == g
            self.G_k.append(X[m].T @ X[m])
            self.c_k.append(X[m].T @ y[m])
            self.yy_k.append(float(y[m] @ y[m]))
            self.n_k.append(int(m.sum()))
        self.G = sum(self.G_k)
        self.c = sum(self.c_k)
        self.yy = sum(self.yy_k)

    @staticmethod
    def _solve(G, c, idx):
        b, *_ = np.linalg.lstsq(G[np.ix_(idx, idx)], c[idx], rcond=1e-13)
        return b

    def ols(self, support):
        """Coefficients on ``support`` (others 0) and the RSS over all samples."""
        beta = np.zeros(self.G.shape[0])
        idx = np.flatnonzero(support)
        if idx.size:
            beta[idx] = self._solve(self.G, self.c, idx)
        rss = self.yy - 2.0 * beta @ self.c + beta @ self.G @ beta
        return beta, float(max(rss, 0.0))

    def heldout_sse(self, support):
        """Leave-one-insertion-out SSE: fit on the other insertions, predict this one."""
        idx = np.flatnonzero(support)
        total = 0.0
        for G_k, c_k, yy_k in zip(self.G_k, self.c_k, self.yy_k):
            if not idx.size:
                total += yy_k
                continue
            b = self._solve(self.G - G_k, self.c - c_k, idx)
            Gs = G_k[np.ix_(idx, idx)]
            total += yy_k - 2.0 * b @ c_k[idx] + b @ Gs @ b
        return float(total)


def bic(rss, n, k):
    """Gaussian BIC with unknown variance: ``n ln(RSS/n) + k ln n``."""
    return n * math.log(max(rss, 1e-300) / n) + k * math.log(n)


def stlsq(gram, threshold, max_iter=25):
    """Sequentially thresholded least squares (pysindy's STLSQ, no ridge); return support."""
    support = np.ones(gram.G.shape[0], dtype=bool)
    for _ in range(max_iter):
        beta, _ = gram.ols(support)
        new = support & (np.abs(beta) >= threshold)
        if np.array_equal(new, support):
            break
        support = new
    return support


def sparse_select(lib, noise):
    """STLSQ over a threshold path, BIC choice, then leave-one-insertion-out pruning."""
    X, y = lib.X, lib.r
    n = y.size
    scale = np.sqrt(np.mean(X ** 2, axis=0))
    gram = Gram(X / scale, y, lib.group)
    empty = np.zeros(X.shape[1], dtype=bool)
    path = [(bic(gram.yy, n, 0), float('inf'), empty)]     # the null model is a candidate too
    seen = {()}
    for lam in np.concatenate([[0.0], np.geomspace(1e-3 * noise, 30.0 * noise, 60)]):
        s = stlsq(gram, lam)
        key = tuple(np.flatnonzero(s))
        if key in seen:
            continue
        seen.add(key)
        _, rss = gram.ols(s)
        path.append((bic(rss, n, int(s.sum())), lam, s))
    best = min(path, key=lambda p: p[0])
    support = best[2].copy()
    pruned = []
    while support.any():
        # a term stays only if removing it raises both the held-out SSE and the BIC
        base = gram.heldout_sse(support)
        bic_s = bic(gram.ols(support)[1], n, int(support.sum()))
        held, bics = {}, {}
        for j in np.flatnonzero(support):
            s2 = support.copy()
            s2[j] = False
            held[j] = gram.heldout_sse(s2) - base
            bics[j] = bic(gram.ols(s2)[1], n, int(s2.sum())) - bic_s
        j, g = min(held.items(), key=lambda kv: kv[1])
        if g > 0:
            j, g = min(bics.items(), key=lambda kv: kv[1])
            if g >= 0:
                break
        support[j] = False
        pruned.append(lib.names[j])
    beta, rss = gram.ols(support)
    return {'support': support, 'beta': beta / scale, 'rss': rss, 'bic_path_best': best[0],
            'threshold': float(best[1]), 'n_path': len(path), 'pruned': pruned,
            'gram': gram, 'scale': scale}


# ---------------------------------------------------------------------------------------------
# findings


def _parameters(effect, lib, beta, support):
    """Effect parameters (SI) from the coefficients of its selected columns."""
    c = {nm: float(b) for nm, b, s in zip(lib.names, beta, support) if s and
         lib.effects[lib.names.index(nm)] == effect}

    def get(suffix):
        return c.get(f'{effect}:{suffix}', 0.0)

    if effect == 'sensor_bias_drift':
        return {'b0': get('1'), 'b1': get('t')}
    if effect == 'sensor_delay':
        return {'delay': get('-dF/dt')}
    if effect == 'tool_inertia':
        return {'m': get('a')}
    if effect == 'contact_offset':
        return {'x0': get('-dF/dx')}
    if effect == 'tool_compliance':
        inv = get('-F dF/dx')
        return {'k_t': 1.0 / inv if inv != 0 else float('inf'), 'inv_k_t': inv}
    if effect == 'shaft_friction':
        return {'c_f': get('sign(v) l'), 'b_f': get('v l')}
    if effect == 'slow_relaxation':
        ks = {float(nm.split('/')[-1].rstrip(')')): b for nm, b in c.items()}
        k2 = sum(ks.values())
        tau = sum(tau * b for tau, b in ks.items()) / k2 if k2 else float('nan')
        return {'K2': k2, 'tau2': tau}
    if effect == 'secondary_fracture':
        nm, b = max(c.items(), key=lambda kv: abs(kv[1]))
        return {'dF': b, 'x2': lib.atom_ends[nm], 'w': ATOM_WIDTH}
    if effect == 'tissue_motion':
        bs, bc = get('-sin dF/dx'), get('-cos dF/dx')
        # A sin(wt + phi) = A cos(phi) sin(wt) + A sin(phi) cos(wt)
        return {'A': math.hypot(bs, bc), 'f': lib.freq, 'phi': math.atan2(bc, bs)}
    raise KeyError(effect)


def confidence(delta_bic):
    """Return the naive BIC confidence: ``1 - exp(dBIC/2)`` clipped to [0, 1]."""
    return float(np.clip(1.0 - math.exp(min(delta_bic / 2.0, 50.0)), 0.0, 1.0))


def run_baseline(trials, fit=None, progress=None):
    """
    Diagnose ``trials`` with the generic baseline; return a doc like SPEC section 6.

    The doc has ``schema``, ``model``, ``verdict``, ``findings`` (``effect``, ``confidence``,
    ``parameters``, ``delta_bic``, ``terms``, ``where``, ``explanation``) and ``unexplained``
    (always empty), plus ``baseline_details`` (samples, noise, selection path, every effect's
    dBIC alone against no term, the base fit).
    """
    say = progress or (lambda msg: None)
    trials = list(trials)
    t0 = time.perf_counter()
    if fit is None:
        say('base fit')
        fit = fit_three_phase(trials)
    t1 = time.perf_counter()
    sims = fit.predict(trials)
    say('library')
    lib = build_library(trials, sims)
    noise = float(fit.noise_n) if math.isfinite(fit.noise_n) else float(np.std(lib.r))
    say('sparse regression')
    sel = sparse_select(lib, noise)
    gram, n = sel['gram'], lib.r.size
    support = sel['support']
    k_sel = int(support.sum())
    bic_sel = bic(sel['rss'], n, k_sel)
    _, rss0 = gram.ols(np.zeros_like(support))
    bic0 = bic(rss0, n, 0)
    effs = sorted({e for e, s in zip(lib.effects, support) if s})
    findings = []
    for e in effs:
        mine = np.array([le == e for le in lib.effects])
        s2 = support & ~mine
        _, rss2 = gram.ols(s2)
        dbic = bic_sel - bic(rss2, n, int(s2.sum()))
        params = _parameters(e, lib, sel['beta'], support)
        terms = {nm: float(b)
                 for nm, b, s, le in zip(lib.names, sel['beta'], support, lib.effects)
                 if s and le == e}
        findings.append({'effect': e, 'confidence': confidence(dbic),
                         'where': {'phases': WHERE[e]}, 'parameters': params,
                         'delta_bic': float(dbic), 'terms': terms,
                         'explanation': f'Residual regression selects {len(terms)} '
                                        f'linearised {e} term(s), dBIC {dbic:.0f}.'})
    findings.sort(key=lambda f: f['delta_bic'])
    alone = {}
    for e in dict.fromkeys(lib.effects):
        mine = np.array([le == e for le in lib.effects])
        _, rss1 = gram.ols(mine)
        alone[e] = float(bic(rss1, n, int(mine.sum())) - bic0)
    verdict = ('missing_physics' if any(f['confidence'] > 0.5 for f in findings)
               else 'no_significant_mismatch')
    span = float(np.ptp(np.concatenate([tr.f for tr in trials])))
    details = {'n_samples': int(n), 'n_trials': len(trials), 'n_columns': len(lib.names),
               'noise_n': noise, 'rms_residual_before': math.sqrt(rss0 / n),
               'rms_residual_after': math.sqrt(sel['rss'] / n),
               'base_nrmsd': math.sqrt(rss0 / n) / span,
               'threshold_n': sel['threshold'], 'n_supports_on_path': sel['n_path'],
               'pruned': sel['pruned'], 'tissue_motion_freq_hz': lib.freq,
               'selected_terms': [nm for nm, s in zip(lib.names, support) if s],
               'delta_bic_alone': alone, 'delta_bic_all_selected': float(bic_sel - bic0),
               'time_base_fit_s': t1 - t0, 'time_regression_s': time.perf_counter() - t1}
    return {'schema': 'tissue_force.diagnosis/1', 'model': 'three_phase', 'verdict': verdict,
            'baseline': {'nrmsd': details['base_nrmsd']}, 'findings': findings,
            'unexplained': [], 'baseline_details': details}, fit, lib


def linearisation_check(trials, fit, lib, effects):
    """
    How well each hidden effect's linearised columns represent the effect itself.

    For every effect in ``effects`` (``{name: {param: value}}``, the truth), the effect is
    simulated inside the fitted base model and the force difference it makes is regressed on
    that effect's columns of ``lib``. Returns ``{name: {'r2', 'parameters', 'rms_n'}}``.
    """
    base = np.concatenate([s.force for s in fit.predict(trials)])
    out = {}
    for name, values in effects.items():
        with_e = replace(fit, effects=Effects({name: values}), per_bag={})
        delta = np.concatenate([s.force for s in with_e.predict(trials)]) - base
        mine = np.array([le == name for le in lib.effects])
        beta = np.zeros(len(lib.names))
        if mine.any():
            b, *_ = np.linalg.lstsq(lib.X[:, mine], delta, rcond=None)
            beta[mine] = b
        res = delta - lib.X @ beta
        tot = float(delta @ delta)
        out[name] = {'rms_n': math.sqrt(tot / delta.size),
                     'r2': 1.0 - float(res @ res) / tot if tot > 0 else float('nan'),
                     'parameters': _parameters(name, lib, beta, mine) if mine.any() else {}}
    return out


if __name__ == '__main__':     # a quick look at one clean case (make bench runs every file)
    import tempfile
    from tissue_force_ros.bag.trials import load_trials
    from tissue_force_ros.cases.concealed import CASES, write_case

    case = next(c for c in CASES if c.name == 'clean')
    case = replace(case, motion={**case.motion, 'insertions': case.motion['insertions'][2:],
                                 'repeats': 1})
    with tempfile.TemporaryDirectory() as d:
        truth = write_case(case, d, 11)
        doc, _, _ = run_baseline(load_trials([truth['bag']]))
    det = doc['baseline_details']
    print(f'clean case, {det["n_samples"]} samples: verdict {doc["verdict"]}; selected '
          f'{", ".join(det["selected_terms"]) or "nothing"}')
    for f in doc['findings']:
        print(f'  {f["effect"]:20s} dBIC {f["delta_bic"]:8.1f} confidence {f["confidence"]:.3f}')
