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
Reports of a fit: text tables like paper 000 Tables 2 and 4, plots, an HTML page.

``fit_report(fit)`` returns a string (lmfit style: statistics, variables with standard errors,
held parameters in words, correlations, per-trial NRMSD); ``write_report(dir, fit, trials)``
writes PNG plots of measured vs fitted force over depth and time per trial and an index.html.
"""

from __future__ import annotations

import html
import math
import os
from typing import Any, Callable, Sequence, TYPE_CHECKING

import numpy as np

from .three_phase_fit import param_names
from ..model import phases as ph

if TYPE_CHECKING:
    from .per_recording import FitResult
    from .three_phase_base import ThreePhaseFit
    from ..bag.trials import Trial


def population_nrmsd(fit: ThreePhaseFit, trials: Sequence[Trial]) -> list[float]:
    """
    Return the NRMSD of each trial with the fitted parameters alone (specimen scales 1).

    This is what the force node, which runs one parameter set, reaches on these recordings;
    the per-trial NRMSD of the fit uses each trial's own stiffness and fracture scales.

    Parameters
    ----------
    fit : ThreePhaseFit
        The fit.
    trials : sequence of Trial
        The trials (``t, x, v, f`` arrays, SI; ``bag``).

    Returns
    -------
    list of float
        Each trial's NRMSD, a fraction of its force range.

    """
    from ..model.three_phase import ThreePhaseModel
    from .three_phase_fit import nrmsd
    out = []
    for tr in trials:
        sim = ThreePhaseModel(fit.params, fit.trial_effects(tr.bag), check=False).simulate(
            tr.t, tr.x, tr.v)
        out.append(nrmsd(tr.f, sim.force))
    return out


def statistics_lines(fit: FitResult, method: str, detail: str = '') -> list[str]:
    """
    Return the ``[[Fit Statistics]]`` lines of a fit report (both models).

    ``method`` names the stages before the joint ``least_squares``; ``detail`` goes between
    the number of samples and the noise (e.g. the number of varied parameters).

    Parameters
    ----------
    fit : FitResult
        The fit (either model).
    method : str
        The stages before the joint ``least_squares``.
    detail : str, default ''
        Text between the number of samples and the noise (its own separator included,
        e.g. ``'nvarys = 12, '``).

    Returns
    -------
    list of str
        The lines (noise in N, NRMSD in %).

    """
    return ['[[Fit Statistics]]',
            f'    method     = {method} + least_squares (trf, soft_l1), nfev = {fit.nfev}',
            f'    ndata      = {fit.ndata}, {detail}noise = {fit.noise_n:.4g} N (free space)',
            f'    NRMSD      = {fit.nrmsd:.4%} over all samples, BIC = {fit.bic:.6g}',
            f'    success    = {fit.success} ({fit.message})']


def held_lines(fit: FitResult) -> list[str]:
    """
    Return the ``[[Held at prior]]`` lines: each held parameter and why (none: no lines).

    Parameters
    ----------
    fit : FitResult
        The fit (either model).

    Returns
    -------
    list of str
        The lines; empty when nothing is held.

    """
    if not fit.held:
        return []
    return ['[[Held at prior]]'] + [f'    {name}: {why}' for name, why in fit.held.items()]


def correlation_lines(fit: FitResult, top: int = 12) -> list[str]:
    """
    Return the ``[[Correlations]]`` lines: the ``top`` largest ``|C| >= 0.1``, largest first.

    Parameters
    ----------
    fit : FitResult
        The fit (either model).
    top : int, default 12
        Most correlations listed.

    Returns
    -------
    list of str
        The lines; empty without correlations.

    """
    if not fit.correl:
        return []
    pairs = sorted(fit.correl.items(), key=lambda kv: -abs(kv[1]))[:top]
    return (['[[Correlations]] (unreported correlations are < 0.100)']
            + [f'    C({a}, {b}) = {c:+.3f}' for (a, b), c in pairs])


def plot_trials(folder: str | os.PathLike, fit: FitResult, trials: Sequence[Trial],
                decorate: Callable[..., None] | None = None, note: str = '') -> list[str]:
    """
    Write one PNG per trial into ``folder`` (measured and fitted force over depth and time).

    ``decorate(depth_axes, time_axes, trial, simulation)`` adds the model's marks (phases,
    fascia bands); ``note`` ends each title. Returns the file names, in the trials' order.

    Parameters
    ----------
    folder : str or os.PathLike
        Where the images go (made if missing).
    fit : FitResult
        The fit (either model).
    trials : sequence of Trial
        The fitted trials, in the fit's order.
    decorate : callable, optional
        ``decorate(depth_axes, time_axes, trial, simulation)``, the model's marks.
    note : str, default ''
        Text ending each title.

    Returns
    -------
    list of str
        The file names (``trial_00.png`` ...), in the trials' order.

    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    os.makedirs(folder, exist_ok=True)
    images = []
    for k, (tr, sim) in enumerate(zip(trials, fit.predict(trials))):
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 3.8))
        x = np.asarray(tr.x) * 1e3
        a1.plot(x, tr.f, '.', ms=1.5, color='0.5', label='measured')
        a1.plot(x, sim.force, color='C3', lw=1.2, label='fitted')
        a1.set(xlabel='depth (mm)', ylabel='axial force (N)')
        a2.plot(tr.t, tr.f, '.', ms=1.5, color='0.5')
        a2.plot(tr.t, sim.force, color='C3', lw=1.2)
        a2.set(xlabel='time since bag start (s)', ylabel='axial force (N)')
        if decorate is not None:
            decorate(a1, a2, tr, sim)
        a1.legend(fontsize=8)
        fig.suptitle(f'{os.path.basename(str(tr.bag))} insertion {tr.index}: NRMSD '
                     f'{fit.trials[k].nrmsd["overall"]:.2%}{note}')
        fig.tight_layout()
        name = f'trial_{k:02d}.png'
        fig.savefig(os.path.join(folder, name), dpi=100)
        plt.close(fig)
        images.append(name)
    return images


def _phase_bands(a1, a2, tr, sim):
    """Shade the phases of a three-phase simulation on the time axes."""
    for code, color in ((ph.DEFORMATION, 'C0'), (ph.CUTTING, 'C1'), (ph.BEHIND_FRONT, 'C2')):
        m = sim.phase == code
        if m.any():
            a2.axvspan(tr.t[m][0], tr.t[m][-1], color=color, alpha=0.12,
                       label=ph.PHASE_NAMES[code])
    a2.legend(fontsize=8)


def fit_report(fit: ThreePhaseFit, trials: Sequence[Trial] | None = None) -> str:
    """
    Return the text report of a :class:`ThreePhaseFit`.

    With the fitted ``trials`` the table also gives each trial's NRMSD with the parameter file
    alone (specimen scales 1, column ``file``): what the force node reaches.

    Parameters
    ----------
    fit : ThreePhaseFit
        The fit.
    trials : sequence of Trial, optional
        The fitted trials, in the fit's order.

    Returns
    -------
    str
        The report (statistics, variables in SI with standard errors, held parameters,
        correlations, trials), no trailing newline.

    """
    lines = statistics_lines(fit, 'staged') + ['[[Variables]] (SI)']
    vals = dict(zip(param_names(), _flat_values(fit.params)))
    for name in param_names():
        v = vals[name]
        if name in fit.held:
            lines.append(f'    {name:22s} = {v: .6g} (held at prior)')
            continue
        se = fit.reported_stderr().get(name)
        pct = f' ({abs(se / v):.2%})' if se is not None and v else ''
        se_txt = f' +/- {se:.3g}{pct}' if se is not None else ''
        lines.append(f'    {name:22s} = {v: .6g}{se_txt}')
    lines += held_lines(fit) + correlation_lines(fit)
    lines.append('[[Trials]] NRMSD per phase (cf. paper 000 Tables 2 and 4)')
    pop = population_nrmsd(fit, trials) if trials is not None else None
    lines.append(f'    {"bag":30s} {"#":>3s} {"v mm/s":>7s} {"x_f mm":>7s} {"s_k":>6s} '
                 f'{"r_k":>6s} {"g_k":>6s} {"c_k":>6s} {"deform":>8s} {"cutting":>8s} '
                 f'{"overall":>8s}' + (f' {"file":>8s}' if pop is not None else ''))

    def pct(value):
        return f'{value:8.2%}' if math.isfinite(value) else f'{"-":>8s}'
    for k, tf in enumerate(fit.trials):
        xf = f'{tf.fracture.x * 1e3:7.3f}' if tf.fracture else f'{"-":>7s}'
        n = tf.nrmsd
        lines.append(f'    {os.path.basename(str(tf.bag))[:30]:30s} {tf.index:3d} '
                     f'{tf.speed * 1e3:7.3f} {xf} {tf.stiffness_scale:6.3f} '
                     f'{tf.fracture_scale:6.3f} {tf.fracture_force_scale:6.3f} '
                     f'{tf.cutting_scale:6.3f} {pct(n["deformation"])} {pct(n["cutting"])} '
                     f'{pct(n["overall"])}' + (f' {pct(pop[k])}' if pop is not None else ''))
    lines.append("    s_k, r_k, g_k, c_k: the trial's own stiffness, fracture depth, force at "
                 "rupture and cutting law over the file's (specimen variability; - where "
                 'the trial has no such phase)'
                 + ('; file: NRMSD with the parameter file alone (scales 1), what the force '
                    'node reaches on this recording' if pop is not None else ''))
    return '\n'.join(lines)


def _flat_values(p):
    return (p.fs_coeffs + [p.K1, p.tau_s] + p.xf_coeffs + p.ff_coeffs + p.cut_slope_coeffs
            + [p.f_floor, p.delta_back])


def write_report(folder: str | os.PathLike, fit: ThreePhaseFit, trials: Sequence[Trial],
                 title: str = 'three-phase identification', text: str | None = None) -> str:
    """
    Write plots per trial and index.html into ``folder``; return the HTML path.

    ``text`` replaces the page's text (default :func:`fit_report`), e.g. to add the bootstrap.

    Parameters
    ----------
    folder : str or os.PathLike
        Where the report goes (made if missing).
    fit : ThreePhaseFit
        The fit.
    trials : sequence of Trial
        The fitted trials, in the fit's order.
    title : str, default 'three-phase identification'
        The page's title.
    text : str, optional
        The page's text (default :func:`fit_report`), also written to ``report.txt``.

    Returns
    -------
    str
        The path of ``index.html``.

    """
    images = plot_trials(folder, fit, trials, _phase_bands)
    return write_index(folder, title, fit_report(fit, trials) if text is None else text,
                       images)


def write_index(folder: str | os.PathLike, title: str, text: str,
                images: Sequence[str]) -> str:
    """
    Write ``report.txt`` and an ``index.html`` joining ``text`` and the PNG ``images``.

    Parameters
    ----------
    folder : str or os.PathLike
        Where the files go (it must exist).
    title : str
        The page's title.
    text : str
        The report's text.
    images : sequence of str
        The PNG file names in ``folder``, in page order.

    Returns
    -------
    str
        The path of ``index.html``.

    """
    page = ['<!doctype html><meta charset="utf-8"><title>' + html.escape(title) + '</title>',
            f'<h1>{html.escape(title)}</h1><pre>{html.escape(text)}</pre>']
    page += [f'<p><img src="{im}" style="max-width:100%"></p>' for im in images]
    path = os.path.join(folder, 'index.html')
    with open(path, 'w') as fh:
        fh.write('\n'.join(page))
    with open(os.path.join(folder, 'report.txt'), 'w') as fh:
        fh.write(text + '\n')
    return path


def insertion_speed_max(trials: Sequence[Trial]) -> float:
    """
    Return the fastest insertion of ``trials``, m/s.

    The largest of each trial's median speed while it moves inwards in contact (0 when none does).

    The fitted speed polynomials hold up to about this speed; the force node warns past it.

    Parameters
    ----------
    trials : sequence of Trial
        The trials (``x`` m, ``v`` m/s).

    Returns
    -------
    float
        The speed, m/s.

    """
    speeds = []
    for tr in trials:
        v = np.asarray(tr.v, dtype=float)
        inwards = (np.asarray(tr.x) > 0) & (v > 0)
        if inwards.any():
            speeds.append(float(np.median(v[inwards])))
    return max(speeds, default=0.0)


def fit_extra(fit: ThreePhaseFit, trials: Sequence[Trial] | None = None) -> dict[str, Any]:
    """
    Return the extra keys of the parameter file: fit statistics and uncertainties.

    With the fitted ``trials``, ``fit.trial_nrmsd_file`` holds each trial's NRMSD with the file's
    parameters alone (specimen scales 1: what the force node reaches, see :func:`fit_report`).

    Parameters
    ----------
    fit : ThreePhaseFit
        The fit.
    trials : sequence of Trial, optional
        The fitted trials, in the fit's order.

    Returns
    -------
    dict
        ``fit`` (statistics: NRMSD, noise N, ndata, BIC, per-trial NRMSD, held), ``stderr``
        (``{key-safe name: reported standard error}``, SI) and, with ``trials`` that move
        inwards, ``model_speed_max_mps`` (m/s).

    """
    stats = {'nrmsd': float(fit.nrmsd), 'noise_n': float(fit.noise_n),
             'ndata': int(fit.ndata), 'bic': float(fit.bic),
             'trial_nrmsd': [float(t.nrmsd['overall']) for t in fit.trials],
             'held': sorted(fit.held) or ['none']}
    extra = {}
    if trials is not None:
        stats['trial_nrmsd_file'] = [float(v) for v in population_nrmsd(fit, trials)]
        fastest = insertion_speed_max(trials)
        if fastest > 0:
            extra['model_speed_max_mps'] = fastest   # read by the force node (diagnostics)
    return {
        **extra,
        'fit': stats,
        'stderr': {name.replace('[', '_').replace(']', ''): float(v)
                   for name, v in fit.reported_stderr().items() if np.isfinite(v)},
    }
