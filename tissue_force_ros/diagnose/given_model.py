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
Hold a given model (the force node's parameter file) to recordings, and write the corrected one.

``tissue-force diagnose BAG... --params MODEL.yaml`` runs the file's model as the force node
runs it (the same compiled kernel: :meth:`..model.base.Model.simulate` and the node's
:class:`..model.base.Stepper` share one step function) over each recording, locates where it
departs (:func:`.regions.locate`, the diagnosis' own descriptors), and separates the causes
against the diagnosis of the same recordings (:func:`.engine.diagnose_trials`: the base model
refitted, the missing effects named, the *corrected* model = refit + effects):

- **parameters off**: a base coefficient of the corrected model differs from the file's by
  more than :data:`Z_MOVED` of its interval, or the recorded specimens are, on average, stiffer,
  stronger or fracture deeper than the file says (the geometric mean of their specimen scales,
  fitted against the file's coefficients, against the spread between them), or an effect of the
  file is not supported by the recordings, or an effect parameter moved;
- **physics missing**: the diagnosis names an effect (confidence > 0.5) that the file lacks;
- **both**, **none** (neither; what departs is the specimen spread and the noise), or
  **unexplained** (neither, but structured residual is left that no effect explains).

The interval of a coefficient combines its standard error (the joint fit's) with the
population term: the file holds a population's coefficients (specimen scales 1), the
recordings ``n`` specimens whose scales spread by ``sd``, so their mean is known to
``sd / sqrt(n)`` at best (a clean recording from the file's own population differs from it by
that much).

:func:`write_params_out` writes the corrected model as a force-node parameter file
(:func:`..model.paramfile.write_params`, the form ``identify`` writes).
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Optional, Sequence, TYPE_CHECKING

import numpy as np

from .regions import label_samples, locate
from .registry import backend
from .scoring import nrmsd_masked
from ..identify.population import population_term, SCALE_ATTR, SCALE_OF
from ..identify.three_phase_fit import SPECIMEN_SPREAD
from ..model.effects import Effects
from ..model.paramfile import load_params, model_class

if TYPE_CHECKING:   # names for the annotations only
    from ..bag.trials import Trial
    from ..model.base import Model

#: a coefficient is named as moved when it lies this many of its standard deviations (standard
#: error and population term combined) from the file's value: two-sided p = 0.0027, so among
#: the ~18 coefficients of the three-phase model a file of the recordings' own population is
#: called off by chance in about 5 % of cases
Z_MOVED = 3.0
#: the half-width of a reported interval, standard deviations (95 %)
Z_INTERVAL = 1.96
#: two-sided probability of the t-test on the specimen scales' geometric mean (few insertions:
#: 3 degrees of freedom with four, where p < 0.0027 would need t > 7.5)
P_SCALE = 0.01

CAUSES = ('parameters_off', 'physics_missing', 'both', 'none', 'unexplained')

#: what each set of coefficients of :data:`SCALE_OF` is, in words (by its first key)
SET_WORDS = {'fs_coeffs': 'intact-tissue force F_S, K1', 'xf_coeffs': 'fracture depth X_f(v)',
             'ff_coeffs': 'rupture force G(v)', 'cut_slope_coeffs': 'cutting law a(v), F_floor',
             'layer_mu': 'layer moduli', 'interface_K': 'interface strengths'}


@dataclass
class GivenModel:
    """
    A model as the force node would run it, read from its parameter file.

    Attributes
    ----------
    model_name : ``'three_phase'`` or ``'layered'``
    params : the model's parameter object (SI)
    effects : :class:`..model.effects.Effects` of the file (sensor effects included)
    source : the file's path

    """

    model_name: str
    params: object
    effects: Effects
    source: str

    def model(self) -> Model:
        """
        Return the model object (checked as the force node checks it).

        Returns
        -------
        Model
            The file's model with its parameters and effects (:func:`load_given` checked
            them; the object itself is made with ``check=False``).

        """
        return model_class(self.model_name)(self.params, self.effects, check=False)


def load_given(path: str) -> GivenModel:
    """
    Read a force-node parameter file (``identify``'s form) and check it as the node does.

    Parameters
    ----------
    path : str
        The parameter file.

    Returns
    -------
    GivenModel
        Its model name, parameters (SI), effects and path.

    Raises
    ------
    ValueError
        One line naming the file: unreadable, a parameter problem
        (:func:`..model.paramfile.load_params`), a rule the force node refuses the model by
        (``params.validate()``, ``Effects.validate()``: the node's ``build_model``), or a user
        effect registered without a ``stream_window`` (batch only).

    """
    model_name, params, effects, _ = load_params(path, warn=lambda msg: None)
    problems = list(params.validate()) + effects.validate(getattr(params, 'tau_s', None))
    if problems:
        raise ValueError(f'{path}: the force node would refuse this model: '
                         + '; '.join(problems))
    from ..model.effects import user_effect
    batch_only = [n for n in effects.user_names() if user_effect(n).stream_window < 1]
    if batch_only:
        raise ValueError(f'{path}: user effect(s) {", ".join(batch_only)} cannot be run by '
                         'the force node: registered without a stream_window (batch only)')
    return GivenModel(model_name, params, effects, str(path))


def given_predictions(given: GivenModel, trials: Sequence[Trial]) -> list:
    """
    Return the given model's :class:`..model.base.Simulation` of each trial.

    The batch run of the kernel the force node's timer steps (one model, one site per
    insertion, specimen scales 1, the time of each recording from its first sample). The
    sensor effects of the file (bias, delay, inertia) are applied, since the comparison is with
    a measured force; the node publishes them only with ``apply_sensor_effects: true``.

    Parameters
    ----------
    given : GivenModel
        The file's model (:func:`load_given`).
    trials : sequence of Trial
        The insertions (``t`` s, ``x`` m, ``v`` m/s).

    Returns
    -------
    list of Simulation
        One per trial, its force in N.

    """
    model = given.model()
    return [model.simulate(tr.t, tr.x, tr.v) for tr in trials]


def specimen_fit(given: GivenModel, trials, sigma: float, max_nfev: int = 10):
    """
    Return the given model with its coefficients held and each trial's specimen scales fitted.

    What the recordings' specimens are against the file's population: each insertion its own
    force, fracture-depth, rupture-force and cutting scales (the scales a left-out insertion
    gets in the held-out proof), not anchored to a geometric mean of 1, every model and effect
    coefficient at the file's value. The backend gives the start
    (:meth:`.backend.Backend.specimen_options`: each three-phase fracture on the measured drop).
    """
    be = backend(given.model_name)
    return be.refine(trials, given.params, {}, given.effects, fit_effects=(), fit_model=False,
                     anchor_scales=False, max_nfev=max_nfev, sigma=sigma, threads=1,
                     **be.specimen_options(trials))


def scale_shifts(fit, given: GivenModel, force_rms: float, sigma: float) -> dict:
    """
    Return the recorded specimens against the file's population, per set of coefficients.

    A set of coefficients is one that one specimen scale multiplies.

    ``fit`` is :func:`specimen_fit`'s. A set (three-phase: ``F_S`` and ``K1``; ``X_f``;
    ``G``; ``a(v)`` and ``F_floor``) is multiplied, in trial ``k``, by the product of the
    scales it follows (:data:`SCALE_OF`). Per set: ``factor`` (the specimens' geometric mean
    against the file: 1 = the file's population; the refinement moves the scales' mean into
    the coefficients, so the factor is the coefficient ratio times that mean), ``spread``
    (standard deviation of the log scales: the specimen variability), ``interval`` (95 % of
    the factor, t distribution with n - 1 degrees of freedom, the spread no smaller than
    :data:`..identify.three_phase_fit.SPECIMEN_SPREAD`), ``t`` and ``significant``:
    two-sided p < :data:`P_SCALE` *and* a force change above the noise (``|factor - 1|``
    times ``force_rms``, the given model's RMS force in contact, N, over ``sigma``, the
    noise, N): a shift that moves the force by less than the noise is not off.
    """
    from scipy import stats
    out = {}
    sets = {}
    for key, groups in SCALE_OF.get(given.model_name, {}).items():
        sets.setdefault(groups, []).append(key)
    for groups, keys in sets.items():
        per_trial = np.ones(len(fit.trials))
        for group in groups:
            vals = np.array([getattr(tf, SCALE_ATTR[group], None) or 1.0
                             for tf in fit.trials], dtype=float)
            per_trial *= np.where(vals > 0, vals, 1.0)
        logs = np.log(per_trial)
        n = logs.size
        ratio = None
        for key in keys:
            for gv, sv in zip(np.atleast_1d(getattr(given.params, key)),
                              np.atleast_1d(getattr(fit.params, key))):
                if ratio is None and gv != 0 and math.isfinite(sv / gv):
                    ratio = float(sv / gv)
        if n == 0 or ratio is None or ratio <= 0:
            continue
        mean = math.log(ratio) + float(logs.mean())
        factor = math.exp(mean)
        sd = float(logs.std(ddof=1)) if n > 1 else float('nan')
        # a few insertions can agree far better than specimens do (four fracture depths
        # within 0.4 % where the population spreads by 1 %): the spread is taken no smaller
        # than the identification's typical specimen variability, its prior
        se = max(sd, SPECIMEN_SPREAD) / math.sqrt(n) if n > 1 else float('nan')
        if n > 1 and se > 0:
            t = mean / se
            half = float(stats.t.ppf(0.975, n - 1)) * se
            p = 2.0 * float(stats.t.sf(abs(t), n - 1))
        else:
            t = 0.0 if mean == 0 else math.copysign(math.inf, mean)
            half, p = float('nan'), (1.0 if mean == 0 else 0.0)
        relevant = abs(factor - 1.0) * force_rms > sigma
        name = '+'.join(keys)
        out[name] = {'what': SET_WORDS.get(keys[0], name),
                     'applies_to': [f'{given.model_name}.{k}' for k in keys],
                     'factor': factor,
                     'interval': [math.exp(mean - half), math.exp(mean + half)]
                     if math.isfinite(half) else None,
                     'spread': sd, 'n': int(n), 't': t,
                     'significant': bool(p < P_SCALE and relevant)}
    return out


def _flat(d):
    """Return ``{name or name[i]: float}`` of a parameter mapping (lists flattened)."""
    out = {}
    for k, v in d.items():
        if isinstance(v, (list, tuple)):
            for i, x in enumerate(v):
                if isinstance(x, (int, float)) and not isinstance(x, bool):
                    out[f'{k}[{i}]'] = float(x)
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            out[k] = float(v)
    return out


def moved_coefficients(given: GivenModel, corrected, shifts: dict) -> list:
    """
    Return every base coefficient with the file's and the corrected model's values.

    Each entry: ``parameter`` (``three_phase.fs_coeffs[0]``), ``given``, ``fitted``,
    ``sigma`` (standard error and population term in quadrature, the coefficient's units),
    ``interval`` (fitted +- 1.96 sigma), ``change`` (relative), ``z`` and ``moved``
    (``|z| >`` :data:`Z_MOVED`, and the set of coefficients it belongs to moved as a whole,
    :func:`scale_shifts`, if it belongs to one). Each set of coefficients whose level moved, or
    that has no standard errors (the three-phase ``X_f`` coefficients, placed by the fracture
    search), gets one entry more: ``parameter`` in words, ``applies_to`` the coefficients,
    ``given`` 1 and ``fitted`` the specimens' factor on the file's values.
    """
    name = given.model_name
    g, c = _flat(given.params.to_dict()), _flat(corrected.params.to_dict())
    out, no_se = [], set()
    for key, gv in g.items():
        if key not in c:
            continue
        se = corrected.stderr.get(key)
        if se is None or not math.isfinite(se):
            no_se.add(key.split('[')[0])
            continue
        sigma = math.hypot(se, population_term(corrected.trials, name, key, c[key]))
        z = (c[key] - gv) / sigma if sigma > 0 else (0.0 if c[key] == gv else math.inf)
        out.append({'parameter': f'{name}.{key}', 'given': gv, 'fitted': c[key],
                    'sigma': sigma, 'interval': [c[key] - Z_INTERVAL * sigma,
                                                 c[key] + Z_INTERVAL * sigma],
                    'change': (c[key] - gv) / abs(gv) if gv else math.inf,
                    'z': z, 'moved': bool(abs(z) > Z_MOVED)})
    # a polynomial's coefficients trade with each other (a(v)'s quartic, G(v)): one of a set
    # whose level did not move is reported, not named, however far it went alone
    level = {a.split('.', 1)[1]: sh['significant'] for sh in shifts.values()
             for a in sh['applies_to']}
    for m in out:
        key = m['parameter'].split('.', 1)[1].split('[')[0]
        m['moved'] = bool(m['moved'] and level.get(key, True))
    for group, sh in shifts.items():
        if not (sh['significant'] or any(a.split('.', 1)[1] in no_se
                                         for a in sh['applies_to'])):
            continue
        lo, hi = sh['interval'] or [float('nan')] * 2
        out.append({'parameter': sh['what'], 'applies_to': sh['applies_to'], 'given': 1.0,
                    'fitted': sh['factor'],
                    'sigma': sh['factor'] * max(sh['spread'], SPECIMEN_SPREAD)
                    / math.sqrt(sh['n'])
                    if sh['n'] > 1 else float('nan'),
                    'interval': [lo, hi], 'change': sh['factor'] - 1.0, 'z': sh['t'],
                    'moved': sh['significant'],
                    'note': f'factor on {", ".join(sh["applies_to"])}: the recorded '
                            'specimens against the file, interval from their spread'})
    return out


def effect_changes(given: GivenModel, corrected, effects_found) -> tuple:
    """
    Return ``(moved, unsupported, missing)`` of the effects.

    ``moved``: the parameters of an effect in both the file and the corrected model, entries as
    :func:`moved_coefficients` (standard error of the joint fit only); ``unsupported``: effects
    of the file the diagnosis did not find in the recordings; ``missing``: effects found
    that the file lacks.
    """
    moved = []
    for eff in effects_found:
        if eff not in given.effects:
            continue
        for key, gv in given.effects[eff].items():
            cv = corrected.effects[eff].get(key) if eff in corrected.effects else None
            se = corrected.stderr.get(f'{eff}.{key}')
            if cv is None or se is None or not math.isfinite(se) or se <= 0:
                continue
            z = (cv - gv) / se
            moved.append({'parameter': f'effects.{eff}.{key}', 'given': float(gv),
                          'fitted': float(cv), 'sigma': float(se),
                          'interval': [cv - Z_INTERVAL * se, cv + Z_INTERVAL * se],
                          'change': (cv - gv) / abs(gv) if gv else math.inf, 'z': z,
                          'moved': bool(abs(z) > Z_MOVED)})
    unsupported = [e for e in given.effects if e not in effects_found]
    missing = [e for e in effects_found if e not in given.effects]
    return moved, unsupported, missing


def _region_doc(r) -> dict:
    """Return a located region (:class:`.regions.RegionStat`) as the JSON states it."""
    return {'region': r.region, 'significant': bool(r.significant), 'n': int(r.n),
            'bias_z': float(r.bias_z), 'rms_ratio': float(r.rms_ratio),
            'depth_m': [float(v) for v in r.depth_m], 'time_s': [float(v) for v in r.time_s],
            'description': r.describe()}


def cause_of(moved: bool, missing: list, unexplained: list) -> str:
    """Return the cause: parameters_off, physics_missing, both, none or unexplained."""
    if moved and missing:
        return 'both'
    if moved:
        return 'parameters_off'
    if missing:
        return 'physics_missing'
    return 'unexplained' if unexplained else 'none'


def hold_given(given: GivenModel, trials: Sequence[Trial], doc: dict, fits: dict) -> dict:
    """
    Return the ``given_model`` object: the file held to ``trials`` against the diagnosis.

    Parameters
    ----------
    given : GivenModel
        The file's model (:func:`load_given`).
    trials : sequence of Trial
        The insertions.
    doc : dict
        The diagnosis of ``trials`` (:func:`.engine.diagnose_trials`, model
        ``given.model_name``).
    fits : dict
        Its ``fits`` (``'final'``: the corrected model); receives ``'given'`` (the given
        model's simulations), ``'given_labels'`` and ``'given_regions'`` for the report.

    Returns
    -------
    dict
        ``source``, ``cause``, ``sentence``, ``nrmsd`` (given, given with the recordings'
        specimen scales, refit base, corrected), ``located`` (the given model's regions),
        ``moved`` (the moved parameters with their intervals), ``parameters`` (every compared
        coefficient), ``specimen_scales``, ``unsupported_effects``, ``missing_effects``.

    """
    sigma = float(doc['noise_n'])
    sims = given_predictions(given, trials)
    labels = [label_samples(tr, sim) for tr, sim in zip(trials, sims)]
    located = locate(trials, sims, labels, sigma)
    every = [np.ones(tr.t.size, dtype=bool) for tr in trials]
    nrmsd_given = nrmsd_masked(trials, [s.force for s in sims], every)
    spec = specimen_fit(given, trials, sigma)
    contact = np.concatenate([s.tissue_force[tr.x > 0] for tr, s in zip(trials, sims)])
    force_rms = float(np.sqrt(np.mean(contact ** 2))) if contact.size else 0.0
    shifts = scale_shifts(spec, given, force_rms, sigma)
    corrected = fits['final']
    nuisance = set(doc.get('final', {}).get('nuisance', []))
    found = [e for e in doc['final']['effects'] if e not in nuisance]
    named = {f['effect'] for f in doc['findings'] if f['confidence'] > 0.5}
    coeffs = moved_coefficients(given, corrected, shifts)
    eff_moved, unsupported, missing = effect_changes(given, corrected, found)
    missing = [e for e in missing if e in named]
    moved = [m for m in coeffs + eff_moved if m['moved']]
    cause = cause_of(bool(moved or unsupported), missing, doc['unexplained'])
    fits.update(given=sims, given_labels=labels,
                given_regions={r.region for r in located if r.significant})
    out = {
        'source': given.source, 'model': given.model_name, 'cause': cause,
        'nrmsd': {'given': float(nrmsd_given), 'given_specimen_scales': float(spec.nrmsd),
                  'refit': float(doc['baseline']['nrmsd']),
                  'corrected': float(doc['final']['nrmsd'])},
        'located': [_region_doc(r) for r in located],
        'moved': moved, 'parameters': coeffs + eff_moved, 'specimen_scales': shifts,
        'unsupported_effects': unsupported, 'missing_effects': missing,
        'z_moved': Z_MOVED,
    }
    out['sentence'] = sentence(out)
    return finite(out)


def finite(value):
    """Return ``value`` with every non-finite float as None (strict JSON), numpy as Python."""
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def sentence(g: dict) -> str:
    """Return one plain sentence of the cause."""
    n = g['nrmsd']
    head = (f'the given model departs with NRMSD {n["given"]:.2%} against the corrected '
            f'model\'s {n["corrected"]:.2%}')
    moved = ', '.join(f'{m["parameter"]} {m["change"]:+.1%}' for m in g['moved'][:6])
    parts = []
    if g['moved']:
        parts.append(f'parameters off: {moved}')
    if g['unsupported_effects']:
        parts.append('effects of the file not seen in the recordings: '
                     + ', '.join(g['unsupported_effects']))
    if g['missing_effects']:
        parts.append('physics missing: ' + ', '.join(g['missing_effects']))
    if g['cause'] == 'unexplained':
        parts.append('structured residual that no known effect explains')
    if g['cause'] == 'none':
        parts.append('nothing off or missing (what departs is the specimen spread and the '
                     'noise)')
    return f'{g["cause"]}: {head}; ' + '; '.join(parts)


def corrected_effects(doc: dict, fits: dict) -> Effects:
    """
    Return the effects of the corrected model as the force node takes them.

    The effects of the selected model (not the depth origin fitted as a nuisance when the entry
    point was estimated: that belongs to the recording's setup, not the tissue); an effect with
    a value per recording (a breathing phase, a bias) takes the first recording's, as the
    diagnosis' findings report it.
    """
    final = fits['final']
    nuisance = set(doc.get('final', {}).get('nuisance', []))
    chosen = [e for e in doc['final']['effects'] if e not in nuisance]
    out = Effects()
    for name in chosen:
        values = dict(final.effects[name])
        for key, vals in (final.per_bag or {}).items():
            eff, q = key.split('.')
            if eff == name and len(vals):
                values[q] = float(vals[0])
        out.add(name, **values)
    return out


def write_params_out(path: str, doc: dict, fits: dict, trials: Sequence[Trial],
                     bags: Sequence[str] = (), command: Optional[Sequence[str]] = None,
                     effects_modules: Sequence[str] = ()) -> None:
    """
    Write the corrected model (refit + found effects) as a force-node parameter file.

    The form ``identify`` writes (:func:`..model.paramfile.write_params`: ``force_node:
    ros__parameters:`` with the model namespace, ``effects:``, ``fit`` statistics and
    ``stderr``), so the node loads it unchanged; ``fit.source`` says it comes from a diagnosis
    and ``fit.provenance`` holds the bags (``bags``: paths, hashed here) and ``command`` (argv).
    When a user effect is among the effects, ``effects_modules`` (the ``--effects-module``
    arguments; a ``.py`` path made absolute) is written as the node's setting of that name, so
    the node imports them and streams the effect (registered with a ``stream_window``).

    Parameters
    ----------
    path : str
        The file written.
    doc : dict
        The diagnosis (:func:`.engine.diagnose_trials`).
    fits : dict
        Its ``fits`` (``'final'``: the corrected model).
    trials : sequence of Trial
        The insertions diagnosed.
    bags : sequence of str, default ()
        The bags' paths (hashed into ``fit.provenance``).
    command : sequence of str, optional
        The command line (argv), into ``fit.provenance``.
    effects_modules : sequence of str, default ()
        The ``--effects-module`` arguments (a ``.py`` path made absolute).

    """
    from ..provenance import provenance
    from ..model.paramfile import write_params
    model_name = doc['model']
    final = fits['final']
    extra = backend(model_name).fit_extra(final, trials)
    effects = corrected_effects(doc, fits)
    stderr = {k.replace('[', '_').replace(']', ''): float(v)
              for k, v in final.reported_stderr().items()
              if math.isfinite(v) and (('.' not in k) or k.split('.')[0] in effects)}
    extra['stderr'] = stderr
    fit = extra.setdefault('fit', {})
    fit['source'] = 'tissue-force diagnose'
    fit['verdict'] = doc['verdict']
    fit['effects_found'] = list(effects) or ['none']
    fit['provenance'] = provenance(list(bags), list(command or ['tissue-force', 'diagnose',
                                                                *map(str, bags)]))
    if effects.user_names() and effects_modules:
        import os
        extra['effects_modules'] = ','.join(
            os.path.abspath(m) if str(m).endswith('.py') or os.sep in str(m) else str(m)
            for m in effects_modules)
    header = (f'corrected model of a diagnosis ({doc["verdict"]}): the base model refitted '
              f'on the recordings plus the effects found ({", ".join(effects) or "none"})')
    write_params(path, model_name, final.params, effects, extra=extra, header=header)
