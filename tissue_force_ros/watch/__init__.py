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
Live mismatch watch (issue 26 item 2): the force node's prediction against the measured wrench.

Pure Python and numpy, no ROS import: :mod:`.stats` (running sums, the closed-form tests, the
noise out of contact), :mod:`.screen` (the fast effect screen), :mod:`.watcher` (alignment by
stamp, regions, levels, events) and :mod:`.recent` (the last insertions and their offline
diagnosis). The force node (``nodes/force_node.py``) is a thin layer over them.
"""

from .watcher import MismatchEvent, MismatchWatcher, REGIONS, WatchConfig

__all__ = ['MismatchEvent', 'MismatchWatcher', 'REGIONS', 'WatchConfig']
