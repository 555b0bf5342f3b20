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
One step of one group (``identify`` or ``diagnose``), as a Dask task runs it on a worker.

The step is the command itself: :func:`run_step` calls ``tissue-force identify`` or
``tissue-force diagnose`` in the worker process (:func:`tissue_force_ros.cli.main.main`, the same
checks, fits, quality gates, atomic writes and one-line errors as on the command line) with the
group's bags and its output folder, captures what the command prints into ``<step>.log``, and
writes ``<step>.result.json`` last. A step whose result file says ``ok`` for the same command
and the same bags (path, size, modification time) is complete: ``--resume`` skips it.
"""

from contextlib import contextmanager
import glob
import io
import json
import os
import shutil
import sys
import threading
import time

#: the steps a batch can run, in the order they are listed in a group's results
STEPS = ('identify', 'diagnose')
#: main output file of each step, in the group folder
OUTPUT = {'identify': 'params.yaml', 'diagnose': 'diagnosis.json'}
#: report folder of each step (``--report``)
REPORT = {'identify': 'identify_report', 'diagnose': 'diagnosis_report'}
#: schema name of the result files
RESULT_SCHEMA = 'tissue_force.batch_step/1'


def group_dir(out: str, name: str) -> str:
    """Return the output folder of group ``name`` under the batch folder ``out``."""
    return os.path.join(os.path.abspath(out), 'groups', name)


def result_path(out: str, name: str, step: str) -> str:
    """Return the path of the result file of ``step`` of group ``name``."""
    return os.path.join(group_dir(out, name), f'{step}.result.json')


def step_argv(step: str, bags, gdir: str, options: dict) -> list:
    """
    Return the ``tissue-force`` arguments that run ``step`` on ``bags`` into folder ``gdir``.

    ``options`` keys (all optional): ``model``, ``recover``, ``report``, ``prior`` (identify),
    ``candidates``, ``max_effects``, ``calibration_sets``, ``no_heldout``, ``effects_modules``
    (diagnose).
    """
    if step not in STEPS:
        raise ValueError(f'step {step!r}: one of {", ".join(STEPS)}')
    out = os.path.join(gdir, OUTPUT[step])
    argv = [step, *map(str, bags), '--model', options.get('model', 'three_phase')]
    argv += ['--out', out, '--quiet'] if step == 'identify' else ['--json', out]
    if options.get('recover'):
        argv.append('--recover')
    if options.get('report'):
        argv += ['--report', os.path.join(gdir, REPORT[step])]
    if step == 'identify':
        if options.get('prior'):
            argv += ['--prior', str(options['prior'])]
        return argv
    for key, flag in (('candidates', '--candidates'), ('max_effects', '--max-effects'),
                      ('calibration_sets', '--calibration-sets')):
        if options.get(key) is not None:
            argv += [flag, str(options[key])]
    if options.get('no_heldout'):
        argv.append('--no-heldout')
    for module in options.get('effects_modules') or ():
        argv += ['--effects-module', str(module)]
    return argv


def fingerprint(argv, bags) -> dict:
    """Return what makes a step's result current: the command and each bag's size and mtime."""
    from ..bag.reader import bag_files
    files = []
    for bag in bags:
        for part in bag_files(bag):
            st = os.stat(part)
            files.append([os.fspath(part), int(st.st_size), int(st.st_mtime_ns)])
    return {'argv': list(argv), 'files': files}


def load_result(out: str, name: str, step: str):
    """Return the result dict of a step from its file, or ``None`` (missing or unreadable)."""
    try:
        with open(result_path(out, name, step), encoding='utf-8') as fh:
            doc = json.load(fh)
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) and doc.get('schema') == RESULT_SCHEMA else None


def is_complete(out: str, name: str, step: str, bags, options: dict):
    """Return the stored result when ``step`` of the group is complete and current, else None."""
    doc = load_result(out, name, step)
    if not doc or doc.get('status') != 'ok':
        return None
    gdir = group_dir(out, name)
    try:
        current = fingerprint(step_argv(step, bags, gdir, options), bags)
    except (OSError, ValueError):
        return None
    if doc.get('fingerprint') != current:
        return None
    if not os.path.isfile(os.path.join(gdir, OUTPUT[step])):
        return None
    return doc


# -- capture of what a command prints, per thread ----------------------------------------------

_local = threading.local()


class _ThreadStream(io.TextIOBase):
    """``sys.stdout``/``sys.stderr`` stand-in that writes to the calling thread's capture."""

    def __init__(self, fallback, which):
        super().__init__()
        self._fallback = fallback
        self._which = which

    def _target(self):
        return getattr(_local, self._which, None) or self._fallback

    def write(self, text):
        return self._target().write(text)

    def flush(self):
        self._target().flush()

    def isatty(self):
        return False


@contextmanager
def _captured():
    """Capture this thread's ``sys.stdout`` and ``sys.stderr`` into two StringIO."""
    for which in ('stdout', 'stderr'):
        if not isinstance(getattr(sys, which), _ThreadStream):
            setattr(sys, which, _ThreadStream(getattr(sys, which), which))
    out, err = io.StringIO(), io.StringIO()
    _local.stdout, _local.stderr = out, err
    try:
        yield out, err
    finally:
        _local.stdout = _local.stderr = None


# -- the task ------------------------------------------------------------------------------------

def _clear_step(gdir: str, step: str) -> None:
    """Remove a step's previous outputs and the temporary files a killed attempt left."""
    names = [f'{step}.result.json', f'{step}.log', OUTPUT[step], REPORT[step]]
    for name in names:
        path = os.path.join(gdir, name)
        for leftover in [path] + glob.glob(os.path.join(gdir, '.' + glob.escape(name) + '.*')):
            if os.path.isdir(leftover):
                shutil.rmtree(leftover, ignore_errors=True)
            elif os.path.lexists(leftover):
                os.unlink(leftover)


def _reason(step: str, err_text: str, code: int) -> str:
    """Return the command's error line (and hint) from its stderr, or the exit code."""
    lines = [ln.strip() for ln in err_text.splitlines()]
    tag = f'tissue-force {step}: '
    picked = [ln[len(tag):] for ln in lines if ln.startswith(tag + 'error:')
              or ln.startswith(tag + 'hint:')]
    if picked:
        return ' '.join(picked)
    if code == 130:
        return 'interrupted'
    return f'exit code {code}'


def _worker_address():
    try:
        from distributed import get_worker
        return get_worker().address
    except (ImportError, ValueError):
        return None


def run_step(name: str, bags, step: str, out: str, options: dict) -> dict:
    """
    Run ``step`` (identify or diagnose) of group ``name`` on ``bags``; return its result dict.

    The command's failure (bad input, a quality gate) is a result with ``status: failed`` and
    the command's own error line as ``reason``; it is not raised. Keys: ``group``, ``step``,
    ``status``, ``reason``, ``exit_code``, ``argv``, ``bags``, ``fingerprint``, ``wall_s`` and
    ``cpu_s`` (s, of this process while the step ran), ``started``/``ended`` (s since the
    epoch), ``task_started``/``task_s`` (the whole task, result files included), ``worker``,
    ``pid``, ``outputs`` and ``result`` (:mod:`.results`).
    """
    from ..atomic import atomic_write
    from ..cli.main import main as cli_main
    from .results import step_summary
    entered = time.time()
    gdir = group_dir(out, name)
    os.makedirs(gdir, exist_ok=True)
    _clear_step(gdir, step)
    argv = step_argv(step, bags, gdir, options)
    try:
        fp = fingerprint(argv, bags)
    except (OSError, ValueError) as exc:   # the command names the bad bag itself
        fp = {'argv': list(argv), 'files': None, 'error': str(exc)}
    started, c0 = time.time(), time.process_time()
    with _captured() as (cout, cerr):
        try:
            code = int(cli_main(argv))
        except BaseException as exc:     # noqa: B902 - main() catches all but a bug of ours
            code = 1
            print(f'tissue-force {step}: error: batch task: {type(exc).__name__}: {exc}',
                  file=cerr)
    ended, cpu = time.time(), time.process_time() - c0
    out_file = os.path.join(gdir, OUTPUT[step])
    ok = code == 0 and os.path.isfile(out_file)
    with atomic_write(os.path.join(gdir, f'{step}.log')) as fh:
        fh.write('$ tissue-force ' + ' '.join(argv) + '\n' + cout.getvalue()
                 + ('\n--- stderr ---\n' + cerr.getvalue() if cerr.getvalue() else ''))
    doc = {'schema': RESULT_SCHEMA, 'group': name, 'step': step,
           'status': 'ok' if ok else 'failed',
           'reason': None if ok else _reason(step, cerr.getvalue(), code),
           'exit_code': code, 'argv': ['tissue-force', *argv], 'bags': list(map(str, bags)),
           'fingerprint': fp, 'wall_s': ended - started, 'cpu_s': cpu,
           'started': started, 'ended': ended, 'worker': _worker_address(), 'pid': os.getpid(),
           'outputs': {'main': OUTPUT[step], 'log': f'{step}.log'}, 'result': None}
    if ok:
        try:
            doc['result'] = step_summary(step, out_file)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            doc.update(status='failed', reason=f'{OUTPUT[step]} unreadable: {exc}')
    doc['task_started'] = entered
    doc['task_s'] = time.time() - entered     # the whole task: the step, log and result files
    with atomic_write(result_path(out, name, step)) as fh:
        json.dump(doc, fh, indent=1, allow_nan=False, default=float)
    return doc


__all__ = ['fingerprint', 'group_dir', 'is_complete', 'load_result', 'OUTPUT', 'REPORT',
           'result_path', 'run_step', 'step_argv', 'STEPS']
