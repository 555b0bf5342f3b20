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
Calibrated confidence: a finding's region gain against the same fit on resampled clean sets.

Recordings simulated from the selected model without the effect (same motions, the estimated
noise and specimen spread) give the null distribution of the region gain a candidate reaches
where there is nothing to find; the confidence is the normal probability of the observed gain
against that null (docs/diagnose.md, "Confidence").
"""

from functools import partial
import math
from types import SimpleNamespace

import numpy as np

from . import candidates as cand
from .backend import say
from .failures import NUMERICAL, record_failure
from .scoring import criterion, effect_mask, region_gain
from .selection import fit_candidate
from ..identify.per_recording import SPECIMEN_NAMES, specimen_of
from ..progress import delta_bic, effect_values, step


def resample_clean(be, trials, fit, sigma, rng):
    """
    Return recordings simulated from ``fit`` and the specimen scales they were drawn with.

    Same motions, white noise of ``sigma``, specimen scales redrawn with the spread of the
    fitted ones. The scales drawn are the start of the clean set's base fit: its fracture
    samples are where the simulated drops are, as on the recording, where the baseline placed
    them (a start from the recording's scales would leave drops tens of samples off in slow
    insertions, a misfit any candidate touching the fracture could claim).
    """
    # every specimen scale of the model (stiffness, fracture; for the three-phase model also
    # the fracture force and the cutting law), drawn with the spread of the fitted ones
    scales = np.array([specimen_of(tf) for tf in fit.trials], dtype=float)
    spread = (np.std(np.log(scales), axis=0) if len(fit.trials) > 1
              else np.zeros(scales.shape[1]))
    names = SPECIMEN_NAMES[:scales.shape[1]]
    out, drawn = [], []
    for tr in trials:
        draw = np.exp(rng.normal(0.0, spread))
        sim = be.model(fit.params.scaled(*draw), fit.trial_effects(tr.bag),
                       check=False).simulate(tr.t, tr.x, tr.v)
        out.append(SimpleNamespace(bag=tr.bag, index=tr.index, t=tr.t, x=tr.x, v=tr.v,
                                   f=sim.force + rng.normal(0, sigma, tr.t.size),
                                   segments=getattr(tr, 'segments', [])))
        drawn.append(SimpleNamespace(**dict(zip(names, map(float, draw)))))
    return out, SimpleNamespace(trials=drawn, per_bag=fit.per_bag)


def null_gains(be, trials, fit_without, chosen, name, sigma, n_sets, seed, max_nfev,
               progress=None, mapper=map):
    """
    Return the region gains of candidate ``name`` on clean sets simulated without it.

    The sets are drawn here, in order from one generator; their fits are mapped with
    ``mapper`` (:mod:`.mapping`: one task per set with a cluster) and read in that order.
    """
    rng = np.random.default_rng(seed)
    # the draws do not depend on the fits: drawn first, the generator gives the same sets
    sets = [resample_clean(be, trials, fit_without, sigma, rng) for _ in range(n_sets)]
    gains = []
    fitted = mapper(partial(_clean_gain, be, fit_without, chosen, name, sigma, max_nfev), sets)
    for k, out in enumerate(fitted):
        if isinstance(out, NUMERICAL):   # the set is left out of the confidence, and noted
            record_failure('calibration set', name, out, progress)
            continue
        if out is None:
            continue
        gain, detail = out
        gains.append(gain)
        say(progress, step('clean set', k + 1, n_sets, detail, indent=1))
    return gains


def _clean_gain(be, fit_without, chosen, name, sigma, max_nfev, drawn_set):
    """
    Return ``(region gain, progress text)`` of candidate ``name`` on one clean set (one task).

    None when it gave no fit, or the numerical error.
    """
    clean, drawn = drawn_set
    rest = cand.per_recording_of(chosen)
    try:
        base = be.refine(clean, fit_without.params, fit_without.held, fit_without.effects,
                         fit_effects=chosen, per_bag=rest, start=drawn, max_nfev=max_nfev,
                         sigma=sigma)
        c = fit_candidate(be, clean, base, chosen, name, sigma, max_nfev)
    except NUMERICAL as exc:
        return exc
    if c is None:
        return None
    masks = effect_mask(c, name, clean, sigma)
    # a fit that makes its region worse fakes nothing: its gain counts as none
    gain = max(region_gain(clean, base.predict(clean), c.predict(clean), masks, sigma), 0.0)
    return gain, (f'region gain {gain:.2f}, {delta_bic(criterion(c) - criterion(base))}; '
                  f'{effect_values(name, c.effects[name])}')


def confidence_of(gain, null):
    if not null:
        return 0.5
    mu = float(np.mean(null))
    sd = max(float(np.std(null)), 0.02, 0.25 * abs(mu))
    return float(0.5 * (1.0 + math.erf((gain - mu) / (sd * math.sqrt(2.0)))))
