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

"""What :func:`.read_bag` returns: the bag (:class:`BagData`), its topics and their arrays."""

from __future__ import annotations

import os

import numpy as np

from ..errors import BagError
from ..writer import SETUP_RECORD


class TopicInfo:
    """
    What a bag holds on one topic: type, count, encodings.

    Parameters
    ----------
    name : str
        Topic name.
    type_name : str
        ``pkg/msg/Type`` (kept as the attribute ``type``).
    schema_name : str
        The schema name as the file spells it.
    message_encoding : str
        The channel's message encoding (``cdr``).
    count : int
        Number of messages on the topic.

    """

    __slots__ = ('name', 'type', 'schema_name', 'message_encoding', 'count')

    def __init__(self, name: str, type_name: str, schema_name: str, message_encoding: str,
                 count: int) -> None:
        self.name = name
        self.type = type_name
        self.schema_name = schema_name
        self.message_encoding = message_encoding
        self.count = count

    def __repr__(self):
        """Return a short description."""
        return f'TopicInfo({self.name!r}, {self.type!r}, count={self.count})'


class TopicData:
    """
    The decoded messages of one topic, as numpy arrays in log-time order.

    Parameters
    ----------
    name : str
        Topic name.
    type_name : str
        ``pkg/msg/Type`` (kept as the attribute ``type``).
    log_time, publish_time, stamp_ns, frame_id, offset, fields, messages
        As the attributes below.
    sec, nanosec : numpy.ndarray, optional
        ``header.stamp`` as its two integer fields; when given, ``stamp`` is computed from
        them (else from ``stamp_ns``).

    Attributes
    ----------
    name : str
        Topic name.
    type : str
        ``pkg/msg/Type``.
    log_time : numpy.ndarray
        (n,) int64 ns, MCAP log time.
    publish_time : numpy.ndarray
        (n,) int64 ns.
    stamp_ns : numpy.ndarray
        (n,) int64 ns, ``header.stamp`` (geometry types; zeros without a header).
    stamp : numpy.ndarray
        (n,) float64 s, ``header.stamp``.
    frame_id : numpy.ndarray
        (n,) str array, ``header.frame_id``.
    offset : numpy.ndarray
        (n,) int64, byte offset in the file of the chunk (or record) holding the message.
    fields : dict
        Dict of (n, k) float64 arrays: ``position``/``orientation`` (xyzw),
        ``linear``/``angular`` or ``force``/``torque``; also reachable as attributes.
    messages : list or None
        Decoded message objects (``mcap_ros2``) for non-geometry types, else None.

    """

    def __init__(self, name: str, type_name: str, log_time: np.ndarray,
                 publish_time: np.ndarray, stamp_ns: np.ndarray, frame_id: np.ndarray,
                 offset: np.ndarray, fields: dict[str, np.ndarray], messages: list | None = None,
                 sec: np.ndarray | None = None, nanosec: np.ndarray | None = None) -> None:
        self.name = name
        self.type = type_name
        self.log_time = log_time
        self.publish_time = publish_time
        self.stamp_ns = stamp_ns
        if sec is not None:
            self.stamp = sec.astype(np.float64) + nanosec.astype(np.float64) * 1e-9
        else:
            self.stamp = stamp_ns.astype(np.float64) * 1e-9
        self.frame_id = frame_id
        self.offset = offset
        self.fields = fields
        self.messages = messages

    def __len__(self):
        """Return the number of messages."""
        return len(self.log_time)

    def __getattr__(self, name):
        """Return a field array (``force``, ``position``, ...)."""
        fields = self.__dict__.get('fields') or {}
        if name in fields:
            return fields[name]
        raise AttributeError(f'topic {self.__dict__.get("name")} has no field {name!r}')

    def __repr__(self):
        """Return a short description."""
        return f'TopicData({self.name!r}, {self.type!r}, n={len(self)})'


class BagData:
    """
    The result of :func:`read_bag`.

    Parameters
    ----------
    path : str or os.PathLike
        The bag (file or rosbag2 folder); the other attributes start empty.

    Attributes
    ----------
    path : str
        The bag (file or rosbag2 folder).
    files : list of str
        The MCAP files read.
    profile : str or None
        MCAP profile of the first file (``ros2``).
    library : str or None
        Writer library of the first file.
    topics : dict
        Dict topic -> :class:`TopicInfo` for every topic in the bag.
    data : dict
        Dict topic -> :class:`TopicData` for the topics read.
    metadata : dict
        Dict name -> dict of every MCAP metadata record.
    start_ns : int or None
        First log time (ns), or None for an empty bag.
    end_ns : int or None
        Last log time (ns), or None.
    damage : list of tuple
        List of ``(file, byte offset, what)`` skipped in recover mode.

    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = str(path)
        self.files = []
        self.profile = None
        self.library = None
        self.topics = {}
        self.data = {}
        self.metadata = {}
        self.start_ns = None
        self.end_ns = None
        self.damage = []

    def __getitem__(self, topic):
        """Return the :class:`TopicData` of ``topic``."""
        try:
            return self.data[topic]
        except KeyError:
            raise BagError(f'topic {topic} was not read; read topics: '
                           f'{sorted(self.data) or "none"}', self.path, topic) from None

    def __contains__(self, topic):
        """Tell whether ``topic`` was read."""
        return topic in self.data

    @property
    def message_count(self) -> int:
        """The number of messages in the bag (all topics)."""
        return sum(t.count for t in self.topics.values())

    @property
    def duration_s(self) -> float:
        """Last minus first log time, in s (0 for an empty bag)."""
        if self.start_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) * 1e-9

    @property
    def setup(self) -> dict[str, str] | None:
        """The ``tissue_force_setup`` metadata record (dict of str), or None."""
        return self.metadata.get(SETUP_RECORD)

    def topics_of_type(self, type_name: str) -> list[str]:
        """
        Return the names of the topics of ``type_name`` (``pkg/msg/Type``).

        Parameters
        ----------
        type_name : str
            ``pkg/msg/Type``.

        Returns
        -------
        list of str
            The topic names, sorted.

        """
        return sorted(n for n, t in self.topics.items() if t.type == type_name)
