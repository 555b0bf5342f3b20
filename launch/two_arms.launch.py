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

r"""
Two arms on one graph: a force node in ``/psm1`` and one in ``/psm2``.

    ros2 launch tissue_force_ros two_arms.launch.py \
        psm1_params_file:=/path/PSM1.yaml psm2_params_file:=/path/PSM2.yaml
    ros2 launch tissue_force_ros two_arms.launch.py managed:=true autostart:=true

Each is ``force_node.launch.py`` in its namespace: ``/psm1/tool/pose`` in,
``/psm1/tissue_force/wrench`` out (and the same under ``/psm2``); both report on
``/diagnostics``, told apart by the status name and hardware_id (``/psm1/force_node``).
``psmN_remappings`` connects an arm to the robot's own topic names. ``managed:=true`` starts
both as managed (lifecycle) nodes, unconfigured unless ``autostart:=true``, as in
``force_node.launch.py``.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, GroupAction, IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration

PACKAGE = 'tissue_force_ros'
#: The launch file included per arm, relative to the package's share folder.
FORCE_NODE_LAUNCH = 'launch/force_node.launch.py'
ARMS = ('psm1', 'psm2')
#: name -> (default, description) of the launch arguments (per arm, ``{arm}`` replaced).
ARGUMENTS = {
    '{arm}_params_file': ('', 'Parameter file of the {arm} force node (empty: the preset)'),
    '{arm}_remappings': ('', 'Remapping rules FROM:=TO of the {arm} force node, e.g. '
                             "'tool/pose:=/{arm}/tip_pose'"),
    'use_sim_time': ('false', 'true: both nodes run on /clock'),
    'managed': ('false', 'true: both arms run the managed (lifecycle) force node'),
    'autostart': ('false', 'With managed:=true: configure and activate both nodes at start'),
}


def generate_launch_description():
    """Declare the arguments and include the force node once per arm, each in its group."""
    declared, seen = [], set()
    for arm in ARMS:
        for name, (default, text) in ARGUMENTS.items():
            name = name.format(arm=arm)
            if name not in seen:
                seen.add(name)
                declared.append(DeclareLaunchArgument(
                    name, default_value=default, description=text.format(arm=arm)))
    source = PythonLaunchDescriptionSource(
        os.path.join(get_package_share_directory(PACKAGE), FORCE_NODE_LAUNCH))
    arms = [GroupAction([IncludeLaunchDescription(source, launch_arguments={
        'namespace': arm,
        'params_file': LaunchConfiguration(f'{arm}_params_file'),
        'remappings': LaunchConfiguration(f'{arm}_remappings'),
        'use_sim_time': LaunchConfiguration('use_sim_time'),
        'managed': LaunchConfiguration('managed'),
        'autostart': LaunchConfiguration('autostart'),
    }.items())]) for arm in ARMS]
    return LaunchDescription(declared + arms)
