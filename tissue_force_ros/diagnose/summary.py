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


def summary_text(doc):
    """Return a few lines: verdict, baseline fit, each finding, what is left unexplained."""
    b = doc['baseline']
    lines = [f'verdict: {doc["verdict"]}  (model {doc["model"]}, {doc.get("n_trials", "?")} '
             f'insertions, noise {doc.get("noise_n", float("nan")):.3g} N)',
             f'baseline NRMSD {b["nrmsd"]:.2%}, held-out {b["heldout_nrmsd"]:.2%}']
    for f in doc['findings']:
        params = ', '.join(f'{k} = {v:.4g}' for k, v in f['parameters'].items())
        lines.append(f'  {f["effect"]} (confidence {f["confidence"]:.2f}): {params}; '
                     f'held-out NRMSD in {"/".join(f["where"]["phases"])} '
                     f'{f["heldout_nrmsd_before"]:.2%} -> {f["heldout_nrmsd_after"]:.2%}, '
                     f'dBIC {f["delta_bic"]:.0f}')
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
