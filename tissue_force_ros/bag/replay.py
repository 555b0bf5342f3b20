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
Replay scheduling: what ``tissue-force replay`` publishes, in which order and when.

Pure Python and numpy, no rclpy: :func:`load_plan` turns a bag into a :class:`ReplayPlan` (every
message of the chosen topics on one time line), and :class:`Player` walks that time line against
a wall clock, calling the publish functions it is given. The ROS side (publishers, message
construction, ``/clock``) lives in ``tissue_force_ros/cli/replay.py``; the tests drive the
player with a fake clock.

Time line (SPEC section 5: ``header.stamp`` is the sample time):

- A message is placed at its ``header.stamp`` when its type starts with a ``std_msgs/Header``
  and its topic's stamps are set (not all equal). Otherwise it is placed at its MCAP log time,
  shifted onto the stamp time base by the median ``log_time - stamp`` of the stamped topics
  (zero when no topic is stamped, or when log time equals stamp, as in the package's bags).
- Messages are published in time-line order (ties in topic order, then in recorded order), so
  a topic whose stamps go backwards is published sorted.
- Messages sharing one time form a *group*; with the default clock mode, ``/clock`` is set to
  that time just before the group is published, so a node with ``use_sim_time`` sees
  ``now() == header.stamp`` of the newest message.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
import os
import statistics
import time

import numpy as np

from .errors import BagError
from .msgdefs import normalize_type
from .reader import bag_files, GEOMETRY_TYPES, read_bag, TopicData

#: Topic that replay publishes itself; a recorded one is not replayed.
CLOCK_TOPIC = '/clock'

#: Longest single sleep of the player, s (a stop request is seen within this time).
MAX_SLEEP_S = 0.1

_HEADER_FIELD = ('Header', 'std_msgs/Header', 'std_msgs/msg/Header')


@dataclass
class ReplayTopic:
    """
    One topic that will be published.

    Attributes
    ----------
    name : str
        Topic name.
    type_name : str
        ``pkg/msg/Type``.
    kind : str
        ``'geometry'`` (decoded arrays in :attr:`data`) or ``'serialized'`` (raw CDR in
        :attr:`payloads`).
    count : int
        Messages in the plan.
    durability : str
        Recorded offered durability, ``'volatile'`` or ``'transient_local'``.
    time_source : str
        ``'header.stamp'`` or ``'log time'``.
    data : TopicData or None
        :class:`~tissue_force_ros.bag.reader.TopicData` (geometry topics).
    payloads : list of bytes or None
        CDR payloads, encapsulation header included (serialized topics).
    log_time : numpy.ndarray or None
        (n,) int64 MCAP log times, ns (serialized topics).
    has_header : bool
        The type starts with a ``std_msgs/Header`` (serialized topics).
    qos_name : str
        QoS profile of ``topics.yaml`` it is published with (set by the publisher).

    """

    name: str
    type_name: str
    kind: str
    count: int = 0
    durability: str = 'volatile'
    time_source: str = 'header.stamp'
    data: TopicData | None = None
    payloads: list[bytes] | None = None
    log_time: np.ndarray | None = None
    has_header: bool = False
    qos_name: str = ''


@dataclass
class ReplayPlan:
    """
    The bag's messages on one time line.

    Attributes
    ----------
    path : str
        The bag.
    topics : list of ReplayTopic
        The :class:`ReplayTopic` of each topic, in bag order.
    skipped : list of tuple
        ``(topic, type, reason)`` of each topic not replayed.
    time_ns : numpy.ndarray
        (m,) int64 ns, time of each message on the line (header stamp base), sorted.
    topic_index : numpy.ndarray
        (m,) int32, index into :attr:`topics`.
    message_index : numpy.ndarray
        (m,) int64, index of the message within its topic.
    group_start : numpy.ndarray
        (g + 1,) int64, message indices where each group of equal time starts, followed by m.
    bag_start_ns : int
        Earliest time of the whole plan, ns, before ``start_s`` was applied.
    log_offset_ns : int
        Shift applied to log times of unstamped topics, ns.

    """

    path: str
    topics: list[ReplayTopic]
    skipped: list[tuple[str, str, str]]
    time_ns: np.ndarray
    topic_index: np.ndarray
    message_index: np.ndarray
    group_start: np.ndarray
    bag_start_ns: int = 0
    log_offset_ns: int = 0

    @property
    def n_messages(self) -> int:
        """The number of messages in the plan."""
        return int(self.time_ns.size)

    @property
    def n_groups(self) -> int:
        """The number of distinct times (``/clock`` ticks of the default clock mode)."""
        return int(self.group_start.size - 1)

    @property
    def group_time_ns(self) -> np.ndarray:
        """The (g,) int64 time of each group, ns."""
        return self.time_ns[self.group_start[:-1]]

    @property
    def duration_s(self) -> float:
        """The time from the first to the last message of the plan, s."""
        if not self.time_ns.size:
            return 0.0
        return float(self.time_ns[-1] - self.time_ns[0]) * 1e-9

    def counts(self) -> dict[str, int]:
        """
        Return the number of messages of each topic in the plan.

        Returns
        -------
        dict
            ``{topic: messages in the plan}``.

        """
        return {t.name: t.count for t in self.topics}

    def without(self, dropped: Mapping[str, str]) -> ReplayPlan:
        """
        Return the plan without some topics (their messages and their stamps leave the line).

        Parameters
        ----------
        dropped : Mapping[str, str]
            ``{topic name: reason}``; the reasons go into :attr:`skipped`.

        Returns
        -------
        ReplayPlan
            A new :class:`ReplayPlan` (topics keep their order); the plan itself when
            ``dropped`` is empty.

        """
        if not dropped:
            return self
        keep = [k for k, t in enumerate(self.topics) if t.name not in dropped]
        remap = np.full(len(self.topics), -1, np.int32)
        remap[keep] = np.arange(len(keep), dtype=np.int32)
        mask = np.isin(self.topic_index, keep)
        time_ns = self.time_ns[mask]
        group_start = _group_starts(time_ns)
        skipped = list(self.skipped) + [(t.name, t.type_name, dropped[t.name])
                                        for t in self.topics if t.name in dropped]
        return ReplayPlan(self.path, [self.topics[k] for k in keep], skipped, time_ns,
                          remap[self.topic_index[mask]], self.message_index[mask],
                          group_start, self.bag_start_ns, self.log_offset_ns)


def _group_starts(time_ns):
    """Return the indices where each run of equal times starts, followed by the length."""
    cuts = np.flatnonzero(np.diff(time_ns)) + 1
    return np.concatenate(([0], cuts, [time_ns.size])).astype(np.int64)


def _first_field_is_header(schema_text):
    for line in schema_text.splitlines():
        line = line.split('#', 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        return len(parts) >= 2 and parts[0] in _HEADER_FIELD and parts[1] == 'header'
    return False


def cdr_header_stamp(payload: bytes) -> int | None:
    """
    Return ``header.stamp`` in ns from a CDR payload whose message starts with a Header.

    Handles the CDR (``00 00`` big-endian, ``00 01`` little-endian) and plain XCDR2
    (``00 06`` / ``00 07``) encapsulations; the stamp is the first 8 bytes of the body in each.

    Parameters
    ----------
    payload : bytes
        The serialized message, encapsulation header included.

    Returns
    -------
    int or None
        The stamp, ns, or None when the payload is too short or its encapsulation is another
        one.

    """
    if len(payload) < 12 or payload[0] != 0 or payload[1] not in (0, 1, 6, 7):
        return None
    order = '<' if payload[1] & 1 else '>'
    sec, nsec = np.frombuffer(payload, dtype=f'{order}i4,{order}u4', count=1, offset=4)[0]
    return int(sec) * 1_000_000_000 + int(nsec)


def _durability(metadata):
    """Return the offered durability named in a channel's ``offered_qos_profiles``."""
    text = (metadata or {}).get('offered_qos_profiles', '')
    if not text:
        return 'volatile'
    try:
        import yaml
        profiles = yaml.safe_load(text) or []
    except Exception:  # noqa: B902 - recorded text of unknown quality
        return 'volatile'
    for prof in profiles if isinstance(profiles, list) else [profiles]:
        value = prof.get('durability') if isinstance(prof, dict) else None
        if value in (1, 'transient_local', 'RMW_QOS_POLICY_DURABILITY_TRANSIENT_LOCAL'):
            return 'transient_local'
    return 'volatile'


def _read_serialized(path, names):
    """Return ``{topic: (log times, payloads, schema text)}`` read as raw MCAP messages."""
    from mcap.reader import make_reader

    logs = {name: [] for name in names}
    payloads = {name: [] for name in names}
    texts = dict.fromkeys(names, '')
    for file in bag_files(path):
        with open(file, 'rb') as fh:
            reader = make_reader(fh)
            for schema, channel, message in reader.iter_messages(topics=list(names),
                                                                 log_time_order=True):
                if not texts[channel.topic] and schema is not None:
                    texts[channel.topic] = schema.data.decode('utf-8', 'replace')
                logs[channel.topic].append(int(message.log_time))
                payloads[channel.topic].append(bytes(message.data))
    return {name: (np.asarray(logs[name], np.int64), payloads[name], texts[name])
            for name in names}


def _durabilities(path):
    """Return ``{topic: durability}`` from the channel metadata of every file of the bag."""
    from mcap.reader import make_reader

    out = {}
    for file in bag_files(path):
        try:
            with open(file, 'rb') as fh:
                summary = make_reader(fh).get_summary()
        except Exception:  # noqa: B902 - damaged files are the reader's business
            continue
        for ch in (summary.channels.values() if summary is not None else ()):
            if out.get(ch.topic) != 'transient_local':
                out[ch.topic] = _durability(ch.metadata)
    return out


def load_plan(path: str | os.PathLike[str], topics: Sequence[str] | None = None,
              start_s: float = 0.0, recover: bool = False) -> ReplayPlan:
    """
    Read a bag and lay its messages on one time line.

    Parameters
    ----------
    path : str or os.PathLike
        ``.mcap`` file or rosbag2 folder.
    topics : sequence of str, optional
        Names to replay; None replays every topic (except a recorded ``/clock``).
    start_s : float, default 0.0
        Skip what lies earlier than this many seconds after the first message, s.
    recover : bool, default False
        Read a damaged bag as far as it goes (geometry topics; see ``read_bag``).

    Returns
    -------
    ReplayPlan
        The bag's messages on one time line.

    Raises
    ------
    BagError
        When the bag cannot be read or a requested topic is not in it.
    ValueError
        When ``start_s`` is negative or beyond the last message.

    """
    if start_s < 0:
        raise ValueError(f'--start must be >= 0, not {start_s}')
    summary = read_bag(path, topics=[], recover=recover)
    names = list(summary.topics)
    if topics is not None:
        missing = [t for t in topics if t not in summary.topics]
        if missing:
            raise BagError(f'topic(s) {", ".join(missing)} not in the bag; it has: '
                           f'{", ".join(sorted(summary.topics)) or "no topics"}', path,
                           missing[0])
        names = list(dict.fromkeys(topics))
    skipped, geometry, serialized = [], [], []
    for name in names:
        info = summary.topics[name]
        type_name = normalize_type(info.type)
        if name == CLOCK_TOPIC:
            skipped.append((name, type_name, 'replay publishes its own /clock from the stamps'))
        elif info.message_encoding != 'cdr':
            skipped.append((name, type_name,
                            f'message encoding {info.message_encoding!r} is not cdr'))
        elif info.count == 0:
            skipped.append((name, type_name, 'no messages'))
        elif type_name in GEOMETRY_TYPES:
            geometry.append(name)
        elif type_name.split('/')[1:2] != ['msg']:
            skipped.append((name, type_name, 'not a message type (service or action event)'))
        else:
            serialized.append(name)
    durability = _durabilities(path)
    plan_topics = []
    if geometry:
        bag = read_bag(path, topics=geometry, recover=recover)
        for name in geometry:
            td = bag.data.get(name)
            if td is None or not len(td):
                skipped.append((name, summary.topics[name].type, 'no readable messages'))
                continue
            plan_topics.append(ReplayTopic(name, td.type, 'geometry', len(td),
                                           durability.get(name, 'volatile'), data=td))
    raw = {}
    if serialized:
        try:
            raw = _read_serialized(path, serialized)
        except Exception as exc:  # noqa: B902 - the mcap library's errors are not one class
            for name in serialized:
                skipped.append((name, summary.topics[name].type,
                                f'raw messages not readable: {exc}'))
            serialized = []
    for name in serialized:
        logs, payloads, text = raw[name]
        if not payloads:
            skipped.append((name, summary.topics[name].type, 'no readable messages'))
            continue
        plan_topics.append(ReplayTopic(
            name, normalize_type(summary.topics[name].type), 'serialized', len(payloads),
            durability.get(name, 'volatile'), payloads=payloads, log_time=logs,
            has_header=_first_field_is_header(text)))
    order = {name: i for i, name in enumerate(names)}
    plan_topics.sort(key=lambda t: order[t.name])
    return _build(path, plan_topics, skipped, start_s)


def _build(path, plan_topics, skipped, start_s):
    stamped, unstamped = {}, {}
    offsets = []
    for k, t in enumerate(plan_topics):
        if t.kind == 'geometry':
            stamps, logs = t.data.stamp_ns, t.data.log_time
        else:
            stamps, logs = None, t.log_time
            if t.has_header:
                vals = [cdr_header_stamp(p) for p in t.payloads]
                if all(v is not None for v in vals):
                    stamps = np.asarray(vals, np.int64)
        if stamps is not None and (stamps.size == 1 or np.any(stamps != stamps[0])):
            stamped[k] = stamps
            offsets.append(float(np.median(logs - stamps)))
        else:
            unstamped[k] = logs
            t.time_source = 'log time'
    log_offset = int(round(statistics.median(offsets))) if offsets else 0
    times, tidx, midx = [], [], []
    for k in range(len(plan_topics)):
        tk = stamped[k] if k in stamped else unstamped[k] - log_offset
        times.append(tk.astype(np.int64))
        tidx.append(np.full(tk.size, k, np.int32))
        midx.append(np.arange(tk.size, dtype=np.int64))
    if times:
        time_ns = np.concatenate(times)
        topic_index = np.concatenate(tidx)
        message_index = np.concatenate(midx)
        order = np.lexsort((message_index, topic_index, time_ns))
        time_ns, topic_index, message_index = time_ns[order], topic_index[order], \
            message_index[order]
    else:
        time_ns = np.zeros(0, np.int64)
        topic_index = np.zeros(0, np.int32)
        message_index = np.zeros(0, np.int64)
    bag_start = int(time_ns[0]) if time_ns.size else 0
    if start_s and time_ns.size:
        first = np.searchsorted(time_ns, bag_start + int(round(start_s * 1e9)), 'left')
        if first >= time_ns.size:
            raise ValueError(f'--start {start_s} s is beyond the last message '
                             f'({(time_ns[-1] - bag_start) * 1e-9:.3f} s)')
        time_ns, topic_index, message_index = time_ns[first:], topic_index[first:], \
            message_index[first:]
    for k, t in enumerate(plan_topics):
        t.count = int(np.count_nonzero(topic_index == k))
    return ReplayPlan(str(path), plan_topics, skipped, time_ns, topic_index, message_index,
                      _group_starts(time_ns), bag_start, log_offset)


@dataclass
class PlayStats:
    """
    What a :meth:`Player.run` did.

    Attributes
    ----------
    messages : int
        Messages published.
    clock_messages : int
        ``/clock`` messages published.
    loops : int
        Passes through the plan completed (a pass cut short by a stop is not counted).
    wall_s : float
        Wall time from the first publication to the last, s.
    bag_s : float
        Bag time covered over the same span, s (passes of a loop add up).
    max_lag_s : float
        Largest delay of a group behind its scheduled wall time, s.
    late_groups : int
        Groups published more than 1 ms behind schedule.
    stopped : bool
        True when the run ended on request (Ctrl-C, shutdown).
    per_topic : dict
        ``{topic: messages published}``.

    """

    messages: int = 0
    clock_messages: int = 0
    loops: int = 0
    wall_s: float = 0.0
    bag_s: float = 0.0
    max_lag_s: float = 0.0
    late_groups: int = 0
    stopped: bool = False
    per_topic: dict[str, int] = field(default_factory=dict)


class Player:
    """
    Walk a :class:`ReplayPlan` against a wall clock and call the publish functions.

    Group ``i`` (time ``T_i``) is published at wall time ``w0 + (T_i - T_0) / rate``; when the
    player falls behind, it publishes at once and counts the lag (it never skips). Clock modes:

    - ``clock_rate_hz == 0`` (default): ``publish_clock(T_i)`` just before each group, so the
      clock steps through the header stamps exactly.
    - ``clock_rate_hz > 0``: ``publish_clock`` at that wall-clock rate with the playback time
      ``T_0 + (w - w0) * rate``, never beyond the next group's time and never going back
      (as ``ros2 bag play --clock HZ``); no tick is tied to a group.
    - ``publish_clock is None``: no clock.

    With ``loop``, the plan starts again one median sample period after its last group; the
    clock then jumps back to ``T_0``.

    Parameters
    ----------
    plan : ReplayPlan
        What to play.
    publish : callable
        Called as ``publish(topic_index, message_index)`` for each message.
    publish_clock : callable or None, optional
        Called as ``publish_clock(time_ns)``, or None.
    rate : float, default 1.0
        Playback speed factor (> 0).
    clock_rate_hz : float, default 0.0
        See above, Hz.
    loop : bool, default False
        Start again after the end until stopped.
    now : callable, default time.monotonic
        Wall clock, s.
    sleep : callable, default time.sleep
        Sleep function, s.
    should_stop : callable or None, optional
        Callable returning True to stop before the next group.
    max_loops : int or None, optional
        Stop after this many passes (``loop`` only; None = no limit).

    Raises
    ------
    ValueError
        When ``rate`` is not > 0 or ``clock_rate_hz`` is negative.

    """

    def __init__(self, plan: ReplayPlan, publish: Callable[[int, int], object],
                 publish_clock: Callable[[int], object] | None = None, rate: float = 1.0,
                 clock_rate_hz: float = 0.0, loop: bool = False,
                 now: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], object] = time.sleep,
                 should_stop: Callable[[], bool] | None = None,
                 max_loops: int | None = None) -> None:
        if not rate > 0:
            raise ValueError(f'--rate must be > 0, not {rate}')
        if clock_rate_hz < 0:
            raise ValueError(f'--clock-rate must be >= 0, not {clock_rate_hz}')
        self.plan = plan
        self.publish = publish
        self.publish_clock = publish_clock
        self.rate = float(rate)
        self.clock_rate_hz = float(clock_rate_hz)
        self.loop = bool(loop)
        self.now = now
        self.sleep = sleep
        self.should_stop = should_stop or (lambda: False)
        self.max_loops = max_loops
        gt = plan.group_time_ns
        self.period_ns = int(np.median(np.diff(gt))) if gt.size > 1 else 0

    def run(self) -> PlayStats:
        """
        Play until the end (or, with ``loop``, until stopped).

        A ``KeyboardInterrupt`` (Ctrl-C) ends the run like a stop request: the statistics so
        far are returned with ``stopped`` set.

        Returns
        -------
        PlayStats
            What the run did.

        """
        stats = PlayStats(per_topic={t.name: 0 for t in self.plan.topics})
        if not self.plan.n_messages:
            return stats
        self._walls = [None, None]
        try:
            self._play(stats)
        except KeyboardInterrupt:
            stats.stopped = True
        if self._walls[0] is not None:
            stats.wall_s = self._walls[1] - self._walls[0]
        return stats

    def _play(self, stats):
        plan = self.plan
        walls = self._walls
        names = [t.name for t in plan.topics]
        gtime = plan.group_time_ns
        starts = plan.group_start
        t0 = int(gtime[0])
        tick = 1.0 / self.clock_rate_hz if self.clock_rate_hz > 0 else None
        wall0 = self.now()
        last_clock = None
        done_s = 0.0
        next_tick = wall0
        while True:
            for g in range(plan.n_groups):
                if self.should_stop():
                    stats.stopped = True
                    return
                tg = int(gtime[g])
                target = wall0 + (tg - t0) * 1e-9 / self.rate
                while True:
                    w = self.now()
                    if tick is not None and self.publish_clock is not None and w >= next_tick:
                        play = t0 + int((w - wall0) * self.rate * 1e9)
                        play = min(play, tg)
                        if last_clock is not None and play < last_clock:
                            play = last_clock
                        self.publish_clock(play)
                        last_clock = play
                        stats.clock_messages += 1
                        next_tick += tick
                        if next_tick <= w:       # fell behind: skip the missed ticks
                            next_tick = w + tick
                        continue
                    if w >= target:
                        break
                    wake = target if tick is None else min(target, next_tick)
                    self.sleep(min(MAX_SLEEP_S, max(0.0, wake - w)))
                    if self.should_stop():
                        stats.stopped = True
                        return
                lag = w - target
                if lag > stats.max_lag_s:
                    stats.max_lag_s = lag
                if lag > 1e-3:
                    stats.late_groups += 1
                if walls[0] is None:
                    walls[0] = w
                if tick is None and self.publish_clock is not None:
                    self.publish_clock(tg)
                    last_clock = tg
                    stats.clock_messages += 1
                for i in range(int(starts[g]), int(starts[g + 1])):
                    k = int(plan.topic_index[i])
                    self.publish(k, int(plan.message_index[i]))
                    stats.per_topic[names[k]] += 1
                stats.messages += int(starts[g + 1] - starts[g])
                stats.bag_s = done_s + (tg - t0) * 1e-9
                walls[1] = self.now()
            stats.loops += 1
            if not self.loop or (self.max_loops is not None and stats.loops >= self.max_loops):
                return
            done_s += (int(gtime[-1]) - t0 + self.period_ns) * 1e-9
            wall0 = wall0 + (int(gtime[-1]) - t0 + self.period_ns) * 1e-9 / self.rate
            last_clock = None
