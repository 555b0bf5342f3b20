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
The jobs of the identification and diagnosis workers, without ROS (R4).

:func:`run_fit` fits bags and writes the parameter file as ``tissue-force identify`` does;
:func:`run_diagnose` diagnoses bags as ``tissue-force diagnose`` does (a given model held to
them with ``params``). ``identify_node`` runs them in its worker thread and worker processes;
the force node's ``~/diagnose_recent`` runs :func:`run_diagnose` through
:func:`.watch.recent.run_recent`. Nothing here imports rclpy, so the watch and the command line
can use them without a ROS graph.
"""

import json
import math
import os
import time

#: the parameter (and goal field) naming the bags, quoted in the errors
BAGS = 'bags'

#: models the jobs accept
MODELS = ('three_phase', 'layered')

#: schema of the fit result (``identify_node``'s ``~/result``)
RESULT_SCHEMA = 'tissue_force.identify_result/1'


def _finite(value):
    """Return ``value`` with non-finite floats replaced by None, recursively (strict JSON)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if callable(getattr(value, 'tolist', None)):            # numpy arrays and scalars
        return _finite(value.tolist())
    return value


def run_fit(bags, model='three_phase', out='PARAMS.yaml', prior=None, progress=None,
            bootstrap=0, bootstrap_seed=0, tick=None, report_dir=None) -> dict:
    """
    Fit ``bags`` and write the parameter file, as ``tissue-force identify`` does.

    :param bags: list of bag paths
    :param model: ``'three_phase'`` (``'layered'`` is not fitted yet: ValueError)
    :param out: parameter file to write (replaced atomically)
    :param prior: parameter file or preset name, or None
    :param progress: callable(stage: str), or None
    :param bootstrap: number of bootstrap resamples of the insertions (0: none)
    :param bootstrap_seed: seed of the resampling
    :param tick: callable(stage, done, total) of the fit's counts (trials, evaluations,
        resamples), or None
    :param report_dir: folder for the HTML report (``identify --report``), or None
    :return: the result document (dict, JSON-able) of schema :data:`RESULT_SCHEMA`; its
        ``paths_written`` lists the parameter file, then the report's files
    :raises ValueError: when the bags cannot be read or fitted (the message says why)
    """
    from tissue_force_ros.bag.trials import load_trials
    from tissue_force_ros.identify.report import fit_extra, fit_report
    from tissue_force_ros.identify.three_phase_fit import fit_three_phase
    from tissue_force_ros.model.paramfile import load_params, write_params

    if not bags:
        raise ValueError(f'parameter {BAGS!r} is empty: give the bags to fit')
    if model != 'three_phase':
        raise ValueError(f'the {model} fit is not available yet; use model three_phase')
    t_start = time.monotonic()
    trials = load_trials(list(bags))
    prior_params = None
    if prior:
        name, prior_params, _, _ = load_params(prior)
        if name != 'three_phase':
            raise ValueError(f'prior {prior} is a {name} set, not three_phase')
    from tissue_force_ros.identify.entry import refine_estimated_entries
    trials, _ = refine_estimated_entries(trials)   # as the identify command does
    fit = fit_three_phase(trials, prior=prior_params, progress=progress, tick=tick)
    extra = fit_extra(fit, trials)
    report = fit_report(fit, trials)
    boot_doc = None
    if bootstrap:
        from tissue_force_ros.identify.bootstrap import (bootstrap_extra, bootstrap_report,
                                                         bootstrap_three_phase)
        if progress is not None:
            progress(f'bootstrap ({int(bootstrap)} resamples)')
        boot = bootstrap_three_phase(
            trials, fit, n=int(bootstrap), seed=int(bootstrap_seed),
            progress=None if tick is None else (
                lambda done, total: tick('bootstrap resamples', done, total)))
        extra.update(bootstrap_extra(boot))
        report += '\n' + bootstrap_report(boot)
        boot_doc = {'resamples': boot.n_ok, 'failed': boot.n_failed, 'level': boot.level,
                    'seed': boot.seed, 'lower': boot.lower, 'upper': boot.upper,
                    'elapsed_s': boot.elapsed_s}
    out = os.path.abspath(out)
    from tissue_force_ros.provenance import provenance
    # the node's own command: its executable and the parameters the fit ran with
    command = ['identify_node', f'bags:={",".join(map(str, bags))}', f'out:={out}',
               f'prior:={prior or ""}', f'bootstrap:={int(bootstrap or 0)}',
               f'bootstrap_seed:={int(bootstrap_seed or 0)}']
    extra.setdefault('fit', {})['provenance'] = provenance(list(bags), command)
    folder = os.path.dirname(out)
    if folder:
        os.makedirs(folder, exist_ok=True)
    tmp = f'{out}.tmp{os.getpid()}'
    try:
        write_params(tmp, 'three_phase', fit.params, fit.effects, extra=extra,
                     header='written by identify_node (as tissue-force identify) from: ' +
                            ' '.join(map(str, bags)))
        os.replace(tmp, out)
    except BaseException:       # an error, or a canceled action's worker (SIGTERM)
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    written = [out]
    if report_dir:
        from tissue_force_ros.identify.report import write_report
        if progress is not None:
            progress('report')
        written += _write_folder(report_dir, lambda folder: write_report(folder, fit, trials,
                                                                         text=report))
    trial_rows = []
    for tf in fit.trials:
        trial_rows.append({
            'bag': tf.bag, 'index': int(tf.index), 'speed_m_s': float(tf.speed),
            'n_samples': int(tf.n_samples),
            'nrmsd': float(tf.nrmsd.get('overall', float('nan'))),
            'nrmsd_deformation': float(tf.nrmsd.get('deformation', float('nan'))),
            'nrmsd_cutting': float(tf.nrmsd.get('cutting', float('nan'))),
            'stiffness_scale': float(tf.stiffness_scale),
            'fracture_scale': float(tf.fracture_scale),
            'fracture_found': tf.fracture is not None,
        })
    return _finite({
        'schema': RESULT_SCHEMA,
        'kind': 'fit',
        'success': True,
        'model': model,
        'bags': [str(b) for b in bags],
        'params_path': out,
        'paths_written': written,
        'nrmsd': float(fit.nrmsd),
        'noise_n': float(fit.noise_n),
        'ndata': int(fit.ndata),
        'bic': float(fit.bic),
        'fit_converged': bool(fit.success),
        'fit_message': str(fit.message),
        'nfev': int(fit.nfev),
        'free': list(fit.free),
        'held': {str(k): str(v) for k, v in fit.held.items()},
        'trials': trial_rows,
        'elapsed_s': time.monotonic() - t_start,
        'bootstrap': boot_doc,
        'report': report,
    })


def _write_folder(folder, write):
    """Run ``write(tmp)`` in an atomic folder beside ``folder``; return the files it placed."""
    from tissue_force_ros.atomic import atomic_folder
    folder = os.path.abspath(folder)
    with atomic_folder(folder) as tmp:
        write(tmp)
        rel = sorted(os.path.relpath(os.path.join(root, name), tmp)
                     for root, _, files in os.walk(tmp) for name in files)
    return [os.path.join(folder, r) for r in rel]


def _refuse_inputs(bags, outputs):
    """Raise ValueError when an output path (file or folder) is one of the input bags."""
    inputs = {os.path.realpath(b) for b in bags}
    for what, path in outputs:
        if path and os.path.realpath(path) in inputs:
            raise ValueError(f'{what} {path} is one of the input bags: refused')


def run_diagnose(bags: list, model: str = 'three_phase', json_out: str = None,
                 report_dir: str = None, candidates: list = None, max_effects: int = 3,
                 calibration_sets: int = 3, loo: bool = True, progress=None,
                 params: str = None) -> tuple:
    """
    Diagnose ``bags`` as ``tissue-force diagnose`` does; write the JSON and report if asked.

    :param bags: list of bag paths
    :param model: ``'three_phase'`` or ``'layered'``
    :param json_out: file for the diagnosis document (atomic), or None
    :param report_dir: folder for the HTML report, or None
    :param candidates: effect names to try (None or empty: the whole library)
    :param max_effects: most effects added by forward selection
    :param calibration_sets: resampled clean sets per finding (confidence)
    :param loo: False for ``--no-heldout`` (the figures are then in-sample)
    :param progress: callable(step) of the diagnosis' steps (:class:`..progress.Step`)
    :param params: a given model (a force-node parameter file) held to the recordings, as
        ``tissue-force diagnose --params``: the document's ``given_model``; None: none
    :return: ``(document, paths written)``; the document follows SPEC section 6
    :raises ValueError: unreadable bags, no contact, unknown effects (the message says why)
    """
    from tissue_force_ros.cli.loading import load_clean_trials
    from tissue_force_ros.cli.quality import contact_problem
    from tissue_force_ros.diagnose.engine import diagnose_trials

    if not bags:
        raise ValueError(f'parameter {BAGS!r} is empty: give the bags to diagnose')
    if model not in MODELS:
        raise ValueError(f'model {model!r}: one of {", ".join(MODELS)}')
    _refuse_inputs(bags, [('json_out', json_out), ('report_dir', report_dir)])
    given = None
    if params:
        from tissue_force_ros.diagnose.given_model import load_given
        given = load_given(params)
        if given.model_name != model:
            raise ValueError(f'the given model {params} is a {given.model_name} model, not '
                             f'{model}')
    trials = load_clean_trials(list(bags), False, what='diagnose')
    problem = contact_problem(trials)
    if problem:
        raise ValueError(f'cannot judge the model: {problem}')
    fits = {}
    doc = _finite(diagnose_trials(trials, model=model, progress=progress,
                                  candidates=list(candidates or []) or None,
                                  max_effects=int(max_effects), loo=bool(loo),
                                  calibration_sets=int(calibration_sets), fits=fits))
    if given is not None:
        from tissue_force_ros.diagnose.given_model import hold_given
        if progress is not None:
            progress('the given model held to the recordings')
        doc['given_model'] = _finite(hold_given(given, fits['trials'], doc, fits))
    written = []
    if json_out:
        from tissue_force_ros.atomic import atomic_write
        json_out = os.path.abspath(json_out)
        with atomic_write(json_out) as fh:
            fh.write(json.dumps(doc, indent=2, allow_nan=False))
        written.append(json_out)
    if report_dir:
        from tissue_force_ros.diagnose.report import write_report
        if progress is not None:
            progress('report')
        written += _write_folder(report_dir, lambda folder: write_report(folder, doc, fits))
    return doc, written
