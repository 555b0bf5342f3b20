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
Checks every subcommand makes before any work.

Outputs never overwrite inputs, output folders exist and are writable, names given on the command
line are known.

:class:`CliError` is the error the top-level handler of ``tissue-force`` prints in one line
(``tissue-force <cmd>: error: ...``) with a hint on the next; its ``code`` is the exit status
(1: bad input or a result refused, 2: a usage error).
"""

import difflib
import os


class CliError(Exception):
    """A user-facing error: one line of message, an optional hint, an exit code (1 or 2)."""

    def __init__(self, message: str, hint: str = None, code: int = 1):
        super().__init__(message)
        self.hint = hint
        self.code = int(code)


def suggest(word: str, choices) -> str:
    """Return ``" (did you mean 'x'?)"`` for the nearest of ``choices``, or ``''``."""
    near = difflib.get_close_matches(str(word), [str(c) for c in choices], n=1, cutoff=0.6)
    return f' (did you mean {near[0]!r}?)' if near else ''


def check_names(given, valid, what: str, option: str) -> list:
    """
    Return ``given`` names stripped; raise :class:`CliError` (code 2) on an unknown one.

    The message lists every valid name and the nearest one.
    """
    out = []
    valid = list(valid)
    for name in given:
        name = str(name).strip()
        if not name:
            continue
        if name not in valid:
            raise CliError(f'{option}: unknown {what} {name!r}{suggest(name, valid)}',
                           hint=f'valid {what}s: {", ".join(valid)}', code=2)
        out.append(name)
    return out


def _real(path) -> str:
    return os.path.realpath(os.path.abspath(os.fspath(path)))


def same_file(a, b) -> bool:
    """Tell whether paths ``a`` and ``b`` name one file (symlinks and hard links resolved)."""
    if _real(a) == _real(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def _inside(path, folder) -> bool:
    real, top = _real(path), _real(folder)
    return os.path.isdir(top) and os.path.commonpath([real, top]) == top


def refuse_input_overwrite(inputs, outputs) -> None:
    """
    Raise :class:`CliError` (code 2) when an output would replace or land inside an input.

    :param inputs: paths read by the command (files or rosbag2 folders; names that are not
        files, e.g. presets, are skipped)
    :param outputs: ``(option, path)`` pairs of what the command writes (``path`` ``None``:
        not written)
    """
    inputs = [os.fspath(p) for p in inputs if p is not None]
    outputs = [(opt, os.fspath(p)) for opt, p in outputs if p is not None]
    for opt, out in outputs:
        for inp in inputs:
            if not os.path.exists(inp):
                continue
            if same_file(out, inp):
                raise CliError(f'{opt} {out} is also an input ({inp}): refusing to overwrite '
                               'an input', hint='write the output to another path', code=2)
            if os.path.isdir(inp) and _inside(out, inp):
                raise CliError(f'{opt} {out} lies inside the input folder {inp}: refusing to '
                               'write into an input', hint='write the output elsewhere', code=2)
            if os.path.isdir(out) and _inside(inp, out):
                raise CliError(f'{opt} {out} holds the input {inp}: refusing to write over '
                               'an input', hint='write the output elsewhere', code=2)
    for i, (opt_a, a) in enumerate(outputs):
        for opt_b, b in outputs[i + 1:]:
            if same_file(a, b):
                raise CliError(f'{opt_a} and {opt_b} name the same path {a}',
                               hint='give each output its own path', code=2)


def check_output_file(path, option: str) -> None:
    """
    Raise :class:`CliError` unless ``path`` can be written.

    Its folder exists and is writable, and it is not a folder. An existing file is replaced
    (atomically) only after the check.
    """
    path = os.fspath(path)
    if not path:
        raise CliError(f'{option}: empty path', code=2)
    if os.path.isdir(path):
        raise CliError(f'{option} {path} is a folder, not a file',
                       hint='give a file name', code=2)
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise CliError(f'{option} {path}: the folder {folder} does not exist',
                       hint=f'create it first (mkdir -p {folder})')
    if not os.access(folder, os.W_OK | os.X_OK):
        raise CliError(f'{option} {path}: the folder {folder} is not writable',
                       hint='choose a folder you may write to')
    if os.path.exists(path) and not os.access(path, os.W_OK):
        raise CliError(f'{option} {path}: the file exists and is read-only',
                       hint='remove it or choose another name')


def check_output_folder(path, option: str) -> None:
    """
    Raise :class:`CliError` unless folder ``path`` exists and is writable, or can be created.

    It can be created when its nearest existing ancestor is a writable folder.
    """
    path = os.path.abspath(os.fspath(path))
    if os.path.exists(path):
        if not os.path.isdir(path):
            raise CliError(f'{option} {path} exists and is not a folder',
                           hint='give a folder name', code=2)
        if not os.access(path, os.W_OK | os.X_OK):
            raise CliError(f'{option} {path}: the folder is not writable',
                           hint='choose a folder you may write to')
        return
    up = os.path.dirname(path)
    while up and not os.path.exists(up):
        nxt = os.path.dirname(up)
        if nxt == up:
            break
        up = nxt
    if not os.path.isdir(up):
        raise CliError(f'{option} {path}: {up} is not a folder', code=2)
    if not os.access(up, os.W_OK | os.X_OK):
        raise CliError(f'{option} {path}: cannot create it, {up} is not writable',
                       hint='choose a folder you may write to')


def check_input_files(paths, what: str = 'input') -> None:
    """Raise :class:`CliError` when an input path does not exist or cannot be read."""
    for p in paths:
        p = os.fspath(p)
        if not os.path.exists(p):
            raise CliError(f'{p}: no such file or folder', hint=f'check the {what} path')
        if not os.access(p, os.R_OK):
            raise CliError(f'{p}: not readable', hint='check its permissions')


__all__ = ['CliError', 'check_input_files', 'check_names', 'check_output_file',
           'check_output_folder', 'refuse_input_overwrite', 'same_file', 'suggest']
