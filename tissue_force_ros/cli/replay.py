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

"""``tissue-force replay``: publish a bag on ROS 2 topics, with ``/clock`` from its stamps."""

DESCRIPTION = """\
Publish the messages of an MCAP bag on their topics at their recorded timing (scaled by
--rate), with /clock (rosgraph_msgs/Clock) following the header stamps, so that a node started
with use_sim_time:=true runs against the recording.

PoseStamped, TwistStamped and WrenchStamped are rebuilt from the decoded arrays; other message
types are deserialised from their recorded CDR with rclpy when their interface package is
installed, else skipped with a note. A recorded /clock is not replayed.

Timing: each message is placed at its header.stamp (log time, shifted onto the stamp base, for
types without a header). Messages of one stamp are published together; by default /clock is
set to that stamp just before them (--clock-rate HZ instead ticks /clock at HZ of wall time,
like ros2 bag play --clock HZ). With --loop the bag starts again after its end and /clock
jumps back to the first stamp: nodes using sim time see time go backwards at each pass.
Ctrl-C stops cleanly (exit code 0).

examples:
  tissue-force replay bags/sheep_clean_5speeds.mcap
  tissue-force replay run.mcap --rate 2 --topics /tool/pose /tool/twist --start 10
  tissue-force replay run.mcap --loop --wait-for-subscribers 1
"""


def add_arguments(parser):
    """Add the options of ``replay``."""
    parser.add_argument('bag', metavar='BAG', help='MCAP bag (.mcap file or rosbag2 folder)')
    parser.add_argument('--rate', type=float, default=1.0, metavar='R',
                        help='playback speed factor (2 = twice as fast); default 1')
    parser.add_argument('--loop', action='store_true',
                        help='start again after the end, until Ctrl-C')
    parser.add_argument('--topics', nargs='+', metavar='TOPIC',
                        help='replay only these topics (default: all)')
    parser.add_argument('--start', type=float, default=0.0, metavar='S',
                        help='skip the first S seconds of the bag (header-stamp time); '
                             'default 0')
    parser.add_argument('--clock-rate', type=float, default=0.0, metavar='HZ',
                        help='publish /clock at HZ of wall time with the playback time; '
                             'default 0: one /clock per distinct header stamp, before its '
                             'messages')
    parser.add_argument('--no-clock', action='store_true', help='do not publish /clock')
    parser.add_argument('--wait-for-subscribers', type=int, default=0, metavar='N',
                        help='before playing, wait until each topic of --wait-topics has at '
                             'least N subscribers; default 0 (do not wait)')
    parser.add_argument('--wait-topics', nargs='+', metavar='TOPIC',
                        help='topics --wait-for-subscribers looks at (default: every replayed '
                             'topic and /clock)')
    parser.add_argument('--wait-timeout', type=float, default=30.0, metavar='S',
                        help='give up waiting for subscribers after S seconds and play; '
                             'default 30')
    parser.add_argument('--delay', type=float, default=0.0, metavar='S',
                        help='sleep S seconds after the publishers are created (discovery); '
                             'default 0')
    parser.add_argument('--max-loops', type=int, metavar='N',
                        help='with --loop, stop after N passes')
    parser.add_argument('--recover', action='store_true',
                        help='read a damaged bag like `ros2 bag reindex` and replay every '
                             'intact message (as info --recover does)')
    parser.add_argument('--quiet', action='store_true', help='print nothing but errors')


_GEOMETRY_FIELDS = {
    'geometry_msgs/msg/PoseStamped': (('pose', 'position', 'position', ('x', 'y', 'z')),
                                      ('pose', 'orientation', 'orientation',
                                       ('x', 'y', 'z', 'w'))),
    'geometry_msgs/msg/TwistStamped': (('twist', 'linear', 'linear', ('x', 'y', 'z')),
                                       ('twist', 'angular', 'angular', ('x', 'y', 'z'))),
    'geometry_msgs/msg/WrenchStamped': (('wrench', 'force', 'force', ('x', 'y', 'z')),
                                        ('wrench', 'torque', 'torque', ('x', 'y', 'z'))),
}

#: Rows converted from numpy to Python values at a time (bounded memory for long bags).
_BLOCK = 4096

#: Longest wait for the subscribers' acknowledgements after the last message, s.
FLUSH_TIMEOUT_S = 2.0


class GeometryBuilder:
    """
    Build rclpy stamped geometry messages from a topic's decoded arrays, block by block.

    :param msg_class: ``PoseStamped``, ``TwistStamped`` or ``WrenchStamped``
    :param data: :class:`~tissue_force_ros.bag.reader.TopicData` of the topic
    """

    def __init__(self, msg_class, data):
        self.msg_class = msg_class
        self.data = data
        self.fields = _GEOMETRY_FIELDS[data.type]
        self._block = -1
        self._rows = None

    def _load(self, block):
        import numpy as np

        lo, hi = block * _BLOCK, (block + 1) * _BLOCK
        ns = self.data.stamp_ns[lo:hi]
        sec = (ns // 1_000_000_000).tolist()
        nsec = (ns % 1_000_000_000).tolist()
        frames = [str(f) for f in self.data.frame_id[lo:hi]]
        values = [np.asarray(self.data.fields[arr][lo:hi], dtype=float).tolist()
                  for _, _, arr, _ in self.fields]
        self._rows = (sec, nsec, frames, values)
        self._block = block

    def __call__(self, i):
        """Return message ``i`` of the topic."""
        block, j = divmod(i, _BLOCK)
        if block != self._block:
            self._load(block)
        sec, nsec, frames, values = self._rows
        msg = self.msg_class()
        stamp = msg.header.stamp
        stamp.sec = sec[j]
        stamp.nanosec = nsec[j]
        msg.header.frame_id = frames[j]
        for (outer, inner, _, names), vals in zip(self.fields, values):
            target = getattr(getattr(msg, outer), inner)
            for name, value in zip(names, vals[j]):
                setattr(target, name, value)
        return msg


def _serialized_builder(msg_class, payloads):
    from rclpy.serialization import deserialize_message

    def build(i):
        return deserialize_message(payloads[i], msg_class)
    return build


def _qos_for(interfaces, replay_entries, topic):
    """Return the QoS profile of a replayed topic: topics.yaml entry, else recorded durability."""
    for entry in replay_entries.values():
        if entry['kind'] == 'topic' and entry['name'] == topic.name:
            return interfaces.qos_profile(entry), entry['qos']
    name = 'latched' if topic.durability == 'transient_local' else 'reliable'
    return interfaces.qos_profile(name), name


def make_replay_node(plan, clock=True, context=None):
    """
    Return ``(node, plan, publish, publish_clock)`` for a plan.

    Topics whose message class cannot be imported, or whose first recorded message does not
    deserialise into it, get no publisher: they leave the returned plan (``plan.skipped``
    says why), so their stamps do not tick ``/clock`` and the counts are of what is sent.

    :param plan: :class:`~tissue_force_ros.bag.replay.ReplayPlan`
    :param clock: create the ``/clock`` publisher
    :param context: rclpy context (default: the global one)
    """
    from rclpy.node import Node

    from .. import interfaces

    class ReplayNode(Node):
        """Publishers of one replay: one per bag topic, plus ``/clock``."""

        def __init__(self):
            super().__init__('replay', context=context)
            self.dropped = {}
            self.publishers_by_name = {}
            self.builders_by_name = {}
            entries = interfaces.load_topics()['replay']
            for topic in plan.topics:
                try:
                    cls = interfaces.msg_type(topic.type_name)
                except (ImportError, ValueError) as exc:
                    self.dropped[topic.name] = f'message class not available: {exc}'
                    continue
                if topic.kind == 'geometry':
                    builder = GeometryBuilder(cls, topic.data)
                else:
                    builder = _serialized_builder(cls, topic.payloads)
                    try:
                        builder(0)
                    except Exception as exc:  # noqa: B902 - rclpy raises several types
                        self.dropped[topic.name] = (f'the recorded CDR does not deserialise as '
                                                    f'{topic.type_name}: {exc}')
                        continue
                qos, topic.qos_name = _qos_for(interfaces, entries, topic)
                self.publishers_by_name[topic.name] = self.create_publisher(cls, topic.name,
                                                                            qos)
                self.builders_by_name[topic.name] = builder
            self.clock_publisher = None
            if clock:
                entry = entries['clock']
                self._clock_class = interfaces.msg_type(entry)
                self.clock_publisher = self.create_publisher(
                    self._clock_class, entry['name'], interfaces.qos_profile(entry))
            self.bind(plan.without(self.dropped))

        def bind(self, bound):
            """Index the publishers by the topic indices of ``bound`` (the plan played)."""
            self.plan = bound
            self._publishers = [self.publishers_by_name[t.name] for t in bound.topics]
            self._builders = [self.builders_by_name[t.name] for t in bound.topics]

        def publish_callback(self, k, i):
            """Publish message ``i`` of topic ``k`` of the bound plan."""
            self._publishers[k].publish(self._builders[k](i))

        def clock_callback(self, time_ns):
            """Publish ``/clock`` at ``time_ns`` (ns of the stamp time base)."""
            msg = self._clock_class()
            msg.clock.sec = int(time_ns // 1_000_000_000)
            msg.clock.nanosec = int(time_ns % 1_000_000_000)
            self.clock_publisher.publish(msg)

        def all_publishers(self):
            """Return every publisher (bag topics and ``/clock``)."""
            pubs = list(self.publishers_by_name.values())
            return pubs + ([self.clock_publisher] if self.clock_publisher else [])

    node = ReplayNode()
    return node, node.plan, node.publish_callback, (node.clock_callback if clock else None)


def _wait_for_subscribers(node, context, count, topics, timeout, say, stop):
    import time

    deadline = time.monotonic() + timeout
    pubs = node.all_publishers()
    if topics:
        unknown = sorted(set(topics) - {p.topic_name for p in pubs})
        if unknown:
            raise ValueError(f'--wait-topics: {", ".join(unknown)} not replayed')
        pubs = [p for p in pubs if p.topic_name in topics]
    while context.ok() and not stop.is_set():
        missing = [p.topic_name for p in pubs if p.get_subscription_count() < count]
        if not missing:
            return True
        if time.monotonic() > deadline:
            say(f'waited {timeout:g} s for {count} subscriber(s): still missing on '
                f'{", ".join(missing)}; playing anyway')
            return False
        time.sleep(0.02)
    return False


def _flush(node, timeout_s):
    """Wait up to ``timeout_s`` for the subscribers to acknowledge what was published."""
    import time

    from rclpy.duration import Duration

    deadline = time.monotonic() + timeout_s
    ok = True
    for pub in node.all_publishers():
        left = max(0.0, deadline - time.monotonic())
        ok = pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))) and ok
    return ok


def _describe(plan, args):
    lines = [f'{plan.path}: {plan.n_messages} messages, {plan.duration_s:.3f} s, '
             f'{plan.n_groups} distinct stamps']
    for t in plan.topics:
        lines.append(f'  {t.name}  {t.type_name}  {t.count} msgs  (time: {t.time_source}, '
                     f'qos: {t.qos_name or "-"})')
    for name, type_name, reason in plan.skipped:
        lines.append(f'  {name}  {type_name}  not replayed: {reason}')
    if plan.log_offset_ns:
        lines.append(f'  log times shifted by {-plan.log_offset_ns * 1e-9:+.6f} s onto the '
                     'header-stamp time base')
    if args.no_clock:
        clock = 'no /clock'
    elif args.clock_rate:
        clock = f'/clock at {args.clock_rate:g} Hz (wall)'
    else:
        clock = '/clock at every stamp'
    lines.append(f'  rate {args.rate:g}, {clock}' + (', loop' if args.loop else '') +
                 (f', from {args.start:g} s' if args.start else ''))
    return '\n'.join(lines)


def run(args):
    """Replay the bag; return 0 when it played to the end or was stopped (Ctrl-C, SIGTERM)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from ..bag.replay import load_plan, Player

    from ..bag.errors import BagError
    from ..bag.samples import damaged_bag_error
    from .inputs import number
    from .safe_io import check_input_files, CliError
    from .signals import stop_on_signals

    check_input_files([args.bag], 'bag')
    number(args.rate, '--rate', low=0.0, strict_low=True)
    number(args.clock_rate, '--clock-rate', low=0.0)

    def say(text):
        if not args.quiet:
            print(text, flush=True)

    try:
        plan = load_plan(args.bag, topics=args.topics, start_s=args.start, recover=args.recover)
    except BagError as exc:
        if exc.offset is not None and not args.recover:
            raise damaged_bag_error(exc) from None
        raise
    if not plan.n_messages:
        raise CliError(f'{args.bag}: nothing to replay (no message on the topics chosen)',
                       hint='tissue-force info shows the topics and messages of the bag')
    context = rclpy.Context()
    rclpy.init(args=getattr(args, 'ros_argv', None), context=context)
    stop, restore_signals = stop_on_signals()   # stop between two stamps, stats printed
    node = None
    stats = None
    try:
        node, plan, publish, publish_clock = make_replay_node(
            plan, clock=not args.no_clock, context=context)
        say(_describe(plan, args))
        if not plan.n_messages:
            raise CliError(f'{args.bag}: no topic can be published (no message class for '
                           'any of its types)',
                           hint='tissue-force info shows the topics and types of the bag')
        if args.wait_for_subscribers > 0:
            _wait_for_subscribers(node, context, args.wait_for_subscribers, args.wait_topics,
                                  args.wait_timeout, say, stop)
        if args.delay > 0:
            stop.wait(args.delay)
        player = Player(plan, publish, publish_clock, rate=args.rate,
                        clock_rate_hz=args.clock_rate, loop=args.loop,
                        should_stop=lambda: stop.is_set() or not context.ok(),
                        max_loops=args.max_loops)
        stats = player.run()
        # reliable delivery of the last messages: destroying a publisher drops what its
        # subscribers have not acknowledged yet
        if context.ok() and not _flush(node, FLUSH_TIMEOUT_S):
            say(f'replay: not every message was acknowledged within {FLUSH_TIMEOUT_S:g} s')
    except (KeyboardInterrupt, ExternalShutdownException):
        say('replay: interrupted')
    finally:
        restore_signals()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
    if stats is not None:
        speed = stats.bag_s / stats.wall_s if stats.wall_s > 0 else 0.0
        say(f'replay: {stats.messages} messages, {stats.clock_messages} /clock, '
            f'{stats.loops} pass(es) in {stats.wall_s:.3f} s wall (x{speed:.3g} of bag time), '
            f'max lag {stats.max_lag_s * 1e3:.2f} ms, {stats.late_groups} stamp(s) > 1 ms late'
            + (', stopped' if stats.stopped else ''))
    return 0


def main(argv=None) -> int:
    """
    Run replay as a ROS executable (``ros2 run tissue_force_ros replay BAG ...``).

    Takes the same options as ``tissue-force replay``, plus ROS arguments after
    ``--ros-args`` (e.g. ``-r /tool/pose:=/rig/pose``, ``-r __ns:=/rig1``), which rclpy applies
    to the replay node.
    """
    import argparse
    import sys

    from rclpy.utilities import remove_ros_args

    from .main import _debug_parent, report_error

    parser = argparse.ArgumentParser(prog='replay', description=DESCRIPTION,
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     parents=[_debug_parent()])
    add_arguments(parser)
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(remove_ros_args(args=['replay'] + argv)[1:])
    args.ros_argv = ['replay'] + argv            # remaps, node name, namespace for rclpy
    try:
        return int(run(args) or 0)
    except KeyboardInterrupt:
        print('replay: interrupted', file=sys.stderr)
        return 130
    except Exception as exc:       # noqa: B902 - one line, as `tissue-force replay` prints it
        return report_error('replay', exc, debug=bool(getattr(args, 'debug', False)),
                            prog='replay')


if __name__ == '__main__':
    import sys
    sys.exit(main())
