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
How one diagnosis runs its independent pieces: in this process, or as tasks on Dask workers.

A *mapper* is a callable ``mapper(fn, items)`` returning an iterable of ``fn(item)`` **in the
order of** ``items``, whatever order they finish in: the engine consumes the results as its
serial loop did, so the conclusions do not depend on scheduling. The default, :data:`serial`,
is the builtin ``map`` (lazy: each piece runs when the loop reaches it, exactly as the loop
ran before the mapper, so the one-process diagnosis is unchanged to the last bit).
:class:`DaskMapper` submits every item at once to a ``distributed.Client`` and yields the
results in order as they arrive.

The pieces mapped (docs/batch.md, "One diagnosis over a cluster"): the screening of each
candidate effect and the joint fit of each screened one (:mod:`.engine`), the fits of the
resampled clean sets (:mod:`.calibration`), the held-out folds (the backends' ``heldout``).
``fn`` and the items must pickle: module-level functions bound with ``functools.partial`` to
the backend (stateless), the insertions, fits and candidates (plain data, no pool or kernel
held); the progress callback never goes to a task.

The diagnosis's mapper is a context variable (:func:`using`, :func:`current`), as the failure
list is (:mod:`.failures`): the engine's loops take it from there, and a task on a worker sees
the default, so nothing is mapped twice.
"""

from __future__ import annotations

import builtins
import contextlib
import contextvars
import time
from typing import Any, Callable, Iterable, Iterator, Optional

#: the one-process mapper: the builtin ``map``
serial = builtins.map
_MAPPER = contextvars.ContextVar('diagnosis_mapper', default=serial)


def current() -> Callable:
    """
    Return the mapper of the diagnosis running (:data:`serial` outside one, on a worker).

    Returns
    -------
    callable
        ``mapper(fn, items)``: an iterable of ``fn(item)`` in the order of ``items``.

    """
    return _MAPPER.get()


@contextlib.contextmanager
def using(mapper: Optional[Callable]) -> Iterator[None]:
    """
    Map the pieces of a diagnosis run in the ``with`` block with ``mapper`` (None: serial).

    Parameters
    ----------
    mapper : callable or None
        ``mapper(fn, items)``, an iterable of ``fn(item)`` in the order of ``items``; None
        (or anything false) is :data:`serial`.

    Yields
    ------
    None
        Nothing: the block runs with the mapper set, the one before is restored after it.

    """
    token = _MAPPER.set(mapper or serial)
    try:
        yield
    finally:
        _MAPPER.reset(token)


def fold_kwargs():
    """
    Return the keyword arguments that map a backend's folds: ``{'mapper': ...}`` with a cluster.

    The folds run as tasks with a cluster; without one nothing is passed, so a backend whose
    fold methods take no ``mapper`` still diagnoses in one process.
    """
    mapper = current()
    return {} if mapper is serial else {'mapper': mapper}


def _run(fn, item):
    """
    Run one task on a worker.

    ``fn(item)`` with one BLAS thread, as the diagnosis runs (``fn`` arrives scattered: a future of
    it in the task's arguments).

    Return ``(raised, value or exception, failures recorded, seconds, CPU seconds)``: an
    exception is returned, not raised, so that the client raises it at the item's place in the
    order (and Dask retries nothing); the failures the piece recorded are replayed on the
    client.
    """
    from ..identify import blas
    from .failures import collected
    t0, c0 = time.perf_counter(), time.process_time()
    with blas.limit(1), collected() as failures:
        try:
            value, raised = fn(item), False
        except Exception as exc:   # noqa: B902 - raised on the client, at the item's place
            value, raised = exc, True
    return raised, value, failures, time.perf_counter() - t0, time.process_time() - c0


class DaskMapper:
    """
    A mapper on a ``distributed.Client``: one task per item, the results in the items' order.

    ``fn`` (with what it is bound to: the insertions, the current fit) is scattered once per
    call and every task refers to it. One item runs here (a round trip would only add to it).
    A task's exception is raised when the loop reaches its item, as the builtin ``map`` would;
    the failures a task recorded (:func:`.failures.record_failure`) are added to the
    diagnosis's list at that point too.

    Parameters
    ----------
    client : distributed.Client
        The cluster's client the tasks are submitted to.

    Attributes
    ----------
    client : distributed.Client
        As given.
    tasks : int
        Tasks submitted.
    task_s, task_cpu_s : list of float
        The seconds and CPU seconds (its worker process's) each task took, s, in the order
        read (for the benchmark and the tests).

    """

    def __init__(self, client: Any) -> None:
        self.client = client
        #: tasks submitted; the seconds and CPU seconds (its worker process's) each took, in
        #: the order read (for the benchmark and the tests)
        self.tasks = 0
        self.task_s = []
        self.task_cpu_s = []

    def __call__(self, fn: Callable[[Any], Any], items: Iterable) -> Iterator:
        """
        Map ``fn`` over ``items`` on the cluster; yield the results in the items' order.

        Fewer than two items run here, with the builtin ``map``; otherwise ``fn`` is scattered
        once and each item is one task.

        Parameters
        ----------
        fn : callable
            A function of one item; it and the items must pickle.
        items : iterable
            The items.

        Returns
        -------
        iterator
            ``fn(item)`` of each item, in their order; a task's exception is raised when its
            item is reached.

        """
        items = list(items)
        if len(items) < 2:
            return map(fn, items)
        shared = self.client.scatter(fn, hash=False)
        futures = self.client.map(_run, [shared] * len(items), items, pure=False)
        self.tasks += len(items)
        return self._in_order(futures)

    def _in_order(self, futures):
        from .failures import replay
        for fut in futures:
            raised, value, failures, seconds, cpu = fut.result()
            self.task_s.append(seconds)
            self.task_cpu_s.append(cpu)
            replay(failures)
            if raised:
                raise value
            yield value

    def __repr__(self):
        return f'DaskMapper({self.client!r})'


__all__ = ['current', 'DaskMapper', 'serial', 'using']
