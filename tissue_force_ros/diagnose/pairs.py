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
Two effects found together when neither is found alone.

Forward selection adds one effect a round, each explaining a located region by itself. Two
missing effects that act in one region (a shaft friction and a slow relaxation in every hold
after rupture) each leave the other's share of its residual: neither alone explains half of
it, and one fitted alone takes the other's share by bending its own parameters (the
relaxation pulled as fast as the tissue's own branch, which SPEC section 4 rules out). A round
that accepts no single effect while a region stays significant then tries the strongest failed
candidate with each other strong one on top of it (:func:`pair_of`). The pair is found only
when each member passes every gate of a finding given the other and the two together pass the
held-out proof against the fit without both.
"""

from dataclasses import replace

from .backend import say
from .failures import NUMERICAL, record_failure
from .heldout import predictions
from .regions import located_of
from .scoring import criterion, nrmsd_masked, passes_gates, score_candidate
from .selection import fit_candidate, refit_without
from ..progress import delta_bic, effect_values, evidence, explained, percent, step

#: How many of a round's strongest candidates (by BIC, each lowering it by more than 10 with
#: its size clear of "no effect") the pairs are drawn from.
PAIR_POOL = 3

#: The held-out NRMSD over the pair's regions must fall below this share of the one without
#: it (the single candidates' rule, :func:`.scoring.proven`).
PAIR_PROOF = 0.98


def pair_of(be, trials, scored, located, current_preds, chosen, sigma, loo, max_nfev,
            progress=None):
    """
    Return ``(first, second, held-out predictions)`` of two effects found together, or None.

    ``scored`` are the round's candidates (:class:`.scoring.Candidate`) against the fit
    without them, ``located`` its located regions (a pair is sought only for a region found
    significant), ``current_preds`` its held-out predictions. The first member is one of the
    two strongest candidates that failed a gate; each other strong candidate is fitted on top
    of it (:func:`.selection.fit_candidate`). Each member is scored given the other
    (:func:`_scored_pair`) and must pass the gates of a finding (:func:`_member_passes`), the
    first with a region left significant by the second to explain (the second may be one the
    first's fit leaves below the variance test: a friction under a relaxation pulled to take
    its share), and the pair the held-out proof over the samples where either acts.
    """
    if not any(r.significant for r in located):
        return None     # (below the variance test each effect answers to its own likelihood)
    strong = sorted((c for c in scored if c.delta_bic < -10 and c.interval_ok),
                    key=lambda c: c.delta_bic)[:PAIR_POOL]
    tried = set()
    for a in [c for c in strong if not passes_gates(c)][:2]:
        for b in strong:
            if b is a or frozenset((a.name, b.name)) in tried:
                continue
            tried.add(frozenset((a.name, b.name)))
            found = _tried_pair(be, trials, a, b, chosen, sigma, loo, current_preds,
                                max_nfev, progress)
            if found is not None:
                return found
    return None


def _tried_pair(be, trials, a, b, chosen, sigma, loo, current_preds, max_nfev, progress):
    """Return ``(a given b, b given a, held-out predictions)`` when the pair is found, or None."""
    say(progress, step('pair', detail=f'{a.name} + {b.name}'))
    try:
        ca, cb = _scored_pair(be, trials, a, b, chosen, sigma, max_nfev)
    except NUMERICAL as exc:
        record_failure('pair fit', f'{a.name}+{b.name}', exc, progress)
        return None
    for c in (cb, ca):
        say(progress, step(c.name, detail=f'given the other: {delta_bic(c.delta_bic)}, '
                           f'region gain {c.region_gain:.2f}, explains '
                           f'{explained(c.explained)}; {effect_values(c.name, c.params)}'
                           + (f'; not {c.name}: {c.unphysical}' if c.unphysical else ''),
                           indent=1))
    if ca.blind or not (_member_passes(ca) and _member_passes(cb)):
        return None
    preds = _pair_proof(be, trials, ca, cb, chosen, sigma, loo, current_preds, progress)
    return None if preds is None else (ca, cb, preds)


def _scored_pair(be, trials, a, b, chosen, sigma, max_nfev):
    """
    Return the candidates ``a`` given ``b`` and ``b`` given ``a`` from their joint fit.

    Each is scored against the better (by :func:`.scoring.criterion`) of the other's own fit
    and the pair refitted without it from the pair's solution: the pair may reach a basin
    neither reached alone (a compliance moved from 409 to 89 MN/m beside a friction on a
    stick-slip outside the library), and a member is credited only with what removing it from
    that basin costs.
    """
    pair = fit_candidate(be, trials, a.fit, chosen + [a.name], b.name, sigma, max_nfev)
    return tuple(_given(be, trials, pair, mine, other, chosen, sigma, max_nfev)
                 for mine, other in ((a, b), (b, a)))


def _given(be, trials, pair, mine, other, chosen, sigma, max_nfev):
    """Return candidate ``mine`` of ``pair`` scored against its best fit without it."""
    without = refit_without(be, trials, pair, mine.name, chosen + [other.name], sigma,
                            max_nfev)
    if criterion(other.fit) < criterion(without):
        without = other.fit
    labels, located = located_of(trials, without, sigma)
    return score_candidate(trials, pair, without, mine.name, sigma, labels, located)


def _member_passes(c):
    """
    Return True when pair member ``c``, scored given the other, passes the gates of a finding.

    Every gate of :func:`.scoring.passes_gates` but the region gain: that share is the sum of
    squares over every sample where the fit moved, and beside the other member the base moves
    too, a fracture placed a sample off among them (a relaxation beside a friction that
    explains all of every hold and retraction: ΔBIC -8278, region gain 0.24, the two together
    below zero). That it explains a located region (half of its excess) stands, and the pair
    as a whole answers to the held-out proof.
    """
    return passes_gates(replace(c, region_gain=1.0))


def _pair_proof(be, trials, ca, cb, chosen, sigma, loo, current_preds, progress):
    """
    Return the pair's held-out predictions when its held-out proof holds, else None.

    The held-out NRMSD over the samples where either member acts, against ``current_preds``
    (the fit without both), falls below :data:`PAIR_PROOF` of it; both candidates record it.
    """
    held = evidence(loo and len(trials) > 1)
    say(progress, step(f'{held} proof', detail=f'{ca.name} + {cb.name}'))
    where = [x | y for x, y in zip(ca.where, cb.where)]
    try:
        preds = predictions(be, trials, cb.fit, chosen + [ca.name, cb.name], sigma, loo)
    except NUMERICAL as exc:
        record_failure('held-out proof', f'{ca.name}+{cb.name}', exc, progress)
        return None
    before = nrmsd_masked(trials, current_preds, where)
    after = nrmsd_masked(trials, preds, where)
    for c in (ca, cb):
        c.heldout_before, c.heldout_after = before, after
    say(progress, step(f'{ca.name} + {cb.name}', detail=f'{held} NRMSD over their regions '
                       f'{percent(before)} -> {percent(after)}', indent=1))
    return preds if after < PAIR_PROOF * before else None
