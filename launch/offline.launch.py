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
Offline work: replay a bag, run the force node on its /clock, watch both in the monitor.

    ros2 launch tissue_force_ros offline.launch.py bag:=/path/run.mcap \
        params_file:=/path/PARAMS.yaml [namespace:=psm1] [rate:=0.5] [monitor:=false]

``replay`` publishes the bag's topics under their recorded names (absolute in the package's
bags: ``/tool/pose``) and ``/clock``; :data:`REPLAY_REMAPPINGS` puts them onto the relative
names, so that with ``namespace`` they land where the force node of that namespace listens.
It waits for the force node's subscription before it plays, and the launch ends when the bag
has played (``exit_at_end:=false`` keeps the nodes running). The force node is
``force_node.launch.py`` with ``use_sim_time:=true``; the monitor is ``tissue-force monitor
--plain`` in the same namespace (measured ``tool/wrench`` beside the predicted one).
"""

import os

from ament_index_python.packages import get_package_prefix, get_package_share_directory
from launch import LaunchDescription
from launch.actions import (DeclareLaunchArgument, EmitEvent, ExecuteProcess,
                            IncludeLaunchDescription, OpaqueFunction, RegisterEventHandler)
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'tissue_force_ros'
REPLAY_EXECUTABLE = 'replay'
MONITOR_EXECUTABLE = 'tissue-force'
#: The force node's launch file, relative to the package's share folder.
FORCE_NODE_LAUNCH = 'launch/force_node.launch.py'
#: The bag's recorded (absolute) names onto the relative names of topics.yaml.
REPLAY_REMAPPINGS = [('/tool/pose', 'tool/pose'), ('/tool/twist', 'tool/twist'),
                     ('/tool/wrench', 'tool/wrench')]
#: name -> (default, description) of the launch arguments; ``None``: required.
ARGUMENTS = {
    'bag': (None, 'MCAP bag to replay (.mcap file or rosbag2 folder)'),
    'params_file': ('', 'Parameter file of the force node, e.g. the one `tissue-force '
                        'identify` wrote from this bag (empty: the preset)'),
    'namespace': ('', 'Namespace of replay, force node and monitor (empty: the root)'),
    'rate': ('1.0', 'Playback speed factor of the replay'),
    'loop': ('false', 'true: replay the bag again after its end'),
    'monitor': ('true', 'false: no monitor'),
    'exit_at_end': ('true', 'true: the launch ends when the replay has played the bag'),
}


def _actions(context):
    from tissue_force_ros.nodes.launch_args import as_bool, normalize_namespace

    def arg(name):
        return LaunchConfiguration(name).perform(context)

    namespace = arg('namespace').strip().rstrip('/')
    ns = normalize_namespace(namespace)
    replay_args = [arg('bag'), '--rate', arg('rate'),
                   '--wait-for-subscribers', '1', '--wait-topics', f'{ns}/tool/pose', '/clock',
                   '--wait-timeout', '60']
    if as_bool(arg('loop')):
        replay_args.append('--loop')
    replay = Node(package=PACKAGE, executable=REPLAY_EXECUTABLE, name='replay',
                  namespace=namespace or None, arguments=replay_args,
                  remappings=REPLAY_REMAPPINGS, output='screen')
    force_node = IncludeLaunchDescription(
        PythonLaunchDescriptionSource(
            os.path.join(get_package_share_directory(PACKAGE), FORCE_NODE_LAUNCH)),
        launch_arguments={'namespace': namespace, 'params_file': arg('params_file'),
                          'use_sim_time': 'true'}.items())
    actions = [force_node, replay]
    if as_bool(arg('monitor')):
        cmd = [os.path.join(get_package_prefix(PACKAGE), 'lib', PACKAGE, MONITOR_EXECUTABLE),
               'monitor', '--plain', '--refresh', '1']     # one plain snapshot a second
        if ns:
            cmd += ['--remap', f'__ns:={ns}']
        actions.append(ExecuteProcess(cmd=cmd, name='monitor', output='screen'))
    if as_bool(arg('exit_at_end')):
        actions.append(RegisterEventHandler(OnProcessExit(
            target_action=replay, on_exit=[EmitEvent(event=Shutdown(reason='bag played'))])))
    return actions


def generate_launch_description():
    """Declare the arguments; the actions are made once they are known (OpaqueFunction)."""
    declared = []
    for name, (default, text) in ARGUMENTS.items():
        if default is None:
            declared.append(DeclareLaunchArgument(name, description=text))
        else:
            declared.append(DeclareLaunchArgument(name, default_value=default,
                                                  description=text))
    return LaunchDescription(declared + [OpaqueFunction(function=_actions)])
