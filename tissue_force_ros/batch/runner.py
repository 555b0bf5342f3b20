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
Running a batch on Dask.

An embedded ``LocalCluster`` of worker processes, or a running scheduler; one task per group and
step, retried on failure and resubmitted by Dask when its worker dies; results collected as they
complete.
"""

from contextlib import contextmanager, redirect_stdout
import importlib.util
import os
import sys
import time

from .tasks import is_complete, run_step

#: the Dask setting of the environment a LocalCluster's worker processes are spawned with
WORKER_ENVIRON = 'distributed.nanny.pre-spawn-environ'
#: default number of times Dask reruns a task that raised (``Client.submit(retries=)``)
DEFAULT_RETRIES = 2


def default_workers() -> int:
    """Return the worker count of an embedded cluster: one process per CPU this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


@contextmanager
def dask_client(scheduler: str = None, workers: int = None, quiet: bool = False):
    """
    Yield a ``distributed.Client`` of a running scheduler or of a new ``LocalCluster``.

    The client is of the scheduler at ``scheduler`` (address, e.g. ``tcp://host:8786``), or of a
    new ``LocalCluster`` of ``workers`` processes with one thread each (closed on exit). The
    dashboard address is printed on stderr when there is one.
    """
    import logging
    import dask
    from distributed import Client, LocalCluster
    cluster = None
    if scheduler:
        try:
            client = Client(scheduler, timeout='20s')
        except (OSError, ValueError, TimeoutError) as exc:
            err = OSError(f'cannot reach the Dask scheduler {scheduler}: {exc}')
            err.hint = ('start one (dask scheduler; dask worker ADDRESS --nthreads 1) or leave '
                        'out --scheduler for a LocalCluster')
            raise err from None
    else:
        # a free port: several clusters may run on one host; without Dask's
        # MALLOC_TRIM_THRESHOLD_=65536 for the workers (memory handed back to the system at
        # every free: the fits' many small arrays took 1.5 to 2 times the CPU of one process)
        with dask.config.set({f'{WORKER_ENVIRON}.MALLOC_TRIM_THRESHOLD_': None}):
            cluster = LocalCluster(n_workers=workers or default_workers(), threads_per_worker=1,
                                   processes=True, dashboard_address=':0',
                                   silence_logs=logging.ERROR)
        client = Client(cluster)
    try:
        if not quiet:
            info = client.scheduler_info()
            n = len(info.get('workers', {}))
            where = scheduler or f'LocalCluster, {n} worker process(es)'
            print(f'dask: {where} ({client.scheduler.address})', file=sys.stderr)
            if 'dashboard' in (info.get('services') or {}):
                note = '' if importlib.util.find_spec('bokeh') else ' (pages need bokeh)'
                print(f'dask dashboard: {client.dashboard_link}{note}', file=sys.stderr)
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _failed(name, step, bags, reason) -> dict:
    return {'group': name, 'step': step, 'status': 'failed', 'reason': reason, 'bags': bags,
            'wall_s': None, 'cpu_s': None, 'result': None}


def run_groups(client, groups, steps, out: str, options: dict, resume: bool = False,
               retries: int = DEFAULT_RETRIES, progress: str = 'lines') -> dict:
    """
    Run ``steps`` of every group on ``client``; return ``{group: {step: result}}``.

    A group with a ``problem`` gets a failed result per step and no task. With ``resume`` a
    step complete from an earlier run (:func:`~.tasks.is_complete`) is not rerun (its result
    is marked ``resumed``). A task that raises is retried ``retries`` times; one whose worker
    dies is resubmitted by the scheduler (``distributed.scheduler.allowed-failures``). A step
    that still fails is a failed result with the reason; the others go on.

    :param progress: ``'bar'`` (Dask's text progress bar on stderr), ``'lines'`` (one line per
        finished task on stderr) or ``'none'``
    """
    from distributed import as_completed
    results = {g.name: {} for g in groups}
    futures, submitted = {}, {}
    for g in groups:
        for step in steps:
            if g.problem:
                results[g.name][step] = _failed(g.name, step, g.bags, g.problem)
                continue
            done = is_complete(out, g.name, step, g.bags, options) if resume else None
            if done is not None:
                done['resumed'] = True
                results[g.name][step] = done
                continue
            # the longer diagnosis first, so that short steps fill the end of the batch
            fut = client.submit(run_step, g.name, list(g.bags), step, out, options,
                                key=f'{step}-{g.name}-{time.time_ns()}', pure=False,
                                retries=retries, priority=1 if step == 'diagnose' else 0)
            futures[fut] = (g, step)
            submitted[fut.key] = time.time()
    if futures and progress == 'bar':
        from distributed import progress as dask_progress
        with redirect_stdout(sys.stderr):
            dask_progress(list(futures))
        print(file=sys.stderr)
    for k, fut in enumerate(as_completed(list(futures)), 1):
        g, step = futures[fut]
        try:
            doc = fut.result()
        except Exception as exc:        # noqa: B902 - KilledWorker, a bug: the group failed
            doc = _failed(g.name, step, g.bags, f'task failed: {type(exc).__name__}: {exc}')
        doc['client_wall_s'] = time.time() - submitted[fut.key]
        results[g.name][step] = doc
        if progress == 'lines':
            reason = str(doc['reason'])
            what = 'ok' if doc['status'] == 'ok' else 'FAILED: ' + (
                reason if len(reason) <= 120 else reason[:117] + '...')
            wall = '' if doc.get('wall_s') is None else f' {doc["wall_s"]:.1f} s'
            print(f'[{k}/{len(futures)}] {g.name} {step}{wall} {what}', file=sys.stderr,
                  flush=True)
    return results


__all__ = ['dask_client', 'DEFAULT_RETRIES', 'default_workers', 'run_groups']
