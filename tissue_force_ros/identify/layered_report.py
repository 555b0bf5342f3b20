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
Reports of a layered fit: the text report, the extra keys of the parameter file, plots, the CLI.

``fit_report(fit)`` returns a string (statistics; fitted values in the paper's units with
standard errors and staged starting values; held parameters and why; the drops found; NRMSD per
trial overall, per layer and over the retraction; the consistency facts and the ``validate()``
verdict of the result, as ``check-params`` prints them). ``fit_extra(fit)`` gives the fit
statistics and standard errors for ``write_params``; ``write_report`` writes plots and an
index.html; ``identify_cli(args)`` is ``tissue-force identify --model layered``.
"""

from __future__ import annotations

import math
import os
from typing import Any, Sequence, TYPE_CHECKING

from .report import correlation_lines, held_lines, plot_trials, statistics_lines, write_index

if TYPE_CHECKING:
    import argparse

    from .layered_fit import LayeredFit
    from ..bag.trials import Trial

# flat name -> (label, unit label, factor from SI)
_UNITS = {
    'layer_mu': ('mu', 'kPa', 1e-3),
    'interface_depths': ('z', 'mm', 1e3),
    'interface_thickness': ('h_f', 'mm', 1e3),
    'interface_sigma_mn': ('sigma_mn', 'MPa', 1e-6),
    'interface_G_c': ('G_c', 'kJ/m^2', 1e-3),
    'interface_K': ('K', 'MPa/mm', 1e-9),
    'cutting_G_c': ('cutting G_c', 'kJ/m^2', 1e-3),
    'friction_coefficient': ('mu_f', '-', 1.0),
}


def _split(name):
    if '[' in name:
        key, i = name[:-1].split('[')
        return key, int(i)
    return name, None


def _value(params, name):
    key, i = _split(name)
    val = getattr(params, key)
    return val[i] if i is not None else val


def _row(fit, name, label):
    key, _ = _split(name)
    _, unit, fac = _UNITS[key]
    v = _value(fit.params, name) * fac
    v0 = _value(fit.staged, name) * fac
    fmt = '10.4f' if unit == 'mm' else '10.6g'   # depths: fixed micrometre resolution
    if name in fit.held:
        return f'    {label:34s} = {v:{fmt}} {unit:7s} (held at prior)'
    se = fit.stderr.get(name)
    if se is None or not math.isfinite(se):
        se_txt = ' ' * 24
    else:
        pct = f'({abs(se * fac / v):.2%})' if v else ''
        se_txt = f' +/- {se * fac:<9.3g}{pct:>10s}'
    init = f'{v0:.4f}' if unit == 'mm' else f'{v0:.6g}'
    return f'    {label:34s} = {v:{fmt}} {unit:7s}{se_txt} (init = {init})'


def fit_report(fit: LayeredFit) -> str:
    """
    Return the text report of a :class:`.layered_fit.LayeredFit`.

    Parameters
    ----------
    fit : LayeredFit
        The fit.

    Returns
    -------
    str
        The report (see the module docstring), values in the paper's units (kPa, mm, MPa,
        kJ/m^2, MPa/mm), no trailing newline.

    """
    p = fit.params
    lines = statistics_lines(
        fit, 'staged (drops, linear least squares, drop work)',
        f'nvarys = {len(fit.free)} + {2 * len(fit.trials)} per-trial scales, ')
    lines += [f'    prior      = {fit.prior_name} (held values and layer names)',
              '[[Variables]]']
    for i, name in enumerate(p.layer_names):
        lines.append(f'    layer {i} {name}: top {p.layer_tops[i] * 1e3:.3f} mm, thickness '
                     f'{p.layer_thicknesses[i] * 1e3:.3f} mm'
                     + (' (continues below)' if i == p.n_layers - 1 else ''))
        lines.append(_row(fit, f'layer_mu[{i}]', f'  mu[{i}]'))
    for j in range(p.n_interfaces):
        lines.append(f'    interface {j} (crack area A_c = pi d_minor h_f = '
                     f'{p.crack_area(j) * 1e6:.4g} mm^2):')
        for key, lab in (('interface_depths', 'z'), ('interface_thickness', 'h_f'),
                         ('interface_sigma_mn', 'sigma_mn'), ('interface_G_c', 'G_c'),
                         ('interface_K', 'K')):
            lines.append(_row(fit, f'{key}[{j}]', f'  {lab}[{j}]'))
        lines.append(f'      delta0 = sigma_mn/K = {p.interface_delta0[j] * 1e3:.4g} mm, delta_f '
                     f'= 2 G_c/sigma_mn = {p.interface_delta_f[j] * 1e3:.4g} mm, peak A_c '
                     f'sigma_mn = {p.puncture_peak_force(j):.4g} N, drop work A_c G_c = '
                     f'{p.puncture_work(j) * 1e3:.4g} mJ')
    lines.append(_row(fit, 'cutting_G_c', 'cutting G_c')
                 + f' -> cutting force {p.cutting_force:.4g} N')
    lines.append(_row(fit, 'friction_coefficient', 'friction coefficient mu_f'))
    lines += held_lines(fit) + correlation_lines(fit)
    lines.append('[[Drops]] onset (interface depth) -> peak -> trough, inserting stroke')
    for tf, drops in zip(fit.trials, fit.drops):
        txt = '; '.join(f'{d.x_onset * 1e3:.2f} -> {d.x_peak * 1e3:.2f} mm {d.f_peak:.2f} N -> '
                        f'{d.x_trough * 1e3:.2f} mm {d.f_trough:.2f} N' for d in drops)
        lines.append(f'    {os.path.basename(str(tf.bag))[:24]} #{tf.index}: {txt or "none"}')
    names = list(p.layer_names) + ['retraction']
    lines.append('[[Trials]] NRMSD overall, per layer (inserting stroke) and over the retraction')
    head = ''.join(f' {n[:11]:>11s}' for n in names)
    lines.append(f'    {"bag":24s} {"#":>3s} {"s_k":>6s} {"r_k":>6s} {"overall":>8s}{head}')
    for tf in fit.trials:
        cells = ''.join(f' {tf.nrmsd.get(n, float("nan")):11.2%}' for n in names)
        lines.append(f'    {os.path.basename(str(tf.bag))[:24]:24s} {tf.index:3d} '
                     f'{tf.stiffness_scale:6.3f} {tf.fracture_scale:6.3f} '
                     f'{tf.nrmsd["overall"]:8.2%}{cells}')
    lines.append('[[Consistency]] (check-params on the result)')
    for fact in p.consistency_facts():
        lines.append(f'    {fact}')
    problems = p.validate()
    if problems:
        lines.append('    validate(): the result breaks these rules:')
        lines.extend(f'      - {prob}' for prob in problems)
    else:
        lines.append('    validate(): no rule broken (delta0 and delta_f are derived from K, '
                     'sigma_mn and G_c, so the bilinear law holds by construction; the '
                     'geometric constraints delta0 <= d_minor, delta_f <= d_major are checked)')
    if fit.notes:
        lines.append('[[Notes]]')
        lines.extend(f'    {n}' for n in fit.notes)
    return '\n'.join(lines)


def fit_extra(fit: LayeredFit) -> dict[str, dict[str, Any]]:
    """
    Return the extra keys of the parameter file: fit statistics and standard errors.

    Parameters
    ----------
    fit : LayeredFit
        The fit.

    Returns
    -------
    dict
        ``fit`` (method, prior, NRMSD, noise N, ndata, nfev, BIC, success, per-trial NRMSD
        and scales, free and held names) and ``stderr`` (``{key-safe name: white standard
        error}``, SI; the specimen scales left out).

    """
    def key(name):
        return name.replace('[', '_').replace(']', '')
    return {
        'fit': {'method': 'layered staged + joint least_squares',
                'prior': str(fit.prior_name),
                'nrmsd': float(fit.nrmsd), 'noise_n': float(fit.noise_n),
                'ndata': int(fit.ndata), 'nfev': int(fit.nfev),
                'bic': float(fit.bic) if math.isfinite(fit.bic) else 0.0,
                'success': bool(fit.success),
                'trial_nrmsd': [float(t.nrmsd['overall']) for t in fit.trials],
                'stiffness_scale': [float(t.stiffness_scale) for t in fit.trials],
                'fracture_scale': [float(t.fracture_scale) for t in fit.trials],
                'free': list(fit.free) or ['none'],
                'held': sorted(fit.held) or ['none']},
        'stderr': {key(name): float(v) for name, v in fit.stderr.items()
                   if math.isfinite(v) and '_scale[' not in name},
    }


def write_report(folder: str | os.PathLike, fit: LayeredFit, trials: Sequence[Trial],
                 title: str = 'layered identification') -> str:
    """
    Write a plot per trial, report.txt and index.html into ``folder``; return the HTML path.

    Parameters
    ----------
    folder : str or os.PathLike
        Where the report goes (made if missing).
    fit : LayeredFit
        The fit.
    trials : sequence of Trial
        The fitted trials, in the fit's order.
    title : str, default 'layered identification'
        The page's title.

    Returns
    -------
    str
        The path of ``index.html``.

    """
    p = fit.params

    def fascia(a1, a2, tr, sim):
        for j in range(p.n_interfaces):
            z = p.interface_depths[j] * 1e3
            a1.axvspan(z, z + p.interface_thickness[j] * 1e3, color='C0', alpha=0.15)
    images = plot_trials(folder, fit, trials, fascia, ' (bands: fascia)')
    return write_index(folder, title, fit_report(fit), images)


def identify_cli(args: argparse.Namespace) -> int:
    """
    Run ``tissue-force identify --model layered`` with parsed ``args``; return 0.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options: ``bags``, ``pose_topic``, ``twist_topic``, ``wrench_topic``,
        ``prior``, ``out``, ``report`` and optionally ``quiet``.

    Returns
    -------
    int
        0 (the exit code).

    """
    import sys

    from .layered_fit import fit_layered
    from .progress import Progress
    from ..bag.trials import load_trials
    from ..model.paramfile import write_params

    topics = {'pose': args.pose_topic, 'twist': args.twist_topic, 'wrench': args.wrench_topic}
    trials = load_trials(args.bags, topics=topics)
    print(f'{len(trials)} insertion(s) in {len(args.bags)} bag(s)', file=sys.stderr)
    with Progress('identify', quiet=getattr(args, 'quiet', False)) as bar:
        fit = fit_layered(trials, prior=args.prior, progress=bar.stage)
    print(fit_report(fit))
    write_params(args.out, 'layered', fit.params, fit.effects, extra=fit_extra(fit),
                 header='written by tissue-force identify --model layered from: '
                        + ' '.join(args.bags))
    print(f'wrote {args.out}')
    if args.report:
        print(f'report: {write_report(args.report, fit, trials)}')
    return 0


__all__ = ['fit_extra', 'fit_report', 'identify_cli', 'write_report']
