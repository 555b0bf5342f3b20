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

"""A short terminal summary of a diagnosis document."""

from ..progress import delta_bic, effect_values, percent


def evidence_label(doc) -> str:
    """
    Return what the document's ``heldout_*`` figures are.

    ``'held-out'`` when they come from leave-one-insertion-out, ``'in-sample'`` otherwise
    (``--no-heldout``, one insertion).
    """
    return 'held-out' if str(doc.get('heldout', 'leave')).startswith('leave') else 'in-sample'


def summary_text(doc: dict) -> str:
    """
    Return a few lines: verdict, baseline fit, each finding, what is left unexplained.

    Parameters
    ----------
    doc : dict
        The diagnosis document (its ``verdict``, ``baseline``, ``findings``, ``unexplained``,
        and, when present, ``identifiability`` and ``failures``).

    Returns
    -------
    str
        The lines, joined by newlines; noise in N, NRMSD figures in percent.

    """
    b = doc['baseline']
    label = evidence_label(doc)
    lines = [f'verdict: {doc["verdict"]}  (model {doc["model"]}, {doc.get("n_trials", "?")} '
             f'insertions, noise {doc.get("noise_n", float("nan")):.3g} N)',
             f'baseline NRMSD {percent(b["nrmsd"])}, {label} {percent(b["heldout_nrmsd"])}']
    if label == 'in-sample':
        lines.append(f'  NRMSD figures {doc.get("heldout")}: no insertion is predicted from '
                     'the others')
    for f in doc['findings']:
        params = effect_values(f['effect'], {k: v for k, v in f['parameters'].items()
                                             if isinstance(v, (int, float))})
        lines.append(f'  {f["effect"]} (confidence {f["confidence"]:.2f}): {params}; '
                     f'{label} NRMSD in {"/".join(f["where"]["phases"])} '
                     f'{percent(f["heldout_nrmsd_before"])} -> '
                     f'{percent(f["heldout_nrmsd_after"])}, {delta_bic(f["delta_bic"])}')
        lines.append(f'    {f["explanation"]}')
    for u in doc['unexplained']:
        lines.append(f'  unexplained: {u["description"]}')
    for note in doc.get('identifiability', []):
        lines.append(f'  not separable here: {note["note"]}')
    for failed in doc.get('failures', []):
        lines.append(f'  failed and left out: {failed["step"]} of {failed["effect"]} '
                     f'({failed["reason"]})')
    if not doc['findings'] and not doc['unexplained']:
        lines.append('  the model explains the recordings to the noise level: nothing is missing')
    return '\n'.join(lines)
