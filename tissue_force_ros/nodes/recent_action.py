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
The force node's ``~/diagnose_recent`` action, served off the node's executor.

The force node's executor runs its timer; an action's execute callback that waits for a
diagnosis there would stop the ticks (the EventsExecutor and the SingleThreadedExecutor run one
callback at a time). The action server therefore lives on a small helper node in the same
process and context, spun by its own executor in a thread of its own, under the force node's
private name (``<node>/diagnose_recent``). The job runs in a worker process with
identify_node's machinery (:func:`.identify_node.run_worker`, :func:`.identify_node.action_job`
kind ``diagnose_recent``): feedback with the diagnosis' steps, cancel stops the worker, the
typed result as identify_node's ``~/diagnosis`` fills it.
"""

import threading
import time
import uuid

import rclpy
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.executors import SingleThreadedExecutor

from tissue_force_ros import interfaces


class RecentDiagnosisHost:
    """
    Serve ``~/diagnose_recent`` of ``node`` from a helper node spun in a thread of its own.

    :param node: the force node; ``node.recent_job(goal)`` returns the worker's keyword
        arguments (:func:`..watch.recent.run_recent`) or raises ValueError
    :param node_name: the node name of the interface file (``force_node``)
    """

    def __init__(self, node, node_name: str) -> None:
        from tissue_force_ros.nodes import identify_node as idn
        self._idn = idn
        self._node = node
        entry = interfaces.topic(node_name, 'diagnose_recent')
        self.action = interfaces.msg_type(entry)
        name = node.get_fully_qualified_name() + entry['name'][1:]     # ~/x -> <node>/x
        self.helper = rclpy.create_node(
            f'{node.get_name()}_recent_{uuid.uuid4().hex[:6]}', namespace=node.get_namespace(),
            context=node.context, start_parameter_services=False, enable_rosout=False)
        self._lock = threading.Lock()
        self._busy = False
        self._closing = threading.Event()
        self.server = ActionServer(
            self.helper, self.action, name, execute_callback=self._execute,
            goal_callback=self._goal, cancel_callback=lambda handle: CancelResponse.ACCEPT)
        self._executor = SingleThreadedExecutor(context=node.context)
        self._executor.add_node(self.helper)
        self._thread = threading.Thread(target=self._spin, name='diagnose_recent',
                                        daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._closing.is_set() and self._node.context.ok():
            try:
                self._executor.spin_once(timeout_sec=0.1)
            except Exception:  # noqa: B902 - a callback racing the shutdown
                if not self._node.context.ok() or self._closing.is_set():
                    return
                raise

    def _goal(self, goal) -> GoalResponse:
        with self._lock:
            if self._busy:
                return GoalResponse.REJECT
            self._busy = True
        return GoalResponse.ACCEPT

    def _execute(self, handle):
        idn = self._idn
        result = self.action.Result()
        t0 = time.monotonic()
        try:
            try:
                job = self._node.recent_job(handle.request)
            except ValueError as exc:
                result.message = f'diagnose_recent refused: {exc}'
                handle.abort()
                return result

            def feedback(msg):
                try:
                    handle.publish_feedback(msg)
                    return True
                except Exception:  # noqa: B902 - rclpy raises at shutdown
                    return False

            outcome, stage = idn.run_worker(
                'diagnose_recent', job, self.action, t0,
                stopped=lambda: handle.is_cancel_requested or self._closing.is_set() or
                not self._node.context.ok(), feedback=feedback)
            result.elapsed_s = time.monotonic() - t0
            if outcome is None:
                result.message = (f'diagnose_recent canceled after {result.elapsed_s:.1f} s'
                                  + (f' in stage {stage!r}' if stage else '')
                                  + '; nothing written')
                try:
                    (handle.canceled if handle.is_cancel_requested else handle.abort)()
                except Exception:  # noqa: B902
                    pass
                return result
            ok, summary, doc, written = outcome
            idn._diagnosis_result(result, ok, summary, doc, written)
            import json
            try:
                result.result_json = json.dumps(doc, allow_nan=False)
            except (TypeError, ValueError) as exc:
                result.result_json = json.dumps({'kind': 'diagnose_recent', 'error': str(exc)})
            (handle.succeed if ok else handle.abort)()
            log = self._node.get_logger()
            (log.info if ok else log.error)(summary)
            return result
        finally:
            with self._lock:
                self._busy = False

    def destroy(self) -> None:
        """Stop the thread and destroy the action server and the helper node."""
        self._closing.set()
        self._thread.join(timeout=5.0)
        try:
            self.server.destroy()
            self._executor.shutdown(timeout_sec=1.0)
            self.helper.destroy_node()
        except Exception:  # noqa: B902 - the context may be down already
            pass
