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
plots of measured vs fitted force per trial and an index.html.

examples:
  tissue-force identify bags/*.mcap --model three_phase --out fitted.yaml --report fit_report
  tissue-force identify run.mcap --model three_phase --out fitted.yaml --prior sheep_cof_2019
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


def run(args):
    """Fit and write; return 0 on success, 1 when the fit fails (with the reason)."""
    import sys

    from ..bag.trials import load_trials
    from ..identify.report import fit_extra, fit_report, write_report
    from ..identify.three_phase_fit import fit_three_phase
    from ..model.paramfile import load_params, write_params

    if args.model == 'layered':
        from ..identify.layered_report import identify_cli
        return identify_cli(args)
    topics = {'pose': args.pose_topic, 'twist': args.twist_topic, 'wrench': args.wrench_topic}
    trials = load_trials(args.bags, topics=topics)
    print(f'{len(trials)} insertion(s) in {len(args.bags)} bag(s)', file=sys.stderr)
    prior = None
    if args.prior:
        name, prior, _, _ = load_params(args.prior)
        if name != 'three_phase':
            raise ValueError(f'--prior {args.prior} is a {name} set, not three_phase')
    fit = fit_three_phase(trials, prior=prior,
                          progress=lambda s: print(f'  fitting: {s} ...', file=sys.stderr))
    text = fit_report(fit)
    print(text)
    write_params(args.out, 'three_phase', fit.params, fit.effects, extra=fit_extra(fit),
                 header='written by tissue-force identify from: ' + ' '.join(args.bags))
    print(f'wrote {args.out}')
    if args.report:
        print(f'report: {write_report(args.report, fit, trials)}')
    return 0
