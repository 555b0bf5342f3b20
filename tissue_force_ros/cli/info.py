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

"""``tissue-force info``: what a bag holds, the setup used and the insertions found."""

DESCRIPTION = """\
Describe bags like `ros2 bag info` (files, size, duration, start/end, topics with type and
count), plus the insertion setup (from the tissue_force_setup record, from --entry/--axis, or
estimated from the data) and the insertions found (start/end time in s from the bag's first
sample, max depth, peak axial force). A bag is an .mcap file or a rosbag2 folder of split
parts. With --json, prints a list of objects (schema tissue_force.info/1).
"""


def add_arguments(parser):
    """Add the info options to ``parser``."""
    parser.add_argument('bags', nargs='+', metavar='BAG', help='.mcap file or rosbag2 folder')
    parser.add_argument('--json', action='store_true', help='print JSON (info-1 schema)')
    parser.add_argument('--recover', action='store_true',
                        help='read damaged bags like `ros2 bag reindex`: keep intact messages')
    parser.add_argument('--entry', metavar='"X Y Z"', help='entry point (m), overrides the bag')
    parser.add_argument('--axis', metavar='"UX UY UZ"', help='insertion axis, overrides the bag')
    parser.add_argument('--pose-topic', help='PoseStamped topic (default /tool/pose or the '
                                             'only one)')
    parser.add_argument('--twist-topic', help='TwistStamped topic (default /tool/twist)')
    parser.add_argument('--wrench-topic', help='WrenchStamped topic (default /tool/wrench)')
    parser.add_argument('--position-unit', choices=['m', 'mm'],
                        help='unit of the pose positions when they are not metres')


def run(args) -> int:
    """Print the report of every bag; return 0 when every bag could be read."""
    import json

    from tissue_force_ros.bag.info import bag_info, format_info

    setup = {k: v for k, v in (('entry_point', args.entry), ('axis', args.axis)) if v}
    topics = {k: v for k, v in (('pose', args.pose_topic), ('twist', args.twist_topic),
                                ('wrench', args.wrench_topic)) if v}
    infos = [bag_info(b, setup=setup or None, topics=topics or None, recover=args.recover,
                      position_unit=args.position_unit) for b in args.bags]
    if args.json:
        print(json.dumps(infos, indent=2))
    else:
        print('\n\n'.join(format_info(i) for i in infos))
    return 0
