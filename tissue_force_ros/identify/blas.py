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
Limit the OpenBLAS thread pools of numpy and scipy for the duration of a fit.

The joint refinement's trust-region solver (``least_squares(..., tr_solver='lsmr')``) takes
norms of vectors longer than 10 000 elements, which OpenBLAS splits over its threads; on a
loaded 2-core machine each such call waits milliseconds for the second thread, which makes
BLAS threading cost 3 to 6 times the fit's wall time (docs/identify.md). A threaded dot product
also sums in another order than a serial one, and the refinement (which ends at ``max_nfev``)
is sensitive to that: changing the thread count changes the fitted values, not only the time.
That is why :func:`limit` is opt-in (``blas_threads=`` of the fits).

No dependency: the pools are set through the ``*_set_num_threads`` symbols of the OpenBLAS
libraries mapped into this process (the wheels' ``scipy_openblas`` builds, or a system
``libopenblas``). The setting is process-wide (OpenBLAS keeps one pool per library, and its
``*_local`` setter is global too in pthread builds), so other threads of the process run
their BLAS calls with the same limit while a fit holds it.
"""

from __future__ import annotations

import contextlib
import ctypes
import threading
from typing import Iterator

_SETTERS = ('scipy_openblas_set_num_threads64_', 'scipy_openblas_set_num_threads',
            'openblas_set_num_threads64_', 'openblas_set_num_threads')
_GETTERS = ('scipy_openblas_get_num_threads64_', 'scipy_openblas_get_num_threads',
            'openblas_get_num_threads64_', 'openblas_get_num_threads')
_lock = threading.Lock()
_depth = [0, None]   # nesting depth, saved thread counts


def _libraries():
    """Return ``[(get, set)]`` of the OpenBLAS libraries loaded in this process."""
    import numpy  # noqa: F401 - make sure numpy's (and scipy's) BLAS is loaded
    paths = set()
    try:
        with open('/proc/self/maps') as fh:
            for line in fh:
                parts = line.split()
                if len(parts) >= 6 and 'openblas' in parts[-1].lower():
                    paths.add(parts[-1])
    except OSError:          # not Linux: nothing to limit
        return []
    out = []
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        get = next((getattr(lib, s) for s in _GETTERS if hasattr(lib, s)), None)
        put = next((getattr(lib, s) for s in _SETTERS if hasattr(lib, s)), None)
        if get is not None and put is not None:
            get.restype = ctypes.c_int
            put.argtypes = [ctypes.c_int]
            put.restype = None
            out.append((get, put))
    return out


def threads() -> list[int]:
    """
    Return the current thread count of each OpenBLAS library loaded.

    Returns
    -------
    list of int
        One thread count per OpenBLAS library mapped into this process (empty when none is,
        or off Linux).

    """
    return [int(get()) for get, _ in _libraries()]


@contextlib.contextmanager
def limit(n: int | None) -> Iterator[None]:
    """
    Run the block with every OpenBLAS pool limited to ``n`` threads (None: leave them alone).

    Nested and concurrent uses share one limit (the first one sets it, the last one restores
    the saved counts).

    Parameters
    ----------
    n : int or None
        Threads per OpenBLAS pool while the block runs (at least 1); None leaves the pools as
        they are.

    Yields
    ------
    None
        Once, while the limit holds (a context manager: ``with limit(1): ...``).

    """
    if n is None:
        yield
        return
    libs = _libraries()
    with _lock:
        if _depth[0] == 0:
            _depth[1] = [int(get()) for get, _ in libs]
            for _, put in libs:
                put(max(1, int(n)))
        _depth[0] += 1
    try:
        yield
    finally:
        with _lock:
            _depth[0] -= 1
            if _depth[0] == 0:
                for (_, put), saved in zip(libs, _depth[1]):
                    put(saved)
