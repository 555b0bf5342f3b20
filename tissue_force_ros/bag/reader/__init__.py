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
Read MCAP bags into numpy arrays, fast, and say exactly where a damaged file is damaged.

:func:`read_bag` parses the MCAP record stream itself (no per-message Python on the fast path):
it takes the chunk indexes from the summary, decompresses each chunk that holds a chosen topic
(zstd, lz4 or none), checks its CRC, takes the message offsets from the chunk's message indexes
and decodes the fixed-layout stamped geometry messages of a whole chunk at once through numpy
structured dtypes (see :mod:`..cdr`). Other message types are decoded one by one with
``mcap_ros2``'s generic CDR decoder.

Strict mode (default) raises :class:`BagError` on any damage: bad magic, a missing footer
(truncated file), summary or chunk CRC mismatches, undecodable chunks, inconsistent indexes,
malformed messages. ``recover=True`` works like ``ros2 bag reindex``: it ignores the indexes,
scans the records linearly, resynchronises after damage, and keeps every message of every chunk
whose CRC (or, for unchecked chunks, structure) is intact; what was skipped is listed in
:attr:`BagData.damage`.

The package's modules follow the seams of the work: :mod:`.index` (the strict read through the
summary), :mod:`.recover` (the linear scan and recovery), :mod:`.decode` (messages to arrays),
:mod:`.mcapfile` (what both reads share) and :mod:`.data` (the result types).
"""

from __future__ import annotations

from collections.abc import Iterable
import os
from pathlib import Path
import re

from .data import BagData, TopicData, TopicInfo
from .decode import assemble, GEOMETRY_TYPES
from .index import IndexedFile
from .recover import ScanningFile
from ..errors import BagError
from ..msgdefs import normalize_type

__all__ = ['BagData', 'bag_files', 'GEOMETRY_TYPES', 'read_bag', 'TopicData', 'TopicInfo']


def _natural_key(p):
    return [int(s) if s.isdigit() else s for s in re.split(r'(\d+)', p.name)]


def bag_files(path: str | os.PathLike[str]) -> list[Path]:
    """
    Return the MCAP files of a bag: the file itself, or the parts of a rosbag2 folder.

    A folder's parts come from its ``metadata.yaml`` (``relative_file_paths``) when it has one,
    else from its ``*.mcap`` files in natural order.

    Parameters
    ----------
    path : str or os.PathLike
        ``.mcap`` file or rosbag2 folder.

    Returns
    -------
    list of pathlib.Path
        The MCAP files, in order.

    Raises
    ------
    BagError
        If ``path`` does not exist, its ``metadata.yaml`` does not parse or lists missing
        files, or the folder holds no ``.mcap`` file.

    """
    p = Path(path)
    if not p.exists():
        raise BagError('no such file or folder', p)
    if p.is_file():
        return [p]
    meta = p / 'metadata.yaml'
    files = []
    if meta.is_file():
        import yaml
        try:
            info = yaml.safe_load(meta.read_text()) or {}
            rel = info.get('rosbag2_bagfile_information', {}).get('relative_file_paths') or []
        except (yaml.YAMLError, AttributeError) as exc:
            raise BagError(f'metadata.yaml does not parse: {exc}', p) from None
        files = [p / r for r in rel if (p / r).suffix == '.mcap']
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise BagError(f'metadata.yaml lists missing files: {", ".join(missing)}', p)
    if not files:
        files = sorted(p.glob('*.mcap'), key=_natural_key)
    if not files:
        raise BagError('folder holds no .mcap file', p)
    return files


class _File(IndexedFile, ScanningFile):
    """One MCAP file: read through its summary, or scanned (recover mode, or no summary)."""


def read_bag(path: str | os.PathLike[str], topics: str | Iterable[str] | None = None,
             recover: bool = False) -> BagData:
    """
    Read a bag (an ``.mcap`` file or a rosbag2 folder of split ``.mcap`` parts) into arrays.

    Parameters
    ----------
    path : str or os.PathLike
        ``.mcap`` file or rosbag2 folder.
    topics : str or iterable of str, optional
        ``None`` reads every topic of a stamped geometry type (PoseStamped, TwistStamped,
        WrenchStamped); a list reads exactly those topics (other types through the generic
        decoder); ``[]`` reads only the summary (topics, counts, metadata); a str is one
        topic.
    recover : bool, default False
        Ignore indexes, scan linearly and keep every intact message (see module doc).

    Returns
    -------
    BagData
        The bag's topics, metadata and arrays.

    Raises
    ------
    BagError
        On damage (strict mode), on missing topics, or when nothing is readable.

    """
    files = bag_files(path)
    if isinstance(topics, str):
        topics = [topics]
    want = None if topics is None else list(topics)

    def select(channel, schemas):
        if want is None:
            s = schemas.get(channel.schema_id)
            return (s is not None and normalize_type(s.name) in GEOMETRY_TYPES
                    and channel.message_encoding == 'cdr')
        return channel.topic in want

    result = BagData(path)
    parts = {}
    starts, ends = [], []
    for file in files:
        f = _File(file, recover)
        try:
            if recover or not f.read_indexed(select):
                f.scan(select)
            f.finish()
            for topic, p in f.parts.items():
                parts.setdefault(topic, []).extend(p)
            result.files.append(str(file))
            if result.profile is None:
                result.profile, result.library = f.profile, f.library
            result.damage.extend(f.damage)
            for name, value in f.metadata.items():
                result.metadata.setdefault(name, value)
            for cid, ch in f.channels.items():
                schema = f.schemas.get(ch.schema_id)
                sname = schema.name if schema else ''
                info = result.topics.get(ch.topic)
                if info is None:
                    result.topics[ch.topic] = TopicInfo(ch.topic, normalize_type(sname), sname,
                                                        ch.message_encoding, 0)
                    info = result.topics[ch.topic]
                info.count += f.counts.get(cid, 0)
            if f.t_range is not None:
                starts.append(f.t_range[0])
                ends.append(f.t_range[1])
        finally:
            f.close()
    if want:
        missing = [t for t in want if t not in result.topics]
        if missing:
            raise BagError(f'topic(s) {", ".join(missing)} not in the bag; it has: '
                           f'{", ".join(sorted(result.topics)) or "no topics"}', path,
                           missing[0])
    for topic, p in parts.items():
        if p:
            result.data[topic] = assemble(topic, p)
    if result.data and all(len(d) for d in result.data.values()):
        starts += [int(d.log_time[0]) for d in result.data.values()]
        ends += [int(d.log_time[-1]) for d in result.data.values()]
    if starts:
        result.start_ns, result.end_ns = int(min(starts)), int(max(ends))
    if recover and not result.topics and result.damage:
        raise BagError('nothing could be recovered: ' + '; '.join(
            f'byte {o}: {r}' for _, o, r in result.damage[:3]), path)
    return result
