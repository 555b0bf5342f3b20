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
``identify_node``: identification and diagnosis of recorded bags as ROS services.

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

The work runs in one worker thread, one job at a time: a request while a job runs is answered
at once with ``success=False`` (busy). The service callbacks sit in a reentrant callback group,
and :func:`main` spins a ``MultiThreadedExecutor``, so the node keeps answering parameter,
service and busy requests during a fit. The fitting itself is plain Python
(:func:`run_fit`, no rclpy), R4.
"""

import importlib
import json
import math
import os
import sys
import threading
import time

from rcl_interfaces.msg import ParameterDescriptor, ParameterType, SetParametersResult
import rclpy
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.exceptions import ParameterUninitializedException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

from tissue_force_ros import interfaces
from tissue_force_ros.nodes import ctrl_c_stops

NODE_NAME = 'identify_node'

#: parameter names
BAGS = 'bags'
MODEL = 'model'
OUT = 'out'
PRIOR = 'prior'
FIT_ON_START = 'fit_on_start'
BOOTSTRAP = 'bootstrap'
BOOTSTRAP_SEED = 'bootstrap_seed'

#: models the ``model`` parameter accepts
MODELS = ('three_phase', 'layered')

#: schema of the fit result published on ``~/result``
RESULT_SCHEMA = 'tissue_force.identify_result/1'

#: message of ``~/diagnose`` while ``tissue_force_ros.diagnose`` does not exist
DIAGNOSE_UNAVAILABLE = 'diagnose is not available yet'

DIAGNOSE_MODULE = 'tissue_force_ros.diagnose'


def _finite(value):
    """Return ``value`` with non-finite floats replaced by None, recursively (strict JSON)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if callable(getattr(value, 'tolist', None)):            # numpy arrays and scalars
        return _finite(value.tolist())
    return value


def run_fit(bags, model='three_phase', out='PARAMS.yaml', prior=None, progress=None,
            bootstrap=0, bootstrap_seed=0):
    """
    Fit ``bags`` and write the parameter file, as ``tissue-force identify`` does.

    :param bags: list of bag paths
    :param model: ``'three_phase'`` (``'layered'`` is not fitted yet: ValueError)
    :param out: parameter file to write (replaced atomically)
    :param prior: parameter file or preset name, or None
    :param progress: callable(stage: str), or None
    :param bootstrap: number of bootstrap resamples of the insertions (0: none)
    :param bootstrap_seed: seed of the resampling
    :return: the result document (dict, JSON-able) of schema :data:`RESULT_SCHEMA`
    :raises ValueError: when the bags cannot be read or fitted (the message says why)
    """
    from tissue_force_ros.bag.trials import load_trials
    from tissue_force_ros.identify.report import fit_extra, fit_report
    from tissue_force_ros.identify.three_phase_fit import fit_three_phase
    from tissue_force_ros.model.paramfile import load_params, write_params

    if not bags:
        raise ValueError(f'parameter {BAGS!r} is empty: give the bags to fit')
    if model != 'three_phase':
        raise ValueError(f'the {model} fit is not available yet; use model three_phase')
    t_start = time.monotonic()
    trials = load_trials(list(bags))
    prior_params = None
    if prior:
        name, prior_params, _, _ = load_params(prior)
        if name != 'three_phase':
            raise ValueError(f'prior {prior} is a {name} set, not three_phase')
    fit = fit_three_phase(trials, prior=prior_params, progress=progress)
    extra = fit_extra(fit, trials)
    report = fit_report(fit, trials)
    boot_doc = None
    if bootstrap:
        from tissue_force_ros.identify.bootstrap import (bootstrap_extra, bootstrap_report,
                                                         bootstrap_three_phase)
        if progress is not None:
            progress(f'bootstrap ({int(bootstrap)} resamples)')
        boot = bootstrap_three_phase(trials, fit, n=int(bootstrap), seed=int(bootstrap_seed))
        extra.update(bootstrap_extra(boot))
        report += '\n' + bootstrap_report(boot)
        boot_doc = {'resamples': boot.n_ok, 'failed': boot.n_failed, 'level': boot.level,
                    'seed': boot.seed, 'lower': boot.lower, 'upper': boot.upper,
                    'elapsed_s': boot.elapsed_s}
    out = os.path.abspath(out)
    from tissue_force_ros.provenance import provenance
    # the node's own command: its executable and the parameters the fit ran with
    command = ['identify_node', f'bags:={",".join(map(str, bags))}', f'out:={out}',
               f'prior:={prior or ""}', f'bootstrap:={int(bootstrap or 0)}',
               f'bootstrap_seed:={int(bootstrap_seed or 0)}']
    extra.setdefault('fit', {})['provenance'] = provenance(list(bags), command)
    folder = os.path.dirname(out)
    if folder:
        os.makedirs(folder, exist_ok=True)
    tmp = f'{out}.tmp{os.getpid()}'
    write_params(tmp, 'three_phase', fit.params, fit.effects, extra=extra,
                 header='written by identify_node (as tissue-force identify) from: ' +
                        ' '.join(map(str, bags)))
    os.replace(tmp, out)
    trial_rows = []
    for tf in fit.trials:
        trial_rows.append({
            'bag': tf.bag, 'index': int(tf.index), 'speed_m_s': float(tf.speed),
            'n_samples': int(tf.n_samples),
            'nrmsd': float(tf.nrmsd.get('overall', float('nan'))),
            'nrmsd_deformation': float(tf.nrmsd.get('deformation', float('nan'))),
            'nrmsd_cutting': float(tf.nrmsd.get('cutting', float('nan'))),
            'stiffness_scale': float(tf.stiffness_scale),
            'fracture_scale': float(tf.fracture_scale),
            'fracture_found': tf.fracture is not None,
        })
    return _finite({
        'schema': RESULT_SCHEMA,
        'kind': 'fit',
        'success': True,
        'model': model,
        'bags': [str(b) for b in bags],
        'params_path': out,
        'nrmsd': float(fit.nrmsd),
        'noise_n': float(fit.noise_n),
        'ndata': int(fit.ndata),
        'bic': float(fit.bic),
        'fit_converged': bool(fit.success),
        'fit_message': str(fit.message),
        'nfev': int(fit.nfev),
        'free': list(fit.free),
        'held': {str(k): str(v) for k, v in fit.held.items()},
        'trials': trial_rows,
        'elapsed_s': time.monotonic() - t_start,
        'bootstrap': boot_doc,
        'report': report,
    })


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
        self.last_result = None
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
