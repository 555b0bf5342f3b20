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


"""``tissue-force batch``: identify and diagnose every group of an archive as Dask tasks."""

DESCRIPTION = """\
Find the bags under ARCHIVE (files or folders, searched recursively: .mcap files and rosbag2
folders), group them (--group-by bag: one group a bag; folder: the bags of one folder;
specimen-metadata: the bags whose tissue_force_specimen record names one specimen id, written
by simulate/import-csv --specimen), and run `tissue-force identify` and/or `tissue-force
diagnose` on each group as Dask tasks. Without --scheduler a LocalCluster of --workers
processes (one thread each) is started; with it the tasks run on that cluster, whose workers
must see the bags and --out at the same paths.

Written under --out: groups/<group>/params.yaml and diagnosis.json (the commands' own files),
<step>.log (what the command printed) and <step>.result.json (status, reason, times; written
last); summary.json, summary.csv, summary.md (fitted parameters, verdicts, which effects were
found where and how often, the groups that failed and why) and params.png (the parameters
across groups with 95 % intervals). A group that fails is reported and the others go on; a
task whose worker dies is run again elsewhere. --resume skips the steps whose result is ok for
the same command and the same bags. Exit status 1 when a group failed (docs/batch.md).

examples:
  tissue-force batch archive/ --group-by folder --do identify,diagnose --out batch_out
  tissue-force batch day1/ day2/ --group-by specimen-metadata --workers 2 --out out --resume
  tissue-force batch archive/ --scheduler tcp://10.0.0.5:8786 --do diagnose --out /shared/out
"""


def add_arguments(parser):
    """Add the options of ``batch``."""
    from ..batch.archive import GROUP_BY
    parser.add_argument('archives', nargs='+', metavar='ARCHIVE',
                        help='bag files or folders holding bags (searched recursively)')
    parser.add_argument('--group-by', choices=GROUP_BY, default='folder',
                        help='what makes one group (one identify/diagnose run)')
    parser.add_argument('--do', default='identify,diagnose', metavar='STEPS',
                        help='steps per group, comma-separated: identify, diagnose')
    parser.add_argument('--out', required=True, metavar='DIR',
                        help='output folder (created; never an input or inside one)')
    parser.add_argument('--scheduler', metavar='ADDRESS',
                        help='address of a running Dask scheduler (default: start a '
                             'LocalCluster)')
    parser.add_argument('--workers', type=int, metavar='N',
                        help='worker processes of the LocalCluster (default: one per CPU)')
    parser.add_argument('--resume', action='store_true',
                        help='skip the steps whose outputs are complete and current')
    parser.add_argument('--retries', type=int, default=2, metavar='K',
                        help='times Dask reruns a task that raised')
    parser.add_argument('--dry-run', action='store_true',
                        help='print the groups and their bags; start no cluster')
    parser.add_argument('--model', choices=('three_phase', 'layered'), default='three_phase',
                        help='model of identify and diagnose')
    parser.add_argument('--prior', metavar='P.yaml|PRESET', help='identify --prior')
    parser.add_argument('--candidates', metavar='A,B,...', help='diagnose --candidates')
    parser.add_argument('--max-effects', type=int, default=3, help='diagnose --max-effects')
    parser.add_argument('--calibration-sets', type=int, default=3,
                        help='diagnose --calibration-sets')
    parser.add_argument('--no-heldout', action='store_true', help='diagnose --no-heldout')
    parser.add_argument('--effects-module', action='append', default=[], metavar='MODULE',
                        help='diagnose --effects-module (imported on the workers: RUNS ITS '
                             'CODE there)')
    parser.add_argument('--recover', action='store_true',
                        help='identify/diagnose --recover (keep the intact messages of damaged '
                             'bags)')
    parser.add_argument('--report', action='store_true',
                        help="also write each step's HTML report into the group folder")
    parser.add_argument('--quiet', action='store_true', help='no progress on stderr')


def _steps(text) -> list:
    from ..batch.tasks import STEPS
    from .safe_io import CliError, check_names
    steps = check_names(str(text).split(','), STEPS, 'step', '--do')
    if not steps:
        raise CliError(f'--do {text!r}: no step named', hint='steps: ' + ', '.join(STEPS),
                       code=2)
    return [s for s in STEPS if s in steps]


def _check(args) -> dict:
    """Check every option and path before any work; return the per-step options."""
    import os
    from .inputs import candidate_names
    from .safe_io import (CliError, check_input_files, check_output_folder,
                          refuse_input_overwrite)
    for opt, value, low in (('--workers', args.workers, 1), ('--retries', args.retries, 0),
                            ('--max-effects', args.max_effects, 0),
                            ('--calibration-sets', args.calibration_sets, 0)):
        if value is not None and value < low:
            raise CliError(f'{opt} {value}: needs >= {low}', code=2)
    if args.scheduler and args.workers:
        raise CliError('--workers sizes the LocalCluster; with --scheduler the cluster '
                       'has its own workers', code=2)
    check_input_files(args.archives, 'archive')
    inputs = list(args.archives)
    if args.prior:
        if os.path.exists(args.prior):
            inputs.append(args.prior)
        from ..model.paramfile import load_params
        name = load_params(args.prior)[0]
        if name != args.model:
            raise CliError(f'--prior {args.prior} is a {name} set, not {args.model}', code=2)
    inputs += [m for m in args.effects_module if os.path.exists(m)]
    refuse_input_overwrite(inputs, [('--out', args.out)])
    check_output_folder(args.out, '--out')
    return {'model': args.model, 'recover': args.recover, 'report': args.report,
            'prior': os.path.abspath(args.prior) if args.prior and os.path.exists(args.prior)
            else args.prior,
            'candidates': ','.join(candidate_names(args.candidates)) if args.candidates
            else None,
            'max_effects': args.max_effects, 'calibration_sets': args.calibration_sets,
            'no_heldout': args.no_heldout,
            'effects_modules': [os.path.abspath(m) if os.path.exists(m) else m
                                for m in args.effects_module]}


def run(args):
    """Run the batch; return 0 when every group passed, 1 when one failed."""
    import os
    import sys
    import time
    from ..batch.archive import find_bags, group_bags
    from ..batch.runner import dask_client, default_workers, run_groups
    from ..batch.summary import summarize, write_summary
    from .safe_io import CliError
    steps = _steps(args.do)
    options = _check(args)
    try:
        bags = find_bags(args.archives)
    except ValueError as exc:
        raise CliError(str(exc), hint='give .mcap files, rosbag2 folders or folders holding '
                       'them') from None
    groups = group_bags(bags, args.group_by)
    print(f'{len(bags)} bag(s) in {len(groups)} group(s) by {args.group_by}; steps: '
          f'{", ".join(steps)}', file=sys.stderr)
    if args.dry_run:
        for g in groups:
            print(f'{g.name}: ' + ' '.join(g.bags) + (f'  [{g.problem}]' if g.problem else ''))
        return 0
    out = os.path.abspath(args.out)
    progress = 'none' if args.quiet else ('bar' if sys.stderr.isatty() else 'lines')
    t0 = time.time()
    with dask_client(args.scheduler, args.workers, quiet=args.quiet) as client:
        os.makedirs(os.path.join(out, 'groups'), exist_ok=True)
        n_workers = len(client.scheduler_info().get('workers', {}))
        results = run_groups(client, groups, steps, out, options, resume=args.resume,
                             retries=args.retries, progress=progress)
    wall = time.time() - t0
    doc = summarize(groups, results, {
        'group_by': args.group_by, 'steps': steps, 'archives': [os.path.abspath(a) for a in
                                                                args.archives],
        'scheduler': args.scheduler or 'LocalCluster',
        'workers': n_workers or args.workers or default_workers(), 'wall_s': wall,
        'resumed_steps': sum(1 for s in results.values() for d in s.values()
                             if d.get('resumed'))})
    paths = write_summary(out, doc)
    for r in doc['groups']:
        verdict = f', {r["verdict"]}' if r['verdict'] else ''
        found = ', '.join(f['effect'] for f in r['findings'] or [])
        print(f'{r["group"]}: {r["status"]}{verdict}' + (f' ({found})' if found else ''))
    print(f'{doc["n_groups"]} group(s), {doc["n_failed_groups"]} failed, {wall:.1f} s; '
          f'summary: {", ".join(os.path.relpath(p) for p in paths)}')
    if doc['failed']:
        for f in doc['failed']:
            print(f'tissue-force batch: group {f["group"]} failed ({f["step"]}): {f["reason"]}',
                  file=sys.stderr)
        return 1
    return 0
