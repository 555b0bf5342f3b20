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
``identify_node``: identification and diagnosis of recorded bags as ROS actions and services.

Parameters (names in the module constants below):

- ``bags`` (string array): MCAP bags (files or rosbag2 folders) to fit.
- ``model`` (string, ``three_phase`` | ``layered``): model to fit.
- ``out`` (string): ROS 2 parameter file to write, the same file ``tissue-force identify``
  writes (``force_node: ros__parameters: ...``).
- ``prior`` (string): parameter file or preset for starting values and unidentifiable
  coefficients, as ``tissue-force identify --prior``; empty: none.
- ``fit_on_start`` (bool): run ``~/fit`` once when the node starts.
- ``bootstrap`` (int, default 0): refit this many resamples of the insertions after the fit
  (``tissue-force identify --bootstrap N``, three-phase only); the percentile intervals go into
  the parameter file (``bootstrap.lower.*``, ``bootstrap.upper.*``) and the result.
- ``bootstrap_seed`` (int, default 0): seed of the resampling.

Services and topics (names, types and QoS from ``interfaces/topics.yaml``, node
``identify_node``):

- ``~/fit`` (std_srvs/Trigger): fit the bags, write ``out``, publish the result; the response
  comes when the fit is done (``success`` is the outcome, ``message`` a one-line summary).
- ``~/diagnose`` (std_srvs/Trigger): ``tissue_force_ros.diagnose.run_diagnosis(bags, model)``
  when that module exists, else ``success=False``, ``'diagnose is not available yet'``.
- ``~/result`` (std_msgs/String, latched): JSON of the last fit (schema
  ``tissue_force.identify_result/1``: per-trial NRMSD, the params path, ...) or of the last
  diagnosis (the document ``run_diagnosis`` returns).

Actions (``tissue_force_msgs``, built from ``msg_specs/action/``):

- ``~/identify`` (Identify): goal = bags, model, out, prior, report_dir, bootstrap (empty or
  negative fields take the parameters above); feedback = the fit's stage, its count
  (``done``/``total``: trials, evaluations, resamples), seconds and a readable line; result =
  a typed summary (insertions, NRMSD, noise, per-insertion NRMSD and speed, convergence) with
  ``params_path``, ``paths_written`` and the JSON of ``~/result``.
- ``~/diagnosis`` (Diagnose): goal = bags, model, json_out, report_dir, candidates,
  max_effects, calibration_sets, no_heldout; feedback = the diagnosis' steps with counts;
  result = verdict, baseline NRMSD, what the figures are (held out or in-sample), typed
  findings (``tissue_force_msgs/Finding``), what stays unexplained, ``paths_written``.

An action's job runs in a spawned worker process (:func:`action_job`), so that cancel stops it
wherever it is: SIGTERM (its atomic writers remove their temporary files), SIGKILL after
:data:`CANCEL_GRACE_S`; the goal ends CANCELED and nothing is written. A goal is rejected while
another job (action or service) runs. The services' jobs run in one worker thread, one job at a
time: a request while a job runs is answered at once with ``success=False`` (busy). The
callbacks sit in a reentrant callback group, and :func:`main` spins a
``MultiThreadedExecutor``, so the node keeps answering parameter, service, cancel and busy
requests during a job. The fitting itself is plain Python (:func:`..jobs.run_fit`,
:func:`..jobs.run_diagnose`, no rclpy), R4.
"""

import importlib
import json
import multiprocessing
import os
import queue as queue_module
import sys
import threading
import time

from rcl_interfaces.msg import ParameterDescriptor, ParameterType, SetParametersResult
import rclpy
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.exceptions import ParameterUninitializedException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

from tissue_force_ros import interfaces
# the jobs (ROS-free, tissue_force_ros.jobs): the node's names for them stay importable here
from tissue_force_ros.jobs import (_finite, _refuse_inputs, BAGS, MODELS, RESULT_SCHEMA,
                                   run_diagnose, run_fit)
from tissue_force_ros.nodes import ctrl_c_stops

NODE_NAME = 'identify_node'

#: parameter names (BAGS, from the jobs module, too)
MODEL = 'model'
OUT = 'out'
PRIOR = 'prior'
FIT_ON_START = 'fit_on_start'
BOOTSTRAP = 'bootstrap'
BOOTSTRAP_SEED = 'bootstrap_seed'

#: message of ``~/diagnose`` while ``tissue_force_ros.diagnose`` does not exist
DIAGNOSE_UNAVAILABLE = 'diagnose is not available yet'

DIAGNOSE_MODULE = 'tissue_force_ros.diagnose'

#: the actions (keys of ``interfaces/topics.yaml``): ``identify`` (tissue_force_msgs/Identify)
#: and ``diagnosis`` (tissue_force_msgs/Diagnose)
ACTIONS = ('identify', 'diagnosis')


#: Seconds between two count updates a worker sends (stage changes are always sent).
FEEDBACK_INTERVAL_S = 0.1
#: Seconds a canceled worker has to clean up after SIGTERM before it is killed.
CANCEL_GRACE_S = 3.0


def _stop_on_sigterm():
    """In a worker process: SIGTERM raises SystemExit, so atomic writers remove their temps."""
    import signal

    def stop(signum, frame):
        raise SystemExit(128 + signum)
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, signal.SIG_IGN)    # Ctrl-C goes to the node, which stops us


def action_job(kind: str, job: dict, queue) -> None:
    """
    Run one action's job in a worker process; report on ``queue``.

    Puts ``('feedback', stage, done, total, text)`` while it runs and, at the end,
    ``('result', ok, one-line summary, document, paths written)``. ``kind`` is
    ``'identify'`` (``job``: keyword arguments of :func:`run_fit`), ``'diagnosis'``
    (those of :func:`run_diagnose`) or ``'diagnose_recent'`` (those of
    :func:`..watch.recent.run_recent`: the force node's recent insertions held to its own
    model). Module-level, so that a spawned process can run it.
    """
    _stop_on_sigterm()
    last = {'stage': None, 't': 0.0, 'held': None}

    def feed(stage, done, total, text, force):
        now = time.monotonic()
        item = ('feedback', str(stage), int(done), int(total), str(text))
        if not force and stage == last['stage'] and 0 < done < total and \
                now - last['t'] < FEEDBACK_INTERVAL_S:
            last['held'] = item      # sent before the next stage: a stage's last count shows
            return
        if last['held'] is not None and last['held'][1] != item[1]:
            queue.put(last['held'])
        last.update(stage=stage, t=now, held=None)
        queue.put(item)

    def progress(msg):
        feed(getattr(msg, 'stage', str(msg).strip()), getattr(msg, 'done', 0),
             getattr(msg, 'total', 0), str(msg).strip(), True)

    def tick(stage, done, total):
        feed(stage, done, total, f'{stage} {int(done)}/{int(total)}', False)

    try:
        if kind == 'identify':
            doc = run_fit(progress=progress, tick=tick, **job)
            written = list(doc.get('paths_written', []))
            summary = (f'fitted {len(doc["trials"])} insertion(s): NRMSD {doc["nrmsd"]:.3%}, '
                       f'wrote {doc["params_path"]}')
        elif kind == 'diagnose_recent':
            from tissue_force_ros.watch.recent import run_recent
            doc, written = run_recent(progress=progress, **job)
            given = doc.get('given_model') or {}
            summary = (f'diagnosis of the last {len(job["insertions"])} insertion(s): '
                       f'{doc.get("verdict")}; the node\'s model: {given.get("cause")}'
                       + (f', wrote {", ".join(written)}' if written else ''))
        else:
            doc, written = run_diagnose(progress=progress, **job)
            summary = (f'diagnosis of {len(job["bags"])} bag(s): {doc.get("verdict")}'
                       + (f', wrote {", ".join(written)}' if written else ''))
        if last['held'] is not None:
            queue.put(last['held'])
        queue.put(('result', True, summary, doc, written))
    except Exception as exc:  # noqa: B902 - every failure is reported, the node lives on
        queue.put(('result', False, f'{kind} failed: {exc}', {
            'schema': RESULT_SCHEMA, 'kind': kind, 'success': False,
            'bags': [str(b) for b in job.get('bags', [])], 'error': str(exc)}, []))


def diagnose_function():
    """
    Return ``(run_diagnosis, None)``, or ``(None, why)`` while the diagnosis is not available.

    ``tissue_force_ros.diagnose`` is looked up at each call, so the service works as soon as
    the module is installed. ``why`` is :data:`DIAGNOSE_UNAVAILABLE`, followed by the reason
    when the module exists but does not import or has no ``run_diagnosis``.
    """
    try:
        module = importlib.import_module(DIAGNOSE_MODULE)
    except ModuleNotFoundError as exc:
        if exc.name == DIAGNOSE_MODULE:
            return None, DIAGNOSE_UNAVAILABLE
        return None, f'{DIAGNOSE_UNAVAILABLE}: {DIAGNOSE_MODULE} does not import: {exc}'
    except Exception as exc:  # noqa: B902 - a module being written may fail in any way
        return None, f'{DIAGNOSE_UNAVAILABLE}: {DIAGNOSE_MODULE} does not import: {exc}'
    func = getattr(module, 'run_diagnosis', None)
    if not callable(func):
        return None, f'{DIAGNOSE_UNAVAILABLE}: {DIAGNOSE_MODULE} has no run_diagnosis'
    return func, None


def run_worker(kind: str, job: dict, action, t0: float, stopped, feedback,
               on_worker=None) -> tuple:
    """
    Run an action's job in a spawned worker process and relay its feedback until it ends.

    The machinery of this node's actions, shared with the force node's ``~/diagnose_recent``:
    the job runs in :func:`action_job` in a process of its own (nothing of the ROS graph is
    forked), so cancel stops it wherever it is (:func:`_stop_process`).

    :param kind: the :func:`action_job` kind; :param job: its keyword arguments
    :param action: the action type (its ``Feedback`` is built here)
    :param t0: ``time.monotonic()`` at the goal's acceptance
    :param stopped: callable, True when the goal must end now (cancel, shutdown)
    :param feedback: callable(Feedback) -> bool; False ends the goal (the context went down)
    :param on_worker: callable(process or None), told the running worker
    :return: ``((ok, summary, document, paths), last stage)``, or ``(None, last stage)``
        when stopped (the worker stopped, its temporary files removed)
    """
    context = multiprocessing.get_context('spawn')   # nothing of the ROS graph is forked
    channel = context.Queue()
    proc = context.Process(target=action_job, args=(kind, job, channel),
                           name=f'{NODE_NAME}-{kind}', daemon=True)
    proc.start()
    if on_worker is not None:
        on_worker(proc)
    stage = ''
    try:
        while True:
            if stopped():
                _stop_process(proc)
                return None, stage
            try:
                item = channel.get(timeout=0.05)
            except queue_module.Empty:
                if proc.is_alive():
                    continue
                try:
                    item = channel.get(timeout=1.0)
                except queue_module.Empty:
                    return (False, f'{kind} failed: the worker process ended (exit code '
                                   f'{proc.exitcode}) without a result', {
                                       'schema': RESULT_SCHEMA, 'kind': kind,
                                       'success': False}, []), stage
            if item[0] == 'feedback':
                _, stage, done, total, text = item
                if not feedback(action.Feedback(
                        stage=stage, done=max(done, 0), total=max(total, 0),
                        elapsed_s=time.monotonic() - t0, text=text)):
                    _stop_process(proc)       # the context went down (Ctrl-C)
                    return None, stage
                continue
            return tuple(item[1:]), stage
    finally:
        if proc.is_alive():
            proc.join(timeout=5.0)
        _stop_process(proc)
        channel.close()
        if on_worker is not None:
            on_worker(None)


def _stop_process(proc):
    """Stop a worker: SIGTERM (it removes its temporary files), SIGKILL after the grace time."""
    if proc.is_alive():
        proc.terminate()
        proc.join(timeout=CANCEL_GRACE_S)
    if proc.is_alive():
        proc.kill()
        proc.join(timeout=5.0)


def _num(value, default=float('nan')):
    """Return ``value`` as a float (None and non-numbers: ``default``)."""
    try:
        return float(value)
    except (TypeError, ValueError):
        return default


def _identify_result(result, ok, summary, doc, written):
    """Fill an ``Identify.Result`` from a :func:`run_fit` document."""
    result.success = bool(ok)
    result.message = summary
    result.model = str(doc.get('model') or '')
    result.params_path = str(doc.get('params_path') or '') if ok else ''
    result.paths_written = [str(p) for p in written]
    trials = doc.get('trials') or []
    result.n_insertions = len(trials)
    result.nrmsd = _num(doc.get('nrmsd'))
    result.noise_n = _num(doc.get('noise_n'))
    result.trial_nrmsd = [_num(t.get('nrmsd')) for t in trials]
    result.trial_speed = [_num(t.get('speed_m_s')) for t in trials]
    result.fit_converged = bool(doc.get('fit_converged', False))
    result.nfev = max(int(doc.get('nfev') or 0), 0)


def _diagnosis_result(result, ok, summary, doc, written):
    """Fill a ``Diagnose.Result`` from a diagnosis document (SPEC section 6)."""
    from tissue_force_msgs.msg import Finding
    result.success = bool(ok)
    result.message = summary
    result.model = str(doc.get('model') or '')
    result.verdict = str(doc.get('verdict') or '')
    baseline = doc.get('baseline') or {}
    result.baseline_nrmsd = _num(baseline.get('nrmsd'))
    result.baseline_heldout_nrmsd = _num(baseline.get('heldout_nrmsd'))
    result.heldout = str(doc.get('heldout') or '')
    findings = []
    for f in doc.get('findings') or []:
        params = {k: v for k, v in (f.get('parameters') or {}).items()
                  if isinstance(v, (int, float)) and not isinstance(v, bool)}
        where = f.get('where') or {}
        findings.append(Finding(
            effect=str(f.get('effect', '')), confidence=_num(f.get('confidence')),
            phases=[str(p) for p in where.get('phases') or []],
            depth_m=[_num(d) for d in where.get('depth_m') or []],
            parameter_names=list(params), parameter_values=[float(v) for v in params.values()],
            heldout_nrmsd_before=_num(f.get('heldout_nrmsd_before')),
            heldout_nrmsd_after=_num(f.get('heldout_nrmsd_after')),
            delta_bic=_num(f.get('delta_bic')), explanation=str(f.get('explanation', ''))))
    result.findings = findings
    result.unexplained = [str(u.get('description', '')) for u in doc.get('unexplained') or []]
    result.noise_n = _num(doc.get('noise_n'))
    result.n_insertions = max(int(doc.get('n_trials') or 0), 0)
    result.paths_written = [str(p) for p in written]


class IdentifyNode(Node):
    """Fit and diagnose bags on request (``~/fit``, ``~/diagnose``); results on ``~/result``."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.declare_parameter(BAGS, Parameter.Type.STRING_ARRAY, ParameterDescriptor(
            description='MCAP bags (files or rosbag2 folders) to fit or diagnose',
            type=ParameterType.PARAMETER_STRING_ARRAY))
        self.declare_parameter(MODEL, 'three_phase', ParameterDescriptor(
            description='model to fit: ' + ' | '.join(MODELS),
            additional_constraints='one of: ' + ', '.join(MODELS)))
        self.declare_parameter(OUT, 'PARAMS.yaml', ParameterDescriptor(
            description='ROS 2 parameter file written by ~/fit (force_node: ros__parameters)'))
        self.declare_parameter(PRIOR, '', ParameterDescriptor(
            description='parameter file or preset for starting values (empty: none)'))
        self.declare_parameter(FIT_ON_START, False, ParameterDescriptor(
            description='run ~/fit once at start-up', read_only=True))
        self.declare_parameter(BOOTSTRAP, 0, ParameterDescriptor(
            description='bootstrap resamples of the insertions after a fit (0: none)'))
        self.declare_parameter(BOOTSTRAP_SEED, 0, ParameterDescriptor(
            description='seed of the bootstrap resampling'))
        self._config = {}
        self._cache_parameters()
        self.add_on_set_parameters_callback(self.validate_parameters_callback)
        self.add_post_set_parameters_callback(self.parameters_set_callback)

        entry = interfaces.topic(NODE_NAME, 'result')
        self.result_publisher = self.create_publisher(
            interfaces.msg_type(entry), entry['name'], interfaces.qos_profile(entry))
        self._string = interfaces.msg_type(entry)
        group = ReentrantCallbackGroup()
        for key, callback in (('fit', self.fit_callback), ('diagnose', self.diagnose_callback)):
            entry = interfaces.topic(NODE_NAME, key)
            self.create_service(interfaces.msg_type(entry), entry['name'], callback,
                                qos_profile=interfaces.qos_profile(entry),
                                callback_group=group)
        self._lock = threading.Lock()
        self._job = None             # (kind, started monotonic, threading.Event, holder dict)
        self._worker = None          # the running action's worker process
        self._closing = threading.Event()     # destroy_node: running goals end now
        self.last_result = None
        self._action_servers = []
        for kind in ACTIONS:
            entry = interfaces.topic(NODE_NAME, kind)
            self._action_servers.append(ActionServer(
                self, interfaces.msg_type(entry), entry['name'],
                execute_callback=lambda handle, kind=kind: self._execute(kind, handle),
                goal_callback=lambda goal, kind=kind: self._goal(kind),
                cancel_callback=lambda handle: CancelResponse.ACCEPT,
                callback_group=group))
        if self._config[FIT_ON_START]:
            self.get_logger().info('fit_on_start: fitting ' + ', '.join(self._config[BAGS]))
            self._start('fit')

    # -- parameters ------------------------------------------------------------------------

    def _cache_parameters(self):
        try:
            bags = list(self.get_parameter(BAGS).value or [])
        except ParameterUninitializedException:      # declared without a value
            bags = []
        self._config = {
            BAGS: bags,
            MODEL: self.get_parameter(MODEL).value,
            OUT: self.get_parameter(OUT).value,
            PRIOR: self.get_parameter(PRIOR).value,
            FIT_ON_START: bool(self.get_parameter(FIT_ON_START).value),
            BOOTSTRAP: int(self.get_parameter(BOOTSTRAP).value),
            BOOTSTRAP_SEED: int(self.get_parameter(BOOTSTRAP_SEED).value),
        }

    def validate_parameters_callback(self, params):
        """Reject a model outside :data:`MODELS` and an empty ``out``."""
        for p in params:
            if p.name == MODEL and p.value not in MODELS:
                return SetParametersResult(successful=False,
                                           reason=f'model must be one of {", ".join(MODELS)}')
            if p.name == OUT and not str(p.value or '').strip():
                return SetParametersResult(successful=False, reason='out must be a path')
            if p.name == BOOTSTRAP and int(p.value) < 0:
                return SetParametersResult(successful=False, reason='bootstrap must be >= 0')
        return SetParametersResult(successful=True)

    def parameters_set_callback(self, params):
        """Refresh the cached configuration after a change."""
        self._cache_parameters()

    # -- jobs ------------------------------------------------------------------------------

    def busy(self):
        """Return the running job's kind and age in s, or None."""
        with self._lock:
            if self._job is None:
                return None
            return self._job[0], time.monotonic() - self._job[1]

    def _start(self, kind):
        """Start a job in the worker thread; return its (event, holder) or None when busy."""
        with self._lock:
            if self._job is not None:
                return None
            config = dict(self._config)
            done = threading.Event()
            holder = {}
            self._job = (kind, time.monotonic(), done, holder)
        worker = threading.Thread(target=self._work, args=(kind, config, done, holder),
                                  name=f'identify_node-{kind}', daemon=True)
        worker.start()
        return done, holder

    def _work(self, kind, config, done, holder):
        try:
            ok, summary, doc = self._job_result(kind, config)
            try:
                text = json.dumps(doc, allow_nan=False)
            except (TypeError, ValueError) as exc:
                ok, summary = False, f'{kind}: the result is not JSON-able: {exc}'
                text = json.dumps({'schema': RESULT_SCHEMA, 'kind': kind, 'success': False,
                                   'error': summary})
            self.last_result = text
            holder.update(ok=ok, message=summary, result=text)
            with self._lock:
                self._job = None
            if self.context.ok():
                self.result_publisher.publish(self._string(data=text))
                (self.get_logger().info if ok else self.get_logger().error)(summary)
        finally:
            with self._lock:
                self._job = None
            holder.setdefault('ok', False)
            holder.setdefault('message', f'{kind}: the worker stopped without a result')
            done.set()

    def _job_result(self, kind, config):
        """Run one job; return ``(ok, one-line summary, result document)``."""
        try:
            if kind == 'fit':
                doc = run_fit(config[BAGS], config[MODEL], config[OUT], config[PRIOR] or None,
                              progress=lambda s: self.get_logger().info(f'fitting: {s}'),
                              bootstrap=config[BOOTSTRAP],
                              bootstrap_seed=config[BOOTSTRAP_SEED])
                return True, (f'fitted {len(doc["trials"])} insertion(s): NRMSD '
                              f'{doc["nrmsd"]:.3%}, wrote {doc["params_path"]}'), doc
            func, why = diagnose_function()
            if func is None:
                raise ValueError(why)
            if not config[BAGS]:
                raise ValueError(f'parameter {BAGS!r} is empty: give the bags to diagnose')
            doc = _finite(func(list(config[BAGS]), config[MODEL]))
            verdict = doc.get('verdict', 'done') if isinstance(doc, dict) else 'done'
            return True, f'diagnosis of {len(config[BAGS])} bag(s): {verdict}', doc
        except Exception as exc:  # noqa: B902 - every failure is reported, the node lives on
            return False, f'{kind} failed: {exc}', {
                'schema': RESULT_SCHEMA, 'kind': kind, 'success': False,
                'model': config[MODEL], 'bags': list(config[BAGS]), 'error': str(exc)}

    def _serve(self, kind, response):
        running = self.busy()
        if running is not None:
            response.success = False
            response.message = f'busy: a {running[0]} has been running for {running[1]:.1f} s'
            return response
        if kind == 'diagnose':
            func, why = diagnose_function()
            if func is None:
                response.success = False
                response.message = why
                return response
        started = self._start(kind)
        if started is None:
            response.success = False
            response.message = 'busy: another job started just now'
            return response
        done, holder = started
        while not done.wait(0.1):
            if not self.context.ok():
                response.success = False
                response.message = 'shutting down'
                return response
        response.success = bool(holder.get('ok', False))
        response.message = holder.get('message', f'{kind}: no result')
        return response

    # -- actions ---------------------------------------------------------------------------

    def _goal(self, kind):
        """Accept a goal when no job runs (and reserve the node for it), else reject it."""
        with self._lock:
            if self._job is not None:
                self.get_logger().warn(f'{kind} goal rejected: a {self._job[0]} is running')
                return GoalResponse.REJECT
            self._job = (kind, time.monotonic(), None, None)
        return GoalResponse.ACCEPT

    def _job_of(self, kind, goal):
        """Return the worker's keyword arguments for ``goal``, node parameters filling gaps."""
        c = self._config
        bags = [os.path.abspath(b) for b in (list(goal.bags) or c[BAGS])]
        model = goal.model or c[MODEL]
        if model not in MODELS:
            raise ValueError(f'model {model!r}: one of {", ".join(MODELS)}')
        if not bags:
            raise ValueError(f'no bags: give them in the goal or the parameter {BAGS!r}')
        report = os.path.abspath(goal.report_dir) if goal.report_dir else None
        if kind == 'identify':
            out = os.path.abspath(goal.out or c[OUT])
            _refuse_inputs(bags, [('out', out), ('report_dir', report)])
            return {'bags': bags, 'model': model, 'out': out,
                    'prior': goal.prior or c[PRIOR] or None, 'report_dir': report,
                    'bootstrap': goal.bootstrap if goal.bootstrap >= 0 else c[BOOTSTRAP],
                    'bootstrap_seed': goal.bootstrap_seed if goal.bootstrap_seed >= 0
                    else c[BOOTSTRAP_SEED]}
        return {'bags': bags, 'model': model,
                'json_out': os.path.abspath(goal.json_out) if goal.json_out else None,
                'report_dir': report, 'candidates': list(goal.candidates),
                'max_effects': goal.max_effects if goal.max_effects >= 0 else 3,
                'calibration_sets': goal.calibration_sets if goal.calibration_sets >= 0 else 3,
                'loo': not goal.no_heldout}

    def _execute(self, kind, handle):
        """Run an accepted goal in a worker process; feedback, cancel and the typed result."""
        action = interfaces.msg_type(interfaces.topic(NODE_NAME, kind))
        result = action.Result()
        t0 = time.monotonic()
        try:
            try:
                job = self._job_of(kind, handle.request)
            except ValueError as exc:
                result.message = f'{kind} refused: {exc}'
                handle.abort()
                self.get_logger().error(result.message)
                return result
            outcome, stage = self._run_worker(kind, job, handle, action, t0)
            elapsed = time.monotonic() - t0
            if outcome is None:              # canceled, or the node is shutting down
                result.message = (f'{kind} canceled after {elapsed:.1f} s'
                                  + (f' in stage {stage!r}' if stage else '')
                                  + ('; the node is shutting down' if self._closing.is_set()
                                     else '') + '; nothing written')
                result.elapsed_s = elapsed
                self._quietly(handle.canceled if handle.is_cancel_requested else handle.abort)
                if self.context.ok():
                    self.get_logger().info(result.message)
                return result
            ok, summary, doc, written = outcome
            (_identify_result if kind == 'identify' else _diagnosis_result)(
                result, ok, summary, doc, written)
            result.elapsed_s = elapsed
            try:
                result.result_json = json.dumps(doc, allow_nan=False)
            except (TypeError, ValueError) as exc:
                result.result_json = json.dumps({'kind': kind, 'error': str(exc)})
            self.last_result = result.result_json
            if self.context.ok():
                self.result_publisher.publish(self._string(data=result.result_json))
            (handle.succeed if ok else handle.abort)()
            (self.get_logger().info if ok else self.get_logger().error)(summary)
            return result
        finally:
            with self._lock:
                self._job = None

    def _run_worker(self, kind, job, handle, action, t0):
        """Run the job in a worker process (:func:`run_worker`) for ``handle``."""
        return run_worker(
            kind, job, action, t0,
            stopped=lambda: handle.is_cancel_requested or self._closing.is_set() or
            not self.context.ok(),
            feedback=lambda msg: self._quietly(handle.publish_feedback, msg),
            on_worker=lambda proc: setattr(self, '_worker', proc))

    def _quietly(self, func, *args):
        """
        Call ``func(*args)``; return True.

        While the node or its context shuts down (Ctrl-C shuts the context first), a failure
        returns False instead of raising.
        """
        try:
            func(*args)
            return True
        except Exception:  # noqa: B902 - rclpy raises RCLError/InvalidHandle at shutdown
            if self._closing.is_set() or not self.context.ok():
                return False
            raise

    def destroy_node(self):
        """
        End a running goal, then destroy the action servers and the node.

        The running goal's worker is stopped, the goal aborted. Waits up to
        :data:`CANCEL_GRACE_S` + 2 s for the goal to end.
        """
        self._closing.set()
        deadline = time.monotonic() + CANCEL_GRACE_S + 2.0
        while self._worker is not None and time.monotonic() < deadline:
            time.sleep(0.02)
        worker = self._worker
        if worker is not None:
            _stop_process(worker)
        while self.busy() is not None and self.busy()[0] in ACTIONS and \
                time.monotonic() < deadline:
            time.sleep(0.02)
        for server in self._action_servers:
            server.destroy()
        self._action_servers = []
        return super().destroy_node()

    def fit_callback(self, request, response):
        """Serve ``~/fit``: fit the configured bags, write ``out``, publish the result."""
        return self._serve('fit', response)

    def diagnose_callback(self, request, response):
        """Serve ``~/diagnose``: run the diagnosis if available, publish its document."""
        return self._serve('diagnose', response)


def main(args=None):
    """Run the node (ROS executable ``identify_node``) on a multi-threaded executor."""
    ctrl_c_stops()
    rclpy.init(args=args)
    node = None
    try:
        node = IdentifyNode()
        executor = MultiThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
