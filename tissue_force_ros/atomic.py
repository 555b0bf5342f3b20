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
Atomic file output.

Nothing is ever left half written, and an existing file is replaced only by a complete new one.

Every writer of the package that produces a user-visible file (parameter YAML, diagnosis JSON,
MCAP bags, report folders) writes into a temporary file *in the target folder* (so that the
final :func:`os.replace` is a rename on one file system, atomic on POSIX) and renames it into
place only when the content is complete. On an exception the temporary file is removed and the
target, if it existed, is untouched.
"""

from contextlib import contextmanager
import os
import shutil
import tempfile


def _new_file_mode() -> int:
    """Return the permission bits a plain ``open(path, 'w')`` would give (0o666 minus umask)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def temp_path_for(path: str, suffix: str = '.part') -> str:
    """
    Create an empty temporary file beside ``path`` (hidden name) and return its path.

    :raises OSError: when the folder does not exist or is not writable
    """
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix='.' + os.path.basename(path) + '.', suffix=suffix,
                               dir=folder)
    os.close(fd)
    return tmp


def commit(tmp: str, path: str) -> None:
    """Give ``tmp`` the mode of a new file (or of the one it replaces); rename it to ``path``."""
    try:
        mode = os.stat(path).st_mode & 0o7777
    except OSError:
        mode = _new_file_mode()
    os.chmod(tmp, mode)
    os.replace(tmp, path)


def discard(tmp: str) -> None:
    """Remove a temporary file (no error when it is gone already)."""
    try:
        os.unlink(tmp)
    except OSError:
        pass


@contextmanager
def atomic_write(path, mode: str = 'w', encoding: str = 'utf-8'):
    """
    Open a temporary file beside ``path`` for writing; rename it to ``path`` on success.

    ``mode`` is ``'w'`` (text, ``encoding``) or ``'wb'``. On an exception inside the block
    the temporary file is removed and ``path`` keeps its old content.
    """
    path = os.fspath(path)
    tmp = temp_path_for(path, '.tmp')
    try:
        kwargs = {} if 'b' in mode else {'encoding': encoding}
        with open(tmp, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        commit(tmp, path)
    except BaseException:
        discard(tmp)
        raise


@contextmanager
def atomic_folder(path):
    """
    Yield a temporary folder beside ``path``; move its files into ``path`` on success.

    The folder ``path`` is created when missing; each file is renamed into place (an existing
    file of the same name is replaced, other files in ``path`` are kept). On an exception the
    temporary folder is removed and ``path`` is untouched.
    """
    path = os.path.abspath(os.fspath(path))
    parent = os.path.dirname(path)
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix='.' + os.path.basename(path) + '.', suffix='.tmp', dir=parent)
    try:
        yield tmp
        os.makedirs(path, exist_ok=True)
        for root, _, files in os.walk(tmp):
            rel = os.path.relpath(root, tmp)
            dest = os.path.normpath(os.path.join(path, rel))
            os.makedirs(dest, exist_ok=True)
            for name in files:
                src = os.path.join(root, name)
                os.chmod(src, _new_file_mode())
                os.replace(src, os.path.join(dest, name))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


__all__ = ['atomic_folder', 'atomic_write', 'commit', 'discard', 'temp_path_for']
