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

"""The one exception the bag layer raises for damaged, empty or inconsistent recordings."""

from __future__ import annotations

import os


class BagError(ValueError):
    """
    A bag cannot be read or does not hold what the analysis needs.

    The message names the file and, where they are known, the topic and the byte offset of the
    damage. The same facts are kept as attributes so that callers need not parse the text.

    Parameters
    ----------
    reason : str
        What is wrong (the message without the location prefix).
    path : str or os.PathLike, optional
        Path of the bag (file or rosbag2 folder).
    topic : str, optional
        Topic concerned.
    offset : int, optional
        Byte offset in the file where the problem was found.

    Attributes
    ----------
    path : str or None
        Path of the bag (file or rosbag2 folder), or ``None``.
    topic : str or None
        Topic concerned, or ``None``.
    offset : int or None
        Byte offset in the file where the problem was found, or ``None``.
    reason : str
        The message without the location prefix.

    """

    def __init__(self, reason: object, path: str | os.PathLike[str] | None = None,
                 topic: str | None = None, offset: int | None = None) -> None:
        self.reason = str(reason)
        self.path = None if path is None else str(path)
        self.topic = topic
        self.offset = None if offset is None else int(offset)
        where = []
        if self.path is not None:
            where.append(self.path)
        if topic is not None:
            where.append(f'topic {topic}')
        if self.offset is not None:
            where.append(f'byte {self.offset}')
        prefix = ', '.join(where)
        super().__init__(f'{prefix}: {self.reason}' if prefix else self.reason)
