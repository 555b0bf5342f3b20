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
The archive summary of a batch.

``summary.json``, ``summary.csv``, ``summary.md`` and ``params.png`` (the fitted parameters of
every group with their 95 % intervals).

Intervals are ``value ± 1.96 stderr`` of the parameter file's local standard errors (the
identification's ``stderr`` block; see docs/identify.md on how far they cover the truth).
"""

import csv
import io
import os
import time

#: schema name of summary.json
SUMMARY_SCHEMA = 'tissue_force.batch_summary/1'
#: two-sided 95 % normal quantile used for the plotted intervals
Z95 = 1.959963984540054
#: marker colour of each diagnosis verdict in params.png
VERDICT_COLOURS = {'no_significant_mismatch': 'tab:blue', 'missing_physics': 'tab:red',
                   'unexplained_mismatch': 'tab:orange', 'not diagnosed': 'tab:grey'}


def _group_row(group, steps: dict) -> dict:
    """Return one group's entry of summary.json from its step results."""
    entry = {'group': group.name, 'bags': list(group.bags), 'steps': {}}
    failed = []
    if group.problem:
        failed.append({'group': group.name, 'step': 'group', 'reason': group.problem})
    for step, doc in steps.items():
        entry['steps'][step] = {k: doc.get(k) for k in ('status', 'reason', 'wall_s', 'cpu_s',
                                                        'worker', 'resumed', 'exit_code')}
        if doc.get('status') != 'ok':
            failed.append({'group': group.name, 'step': step, 'reason': doc.get('reason')})
    ident = (steps.get('identify') or {}).get('result') or {}
    diag = (steps.get('diagnose') or {}).get('result') or {}
    entry.update(model=ident.get('model') or diag.get('model'), params=ident.get('params'),
                 stderr=ident.get('stderr'), nrmsd=ident.get('nrmsd'),
                 verdict=diag.get('verdict'), findings=diag.get('findings'),
                 unexplained=diag.get('unexplained'))
    entry['status'] = 'failed' if failed else 'ok'
    return entry, failed


def summarize(groups, results: dict, meta: dict = None) -> dict:
    """
    Return the summary document of a batch.

    :param groups: the :class:`~.archive.Group` s, in order
    :param results: ``{group name: {step: result dict}}`` (:func:`~.tasks.run_step`)
    :param meta: extra keys (group_by, steps, scheduler, workers, timing)
    """
    rows, failed = [], []
    effects, verdicts = {}, {}
    for g in groups:
        row, bad = _group_row(g, results.get(g.name, {}))
        rows.append(row)
        failed.extend(bad)
        if row['verdict']:
            verdicts[row['verdict']] = verdicts.get(row['verdict'], 0) + 1
        for f in row['findings'] or []:
            e = effects.setdefault(f['effect'], {'count': 0, 'groups': [], 'phases': {},
                                                 'confidence': []})
            e['count'] += 1
            e['groups'].append(g.name)
            for ph in f['phases']:
                e['phases'][ph] = e['phases'].get(ph, 0) + 1
            e['confidence'].append(f['confidence'])
    diagnosed = sum(1 for r in rows if r['verdict'])
    for e in effects.values():
        e['fraction_of_diagnosed'] = e['count'] / diagnosed if diagnosed else None
    doc = {'schema': SUMMARY_SCHEMA, 'created': time.strftime('%Y-%m-%dT%H:%M:%SZ',
                                                              time.gmtime()),
           'n_groups': len(rows), 'n_failed_groups': len({f['group'] for f in failed}),
           'verdicts': verdicts, 'effects': effects, 'failed': failed, 'groups': rows}
    doc.update(meta or {})
    return doc


def _param_names(rows) -> list:
    """Return the parameter names with a standard error in any group, in first-seen order."""
    names = []
    for r in rows:
        for k in (r.get('stderr') or {}):
            if k in (r.get('params') or {}) and k not in names:
                names.append(k)
    return names


def _fmt(x) -> str:
    return '' if x is None else f'{x:.6g}' if isinstance(x, float) else str(x)


def summary_csv(doc: dict) -> str:
    """Return one CSV row per group: status, verdict, effects, NRMSD, each parameter and stderr."""
    names = _param_names(doc['groups'])
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator='\n')
    w.writerow(['group', 'bags', 'status', 'identify', 'diagnose', 'verdict', 'effects',
                'nrmsd'] + [c for n in names for c in (n, n + '_stderr')])
    for r in doc['groups']:
        st = r['steps']
        w.writerow([r['group'], len(r['bags']), r['status'],
                    (st.get('identify') or {}).get('status', ''),
                    (st.get('diagnose') or {}).get('status', ''), r['verdict'] or '',
                    ' '.join(f['effect'] for f in r['findings'] or []), _fmt(r['nrmsd'])]
                   + [_fmt((r.get(k) or {}).get(n)) for n in names for k in ('params',
                                                                             'stderr')])
    return buf.getvalue()


def summary_markdown(doc: dict) -> str:
    """Return the summary as markdown: groups, effects found (where, how often), failures."""
    lines = [f'# Batch summary ({doc["n_groups"]} groups, {doc["n_failed_groups"]} failed)', '']
    for key in ('group_by', 'steps', 'scheduler', 'workers'):
        if key in doc:
            lines.append(f'- {key}: {doc[key]}')
    lines += ['', '## Groups', '', '| group | bags | status | verdict | effects | NRMSD |',
              '|---|---:|---|---|---|---:|']
    for r in doc['groups']:
        nrmsd = '' if r['nrmsd'] is None else f'{100 * r["nrmsd"]:.2f} %'
        effects = ', '.join(f'{f["effect"]} ({_fmt(f["confidence"])})'
                            for f in r['findings'] or [])
        lines.append(f'| {r["group"]} | {len(r["bags"])} | {r["status"]} | '
                     f'{r["verdict"] or ""} | {effects} | {nrmsd} |')
    lines += ['', '## Effects found', '']
    if doc['effects']:
        lines += ['| effect | groups | share of diagnosed | phases | groups named |',
                  '|---|---:|---:|---|---|']
        for name, e in sorted(doc['effects'].items(), key=lambda kv: -kv[1]['count']):
            share = e['fraction_of_diagnosed']
            phases = ', '.join(f'{p} {n}' for p, n in e['phases'].items())
            lines.append(f'| {name} | {e["count"]} | '
                         f'{"" if share is None else f"{100 * share:.0f} %"} | {phases} | '
                         f'{", ".join(e["groups"])} |')
    else:
        lines.append('none')
    lines += ['', '## Failed', '']
    if doc['failed']:
        lines += ['| group | step | reason |', '|---|---|---|']
        lines += [f'| {f["group"]} | {f["step"]} | {(f["reason"] or "").replace("|", "/")} |'
                  for f in doc['failed']]
    else:
        lines.append('none')
    return '\n'.join(lines) + '\n'


def plot_params(doc: dict, path: str) -> bool:
    """
    Plot every fitted parameter across groups with its 95 % interval into ``path`` (PNG).

    Return False (no file) when no group has a fitted parameter.
    """
    rows = [r for r in doc['groups'] if r.get('params')]
    names = _param_names(rows)
    if not names:
        return False
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    ncol = min(4, len(names))
    nrow = -(-len(names) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.2 * ncol, 2.4 * nrow), squeeze=False)
    x = list(range(len(rows)))
    verdicts = [r.get('verdict') or 'not diagnosed' for r in rows]
    for ax, name in zip(axes.flat, names):
        for verdict in dict.fromkeys(verdicts):
            ks = [k for k in x if verdicts[k] == verdict]
            ax.errorbar(ks, [rows[k]['params'].get(name, float('nan')) for k in ks],
                        yerr=[Z95 * (rows[k].get('stderr') or {}).get(name, float('nan'))
                              for k in ks], fmt='o', ms=3, capsize=2,
                        color=VERDICT_COLOURS.get(verdict, 'grey'), label=verdict)
        ax.set_title(name, fontsize=8)
        ax.tick_params(labelsize=6)
        ax.set_xticks(x if len(rows) <= 30 else [])
        if len(rows) <= 30:
            ax.set_xticklabels([r['group'] for r in rows], rotation=90, fontsize=5)
    for ax in list(axes.flat)[len(names):]:
        ax.set_visible(False)
    fig.suptitle(f'fitted parameters (SI) across {len(rows)} groups\n95 % intervals '
                 '(1.96 local stderr); colour: the diagnosis verdict', fontsize=8)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.tight_layout(rect=(0, 0.04, 1, 0.97))
    fig.legend(handles, labels, loc='lower center', ncol=len(labels), fontsize=7,
               frameon=False)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def write_summary(out: str, doc: dict) -> list:
    """Write summary.json, .csv, .md and params.png into ``out`` atomically; return the paths."""
    import json
    from ..atomic import atomic_write
    paths = []
    for name, text in (('summary.json', json.dumps(doc, indent=1, allow_nan=False,
                                                   default=float)),
                       ('summary.csv', summary_csv(doc)), ('summary.md', summary_markdown(doc))):
        path = os.path.join(out, name)
        with atomic_write(path) as fh:
            fh.write(text)
        paths.append(path)
    png = os.path.join(out, 'params.png')
    from ..atomic import commit, discard, temp_path_for
    tmp = temp_path_for(png, '.png')
    try:
        if plot_params(doc, tmp):
            commit(tmp, png)
            paths.append(png)
        else:
            discard(tmp)
    except BaseException:
        discard(tmp)
        raise
    return paths


__all__ = ['plot_params', 'summarize', 'summary_csv', 'summary_markdown', 'SUMMARY_SCHEMA',
           'write_summary']
