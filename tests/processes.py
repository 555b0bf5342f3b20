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
Run slow test cases side by side in worker processes (the suite's time budget, README).

The concealed-effect proofs diagnose one recording per case; each diagnosis is single-threaded
work, so two cases at a time on two cores halve the file's wall time. Test modules call
:func:`run_selected` from a module-scoped fixture and read their case's :func:`outcome`.
"""

from concurrent.futures import ProcessPoolExecutor
import multiprocessing
import os

import pytest


#: Variables that hold numpy's BLAS to one thread in a worker process (two workers on two cores
#: run twice as fast as one worker with two BLAS threads: the diagnosis' linear algebra is small).
ONE_THREAD = {'OPENBLAS_NUM_THREADS': '1', 'OMP_NUM_THREADS': '1', 'MKL_NUM_THREADS': '1'}


def default_workers():
    """
    Return the worker processes of :func:`run_in_processes`.

    ``min(2, cpu count)``, or one under pytest-xdist (``make test``'s workers already share the
    cores: two cases each on two workers would run four diagnoses on two cores).
    """
    if os.environ.get('PYTEST_XDIST_WORKER'):
        return 1
    return max(1, min(2, os.cpu_count() or 1))


def run_in_processes(func, jobs, workers=None):
    """
    Run ``func(*job)`` for every job in fresh processes; return ``{job: result or exception}``.

    Jobs run in spawned processes (nothing of this process' ROS graph or BLAS pool is forked)
    with one BLAS thread each, on :func:`default_workers` workers unless ``workers`` is given.
    ``func`` must be a module-level function. An exception in one job is returned for that job,
    so each test fails on its own case only.
    """
    workers = workers or default_workers()
    with pytest.MonkeyPatch.context() as mp:
        for key, value in ONE_THREAD.items():
            mp.setenv(key, value)
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context('spawn')) as pool:
            futures = {job: pool.submit(func, *job) for job in jobs}
            results = {}
            for job, future in futures.items():
                try:
                    results[job] = future.result()
                except Exception as exc:   # noqa: BLE001 - handed to the test of that job
                    results[job] = exc
    return results


def run_selected(request, folder, func, test_name, param='name', first=()):
    """
    Run ``func(value, folder)`` for the parameter values of a test this session will run.

    Every ``param`` value of the parametrized ``test_name`` (or any of a tuple of names) this
    session will run, in processes (:func:`run_in_processes`); return ``{value: result or
    exception}``. The values in ``first`` (the slowest, in order) start first, so that two
    workers end together rather than one waiting on a long last job.
    """
    names = (test_name,) if isinstance(test_name, str) else tuple(test_name)
    values = [item.callspec.params[param] for item in request.session.items
              if getattr(item, 'originalname', None) in names
              and item.path == request.path and param in item.callspec.params
              and not _not_run(item)]
    rank = {value: k for k, value in enumerate(first)}
    values.sort(key=lambda value: rank.get(value, len(rank)))    # stable: the rest in order
    results = run_in_processes(func, [(value, folder) for value in values])
    return {job[0]: result for job, result in results.items()}


def _not_run(item):
    """
    Return True for an item marked ``xfail(run=False)``.

    pytest will not run it, so neither do we.
    """
    mark = item.get_closest_marker('xfail')
    return mark is not None and mark.kwargs.get('run', True) is False


def outcome(results, key):
    """Return the result for ``key`` of :func:`run_selected`; raise its exception here."""
    if isinstance(results[key], Exception):
        raise results[key]
    return results[key]
