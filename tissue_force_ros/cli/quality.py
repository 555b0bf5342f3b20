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
Quality gates of ``identify`` and the contact check of ``diagnose``.

``identify`` writes a parameter file only when

1. the recordings hold contact: in at least one insertion the axial force stays above
   ``max(6 noise, 1 mN)`` for :data:`CONTACT_SUSTAIN_S` (and at least
   :data:`CONTACT_MIN_SAMPLES` samples) while the tip is in the tissue (``x > 0``);
2. the fitted set breaks no rule that ``check-params`` enforces, over the insertion speeds of
   the recordings (e.g. a negative stiffness, ``X_f(v) <= 0``, a cohesive law off by > 5 %);
3. the fit reaches :data:`MAX_NRMSD` (NRMSD over all samples; a fit worse than that explains
   less than half of the force range and is not a model of the recording).

``--force`` writes the file anyway, marked ``fit: {forced: true, forced_reasons: [...]}``;
the force node warns when it loads such a file.
"""

import numpy as np

#: a sustained force above the noise for this long, s, while x > 0, counts as contact
CONTACT_SUSTAIN_S = 0.05
#: ... and for at least this many samples
CONTACT_MIN_SAMPLES = 5
#: highest NRMSD (fraction of the measured force range) of a fit that is written
MAX_NRMSD = 0.5


def _longest_run(mask) -> int:
    """Return the length of the longest run of True in ``mask``."""
    if not mask.any():
        return 0
    padded = np.concatenate([[0], mask.astype(np.int8), [0]])
    edges = np.flatnonzero(np.diff(padded))
    return int(np.max(edges[1::2] - edges[::2]))


def trial_contact(trial) -> bool:
    """Tell whether ``trial`` shows a sustained axial force above its noise while x > 0."""
    f, x, t = np.asarray(trial.f), np.asarray(trial.x), np.asarray(trial.t)
    if len(f) < CONTACT_MIN_SAMPLES:
        return False
    noise = float(trial.setup.get('noise_n', 0.0) or 0.0)
    thr = max(6.0 * noise, 1e-3)
    inside = (x > 0) & (f > thr)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    need = max(CONTACT_MIN_SAMPLES, int(np.ceil(CONTACT_SUSTAIN_S / dt)) if dt > 0 else 0)
    return _longest_run(inside) >= need


def contact_problem(trials):
    """Return ``None`` when some insertion holds contact, else the sentence saying why not."""
    if not trials:
        return 'no insertion found in the recordings'
    if any(trial_contact(tr) for tr in trials):
        return None
    peak = max(float(np.max(tr.f[tr.x > 0])) if np.any(tr.x > 0) else 0.0 for tr in trials)
    noise = max(float(tr.setup.get('noise_n', 0.0) or 0.0) for tr in trials)
    return (f'the recordings hold no contact: in none of the {len(trials)} insertion(s) does '
            f'the axial force stay above the noise while the tip is in the tissue (peak '
            f'{peak:.3g} N in the tissue, noise {noise:.3g} N)')


def speed_range(trials):
    """Return ``(low, high)``, m/s, of the insertions' speeds (median inwards in contact)."""
    speeds = []
    for tr in trials:
        m = (tr.x > 0) & (tr.v > 0)
        if m.sum() >= 3:
            speeds.append(float(np.median(tr.v[m])))
    if not speeds:
        return None
    return min(speeds), max(speeds)


def fit_problems(model_name, params, effects, trials, nrmsd=None):
    """
    Return the broken rules and quality failures of a fitted set (empty when it may be written).

    :param nrmsd: the fit's NRMSD over all samples (fraction), or ``None``
    """
    from ..model.consistency import check
    problems = []
    rng = speed_range(trials) if model_name == 'three_phase' else None
    try:
        rep = check(model_name, params, effects, rng)
        problems += [f'rule broken: {v}' for v in rep.violations]
    except (ValueError, ArithmeticError) as exc:
        problems.append(f'the consistency check failed: {exc}')
    if nrmsd is not None and not (np.isfinite(nrmsd) and nrmsd <= MAX_NRMSD):
        problems.append(f'the fit explains too little: NRMSD {nrmsd * 100:.1f} % of the force '
                        f'range (at most {MAX_NRMSD * 100:.0f} % is written)')
    return problems


__all__ = ['CONTACT_MIN_SAMPLES', 'CONTACT_SUSTAIN_S', 'MAX_NRMSD', 'contact_problem',
           'fit_problems', 'speed_range', 'trial_contact']
