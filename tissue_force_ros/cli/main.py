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
from contextlib import contextmanager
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
    'batch': ('tissue_force_ros.cli.batch',
              'identify and diagnose every group of an archive of bags on Dask'),
    'replay': ('tissue_force_ros.cli.replay',
               'publish a bag on ROS 2 topics with /clock'),
    'monitor': ('tissue_force_ros.cli.monitor',
                'live terminal view of the force node topics'),
}


def _debug_parent():
    parent = argparse.ArgumentParser(add_help=False)
    parent.add_argument('--debug', action='store_true', default=argparse.SUPPRESS,
                        help='on an error, print the full Python traceback too')
    return parent


def build_parser():
    """Return the top-level argument parser with every subcommand attached."""
    parser = argparse.ArgumentParser(
        prog='tissue-force',
        description='Tool-tissue insertion forces for ROS 2: simulate, identify, diagnose. '
                    'All quantities are SI (m, s, N) unless an option says otherwise. '
                    'An output file is written to a temporary file beside it and renamed into '
                    'place when complete; an output path that is also an input is refused.',
        epilog='exit status: 0 success, 1 error (bad input, damaged file, result refused), '
               '2 usage error, 130 interrupted',
        formatter_class=argparse.ArgumentDefaultsHelpFormatter, parents=[_debug_parent()])
    from ..version import package_version
    parser.add_argument('-V', '--version', action='version',
                        version=f'%(prog)s {package_version()}',
                        help='print the package version and exit')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ImportError:
            continue  # subcommand not built in this checkout
        p = sub.add_parser(name, help=help_text, description=module.DESCRIPTION,
                           formatter_class=argparse.RawDescriptionHelpFormatter,
                           parents=[_debug_parent()])
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def _hint_for(command, exc):
    """Return the hint printed under an error message (or ``None``)."""
    from ..bag.errors import BagError
    hint = getattr(exc, 'hint', None)
    if hint:
        return hint
    if isinstance(exc, BagError) and exc.offset is not None:
        if command in ('info', 'identify', 'diagnose', 'replay'):
            return (f'the file is damaged; `tissue-force {command} --recover` keeps every '
                    'intact message')
        return 'the file is damaged; `tissue-force info --recover` shows what is intact'
    return None


def _message(exc):
    """Return the one-line text of an exception a user should read."""
    if isinstance(exc, OSError) and exc.strerror:
        where = exc.filename if exc.filename is not None else ''
        return f'{where}: {exc.strerror}' if where else exc.strerror
    return str(exc).strip() or type(exc).__name__


def report_error(command, exc, debug=False, stream=None, prog=None):
    """
    Print ``exc`` as ``tissue-force <command>: error: ...`` (plus a hint); return the exit code.

    Expected errors (:class:`~.safe_io.CliError`, ``ValueError``, ``OSError``) give their
    message; anything else is reported as an internal error in one line. The Python traceback
    is printed only when ``debug`` is true. ``prog`` replaces ``tissue-force <command>`` (a
    ROS executable of its own, e.g. ``replay``).
    """
    import traceback
    from .safe_io import CliError
    stream = stream or sys.stderr
    prog = prog or (f'tissue-force {command}' if command else 'tissue-force')
    if debug:
        traceback.print_exception(type(exc), exc, exc.__traceback__, file=stream)
    code = 1
    if isinstance(exc, CliError):
        code = exc.code
        text = str(exc)
    elif isinstance(exc, (ValueError, OSError)):
        text = _message(exc)
    else:
        text = (f'internal error ({type(exc).__name__}: {_message(exc)})')
    print(f'{prog}: error: {text}', file=stream)
    hint = _hint_for(command, exc)
    if hint is None and not isinstance(exc, (CliError, ValueError, OSError)):
        hint = ('this is a bug, not your input: run again with --debug for the full trace '
                'and report it')
    if hint:
        print(f'{prog}: hint: {hint}', file=stream)
    return code


@contextmanager
def _warnings_as_lines(command, debug):
    """
    Show Python warnings as one line each (``tissue-force <cmd>: warning: ...``).

    Numerical ``RuntimeWarning`` s of numpy and scipy (an overflow or an invalid value inside a
    fit) say nothing a user can act on: they are shown only with ``--debug``.
    """
    import warnings

    def show(message, category, filename, lineno, file=None, line=None):
        where = f' ({filename}:{lineno})' if debug else ''
        print(f'tissue-force {command}: warning: {message}{where}', file=sys.stderr)

    with warnings.catch_warnings():
        warnings.showwarning = show
        if not debug:
            warnings.simplefilter('ignore', RuntimeWarning)
        yield


def main(argv=None) -> int:
    """
    Run ``tissue-force`` with ``argv`` (default: ``sys.argv[1:]``) and return the exit code.

    No subcommand ends in a Python traceback: every error is printed in one line with the
    command and a hint, and the exit code is 1 (error) or 2 (usage); ``--debug`` adds the trace.
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:          # --help (0) or a usage error (2), already printed
        return int(exc.code or 0) if isinstance(exc.code, int) or exc.code is None else 2
    if not getattr(args, '_run', None):
        parser.print_help()
        return 2
    debug = bool(getattr(args, 'debug', False))
    args._argv = ['tissue-force', *(sys.argv[1:] if argv is None else argv)]   # as run
    try:
        with _warnings_as_lines(args.command, debug):
            return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print(f'tissue-force {args.command}: interrupted', file=sys.stderr)
        return 130
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except BaseException as exc:       # noqa: B902 - the one place that turns errors into text
        return report_error(args.command, exc, debug)


if __name__ == '__main__':
    sys.exit(main())
