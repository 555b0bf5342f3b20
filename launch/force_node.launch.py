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
The force node with a parameter file, in a namespace, with remappings.

    ros2 launch tissue_force_ros force_node.launch.py
    ros2 launch tissue_force_ros force_node.launch.py namespace:=psm1 \
        params_file:=/path/PARAMS.yaml remappings:='tool/pose:=/PSM1/tip_pose'
    ros2 launch tissue_force_ros force_node.launch.py managed:=true    # lifecycle node

The node loads the package's ``config/force_node.yaml`` (its own settings), then
``params_file`` (the model, e.g. the file ``tissue-force identify`` writes; a file keyed
``force_node:`` is re-keyed ``/**`` so that it applies in the namespace). Its topic names are
relative: in ``namespace`` psm1 they are ``/psm1/tool/pose``, ``/psm1/tissue_force/wrench``, ...;
``/diagnostics`` and ``/clock`` stay absolute. ``managed:=true`` starts the managed (lifecycle)
node instead, unconfigured (``ros2 lifecycle set /psm1/force_node configure``, then
``activate``) or, with ``autostart:=true``, configured and active. Documented in
docs/force_node.md (Launch files, Managed node).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'tissue_force_ros'
EXECUTABLE = 'force_node'
#: The managed (lifecycle) node, same node name and interface (``managed:=true``).
MANAGED_EXECUTABLE = 'managed_force_node'
NODE_NAME = 'force_node'
#: The node's own settings, relative to the package's share folder (setup.py data_files).
CONFIG_FILE = 'config/force_node.yaml'
#: name -> (default, description) of the launch arguments.
ARGUMENTS = {
    'namespace': ('', 'Namespace of the node and of its relative topics, e.g. psm1 '
                      '(empty: the root namespace)'),
    'params_file': ('', 'Parameter file loaded after config/force_node.yaml, e.g. the one '
                        '`tissue-force identify` writes (empty: the preset of the config)'),
    'remappings': ('', 'Remapping rules FROM:=TO separated by spaces, e.g. '
                       "'tool/pose:=/PSM1/tip_pose tool/twist:=/PSM1/tip_twist'"),
    'use_sim_time': ('false', 'true: the node runs on /clock (a replay)'),
    'executor': ('events', 'rclpy executor of the node: events (its default), single or multi'),
    'log_level': ('info', 'Log level of the node: debug, info, warn, error, fatal'),
    'managed': ('false', 'true: the managed (lifecycle) force node, which starts unconfigured '
                         'and publishes only once configured and activated'),
    'autostart': ('false', 'With managed:=true: configure and activate the node at start '
                           '(ignored for the plain node, which is always publishing)'),
}


def _node(context):
    from tissue_force_ros.nodes.launch_args import (as_bool, normalize_namespace,
                                                    params_for_namespace, parse_remappings)

    def arg(name):
        return LaunchConfiguration(name).perform(context)

    namespace = arg('namespace').strip().rstrip('/')
    config = os.path.join(get_package_share_directory(PACKAGE), CONFIG_FILE)
    parameters = [config]
    params_file = arg('params_file').strip()
    if params_file:
        parameters.append(params_for_namespace(params_file, normalize_namespace(namespace),
                                               NODE_NAME))
    parameters.append({'use_sim_time': as_bool(arg('use_sim_time'))})
    managed = as_bool(arg('managed'))
    arguments = ['--executor', arg('executor')]
    if managed and as_bool(arg('autostart')):
        arguments.append('--autostart')
    return [Node(
        package=PACKAGE, executable=MANAGED_EXECUTABLE if managed else EXECUTABLE,
        name=NODE_NAME,
        namespace=namespace or None,
        parameters=parameters,
        remappings=parse_remappings(arg('remappings')),
        arguments=arguments,
        ros_arguments=['--log-level', arg('log_level')],
        output='screen', emulate_tty=True)]


def generate_launch_description():
    """Declare the arguments; the node is made once they are known (OpaqueFunction)."""
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, (default, text) in ARGUMENTS.items()] +
        [OpaqueFunction(function=_node)])
