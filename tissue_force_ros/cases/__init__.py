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
Proof cases: recordings with known hidden physics, to check the package (or a fork) against.

:mod:`.concealed` writes recordings of the package's own models with one effect the model does
not have (the cases the diagnosis is proved on: ``CASES``, ``LAYERED_CASES``, ``write_case``,
``score``); :mod:`.bags` writes insertion recordings of a plain stand-in force law with known
setup and segmentation (``insertion_profile``, ``write_insertion_bag``). Neither needs ROS
(no rclpy). Usage::

    from tissue_force_ros.cases.concealed import CASES, write_case
    truth = write_case(CASES[0], 'out', seed=11)  # out/shaft_friction_11.mcap + truth JSON
"""
