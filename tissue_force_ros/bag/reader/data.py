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

import numpy as np

from ..errors import BagError
from ..writer import SETUP_RECORD


class TopicInfo:
    """What a bag holds on one topic: type, count, encodings."""

    __slots__ = ('name', 'type', 'schema_name', 'message_encoding', 'count')

    def __init__(self, name, type_name, schema_name, message_encoding, count):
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

    :ivar name: topic name
    :ivar type: ``pkg/msg/Type``
    :ivar log_time: (n,) int64 ns, MCAP log time
    :ivar publish_time: (n,) int64 ns
    :ivar stamp_ns: (n,) int64 ns, ``header.stamp`` (geometry types; zeros without a header)
    :ivar stamp: (n,) float64 s, ``header.stamp``
    :ivar frame_id: (n,) str array, ``header.frame_id``
    :ivar offset: (n,) int64, byte offset in the file of the chunk (or record) holding the message
    :ivar fields: dict of (n, k) float64 arrays: ``position``/``orientation`` (xyzw),
        ``linear``/``angular`` or ``force``/``torque``; also reachable as attributes
    :ivar messages: decoded message objects (``mcap_ros2``) for non-geometry types, else None
    """

    def __init__(self, name, type_name, log_time, publish_time, stamp_ns, frame_id, offset,
                 fields, messages=None, sec=None, nanosec=None):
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

    :ivar path: the bag (file or rosbag2 folder)
    :ivar files: the MCAP files read
    :ivar profile: MCAP profile of the first file (``ros2``)
    :ivar library: writer library of the first file
    :ivar topics: dict topic -> :class:`TopicInfo` for every topic in the bag
    :ivar data: dict topic -> :class:`TopicData` for the topics read
    :ivar metadata: dict name -> dict of every MCAP metadata record
    :ivar start_ns: first log time (ns), or None for an empty bag
    :ivar end_ns: last log time (ns), or None
    :ivar damage: list of ``(file, byte offset, what)`` skipped in recover mode
    """

    def __init__(self, path):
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
    def message_count(self):
        """Return the number of messages in the bag (all topics)."""
        return sum(t.count for t in self.topics.values())

    @property
    def duration_s(self):
        """Return last minus first log time, in s (0 for an empty bag)."""
        if self.start_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) * 1e-9

    @property
    def setup(self):
        """Return the ``tissue_force_setup`` metadata record (dict of str), or None."""
        return self.metadata.get(SETUP_RECORD)

    def topics_of_type(self, type_name):
        """Return the names of the topics of ``type_name`` (``pkg/msg/Type``)."""
        return sorted(n for n, t in self.topics.items() if t.type == type_name)
