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
The diagnosis report: measured vs baseline vs corrected model, residuals, findings table.

``write_report(folder, doc, fits)`` writes one PNG per insertion (force over depth and over
time; residual before and after with the located regions of the findings shaded) and an
index.html with the summary and the table of held-out NRMSD before/after and delta BIC.
With a given model (``diagnose --params``: ``fits['given']``) its force and residual are drawn
too, and the samples of its significant regions are marked on the time axis.
"""

from __future__ import annotations

import html
import os

import numpy as np

from .summary import evidence_label, summary_text


def write_report(folder: str, doc: dict, fits: dict) -> str:
    """
    Write the plots and index.html into ``folder``; return the HTML path.

    Parameters
    ----------
    folder : str
        The folder to write into; made if missing.
    doc : dict
        The diagnosis document (its ``findings``, each with ``where``'s ``depth_m`` in m shaded
        on the residual over depth, and ``given_model`` when a model was given).
    fits : dict
        ``trials``, the ``baseline`` and ``final`` fits (their ``predict``); with a given model
        also ``given`` (its simulation of each trial), ``given_labels`` and
        ``given_regions``.

    Returns
    -------
    str
        The path of index.html.

    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    os.makedirs(folder, exist_ok=True)
    trials = fits['trials']
    base = fits['baseline'].predict(trials)
    final = fits['final'].predict(trials)
    given = fits.get('given') or [None] * len(trials)
    images = []
    for k, (tr, b, c) in enumerate(zip(trials, base, final)):
        fig, ax = plt.subplots(2, 2, figsize=(12, 6.5), sharex='col')
        ax[0, 0].plot(tr.x * 1e3, tr.f, '.', ms=1.2, color='0.55', label='measured')
        if given[k] is not None:
            _given_curves(ax, tr, given[k], fits['given_labels'][k], fits['given_regions'])
        ax[0, 0].plot(tr.x * 1e3, b.force, color='C0', lw=1, label='baseline model')
        ax[0, 0].plot(tr.x * 1e3, c.force, color='C3', lw=1, label='corrected model')
        ax[0, 0].set(ylabel='axial force (N)')
        ax[0, 0].legend(fontsize=7)
        ax[1, 0].plot(tr.x * 1e3, tr.f - b.force, color='C0', lw=0.6, label='before')
        ax[1, 0].plot(tr.x * 1e3, tr.f - c.force, color='C3', lw=0.6, label='after')
        ax[1, 0].set(xlabel='depth (mm)', ylabel='residual (N)')
        ax[1, 0].legend(fontsize=7)
        ax[0, 1].plot(tr.t, tr.f, '.', ms=1.2, color='0.55')
        ax[0, 1].plot(tr.t, b.force, color='C0', lw=1)
        ax[0, 1].plot(tr.t, c.force, color='C3', lw=1)
        ax[1, 1].plot(tr.t, tr.f - b.force, color='C0', lw=0.6)
        ax[1, 1].plot(tr.t, tr.f - c.force, color='C3', lw=0.6)
        ax[1, 1].set(xlabel='time since bag start (s)')
        for f in doc['findings']:
            lo, hi = f['where'].get('depth_m', [np.nan, np.nan])
            ax[1, 0].axvspan(lo * 1e3, hi * 1e3, color='C1', alpha=0.12)
        fig.suptitle(f'{os.path.basename(str(tr.bag))} insertion {tr.index}')
        fig.tight_layout()
        name = f'trial_{k:02d}.png'
        fig.savefig(os.path.join(folder, name), dpi=90)
        plt.close(fig)
        images.append(name)
    page_given = _given_html(doc.get('given_model'))
    rows = ''.join(
        f'<tr><td>{html.escape(f["effect"])}</td><td>{f["confidence"]:.2f}</td>'
        f'<td>{html.escape("/".join(f["where"]["phases"]))}</td>'
        f'<td>{f["heldout_nrmsd_before"]:.3%}</td><td>{f["heldout_nrmsd_after"]:.3%}</td>'
        f'<td>{f["delta_bic"]:.0f}</td><td>{html.escape(f["explanation"])}</td></tr>'
        for f in doc['findings'])
    page = ['<!doctype html><meta charset="utf-8"><title>diagnosis</title>',
            '<h1>tissue-force diagnose</h1>',
            f'<pre>{html.escape(summary_text(doc))}</pre>',
            '<table border=1 cellpadding=4><tr><th>effect</th><th>confidence</th>'
            f'<th>where</th><th>{evidence_label(doc)} NRMSD before</th><th>after</th>'
            '<th>&Delta;BIC</th>'
            f'<th>explanation</th></tr>{rows}</table>'] + page_given
    page += [f'<p><img src="{im}" style="max-width:100%"></p>' for im in images]
    path = os.path.join(folder, 'index.html')
    with open(path, 'w') as fh:
        fh.write('\n'.join(page))
    return path


def _given_curves(ax, tr, sim, labels, significant):
    """Draw the given model's force and residual; mark its significant regions' samples."""
    ax[0, 0].plot(tr.x * 1e3, sim.force, color='C2', lw=1, ls='--', label='given model')
    ax[0, 1].plot(tr.t, sim.force, color='C2', lw=1, ls='--')
    ax[1, 0].plot(tr.x * 1e3, tr.f - sim.force, color='C2', lw=0.6, label='given')
    ax[1, 1].plot(tr.t, tr.f - sim.force, color='C2', lw=0.6)
    mark = np.isin(labels, sorted(significant))
    if mark.any():
        # contiguous runs of samples in a region where the given model departs
        edges = np.flatnonzero(np.diff(np.concatenate([[0], mark.astype(int), [0]])))
        for a, b in zip(edges[::2], edges[1::2]):
            ax[1, 1].axvspan(tr.t[a], tr.t[b - 1], color='C2', alpha=0.10, lw=0)
            ax[0, 1].axvspan(tr.t[a], tr.t[b - 1], color='C2', alpha=0.06, lw=0)


def _given_html(g):
    """Return the HTML lines of the given model's section (nothing without one)."""
    if not g:
        return []
    n = g['nrmsd']
    moved = ''.join(
        f'<tr><td>{html.escape(m["parameter"])}</td><td>{m["given"]:.6g}</td>'
        f'<td>{m["fitted"]:.6g}</td><td>{_fmt(m.get("interval"))}</td>'
        f'<td>{_pct(m.get("change"))}</td><td>{_num(m.get("z"))}</td></tr>'
        for m in g['moved'])
    regions = ''.join(
        f'<tr><td>{html.escape(r["region"])}</td><td>{"yes" if r["significant"] else "no"}'
        f'</td><td>{html.escape(r["description"])}</td></tr>' for r in g['located'])
    return [f'<h2>given model: {html.escape(g["source"])}</h2>',
            f'<p><b>{html.escape(g["cause"])}</b>: {html.escape(g["sentence"])}</p>',
            f'<p>NRMSD: given {_pct(n["given"])}, given with the specimens\' own scales '
            f'{_pct(n["given_specimen_scales"])}, refit {_pct(n["refit"])}, corrected '
            f'{_pct(n["corrected"])}. Plots: the given model dashed green, its departing '
            'regions shaded green.</p>',
            '<table border=1 cellpadding=4><tr><th>moved</th><th>given</th><th>fitted</th>'
            f'<th>95 % interval</th><th>change</th><th>z</th></tr>{moved}</table>',
            '<table border=1 cellpadding=4><tr><th>region (given model)</th>'
            f'<th>departs</th><th>residual</th></tr>{regions}</table>']


def _num(v):
    return 'n/a' if v is None else f'{v:.3g}'


def _pct(v):
    return 'n/a' if v is None else f'{v:+.2%}' if v < 0 else f'{v:.2%}'


def _fmt(iv):
    return 'n/a' if not iv or None in iv else f'[{iv[0]:.6g}, {iv[1]:.6g}]'
