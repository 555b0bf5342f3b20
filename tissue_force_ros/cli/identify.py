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
(bootstrap.lower.*, bootstrap.upper.*). A progress line on stderr shows the stage and the
trials or evaluations done when stderr is a terminal (--quiet: never).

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
                        help='ROS 2 parameter file to write')
    parser.add_argument('--report', metavar='DIR', help='write plots and index.html here')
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
                        help='no progress line on stderr (it is shown only on a terminal)')


def run(args):
    """Fit and write; return 0 on success, 1 when the fit fails (with the reason)."""
    import sys

    from ..bag.trials import load_trials
    from ..identify.progress import Progress
    from ..identify.report import fit_extra, fit_report, write_report
    from ..identify.three_phase_fit import fit_three_phase
    from ..model.paramfile import load_params, write_params

    if args.bootstrap < 0:
        raise ValueError('--bootstrap N needs N >= 0')
    if args.bootstrap and not 0.0 < args.bootstrap_level < 1.0:
        raise ValueError('--bootstrap-level must lie between 0 and 1')
    if args.model == 'layered':
        if args.bootstrap:
            raise ValueError('--bootstrap is available for --model three_phase only')
        from ..identify.layered_report import identify_cli
        return identify_cli(args)
    topics = {'pose': args.pose_topic, 'twist': args.twist_topic, 'wrench': args.wrench_topic}
    trials = load_trials(args.bags, topics=topics)
    print(f'{len(trials)} insertion(s) in {len(args.bags)} bag(s)', file=sys.stderr)
    for bag, setup in {str(tr.bag): tr.setup for tr in trials}.items():
        for w in setup.get('warnings', []):
            print(f'warning: {bag}: {w}', file=sys.stderr)
    prior = None
    if args.prior:
        name, prior, _, _ = load_params(args.prior)
        if name != 'three_phase':
            raise ValueError(f'--prior {args.prior} is a {name} set, not three_phase')
    boot = None
    with Progress('identify', quiet=args.quiet) as bar:
        fit = fit_three_phase(trials, prior=prior, progress=bar.stage, tick=bar.tick)
        if args.bootstrap:
            from ..identify.bootstrap import bootstrap_three_phase
            bar.stage('bootstrap')
            boot = bootstrap_three_phase(trials, fit, n=args.bootstrap,
                                         level=args.bootstrap_level, seed=args.bootstrap_seed,
                                         max_nfev=args.bootstrap_nfev,
                                         progress=bar.count('bootstrap resamples'))
    text = fit_report(fit, trials)
    extra = fit_extra(fit, trials)
    if boot is not None:
        from ..identify.bootstrap import bootstrap_extra, bootstrap_report
        text += '\n' + bootstrap_report(boot)
        extra.update(bootstrap_extra(boot))
    print(text)
    write_params(args.out, 'three_phase', fit.params, fit.effects, extra=extra,
                 header='written by tissue-force identify from: ' + ' '.join(args.bags))
    print(f'wrote {args.out}')
    if args.report:
        print(f'report: {write_report(args.report, fit, trials, text=text)}')
    return 0
