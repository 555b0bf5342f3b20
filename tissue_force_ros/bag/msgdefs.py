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
Message definitions of the stamped geometry types, as rosbag2 stores them in MCAP schemas.

rosbag2 (``ros2 bag record -s mcap``) writes the ``.msg`` text of the top-level type followed by
the text of every type it depends on, each introduced by a line of 80 ``=`` and a
``MSG: pkg/Type`` line. The texts below are the Jazzy ``common_interfaces`` files verbatim, so the
schemas this package writes match those of a real recording byte for byte.
"""

SEPARATOR = '=' * 80

_TIME = (
    '# This message communicates ROS Time defined here:\n'
    '# https://design.ros2.org/articles/clock_and_time.html\n'
    '\n'
    '# The seconds component, valid over all int32 values.\n'
    'int32 sec\n'
    '\n'
    '# The nanoseconds component, valid in the range [0, 1e9), to be added to the seconds '
    'component. \n'  # the trailing space is in the upstream file
    '# e.g.\n'
    '# The time -1.7 seconds is represented as {sec: -2, nanosec: 3e8}\n'
    '# The time 1.7 seconds is represented as {sec: 1, nanosec: 7e8}\n'
    'uint32 nanosec\n')

_HEADER = """\
# Standard metadata for higher-level stamped data types.
# This is generally used to communicate timestamped data
# in a particular coordinate frame.

# Two-integer timestamp that is expressed as seconds and nanoseconds.
builtin_interfaces/Time stamp

# Transform frame with which this data is associated.
string frame_id
"""

_VECTOR3 = """\
# This represents a vector in free space.

# This is semantically different than a point.
# A vector is always anchored at the origin.
# When a transform is applied to a vector, only the rotational component is applied.

float64 x
float64 y
float64 z
"""

_POINT = """\
# This contains the position of a point in free space
float64 x
float64 y
float64 z
"""

_QUATERNION = """\
# This represents an orientation in free space in quaternion form.

float64 x 0
float64 y 0
float64 z 0
float64 w 1
"""

_POSE = """\
# A representation of pose in free space, composed of position and orientation.

Point position
Quaternion orientation
"""

_TWIST = """\
# This expresses velocity in free space broken into its linear and angular parts.

Vector3  linear
Vector3  angular
"""

_WRENCH = """\
# This represents force in free space, separated into its linear and angular parts.

Vector3  force
Vector3  torque
"""

_POSE_STAMPED = """\
# A Pose with reference coordinate frame and timestamp

std_msgs/Header header
Pose pose
"""

_TWIST_STAMPED = """\
# A twist with reference coordinate frame and timestamp

std_msgs/Header header
Twist twist
"""

_WRENCH_STAMPED = """\
# A wrench with reference coordinate frame and timestamp

std_msgs/Header header
Wrench wrench
"""


def _concat(top, deps):
    parts = [top]
    for name, text in deps:
        parts.append(f'{SEPARATOR}\nMSG: {name}\n{text}')
    return '\n'.join(parts)


POSE_STAMPED = 'geometry_msgs/msg/PoseStamped'
TWIST_STAMPED = 'geometry_msgs/msg/TwistStamped'
WRENCH_STAMPED = 'geometry_msgs/msg/WrenchStamped'

#: full schema text (top-level definition plus dependencies) per type name
DEFINITIONS = {
    POSE_STAMPED: _concat(_POSE_STAMPED, [
        ('std_msgs/Header', _HEADER), ('builtin_interfaces/Time', _TIME),
        ('geometry_msgs/Pose', _POSE), ('geometry_msgs/Point', _POINT),
        ('geometry_msgs/Quaternion', _QUATERNION)]),
    TWIST_STAMPED: _concat(_TWIST_STAMPED, [
        ('std_msgs/Header', _HEADER), ('builtin_interfaces/Time', _TIME),
        ('geometry_msgs/Twist', _TWIST), ('geometry_msgs/Vector3', _VECTOR3)]),
    WRENCH_STAMPED: _concat(_WRENCH_STAMPED, [
        ('std_msgs/Header', _HEADER), ('builtin_interfaces/Time', _TIME),
        ('geometry_msgs/Wrench', _WRENCH), ('geometry_msgs/Vector3', _VECTOR3)]),
}

#: RIHS01 type hashes of the Jazzy definitions (rosbag2 stores them as ``topic_type_hash``)
TYPE_HASHES = {
    POSE_STAMPED: 'RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8',
    TWIST_STAMPED: 'RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64',
    WRENCH_STAMPED: 'RIHS01_8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77',
}

#: QoS profile string rosbag2 stores in a channel's ``offered_qos_profiles`` (reliable, volatile)
DEFAULT_QOS = (
    '- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n'
    '  deadline:\n    sec: 9223372036\n    nsec: 854775807\n'
    '  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n'
    '  liveliness: 1\n'
    '  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n'
    '  avoid_ros_namespace_conventions: false')


def normalize_type(name):
    """
    Return a type name in the ``pkg/msg/Type`` form.

    Old rosbag2 writers stored ``pkg/Type``; services and actions (``pkg/srv/X``) are kept.
    """
    parts = name.split('/')
    if len(parts) == 2 and parts[0] and parts[1]:
        return f'{parts[0]}/msg/{parts[1]}'
    return name
