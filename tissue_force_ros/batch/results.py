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


"""What a batch keeps of one step's output: the fitted parameters, or the diagnosis' findings."""

import json
import math


def _finite(x):
    try:
        x = float(x)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def flatten(value, prefix: str = '') -> dict:
    """
    Return the numeric leaves of nested dicts and lists as ``{name: float}``.

    Names join dict keys with ``.`` and list indexes with ``_`` (``fs_coeffs_0``,
    ``layers_1.k``), the form of the ``stderr`` keys of a parameter file.
    """
    out = {}
    if isinstance(value, bool):
        return out
    if isinstance(value, dict):
        for k, v in value.items():
            out.update(flatten(v, f'{prefix}.{k}' if prefix else str(k)))
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            out.update(flatten(v, f'{prefix}_{i}'))
    else:
        x = _finite(value)
        if x is not None and prefix:
            out[prefix] = x
    return out


def identify_summary(path: str) -> dict:
    """
    Return the fit of a parameter file.

    ``model``, ``params`` and ``stderr`` (flat, SI), ``effects`` (flat, ``name.param``), ``nrmsd``,
    ``noise_n`` and ``forced``.
    """
    import yaml
    with open(path, encoding='utf-8') as fh:
        data = yaml.safe_load(fh)
    ros = next(v['ros__parameters'] for v in data.values()
               if isinstance(v, dict) and 'ros__parameters' in v)
    model = str(ros['model'])
    fit = ros.get('fit') or {}
    return {'model': model, 'params': flatten(ros.get(model) or {}),
            'stderr': flatten(ros.get('stderr') or {}),
            'effects': flatten(ros.get('effects') or {}),
            'nrmsd': _finite(fit.get('nrmsd')), 'noise_n': _finite(fit.get('noise_n')),
            'forced': bool(fit.get('forced', False))}


def diagnose_summary(path: str) -> dict:
    """
    Return a diagnosis JSON in short.

    ``verdict``, ``baseline`` NRMSD (in-sample, held out), ``findings`` (effect, confidence,
    parameters, their standard errors, phases, held-out NRMSD before/after over the effect's
    region) and the number of ``unexplained`` regions.
    """
    with open(path, encoding='utf-8') as fh:
        doc = json.load(fh)
    findings = []
    for f in doc.get('findings') or []:
        se = f.get('parameter_stderr') or {}
        name = str(f.get('effect'))
        findings.append({
            'effect': name, 'confidence': _finite(f.get('confidence')),
            'parameters': flatten(f.get('parameters') or {}),
            'stderr': {k.split('.', 1)[-1]: _finite(v) for k, v in se.items()},
            'phases': list((f.get('where') or {}).get('phases') or []),
            'heldout_nrmsd_before': _finite(f.get('heldout_nrmsd_before')),
            'heldout_nrmsd_after': _finite(f.get('heldout_nrmsd_after'))})
    base = doc.get('baseline') or {}
    return {'model': doc.get('model'), 'verdict': doc.get('verdict'),
            'baseline_nrmsd': _finite(base.get('nrmsd')),
            'baseline_heldout_nrmsd': _finite(base.get('heldout_nrmsd')),
            'findings': findings, 'unexplained': len(doc.get('unexplained') or [])}


def step_summary(step: str, path: str) -> dict:
    """Return :func:`identify_summary` or :func:`diagnose_summary` of ``path``."""
    return identify_summary(path) if step == 'identify' else diagnose_summary(path)


__all__ = ['diagnose_summary', 'flatten', 'identify_summary', 'step_summary']
