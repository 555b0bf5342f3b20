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
The specimen record of a bag: which specimen (tissue sample, animal, phantom) it was recorded on.

An MCAP metadata record named ``tissue_force_specimen`` with one required key, ``id`` (a
non-empty line of at most 128 printable characters, e.g. ``sheep-07-left``). ``simulate`` and
``import-csv`` write it with ``--specimen ID``; ``tissue-force batch --group-by
specimen-metadata`` puts the bags of one ``id`` in one group. Other keys are kept by readers and
ignored by the package.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .writer import BagWriter

#: name of the MCAP metadata record that names the specimen of a bag
SPECIMEN_RECORD = 'tissue_force_specimen'
#: key of the specimen identifier inside :data:`SPECIMEN_RECORD`
SPECIMEN_KEY = 'id'
#: longest identifier accepted, characters
MAX_ID_LENGTH = 128


def check_specimen_id(text: object) -> str:
    """
    Return ``text`` stripped when it is a valid specimen identifier.

    Parameters
    ----------
    text : str
        The identifier (converted with ``str``).

    Returns
    -------
    str
        The identifier, stripped.

    Raises
    ------
    ValueError
        Empty, longer than :data:`MAX_ID_LENGTH`, or holding a control character (a line
        break, a tab).

    """
    value = str(text).strip()
    if not value:
        raise ValueError('specimen id is empty')
    if len(value) > MAX_ID_LENGTH:
        raise ValueError(f'specimen id {value[:20]!r}...: longer than {MAX_ID_LENGTH} '
                         'characters')
    if not value.isprintable():
        raise ValueError(f'specimen id {value!r}: holds a control character')
    return value


def write_specimen(writer: BagWriter, specimen_id: str, **extra: object) -> None:
    """
    Write the specimen record with ``id`` (checked) and any ``extra`` str keys to ``writer``.

    Parameters
    ----------
    writer : BagWriter
        An open writer.
    specimen_id : str
        The identifier (:func:`check_specimen_id`).
    **extra : object
        Further entries of the record, written as ``str``.

    Raises
    ------
    ValueError
        If ``specimen_id`` is not a valid identifier.

    """
    record = {SPECIMEN_KEY: check_specimen_id(specimen_id)}
    record.update({str(k): str(v) for k, v in extra.items()})
    writer.write_metadata(SPECIMEN_RECORD, record)


def read_specimen(path: str | os.PathLike[str]) -> str | None:
    """
    Return the specimen ``id`` of the bag at ``path`` (file or rosbag2 folder), or ``None``.

    Reads the summary only (no messages). A rosbag2 folder whose parts name different
    specimens is refused.

    Parameters
    ----------
    path : str or os.PathLike
        The bag.

    Returns
    -------
    str or None
        The specimen id, None when the bag has no specimen record.

    Raises
    ------
    BagError
        The bag cannot be read, or its parts disagree.

    """
    from .errors import BagError
    from .reader import bag_files, read_bag
    ids = set()
    for part in bag_files(path):
        record = read_bag(part, topics=[]).metadata.get(SPECIMEN_RECORD) or {}
        if record.get(SPECIMEN_KEY) is not None:
            ids.add(str(record[SPECIMEN_KEY]).strip())
    if len(ids) > 1:
        raise BagError(f'its parts name several specimens ({", ".join(sorted(ids))})',
                       os.fspath(path))
    return ids.pop() if ids else None


__all__ = ['check_specimen_id', 'MAX_ID_LENGTH', 'read_specimen', 'SPECIMEN_KEY',
           'SPECIMEN_RECORD', 'write_specimen']
