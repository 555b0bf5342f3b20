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

"""``tissue-force identify``: fit model parameters from bags, write a ROS 2 parameter file."""

DESCRIPTION = """\
Fit the model to the insertions recorded in one or more MCAP bags and write a ROS 2 parameter
file (force_node: ros__parameters: ...) that the force node loads unchanged. The three-phase
fit is staged like paper 000 (fracture point per trial, deformation, X_f(v) and G(v)
regressions, cutting slope a(v)) and then refined jointly with per-trial specimen scales.
Coefficients the data cannot identify (e.g. the speed dependence when all insertions run at
one speed) are held at the prior and named in the report. With --report DIR it also writes
plots of measured vs fitted force per trial and an index.html. With --bootstrap N it refits
N resamples of the insertions (drawn with replacement, warm-started from the fit) and adds
percentile intervals of every parameter to the report and to the parameter file
(bootstrap.lower.*, bootstrap.upper.*). Progress goes to stderr: on a terminal one line
rewritten in place (the stage and the trials or evaluations done), elsewhere (a pipe, a CI log)
one plain line per stage with its count and seconds (--quiet: none). The file records
its provenance under fit.provenance: the package version, the command as run, the UTC time and
each bag's path, SHA-256 and size.

examples:
  tissue-force identify bags/*.mcap --model three_phase --out fitted.yaml --report fit_report
  tissue-force identify run.mcap --model three_phase --out fitted.yaml --prior sheep_cof_2019
  tissue-force identify bags/*.mcap --out fitted.yaml --bootstrap 200 --report fit_report
"""


def add_arguments(parser):
    """Add the options of ``identify``."""
    parser.add_argument('bags', nargs='+', metavar='BAG', help='MCAP bags (ros2 profile)')
    parser.add_argument('--model', choices=('three_phase', 'layered'), default='three_phase',
                        help='model to fit')
    parser.add_argument('--out', required=True, metavar='PARAMS.yaml',
                        help='ROS 2 parameter file to write (written only when the fit passes '
                             'the quality gates, atomically; an existing file is replaced, '
                             'never when it is an input)')
    parser.add_argument('--report', metavar='DIR',
                        help='write plots and index.html here (files of the same name are '
                             'replaced when the report is complete; never an input)')
    parser.add_argument('--recover', action='store_true',
                        help='read damaged bags like `ros2 bag reindex`: keep every intact '
                             'message (as info --recover does)')
    parser.add_argument('--force', action='store_true',
                        help='write the parameter file even when a quality gate fails (no '
                             'contact, a broken rule, NRMSD > 50 %%); the file is marked '
                             'fit: {forced: true} and the force node warns when it loads it')
    parser.add_argument('--prior', metavar='P.yaml|PRESET',
                        help='starting values and values for unidentifiable coefficients '
                             '(default: speed-independent X_f, G and a(v))')
    parser.add_argument('--pose-topic', default='/tool/pose', help='PoseStamped topic')
    parser.add_argument('--twist-topic', default='/tool/twist', help='TwistStamped topic')
    parser.add_argument('--wrench-topic', default='/tool/wrench', help='WrenchStamped topic')
    parser.add_argument('--bootstrap', type=int, default=0, metavar='N',
                        help='refit N resamples of the insertions (with replacement) and '
                             'report percentile intervals (three_phase; 0: off)')
    parser.add_argument('--bootstrap-level', type=float, default=0.95, metavar='L',
                        help='two-sided coverage of the bootstrap intervals')
    parser.add_argument('--bootstrap-seed', type=int, default=0, metavar='S',
                        help='seed of the resampling (the intervals are reproducible)')
    parser.add_argument('--bootstrap-nfev', type=int, default=8, metavar='K',
                        help='evaluations of each warm-started refit')
    parser.add_argument('--quiet', action='store_true',
                        help='no progress on stderr (a rewritten line on a terminal, one '
                             'line per stage elsewhere)')
    from ..viewer import add_argument as add_viewer_argument
    add_viewer_argument(parser)


def _check_args(args):
    """Check options and paths before any work (outputs never replace inputs)."""
    import os
    from .inputs import number
    from .safe_io import check_input_files, check_output_file, check_output_folder
    from .safe_io import CliError, refuse_input_overwrite
    if args.bootstrap < 0:
        raise CliError(f'--bootstrap {args.bootstrap}: needs N >= 0', code=2)
    if args.bootstrap_nfev < 1:
        raise CliError(f'--bootstrap-nfev {args.bootstrap_nfev}: needs K >= 1', code=2)
    if args.bootstrap:
        number(args.bootstrap_level, '--bootstrap-level', low=0.0, high=1.0, strict_low=True)
        if not args.bootstrap_level < 1.0:
            raise CliError('--bootstrap-level must lie between 0 and 1', code=2)
    if args.model == 'layered' and args.bootstrap:
        raise CliError('--bootstrap is available for --model three_phase only')
    check_input_files(args.bags, 'bag')
    inputs = list(args.bags)
    if args.prior and os.path.exists(args.prior):
        inputs.append(args.prior)
    refuse_input_overwrite(inputs, [('--out', args.out), ('--report', args.report)])
    check_output_file(args.out, '--out')
    if args.report:
        check_output_folder(args.report, '--report')
    from ..viewer import check_args as check_viewer_args
    check_viewer_args(args)


def _budget_note(fit, trials=()):
    """
    Return a sentence on an optimiser that stopped at its evaluation budget, or ``''``.

    Stopping there is how these fits end (the budget is part of the method, see
    docs/identify.md), not a failure: the sentence says whether the fit reached the noise
    (RMSD at most 1.5 times the sensor noise; the RMSD is the NRMSD times the measured force
    range of ``trials``). The quality gates judge the fit either way.
    """
    import math
    msg = str(getattr(fit, 'message', '') or '')
    if 'aximum number of function evaluations' not in msg:
        return ''
    nrmsd = float(getattr(fit, 'nrmsd', float('nan')))
    noise = float(getattr(fit, 'noise_n', float('nan')) or float('nan'))
    forces = [tr.f for tr in trials if len(tr.f)]
    span = (max(float(f.max()) for f in forces) - min(float(f.min()) for f in forces)
            if forces else float('nan'))
    rmsd = nrmsd * span
    head = (f'note: the optimiser stopped at its evaluation budget ({msg.rstrip(".")}); '
            f'that is not a failure: NRMSD {nrmsd * 100:.2f} %')
    if math.isfinite(rmsd) and math.isfinite(noise) and noise > 0:
        if rmsd <= 1.5 * noise:
            return f'{head}, RMSD {rmsd:.3g} N: the fit reached the noise ({noise:.3g} N)'
        return (f'{head}, RMSD {rmsd:.3g} N, {rmsd / noise:.1f} times the noise '
                f'({noise:.3g} N); the quality gates judge it')
    return f'{head}; the quality gates judge it'


def _budget_line(text, fit):
    """Return the fit report with its ``success = False`` line of a reached budget reworded."""
    msg = str(getattr(fit, 'message', '') or '')
    if 'aximum number of function evaluations' not in msg:
        return text
    return text.replace(f'success    = False ({msg})',
                        'success    = evaluation budget reached (see the note below)')


def _gate(problems, force, out):
    """Print the gate failures; return the mark for a forced file, or raise CliError."""
    from .safe_io import CliError
    if not problems:
        return None
    if not force:
        raise CliError(f'{out} not written: ' + '; '.join(problems),
                       hint='check the recordings (tissue-force info); --force writes the file '
                            'anyway, marked fit: {forced: true}')
    from .inputs import warn
    for p in problems:
        warn(f'--force: writing {out} although {p}')
    return {'forced': True, 'forced_reasons': list(problems)}


def _add_provenance(extra, args):
    """Put ``fit.provenance`` (bags with SHA-256 and size, version, command, UTC time)."""
    from ..provenance import provenance
    prov = getattr(args, '_provenance', None) or provenance(
        args.bags, getattr(args, '_argv', None) or ['tissue-force', 'identify', *args.bags])
    extra.setdefault('fit', {})['provenance'] = prov


def run(args):
    """Fit and write; return 0 on success, 1 when the fit fails or a gate refuses it."""
    import os
    import sys
    from ..model.paramfile import load_params, write_params
    from ..progress import progress_display
    from ..atomic import atomic_folder
    from .inputs import warn
    from .quality import contact_problem, fit_problems
    from .safe_io import CliError
    _check_args(args)
    prior = None
    if args.prior:
        name, prior, _, _ = load_params(args.prior, warn=warn)
        if name != args.model:
            raise CliError(f'--prior {args.prior} is a {name} set, not {args.model}', code=2)
    topics = {'pose': args.pose_topic, 'twist': args.twist_topic, 'wrench': args.wrench_topic}
    from .loading import load_clean_trials
    trials = load_clean_trials(args.bags, args.recover, topics)
    from ..provenance import provenance
    args._provenance = provenance(args.bags, getattr(args, '_argv', None)
                                  or ['tissue-force', 'identify', *args.bags])
    print(f'{len(trials)} insertion(s) in {len(args.bags)} bag(s)', file=sys.stderr)
    for bag, setup in {str(tr.bag): tr.setup for tr in trials}.items():
        for w in setup.get('warnings', []):
            print(f'warning: {bag}: {w}', file=sys.stderr)
    problem = contact_problem(trials)
    if problem and not trials:
        raise CliError(f'{args.out} not written: {problem}',
                       hint='tissue-force info shows the setup and the insertions found')
    if problem and not args.force:
        raise CliError(f'{args.out} not written: {problem}',
                       hint='nothing to fit; --force fits and writes anyway, marked '
                            'fit: {forced: true}')
    if args.model == 'layered':
        return _run_layered(args, trials, problem)
    from ..identify.entry import movable_bags, refine_estimated_entries
    from ..identify.report import fit_extra, fit_report, write_report
    from ..identify.three_phase_fit import fit_three_phase
    boot = None
    with progress_display('identify', quiet=args.quiet) as bar:
        if movable_bags(trials):
            bar.stage('estimated entry points')
        trials, shifts = refine_estimated_entries(trials)
        for bag, d in shifts.items():
            print(f'note: {bag}: estimated entry point moved {d * 1e3:+.3g} mm along the axis '
                  'to where the deformation law fits the whole loading', file=sys.stderr)
        fit = fit_three_phase(trials, prior=prior, progress=bar.stage, tick=bar.tick)
        if args.bootstrap:
            from ..identify.bootstrap import bootstrap_three_phase
            bar.stage('bootstrap')
            boot = bootstrap_three_phase(trials, fit, n=args.bootstrap,
                                         level=args.bootstrap_level, seed=args.bootstrap_seed,
                                         max_nfev=args.bootstrap_nfev,
                                         progress=bar.count('bootstrap resamples'))
    text = _budget_line(fit_report(fit, trials), fit)
    extra = fit_extra(fit, trials)
    if shifts:   # the surfaces the fit stands on (parallel lists: rcl takes no list of maps)
        extra['fit']['entry_refined_bags'] = [str(b) for b in shifts]
        extra['fit']['entry_refined_m'] = [float(d) for d in shifts.values()]
    if boot is not None:
        from ..identify.bootstrap import bootstrap_extra, bootstrap_report
        text += '\n' + bootstrap_report(boot)
        extra.update(bootstrap_extra(boot))
    print(text)
    note = _budget_note(fit, trials)
    if note:
        print(note)
    problems = ([problem] if problem else []) + fit_problems(
        'three_phase', fit.params, fit.effects, trials, getattr(fit, 'nrmsd', None))
    mark = _gate(problems, args.force, args.out)
    if mark:
        extra.setdefault('fit', {}).update(mark)
    _add_provenance(extra, args)
    write_params(args.out, 'three_phase', fit.params, fit.effects, extra=extra,
                 header='written by tissue-force identify from: ' + ' '.join(args.bags)
                 + ('\nFORCED past failed quality gates: ' + '; '.join(problems)
                    if mark else ''))
    print(f'wrote {args.out}' + (' (forced)' if mark else ''))
    if args.report:
        with atomic_folder(args.report) as tmp:
            index = write_report(tmp, fit, trials, text=text)
        print(f'report: {os.path.join(args.report, os.path.relpath(index, tmp))}')
    from ..viewer import write_for
    write_for(args, trials, fit, command='identify')
    return 0


def _run_layered(args, trials, problem):
    """``identify --model layered``: fit, gate and write like the three-phase path."""
    import os
    import sys
    from ..atomic import atomic_folder
    from ..identify.layered_fit import fit_layered
    from ..identify.layered_report import fit_extra, fit_report, write_report
    from ..model.paramfile import write_params
    from ..progress import progress_display
    from .quality import fit_problems
    from ..identify.layered_entry import refine_layered_entries
    with progress_display('identify', quiet=getattr(args, 'quiet', False)) as bar:
        trials, shifts = refine_layered_entries(trials)
        for bag, d in shifts.items():
            print(f'note: {bag}: estimated entry point moved {d * 1e3:+.3g} mm along the axis '
                  "to the layered model's contact step", file=sys.stderr)
        fit = fit_layered(trials, prior=args.prior, progress=bar.stage)
    print(_budget_line(fit_report(fit), fit))
    note = _budget_note(fit, trials)
    if note:
        print(note)
    problems = ([problem] if problem else []) + fit_problems(
        'layered', fit.params, fit.effects, trials, getattr(fit, 'nrmsd', None))
    mark = _gate(problems, args.force, args.out)
    extra = fit_extra(fit)
    if shifts:   # the surfaces the fit stands on, as the three-phase path writes them
        extra.setdefault('fit', {})['entry_refined_bags'] = [str(b) for b in shifts]
        extra['fit']['entry_refined_m'] = [float(d) for d in shifts.values()]
    if mark:
        extra.setdefault('fit', {}).update(mark)
    _add_provenance(extra, args)
    write_params(args.out, 'layered', fit.params, fit.effects, extra=extra,
                 header='written by tissue-force identify --model layered from: '
                        + ' '.join(args.bags)
                        + ('\nFORCED past failed quality gates: ' + '; '.join(problems)
                           if mark else ''))
    print(f'wrote {args.out}' + (' (forced)' if mark else ''))
    if args.report:
        with atomic_folder(args.report) as tmp:
            index = write_report(tmp, fit, trials)
        print(f'report: {os.path.join(args.report, os.path.relpath(index, tmp))}')
    from ..viewer import write_for
    write_for(args, trials, fit, command='identify')
    return 0
