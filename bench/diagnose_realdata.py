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
Diagnose the real needle insertions of ``../shared/realdata`` (issue 6 item 8).

The 15 CSVs of ``needle-insertion-phantom-stokes`` (WillEStokes; skin phantom with an incision
over a fluid-filled 3 mm artery tube; 1, 2, 3 mm/s x 5; 25 mm stroke, 5 s hold, retraction) are
read by path, imported with ``tissue-force import-csv --preset stokes-needle`` into a temporary
folder (or ``--out``) and never copied into the repository. Then ``tissue-force diagnose``
(:func:`tissue_force_ros.diagnose.run_diagnosis`) runs on them; this script writes

* the diagnosis JSON (SPEC section 6) and the diagnosis report (PNG + HTML) into ``--report``
  (default: a folder beside the imported bags);
* ``docs/img/realdata_diagnosis.png``: for one insertion per speed, measured vs baseline vs
  corrected model over time with the motion phases shaded, residual before/after below;
  ``docs/img/realdata_measured.png``: force over depth of every insertion with the measured
  landmarks (contact, skin puncture, second peak, retraction release, exit);
* ``bench/results/diagnose_realdata.json``: verdict, findings (effect, parameters, held-out
  NRMSD before/after, confidence), unexplained regions, run time, per-insertion NRMSD before
  and after, residual RMS by region, and the measured facts used in docs/realdata.md (noise
  before contact, contact depth, puncture drops, hold relaxation, retraction pull).

Heavy: the full run (15 insertions, whole library, leave-one-out, calibration) takes tens of
minutes on the 2-core machine. Quick check: ``--files 3 --calibration-sets 0``.

Run: ``.venv/bin/python bench/diagnose_realdata.py [--files N] [--candidates A,B]
[--calibration-sets K] [--no-heldout] [--probes] [--out DIR] [--report DIR] [--results PATH]``

``--probes`` adds an investigation beside the diagnosis (not part of it): slow relaxation,
shaft friction, a second fracture and a contact offset fitted jointly from starts measured in
the data (see
:func:`probes` and docs/realdata.md).
"""

import argparse
import glob
import hashlib
import json
import math
import os
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
DATASET = 'needle-insertion-phantom-stokes'
PHASE_COLORS = {'approach': '0.92', 'insert': '#e8f1fb', 'hold': '#fdf0d5', 'retract': '#e9f6e9'}


def find_data(explicit=None):
    """Return the dataset folder (``/work/shared/realdata`` or ``../shared/realdata``) or None."""
    shared = [pathlib.Path('/work/shared/realdata'), REPO.parent / 'shared' / 'realdata']
    cands = [pathlib.Path(explicit)] if explicit else [p / DATASET for p in shared]
    return next((p for p in cands if p.is_dir() and glob.glob(str(p / '*.csv'))), None)


def speed_of(path):
    """Return the commanded speed in mm/s from a file name ``<sample>_<v>_<angle>_...``."""
    stem = pathlib.Path(path).stem
    return int(stem.split('filled_')[-1].split('_')[0])


def pick(csvs, n):
    """Return ``n`` of the CSVs spread over the speeds (trial 1 of each speed first)."""
    by_speed = {}
    for c in sorted(csvs):
        by_speed.setdefault(speed_of(c), []).append(c)
    order = []
    for k in range(max(len(v) for v in by_speed.values())):
        order += [v[k] for _, v in sorted(by_speed.items()) if k < len(v)]
    return sorted(order[:n]) if n else sorted(csvs)


def import_csvs(csvs, folder):
    """Import the CSVs with the ``stokes-needle`` preset; return the bag paths (CSV order)."""
    from tissue_force_ros.cli.main import main
    os.makedirs(folder, exist_ok=True)
    if main(['import-csv', *csvs, '--out', str(folder), '--preset', 'stokes-needle']) != 0:
        raise SystemExit('import-csv failed')
    return [str(pathlib.Path(folder) / (pathlib.Path(c).stem + '.mcap')) for c in csvs]


def _git_blob(path):
    data = pathlib.Path(path).read_bytes()
    return hashlib.sha1(b'blob %d\0' % len(data) + data).hexdigest()


def library_versions():
    """
    Return the versions of Python and the numerical libraries the fits run on.

    The real recordings' baseline has basins close in cost, and a change of these has moved it (the
    same findings, other parameters: docs/realdata.md).
    """
    import platform
    import numba
    import numpy
    import scipy
    return {'python': platform.python_version(), 'numpy': numpy.__version__,
            'scipy': scipy.__version__, 'numba': numba.__version__}


def engine_provenance(depth=30):
    """
    Return which commit the imported package is, file by file.

    ``head`` is the repository's HEAD; ``matches_commit`` the newest of the last ``depth``
    commits whose ``tissue_force_ros/**.py`` the imported package equals exactly (None when
    none does: uncommitted edits), so a run from a snapshot or a dirty tree says so.
    """
    import tissue_force_ros
    pkg = pathlib.Path(tissue_force_ros.__file__).resolve().parent
    out = {'module_path': str(pkg), 'head': None, 'matches_commit': None,
           'libraries': library_versions()}

    def git(*args):
        return subprocess.run(['git', *args], cwd=REPO, check=True, capture_output=True,
                              text=True).stdout

    try:
        out['head'] = git('rev-parse', 'HEAD').strip()
        local = {str(p.relative_to(pkg.parent)): _git_blob(p) for p in pkg.rglob('*.py')}
        for commit in git('rev-list', '-n', str(depth), 'HEAD').split():
            tree = git('ls-tree', '-r', commit, 'tissue_force_ros')
            blobs = {line.split('\t')[1]: line.split()[2] for line in tree.splitlines()
                     if line.endswith('.py')}
            if blobs == local:
                out['matches_commit'] = commit
                break
        if out['matches_commit'] != out['head']:
            tree = git('ls-tree', '-r', 'HEAD', 'tissue_force_ros')
            blobs = {line.split('\t')[1]: line.split()[2] for line in tree.splitlines()
                     if line.endswith('.py')}
            out['files_differing_from_head'] = sorted(
                k for k in set(blobs) | set(local) if blobs.get(k) != local.get(k))
    except (OSError, subprocess.CalledProcessError):
        pass
    return out


# ---------------------------------------------------------------------------------------------
# measured facts (model-free), used in docs/realdata.md


def _segments(tr):
    return {lab: (a, b) for lab, a, b in tr.segments}


def _hold_relaxation(tr):
    """Fit F(t) = F_inf + dF exp(-t/tau) to the hold; return a dict of the figures."""
    from scipy.optimize import curve_fit
    a, b = _segments(tr)['hold']
    t, f = tr.t[a:b] - tr.t[a], tr.f[a:b]
    out = {'f_start_n': float(f[0]), 'f_end_n': float(f[-1]), 'duration_s': float(t[-1]),
           'relaxed_fraction': float(1.0 - f[-1] / f[0])}
    try:
        (f_inf, df, tau), _ = curve_fit(lambda s, c, d, k: c + d * np.exp(-s / k), t, f,
                                        p0=(f[-1], f[0] - f[-1], 1.0), maxfev=5000)
        rms = float(np.sqrt(np.mean((f_inf + df * np.exp(-t / tau) - f) ** 2)))
        out.update(exp_tau_s=float(tau), exp_f_inf_n=float(f_inf), exp_rms_n=rms)
    except RuntimeError:
        pass
    return out


def measured_facts(tr):
    """Return the model-free figures of one insertion (SI)."""
    seg = _segments(tr)
    a, b = seg['insert']
    f, x = tr.f, tr.x
    # contact: the start of the last run below 50 mN before the force keeps above it
    low = np.flatnonzero(f[:a + int(np.argmax(f[a:b]))] < 0.05)
    onset = int(low[-1]) + 1 if low.size else a
    pre = np.flatnonzero((np.arange(f.size) < onset) & (x < x[onset] - 0.5e-3))
    noise = float(np.std(np.diff(f[pre])) / math.sqrt(2.0)) if pre.size > 20 else float('nan')
    fi, xi = f[a:b], x[a:b]
    drops = np.diff(fi)
    # the skin puncture: the largest fall of force within 0.1 s
    w = max(1, int(round(0.1 / float(np.median(np.diff(tr.t))))))
    fall = fi[w:] - fi[:-w]
    j = int(np.argmin(fall))
    ra, rb = seg['retract']
    fr, xr = f[ra:rb], x[ra:rb]
    # exit: the depth where the friction pull lets go (last sample below -0.25 N)
    pull = np.flatnonzero(fr < -0.25)
    exit_x = float(xr[pull[-1]]) if pull.size else float('nan')
    after = slice(ra + pull[-1] + 5, None) if pull.size else slice(rb, None)
    plateau = (xr > 6e-3) & (xr < 15e-3)
    k_min = int(np.argmin(fr))
    # the release while retracting: the largest rise of force within 0.1 s deeper than 10 mm
    rise = np.where(xr[w:] > 10e-3, fr[w:] - fr[:-w], -np.inf)
    k_rel = int(np.argmax(rise))
    return {
        'speed_mm_s': float(np.median(tr.v[a:b]) * 1e3),
        'noise_before_contact_n': noise,
        'mean_before_contact_n': float(np.mean(f[pre])) if pre.size else float('nan'),
        'contact_depth_m': float(x[onset]),
        'puncture_depth_m': float(xi[j]), 'puncture_drop_n': float(-fall[j]),
        'largest_one_sample_drop_n': float(-drops.min()),
        'peak_force_n': float(fi.max()), 'peak_depth_m': float(xi[int(np.argmax(fi))]),
        'force_at_full_depth_n': float(fi[-1]), 'max_depth_m': float(x.max()),
        'hold': _hold_relaxation(tr),
        'retract_min_force_n': float(fr[k_min]), 'retract_min_depth_m': float(xr[k_min]),
        'retract_depth_of_zero_crossing_m': float(xr[int(np.argmax(fr < 0))]),
        'retract_release_depth_m': float(xr[k_rel + w]),
        'retract_release_rise_n': float(rise[k_rel]),
        'retract_plateau_6_15mm_n': float(np.mean(fr[plateau])) if plateau.any() else None,
        'retract_exit_depth_m': exit_x,
        'mean_after_exit_n': float(np.mean(f[after])) if f[after].size else None,
    }


# ---------------------------------------------------------------------------------------------
# model comparison


def region_rms(trials, base_sims, final_sims):
    """Return {region: {n, rms_before_n, rms_after_n, bias_before_n, bias_after_n}}."""
    from tissue_force_ros.diagnose.regions import label_samples
    acc = {}
    for tr, sb, sf in zip(trials, base_sims, final_sims):
        lab = label_samples(tr, sb)
        for reg in np.unique(lab):
            m = lab == reg
            e = acc.setdefault(str(reg), [[], []])
            e[0].append(tr.f[m] - sb.force[m])
            e[1].append(tr.f[m] - sf.force[m])
    out = {}
    for reg, (rb, ra) in acc.items():
        rb, ra = np.concatenate(rb), np.concatenate(ra)
        out[reg] = {'n': int(rb.size), 'rms_before_n': float(np.sqrt(np.mean(rb ** 2))),
                    'rms_after_n': float(np.sqrt(np.mean(ra ** 2))),
                    'bias_before_n': float(np.mean(rb)), 'bias_after_n': float(np.mean(ra))}
    return out


def per_trial(trials, base_sims, final_sims, fits):
    """Return the NRMSD of each insertion before/after and the model's fracture depth."""
    from tissue_force_ros.identify.three_phase_fit import nrmsd
    from tissue_force_ros.model import phases as ph
    rows = []
    scales = {(tf.bag, tf.index): tf for tf in fits['final'].trials}
    for tr, sb, sf in zip(trials, base_sims, final_sims):
        ev = sf.event_indices(ph.EV_FRACTURE)
        evb = sb.event_indices(ph.EV_FRACTURE)
        tf = scales.get((tr.bag, tr.index))
        rows.append({
            'bag': pathlib.Path(tr.bag).name, 'speed_mm_s': speed_of(tr.bag),
            'nrmsd_before': float(nrmsd(tr.f, sb.force)),
            'nrmsd_after': float(nrmsd(tr.f, sf.force)),
            'model_fracture_depth_before_m': float(tr.x[evb[0]]) if evb.size else None,
            'model_fracture_depth_after_m': float(tr.x[ev[0]]) if ev.size else None,
            'stiffness_scale': float(tf.stiffness_scale) if tf else None,
            'fracture_scale': float(tf.fracture_scale) if tf else None,
        })
    return rows


def friction_check(trials, fits, doc):
    """
    Compare a shaft_friction finding with the measured retraction pull.

    Returns, per insertion, the measured mean retraction force at 6-15 mm and 15-17 mm and the
    corrected model's force there, and c_f * shaft length for the largest length.
    """
    found = {f['effect']: f for f in doc['findings']}
    if 'shaft_friction' not in found:
        return None
    p = found['shaft_friction']['parameters']
    rows = []
    for tr, sf in zip(trials, fits['final'].predict(trials)):
        ra, rb = _segments(tr)['retract']
        xr, fr, mr = tr.x[ra:rb], tr.f[ra:rb], sf.force[ra:rb]
        row = {'bag': pathlib.Path(tr.bag).name}
        for lo, hi in ((6e-3, 15e-3), (15e-3, 17e-3)):
            m = (xr > lo) & (xr < hi)
            row[f'measured_{lo * 1e3:.0f}_{hi * 1e3:.0f}mm_n'] = float(np.mean(fr[m]))
            row[f'model_{lo * 1e3:.0f}_{hi * 1e3:.0f}mm_n'] = float(np.mean(mr[m]))
        rows.append(row)
    return {'parameters': p, 'per_insertion': rows}


def retraction_analysis(trials, base_sims):
    """
    Where the retraction pull lies against the library's friction term.

    ``shaft_friction`` acts over ``l = max(0, x - x_f*)`` (SPEC section 4): per insertion, the
    share of the pull (samples below -0.25 N while retracting) at ``x > x_f*`` (the model's
    fracture depth), the mean pull there and below, and the slope dF/dx of the pull over
    6-16 mm (a friction spread along the embedded shaft makes the pull grow with depth:
    dF/dx < 0).
    """
    from tissue_force_ros.model import phases as ph
    rows = []
    for tr, sb in zip(trials, base_sims):
        ra, rb = _segments(tr)['retract']
        xr, fr = tr.x[ra:rb], tr.f[ra:rb]
        ev = sb.event_indices(ph.EV_FRACTURE)
        xf = float(tr.x[ev[0]]) if ev.size else float('inf')
        pull = fr < -0.25
        beyond = pull & (xr > xf)
        mid = (xr > 6e-3) & (xr < 16e-3)
        slope = float(np.polyfit(xr[mid], fr[mid], 1)[0]) if mid.sum() > 10 else None
        rows.append({'bag': pathlib.Path(tr.bag).name, 'model_fracture_depth_m': xf,
                     'pull_samples': int(pull.sum()),
                     'share_beyond_fracture': float(beyond.sum() / max(pull.sum(), 1)),
                     'mean_pull_beyond_n': float(np.mean(fr[beyond])) if beyond.any() else None,
                     'mean_pull_below_n': float(np.mean(fr[pull & ~beyond]))
                     if (pull & ~beyond).any() else None,
                     'pull_slope_6_16mm_n_per_m': slope})
    return rows


def hold_relaxation(trials, fit):
    """Return {speed mm/s: {measured_n, model_n}}: mean force lost over the holds."""
    acc = {}
    for tr, sim in zip(trials, fit.predict(trials)):
        a, b = _segments(tr)['hold']
        e = acc.setdefault(str(speed_of(tr.bag)), [[], []])
        e[0].append(float(tr.f[a:a + 5].mean() - tr.f[b - 20:b].mean()))
        e[1].append(float(sim.force[a:a + 5].mean() - sim.force[b - 20:b].mean()))
    return {v: {'measured_n': float(np.mean(m)), 'model_n': float(np.mean(p))}
            for v, (m, p) in sorted(acc.items())}


def probes(trials, fits, facts, loo=True, progress=None):
    """
    Investigation, not the diagnosis: three effects fitted jointly from physical starts.

    Each effect is added to the engine's baseline fit and refined jointly with the base
    parameters (``refine``, as the engine does) from a start measured in the data instead of
    the engine's generic starts: ``slow_relaxation`` from the hold (tau2 = the median
    exponential time constant, K2 from the relaxed force), ``shaft_friction`` from the
    retraction plateau over the shaft length in the phantom (x - contact depth),
    ``secondary_fracture`` at the second force peak (the artery) and ``contact_offset`` at the
    measured contact depth. Reported: parameters with
    standard errors, NRMSD, residual RMS by region, the change of the engine's criterion
    and, for slow relaxation, the leave-one-insertion-out NRMSD (the diagnosis's ``heldout``).
    """
    from tissue_force_ros.diagnose import scoring
    from tissue_force_ros.diagnose.three_phase import heldout
    from tissue_force_ros.diagnose.regions import label_samples
    from tissue_force_ros.identify.three_phase_fit import refine
    base = fits['baseline']
    sigma = base.noise_n
    crit = scoring.criterion
    med = lambda key: float(np.median([f[key] for f in facts]))         # noqa: E731
    tau = float(np.median([f['hold']['exp_tau_s'] for f in facts]))
    relaxed = float(np.median([f['hold']['f_start_n'] - f['hold']['exp_f_inf_n']
                               for f in facts]))
    v = med('speed_mm_s') * 1e-3
    plateau = -float(np.median([f['retract_plateau_6_15mm_n'] for f in facts]))
    shaft = 10.5e-3 - med('contact_depth_m')           # embedded length mid-plateau (6-15 mm)
    starts = {
        'slow_relaxation': {'K2': relaxed / (tau * v), 'tau2': tau},
        'shaft_friction': {'c_f': plateau / shaft, 'b_f': 0.0, 'v_s': 5e-4},
        'secondary_fracture': {'dF': med('peak_force_n') - med('force_at_full_depth_n'),
                               'w': 4e-3, 'x2': med('peak_depth_m')},
        'contact_offset': {'x0': med('contact_depth_m')},
    }
    labels = [label_samples(tr, s) for tr, s in zip(trials, base.predict(trials))]

    def by_region(fit):
        acc = {}
        for tr, s, lab in zip(trials, fit.predict(trials), labels):
            for reg in ('deformation', 'cutting', 'hold', 'retract'):
                acc.setdefault(reg, []).append(tr.f[lab == reg] - s.force[lab == reg])
        return {k: float(np.sqrt(np.mean(np.concatenate(r) ** 2))) for k, r in acc.items()}

    out = {'baseline': {'nrmsd': float(base.nrmsd), 'rms_by_region_n': by_region(base)}}
    for name, start in starts.items():
        if progress:
            progress(f'probe {name} from {start}')
        fit = refine(trials, base.params, base.held, base.effects.copy().add(name, **start),
                     fit_effects=[name], start=base, max_nfev=30, sigma=sigma)
        row = {'start': start, 'parameters': {k: float(x) for k, x in fit.effects[name].items()},
               'stderr': {k.split('.', 1)[1]: float(x) for k, x in fit.stderr.items()
                          if k.startswith(name + '.')},
               'nrmsd': float(fit.nrmsd), 'delta_criterion': float(crit(fit) - crit(base)),
               'rms_by_region_n': by_region(fit),
               'model_after': {'tau_s': float(fit.params.tau_s), 'K1': float(fit.params.K1),
                               'fs_coeffs': list(fit.params.fs_coeffs)}}
        if name == 'slow_relaxation':
            fits['probe_slow_relaxation'] = fit
            row['hold_relaxation_n'] = hold_relaxation(trials, fit)
            if loo:
                if progress:
                    progress('probe slow_relaxation: held-out predictions')
                preds = heldout(trials, fit, [name], sigma)
                base_preds = heldout(trials, base, [], sigma)
                masks = {'all': [np.ones(tr.t.size, bool) for tr in trials],
                         'hold': [lab == 'hold' for lab in labels]}
                row['heldout_nrmsd'] = {
                    k: {'before': float(scoring.nrmsd_masked(trials, base_preds, m)),
                        'after': float(scoring.nrmsd_masked(trials, preds, m))}
                    for k, m in masks.items()}
        out[name] = row
    return out


# ---------------------------------------------------------------------------------------------
# figure


def figure(path, trials, fits, doc):
    """One column per speed: measured vs baseline vs corrected over time, residuals below."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from tissue_force_ros.model import phases as ph
    chosen, seen = [], set()
    for k, tr in enumerate(trials):
        if speed_of(tr.bag) not in seen:
            seen.add(speed_of(tr.bag))
            chosen.append(k)
    chosen = chosen[:3]
    base = fits['baseline'].predict([trials[k] for k in chosen])
    final = fits['final'].predict([trials[k] for k in chosen])
    probe = fits.get('probe_slow_relaxation')
    sp = probe.predict([trials[k] for k in chosen]) if probe is not None else None
    names = ', '.join(f['effect'] for f in doc['findings']) or 'no finding'
    fig, ax = plt.subplots(2, len(chosen), figsize=(4.6 * len(chosen), 5.8), sharex='col',
                           gridspec_kw={'height_ratios': [2.2, 1]}, squeeze=False)
    for col, (k, sb, sf) in enumerate(zip(chosen, base, final)):
        tr = trials[k]
        for row in (0, 1):
            for lab, a, b in tr.segments:
                ax[row, col].axvspan(tr.t[a], tr.t[b - 1], color=PHASE_COLORS.get(lab, '1'),
                                     lw=0, zorder=0)
            for i in sb.event_indices(ph.EV_FRACTURE):
                ax[row, col].axvline(tr.t[i], color='C0', ls=':', lw=0.8)
        ax[0, col].plot(tr.t, tr.f, color='0.35', lw=1.4, label='measured')
        ax[0, col].plot(tr.t, sb.force, color='C0', lw=0.9, label='baseline (three-phase)')
        ax[1, col].plot(tr.t, tr.f - sb.force, color='C0', lw=0.7, label='baseline')
        if doc['findings']:
            ax[0, col].plot(tr.t, sf.force, color='C3', lw=0.9, ls='--',
                            label=f'corrected ({names})')
            ax[1, col].plot(tr.t, tr.f - sf.force, color='C3', lw=0.7, label='corrected')
        if sp is not None:
            ax[0, col].plot(tr.t, sp[col].force, color='C2', lw=1.0, ls='--',
                            label='probe: + slow_relaxation fitted from the hold (not a finding)')
            ax[1, col].plot(tr.t, tr.f - sp[col].force, color='C2', lw=0.7, label='probe')
        ax[1, col].axhline(0, color='0.5', lw=0.5)
        trial_no = pathlib.Path(tr.bag).stem.split('_')[4]
        ax[0, col].set_title(f'{speed_of(tr.bag)} mm/s, trial {trial_no}', fontsize=10)
        ax[1, col].set_xlabel('time since bag start (s)')
        for lab, a, b in tr.segments:
            if lab in ('insert', 'hold', 'retract'):
                ax[0, col].text(0.5 * (tr.t[a] + tr.t[b - 1]), 0.97, lab, fontsize=7,
                                ha='center', va='top', color='0.3',
                                transform=ax[0, col].get_xaxis_transform())
    ax[0, 0].set_ylabel('axial force (N)')
    ax[1, 0].set_ylabel('residual (N)')
    ax[0, 0].legend(fontsize=7, loc='lower left')
    ax[1, 0].legend(fontsize=7, loc='lower left')
    b = doc['baseline']
    if doc['findings']:
        fit_text = f'NRMSD {b["nrmsd"]:.1%} -> {doc["final"]["nrmsd"]:.1%}'
    else:
        fit_text = f'no finding (corrected = baseline), NRMSD {b["nrmsd"]:.1%}'
    if probe is not None:
        fit_text += f'; probe {probe.nrmsd:.1%}'
    fig.suptitle(f'needle into a skin/artery phantom, {len(trials)} insertions: diagnosis '
                 f'{doc["verdict"]}, {fit_text}; dotted line: model fracture', fontsize=10)
    fig.tight_layout()
    os.makedirs(os.path.dirname(path), exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def measured_figure(path, trials, facts):
    """Force over depth of every insertion, the measured landmarks shaded (model-free)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(9.5, 4.6))
    colors = {1: 'C0', 2: 'C1', 3: 'C2'}
    for tr in trials:
        v = speed_of(tr.bag)
        ax.plot(tr.x * 1e3, tr.f, lw=0.6, color=colors.get(v, 'k'), alpha=0.8)
    for v, c in colors.items():
        ax.plot([], [], color=c, label=f'{v} mm/s (5 trials)')

    def band(key, label, color, y):
        vals = [f[key] * 1e3 for f in facts if f[key] is not None and math.isfinite(f[key])]
        ax.axvspan(min(vals), max(vals), color=color, alpha=0.15, lw=0)
        ax.text(0.5 * (min(vals) + max(vals)), y, label, ha='center', fontsize=7)

    band('contact_depth_m', 'contact', 'k', 5.3)
    band('puncture_depth_m', 'skin puncture', 'C3', 5.3)
    band('peak_depth_m', 'second peak', 'C4', 5.6)
    band('retract_release_depth_m', 'pull released', 'C5', -2.75)
    band('retract_exit_depth_m', 'exit', 'C7', -2.75)
    ax.axhline(0, color='0.5', lw=0.5)
    ax.set(xlabel='stage depth x (mm; x = 0 at the stage origin)', ylabel='axial force (N)',
           ylim=(-2.9, 5.9),
           title='needle insertions, measured: insert (upper branch), hold at 25 mm, '
                 'retraction (lower branch)')
    ax.legend(fontsize=8, loc='center left')
    fig.tight_layout()
    os.makedirs(os.path.dirname(path), exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------


def main(argv=None):
    """Import, diagnose, write the report, the figure and the results JSON."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--data', help=f'folder of the CSVs (default: .../realdata/{DATASET})')
    parser.add_argument('--files', type=int, default=0,
                        help='use N of the 15 files, spread over the speeds (0: all)')
    parser.add_argument('--out', help='folder for the imported bags (default: a temp folder)')
    parser.add_argument('--report', help='diagnosis report folder (default: <out>/report)')
    parser.add_argument('--candidates', help='effects to try (default: the whole library)')
    parser.add_argument('--calibration-sets', type=int, default=3)
    parser.add_argument('--max-effects', type=int, default=3)
    parser.add_argument('--no-heldout', action='store_true')
    parser.add_argument('--probes', action='store_true',
                        help='also fit slow relaxation, friction, a second fracture and a '
                             'contact offset from physical starts (results under "probes")')
    parser.add_argument('--figure', default=str(REPO / 'docs' / 'img' / 'realdata_diagnosis.png'),
                        help="README figure ('' for none)")
    parser.add_argument('--results', default=str(REPO / 'bench' / 'results' /
                                                 'diagnose_realdata.json'),
                        help="results JSON ('' for none)")
    args = parser.parse_args(argv)

    data = find_data(args.data)
    if data is None:
        raise SystemExit(f'no {DATASET} CSVs at /work/shared/realdata or ../shared/realdata '
                         '(they are read by path, never copied)')
    csvs = pick(sorted(glob.glob(str(data / '*.csv'))), args.files)
    out = args.out or tempfile.mkdtemp(prefix='realdata_')
    report = args.report or os.path.join(out, 'report')
    t_import = time.time()
    bags = import_csvs(csvs, out)
    t_import = time.time() - t_import

    from tissue_force_ros.diagnose import run_diagnosis
    from tissue_force_ros.diagnose.report import write_report
    from tissue_force_ros.diagnose.summary import summary_text

    t0 = time.time()

    def progress(msg):
        print(f'[{time.time() - t0:7.1f} s] {msg}', file=sys.stderr, flush=True)

    names = [n.strip() for n in args.candidates.split(',')] if args.candidates else None
    fits = {}
    doc = run_diagnosis(bags, progress=progress, fits=fits, candidates=names,
                        max_effects=args.max_effects, loo=not args.no_heldout,
                        calibration_sets=args.calibration_sets)
    run_time = time.time() - t0
    os.makedirs(report, exist_ok=True)
    with open(os.path.join(report, 'diagnosis.json'), 'w') as fh:
        json.dump(doc, fh, indent=1)
    html = write_report(report, doc, fits)
    print(summary_text(doc))
    print(f'report: {html}')

    trials = fits['trials']
    base_sims = fits['baseline'].predict(trials)
    final_sims = fits['final'].predict(trials)
    facts = [dict(bag=pathlib.Path(tr.bag).name, **measured_facts(tr)) for tr in trials]
    probe_rows = None
    if args.probes:
        t1 = time.time()
        probe_rows = probes(trials, fits, facts, loo=not args.no_heldout, progress=progress)
        probe_rows['run_time_s'] = round(time.time() - t1, 1)
    if args.figure:
        figure(args.figure, trials, fits, doc)
        measured = os.path.join(os.path.dirname(args.figure), 'realdata_measured.png')
        measured_figure(measured, trials, facts)
        print(f'figures: {args.figure}, {measured}')
    result = {
        'dataset': DATASET, 'files': [pathlib.Path(c).name for c in csvs],
        'import': f'tissue-force import-csv CSV... --out FOLDER --preset stokes-needle '
                  f'({t_import:.1f} s)',
        'options': {'candidates': names, 'calibration_sets': args.calibration_sets,
                    'max_effects': args.max_effects, 'heldout': not args.no_heldout},
        'engine': engine_provenance(), 'cpu_count': os.cpu_count(),
        'load_average_after': list(os.getloadavg()),
        'run_time_s': round(run_time, 1),
        'n_trials': doc['n_trials'], 'n_samples': int(sum(tr.t.size for tr in trials)),
        'verdict': doc['verdict'], 'baseline': doc['baseline'],
        'final_nrmsd': doc['final']['nrmsd'], 'noise_n_used': doc['noise_n'],
        'findings': [{k: f[k] for k in ('effect', 'parameters', 'heldout_nrmsd_before',
                                        'heldout_nrmsd_after', 'confidence', 'delta_bic',
                                        'where', 'explanation') if k in f}
                     for f in doc['findings']],
        'unexplained': doc['unexplained'], 'located_baseline': doc.get('located'),
        'baseline_params': fits['baseline'].params.to_dict(),
        'final_params': doc['final'].get('params'),
        'final_effects': {n: dict(fits['final'].effects[n]) for n in doc['final']['effects']},
        'per_trial': per_trial(trials, base_sims, final_sims, fits),
        'region_rms': region_rms(trials, base_sims, final_sims),
        'friction_check': friction_check(trials, fits, doc),
        'retraction': retraction_analysis(trials, base_sims),
        'probes': probe_rows,
        'measured': facts,
    }
    if args.results:
        with open(args.results, 'w') as fh:
            json.dump(result, fh, indent=1)
        print(f'wrote {args.results}')
    return result


if __name__ == '__main__':
    main()
