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
Entry point of ``tissue-force``: dispatch to one module per subcommand.

Each subcommand lives in ``tissue_force_ros/cli/<name>.py`` and provides ``DESCRIPTION`` (str),
``add_arguments(parser)`` and ``run(args) -> int``. A subcommand module keeps its heavy imports
(rclpy, scipy, matplotlib) inside ``run`` so that ``--help`` stays fast and works without ROS.
"""

import argparse
import importlib
import sys

# name -> (module, one-line help). Keep in the order a user meets them.
SUBCOMMANDS = {
    'check-params': ('tissue_force_ros.cli.check_params',
                     'consistency facts of a parameter file or preset, in words'),
    'simulate': ('tissue_force_ros.cli.simulate',
                 'simulate insertions from parameters and a motion file into an MCAP bag'),
    'info': ('tissue_force_ros.cli.info',
             'what a bag holds, the setup used and the insertions found'),
    'import-csv': ('tissue_force_ros.cli.import_csv',
                   "convert a lab rig's CSV logs into an MCAP bag"),
    'identify': ('tissue_force_ros.cli.identify',
                 'fit model parameters from bags and write a ROS 2 parameter file'),
    'diagnose': ('tissue_force_ros.cli.diagnose',
                 'locate model/recording mismatch and name the missing physics'),
    'replay': ('tissue_force_ros.cli.replay',
               'publish a bag on ROS 2 topics with /clock'),
    'monitor': ('tissue_force_ros.cli.monitor',
                'live terminal view of the force node topics'),
}


def build_parser():
    """Return the top-level argument parser with every subcommand attached."""
    parser = argparse.ArgumentParser(
        prog='tissue-force',
        description='Tool-tissue insertion forces for ROS 2: simulate, identify, diagnose. '
                    'All quantities are SI (m, s, N) unless an option says otherwise.',
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ImportError:
            continue  # subcommand not built in this checkout
        p = sub.add_parser(name, help=help_text, description=module.DESCRIPTION,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv=None) -> int:
    """Run ``tissue-force`` with ``argv`` (default: ``sys.argv[1:]``) and return the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, '_run', None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        return 130
    except (ValueError, OSError) as exc:
        print(f'tissue-force {args.command}: error: {exc}', file=sys.stderr)
        return 1


if __name__ == '__main__':
    sys.exit(main())
