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

"""Ctrl-C and SIGTERM as a stop flag for the commands that spin ROS (replay, monitor)."""

import signal
import threading


def stop_on_signals():
    """
    Return ``(stop, restore)``: an Event that Ctrl-C and SIGTERM set, and what undoes that.

    The loop checks ``stop`` between two steps instead of taking a KeyboardInterrupt wherever
    the signal lands (inside rclpy's C++ one surfaced as a pybind11 RuntimeError). rclpy
    installs no handler for a context of its own, and a shell that starts a command in the
    background passes SIGINT on as ignored. Installed from the main thread only.
    """
    stop = threading.Event()
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda signum, frame: stop.set())

    def restore():
        for sig, handler in previous.items():
            signal.signal(sig, handler)

    return stop, restore
