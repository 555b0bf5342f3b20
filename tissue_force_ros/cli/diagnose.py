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

"""``tissue-force diagnose``: locate model/recording mismatch and name the missing physics."""

import contextlib

DESCRIPTION = """\
Fit the model to the insertions in the bags, locate where the residual is significant and
structured (by phase, depth, time and motion state, against the noise measured in free space),
try every effect of the library (SPEC section 4) fitted jointly with the model parameters, and
report the effects that improve the leave-one-insertion-out held-out NRMSD and the BIC and
explain their own region. The verdict is missing_physics, no_significant_mismatch or
unexplained_mismatch (structured residual that no known effect explains). Specimen variability
between insertions is modelled by per-insertion scales and is never reported as an effect.
--model layered compares with the layered muscle model of paper 001 (probe insertions through
fascia: needs at least one puncture drop); the steps are the same (docs/diagnose.md).

examples:
  tissue-force diagnose run.mcap --model three_phase --json diagnosis.json --report diag/
  tissue-force diagnose probe.mcap --model layered --json diagnosis.json
  tissue-force diagnose bags/*.mcap --json out.json --candidates shaft_friction,sensor_delay
  tissue-force diagnose run.mcap --params MODEL.yaml --json d.json --params-out fixed.yaml
  tissue-force diagnose bags/*.mcap --json out.json --workers 2
  tissue-force diagnose bags/*.mcap --json out.json --scheduler tcp://10.0.0.5:8786

--params MODEL.yaml holds a given model (the force node's parameter file, effects included) to
the recordings: where it departs, and whether its parameters are off, physics is missing, both
or neither (JSON key given_model); --params-out writes the corrected model (refit + effects
found) as a parameter file the force node loads.

--workers N (a LocalCluster of N processes) or --scheduler ADDRESS (a running Dask scheduler)
runs the independent pieces of the diagnosis as Dask tasks: the screening and joint fit of each
candidate, the resampled clean sets, the held-out folds; the results are read in the order of
the one-process run, so the conclusions are the same (docs/batch.md).
"""


def add_arguments(parser):
    """Add the options of ``diagnose``."""
    parser.add_argument('bags', nargs='+', metavar='BAG', help='MCAP bags (ros2 profile)')
    parser.add_argument('--model', choices=('three_phase', 'layered'), default=None,
                        help='model the recordings are compared with (default: three_phase, '
                             'or the model of --params)')
    parser.add_argument('--json', required=True, metavar='OUT.json',
                        help='write the diagnosis (schema tissue_force.diagnosis/1; written '
                             'atomically, an existing file is replaced, never when it is an '
                             'input)')
    parser.add_argument('--report', metavar='DIR',
                        help='write plots and index.html here (files of the same name are '
                             'replaced when the report is complete; never an input)')
    parser.add_argument('--recover', action='store_true',
                        help='read damaged bags like `ros2 bag reindex`: keep every intact '
                             'message (as info --recover does)')
    parser.add_argument('--candidates', metavar='A,B,...',
                        help='effects to try (default: the whole library); an unknown name '
                             'is refused with the list of valid ones')
    parser.add_argument('--max-effects', type=int, default=3,
                        help='largest number of effects added by forward selection')
    parser.add_argument('--calibration-sets', type=int, default=3,
                        help='resampled clean sets per finding used to calibrate confidence')
    parser.add_argument('--no-heldout', action='store_true',
                        help='skip the leave-one-insertion-out proof (faster, less sure): '
                             'the figures are in-sample and labelled so')
    parser.add_argument('--effects-module', action='append', default=[], metavar='MODULE',
                        help='import MODULE (dotted name or .py path) first: the effects it '
                             'registers join the candidates (docs/custom_effects.md); '
                             "may be repeated. This RUNS THE MODULE'S CODE with your "
                             'permissions: give only modules you trust')
    parser.add_argument('--params', metavar='MODEL.yaml',
                        help='a given model (force-node parameter file, effects included, as '
                             'identify writes it): run it as the force node would and say why '
                             'it departs (JSON key given_model; docs/diagnose.md)')
    parser.add_argument('--params-out', metavar='FILE.yaml',
                        help='write the corrected model (base refitted + effects found) as a '
                             'force-node parameter file (atomically; never an input)')
    parser.add_argument('--scheduler', metavar='ADDRESS',
                        help='run the pieces of the diagnosis as tasks on this Dask scheduler '
                             '(its workers need this package)')
    parser.add_argument('--workers', type=int, metavar='N',
                        help='run the pieces of the diagnosis on a LocalCluster of N worker '
                             'processes (default: none, one process)')
    parser.add_argument('--quiet', action='store_true',
                        help='no progress lines (one line per step on stderr: its count, '
                             'the seconds since the start, parameters with their units)')
    from ..viewer import add_argument as add_viewer_argument
    add_viewer_argument(parser)


def run(args):
    """Diagnose and write the JSON; return 0 (1 when the recordings cannot be judged)."""
    import json
    import os

    from ..atomic import atomic_folder, atomic_write
    from ..diagnose.engine import diagnose_trials
    from ..diagnose.summary import summary_text
    from ..model.effects import load_effects_module
    from ..progress import StepLines
    from .inputs import candidate_names
    from .loading import load_clean_trials
    from .quality import contact_problem
    from .safe_io import (CliError, check_input_files, check_output_file, check_output_folder,
                          refuse_input_overwrite)

    check_input_files(args.bags, 'bag')
    if args.max_effects < 0:
        raise CliError(f'--max-effects {args.max_effects}: needs >= 0', code=2)
    if args.calibration_sets < 0:
        raise CliError(f'--calibration-sets {args.calibration_sets}: needs >= 0', code=2)
    if args.workers is not None and args.workers < 1:
        raise CliError(f'--workers {args.workers}: needs >= 1', code=2)
    if args.scheduler and args.workers:
        raise CliError('--workers sizes the LocalCluster; with --scheduler the cluster '
                       'has its own workers', code=2)
    inputs = list(args.bags) + [m for m in args.effects_module if os.path.exists(m)]
    for module in args.effects_module:      # before --params, which may name their effects
        load_effects_module(module)
    given = _given(args, check_input_files)
    if args.params:
        inputs.append(args.params)
    refuse_input_overwrite(inputs, [('--json', args.json), ('--report', args.report),
                                    ('--params-out', args.params_out)])
    check_output_file(args.json, '--json')
    if args.params_out:
        check_output_file(args.params_out, '--params-out')
    if args.report:
        check_output_folder(args.report, '--report')
    from ..viewer import check_args as check_viewer_args, write_for
    check_viewer_args(args)
    names = candidate_names(args.candidates) if args.candidates else None
    progress = StepLines(quiet=args.quiet)
    trials = load_clean_trials(args.bags, args.recover, what='diagnose')
    if not trials:
        raise CliError(f'{args.json} not written: no insertion found in the bags',
                       hint='tissue-force info shows the setup and the insertions found')
    problem = contact_problem(trials)
    if problem:
        raise CliError(f'cannot judge the model: {problem}; {args.json} not written',
                       hint='a diagnosis compares the model with the force in contact')
    fits = {}
    with _mapper(args) as mapper:
        doc = diagnose_trials(trials, model=args.model, progress=progress, candidates=names,
                              max_effects=args.max_effects, loo=not args.no_heldout,
                              calibration_sets=args.calibration_sets, fits=fits, mapper=mapper)
    text = json.dumps(doc, indent=2, allow_nan=False, default=_jsonable)
    if given is not None:
        from ..diagnose.given_model import hold_given
        progress('the given model held to the recordings')
        # the trials the diagnosis fitted (estimated entry points refined, identify/entry.py)
        doc['given_model'] = hold_given(given, fits['trials'], doc, fits)
        text = json.dumps(doc, indent=2, allow_nan=False, default=_jsonable)
    with atomic_write(args.json) as fh:
        fh.write(text)
    print(summary_text(doc))
    if given is not None:
        print(f'given model {args.params}: {doc["given_model"]["sentence"]}')
    print(f'wrote {args.json}')
    if args.params_out:
        from ..diagnose.given_model import write_params_out
        write_params_out(args.params_out, doc, fits, fits['trials'], bags=args.bags,
                         command=getattr(args, '_argv', None),
                         effects_modules=args.effects_module)
        print(f'wrote {args.params_out} (corrected model for the force node)')
    if args.report:
        from ..diagnose.report import write_report
        with atomic_folder(args.report) as tmp:
            index = write_report(tmp, doc, fits)
        print(f'report: {os.path.join(args.report, os.path.relpath(index, tmp))}')
    write_for(args, fits['trials'], fits['baseline'], fits['final'], command='diagnose')
    return 0


@contextlib.contextmanager
def _mapper(args):
    """
    Yield the diagnosis's mapper.

    None (one process), or a :class:`..diagnose.mapping.DaskMapper` on the client of
    ``--scheduler`` / ``--workers`` (:func:`..batch.runner.dask_client`), whose workers import
    ``--effects-module`` first.
    """
    if not (args.scheduler or args.workers):
        yield None
        return
    import os
    from ..batch.runner import dask_client
    from ..diagnose.mapping import DaskMapper
    from ..model.effects import load_effects_module
    with dask_client(args.scheduler, args.workers, quiet=args.quiet) as client:
        for module in args.effects_module:
            client.run(load_effects_module,
                       os.path.abspath(module) if os.path.exists(module) else module)
        yield DaskMapper(client)


def _given(args, check_input_files):
    """Return the model of ``--params`` (and settle ``args.model``), or None."""
    from .safe_io import CliError
    if not args.params:
        args.model = args.model or 'three_phase'
        return None
    from ..diagnose.given_model import load_given
    check_input_files([args.params], '--params')
    try:
        given = load_given(args.params)
    except ValueError as exc:
        raise CliError(f'--params: {exc}', code=2) from None
    if args.model and args.model != given.model_name:
        raise CliError(f'--params {args.params} holds a {given.model_name} model, but --model '
                       f'is {args.model}', code=2)
    args.model = given.model_name
    return given


def _jsonable(value):
    """Turn numpy scalars and arrays into JSON values (``json.dumps(default=...)``)."""
    import numpy as np
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f'{type(value).__name__} is not JSON serialisable')
