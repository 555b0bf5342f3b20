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
ROS 2 nodes of the package.

- :mod:`.force_node` the real-time force model (``force_node``): tool pose in, wrench, phase,
  events and diagnostics out (``docs/force_node.md``); its parameters (names, descriptors,
  validation, the model built from them) in :mod:`.force_node_params`, the raw CDR of its
  inputs and wrench in :mod:`.force_node_cdr`, ``/diagnostics`` in
  :mod:`.force_node_diagnostics`.
- :mod:`.managed_force_node` the same node as a lifecycle (managed) node
  (``managed_force_node``): configure, activate with the force ramped in, deactivate, faults
  leave the active state.
- :mod:`.safety` its input validation, stale ramp, velocity filter and output guards, pure
  Python so that they are testable without ROS.
"""


def ctrl_c_stops():
    """
    Let SIGINT end the process even when it was started with SIGINT ignored.

    A non-interactive shell starts background jobs (``cmd &``, a test runner started that way)
    with SIGINT ignored; Python then raises no KeyboardInterrupt and a node waits on, as
    ``ros2 run`` nodes (rclcpp) do not. Called before ``rclpy.init`` in the nodes' mains.
    """
    import signal
    import threading
    if threading.current_thread() is threading.main_thread() and \
            signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
