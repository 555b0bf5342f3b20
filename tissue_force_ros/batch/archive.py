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
An archive of recordings: the bags under the given paths, and their groups.

A bag is an ``.mcap`` file or a rosbag2 folder (a folder holding ``metadata.yaml``). Folders are
searched recursively in name order; names starting with ``.`` (temporary files of the atomic
writers) are skipped. One group is one set of bags that one ``identify`` and one ``diagnose``
run analyses together.
"""

from dataclasses import dataclass, field
import os
import re

#: the ways bags are grouped (``--group-by``)
GROUP_BY = ('bag', 'folder', 'specimen-metadata')


@dataclass
class Group:
    """
    One group of bags.

    :ivar name: unique name, also the name of the group's output folder
    :ivar bags: absolute paths of the bags, in name order
    :ivar problem: why the group cannot be analysed (e.g. a bag without a specimen record), or
        ``None``
    """

    name: str
    bags: list = field(default_factory=list)
    problem: str | None = None


def _is_rosbag2_folder(path: str) -> bool:
    return os.path.isfile(os.path.join(path, 'metadata.yaml'))


def find_bags(paths) -> list:
    """
    Return the absolute paths of every bag under ``paths`` (files or folders), without repeats.

    :raises ValueError: a path is neither a bag file nor a folder, or nothing is found
    """
    found = []
    for p in paths:
        p = os.path.abspath(os.fspath(p))
        if os.path.isfile(p):
            found.append(p)
        elif os.path.isdir(p):
            if _is_rosbag2_folder(p):
                found.append(p)
                continue
            for root, dirs, files in os.walk(p):
                dirs[:] = sorted(d for d in dirs if not d.startswith('.'))
                for d in list(dirs):
                    if _is_rosbag2_folder(os.path.join(root, d)):
                        found.append(os.path.join(root, d))
                        dirs.remove(d)
                found.extend(os.path.join(root, f) for f in sorted(files)
                             if f.endswith('.mcap') and not f.startswith('.'))
        else:
            raise ValueError(f'{p}: no such file or folder')
    seen, out = set(), []
    for bag in found:
        key = os.path.realpath(bag)
        if key not in seen:
            seen.add(key)
            out.append(bag)
    if not out:
        raise ValueError('no bag found (an .mcap file or a rosbag2 folder) under '
                         + ', '.join(os.fspath(p) for p in paths))
    return out


def safe_name(text: str) -> str:
    """Return ``text`` as a folder name: ``/`` becomes ``__``, other odd characters ``_``."""
    text = str(text).strip().replace(os.sep, '__').replace('/', '__')
    text = re.sub(r'[^A-Za-z0-9._+-]', '_', text).lstrip('.')
    return text or '_'


def _unique(names) -> list:
    out, used = [], set()
    for n in names:
        k, cand = 1, n
        while cand in used:
            k += 1
            cand = f'{n}-{k}'
        used.add(cand)
        out.append(cand)
    return out


def _relative(paths) -> list:
    """Return ``paths`` relative to their common folder (``.mcap`` dropped)."""
    if len(paths) == 1:
        base = os.path.dirname(paths[0])
    else:
        base = os.path.commonpath(paths)
        if base in paths:
            base = os.path.dirname(base)
    rel = [os.path.relpath(p, base) for p in paths]
    return [r[:-5] if r.endswith('.mcap') else r for r in rel]


def group_bags(bags, group_by: str, specimen_of=None) -> list:
    """
    Return the :class:`Group` s of ``bags`` (absolute paths) by ``group_by`` (:data:`GROUP_BY`).

    ``bag``: one group a bag, named by its path below the bags' common folder. ``folder``: the
    bags of one folder (a rosbag2 folder counts as a bag of its parent). ``specimen-metadata``:
    the bags of one specimen ``id`` (``bag/specimen.py``); bags without the record make one
    group that is reported as failed, ``(no specimen record)``. ``specimen_of(path)`` returns a
    bag's id (default :func:`~tissue_force_ros.bag.specimen.read_specimen`); a bag it cannot
    read makes a failed group of its own.
    """
    if group_by not in GROUP_BY:
        raise ValueError(f'group_by {group_by!r}: one of {", ".join(GROUP_BY)}')
    bags = [os.path.abspath(b) for b in bags]
    if group_by == 'bag':
        return [Group(n, [b]) for n, b in zip(_unique(map(safe_name, _relative(bags))), bags)]
    if group_by == 'folder':
        folders = {}
        for b in bags:
            folders.setdefault(os.path.dirname(b), []).append(b)
        keys = list(folders)
        names = _relative(keys)
        return [Group(n, sorted(folders[k]))
                for n, k in zip(_unique(map(safe_name, names)), keys)]
    if specimen_of is None:
        from ..bag.specimen import read_specimen
        specimen_of = read_specimen
    by_id, missing, broken = {}, [], []
    for b in bags:
        try:
            sid = specimen_of(b)
        except ValueError as exc:          # BagError is a ValueError
            broken.append(Group(safe_name(_relative([b])[0]), [b],
                                f'specimen record unreadable: {exc}'))
            continue
        if sid is None:
            missing.append(b)
        else:
            by_id.setdefault(sid, []).append(b)
    ids = sorted(by_id)
    groups = [Group(n, sorted(by_id[i])) for n, i in zip(_unique(map(safe_name, ids)), ids)]
    if missing:
        groups.append(Group('_no_specimen', missing,
                            f'{len(missing)} bag(s) without a tissue_force_specimen record '
                            '(write it with simulate/import-csv --specimen ID)'))
    groups.extend(broken)
    names = _unique(g.name for g in groups)
    for g, n in zip(groups, names):
        g.name = n
    return groups


__all__ = ['find_bags', 'Group', 'GROUP_BY', 'group_bags', 'safe_name']
