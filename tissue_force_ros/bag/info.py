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

"""What a bag holds, the setup used and the insertions found (``tissue-force info``)."""

from __future__ import annotations

from collections.abc import Mapping
from datetime import datetime, timezone
import os

from .errors import BagError
from .msgdefs import POSE_STAMPED, WRENCH_STAMPED
from .reader import bag_files, read_bag
from .trials import analyse_bag

#: JSON schema id of :func:`bag_info`'s output list
SCHEMA_ID = 'tissue_force.info/1'


def bag_info(path: str | os.PathLike[str], setup: Mapping | None = None,
             topics: Mapping[str, str] | None = None, recover: bool = False,
             position_unit: str | None = None) -> dict:
    """
    Describe one bag as an ``info-1`` object (SPEC section 6), with extra keys.

    Required keys: ``bag``, ``topics`` ({name: {type, count}}), ``duration_s``, ``setup``
    (``source`` is ``metadata``, ``estimated``, ``options``, or ``none`` when no insertion can
    be analysed) and ``insertions`` ([{t_start, t_end, max_depth_m, peak_force_n}], times in s
    from the bag's first sample). Extras: files, size, message count, start/end, profile,
    library, compression, and ``setup.note`` when there is no analysis.

    Parameters
    ----------
    path : str or os.PathLike
        ``.mcap`` file or rosbag2 folder.
    setup : mapping, optional
        Setup overriding the metadata record, as for :func:`.trials.load_trials`.
    topics : mapping, optional
        ``{'pose': ..., 'twist': ..., 'wrench': ...}`` topic names.
    recover : bool, default False
        Read a damaged bag in recover mode.
    position_unit : {None, 'm', 'mm'}, optional
        As for :func:`.trials.load_trials`.

    Returns
    -------
    dict
        The ``info-1`` object.

    Raises
    ------
    BagError
        When the bag itself cannot be read.

    """
    path = os.fspath(path)
    bag = read_bag(path, topics=[], recover=recover)
    files = bag_files(path)
    out = {
        'bag': path,
        'files': [str(f) for f in files],
        'size_bytes': int(sum(os.path.getsize(f) for f in files)),
        'profile': bag.profile,
        'library': bag.library,
        'message_count': int(bag.message_count),
        'start_ns': bag.start_ns,
        'end_ns': bag.end_ns,
        'duration_s': float(bag.duration_s),
        'topics': {name: {'type': t.type, 'count': int(t.count),
                          'serialization_format': t.message_encoding}
                   for name, t in sorted(bag.topics.items())},
        'setup': {'source': 'none'},
        'insertions': [],
    }
    if bag.damage:
        out['damage'] = [{'file': f, 'offset': o, 'what': w} for f, o, w in bag.damage]
    if bag.setup is not None:
        out['setup_record'] = dict(bag.setup)
    has_pose = bool(bag.topics_of_type(POSE_STAMPED))
    has_wrench = bool(bag.topics_of_type(WRENCH_STAMPED))
    if not (has_pose and has_wrench):
        missing = [n for n, ok in (('pose', has_pose), ('wrench', has_wrench)) if not ok]
        out['setup']['note'] = (f'no {" and no ".join(missing)} topic: no insertion analysis'
                                if bag.topics else 'empty bag')
        return out
    try:
        trials, info = analyse_bag(path, setup=setup, topics=topics, recover=recover,
                                   position_unit=position_unit)
    except BagError as exc:
        out['setup']['note'] = 'insertion analysis failed'
        out['setup']['error'] = str(exc)
        return out
    out['setup'] = dict(info)
    out['insertions'] = [t.summary() for t in trials]
    for ins, t in zip(out['insertions'], trials):
        ins['segments'] = [{'label': lab, 't_start': float(t.t[a]), 't_end': float(t.t[b - 1])}
                           for lab, a, b in t.segments]
    return out


def _stamp(ns):
    if ns is None:
        return '-'
    sec, frac = divmod(int(ns), 1_000_000_000)
    dt = datetime.fromtimestamp(sec, tz=timezone.utc)
    return f'{dt:%b %d %Y %H:%M:%S}.{frac // 1_000_000:03d} ({sec}.{frac:09d})'


def _size(n):
    for unit in ('B', 'KiB', 'MiB', 'GiB'):
        if n < 1024 or unit == 'GiB':
            return f'{n:.1f} {unit}' if unit != 'B' else f'{n} B'
        n /= 1024.0
    return f'{n} B'


def format_info(info: dict) -> str:
    """
    Return the human-readable report of one :func:`bag_info` object (like ros2 bag info).

    Parameters
    ----------
    info : dict
        A :func:`bag_info` object.

    Returns
    -------
    str
        The report, several lines.

    """
    lab = '{:<19s}'.format
    lines = [lab('Files:') + ('\n' + ' ' * 19).join(info['files']),
             lab('Bag size:') + _size(info['size_bytes']),
             lab('Storage id:') + f'mcap (profile {info["profile"]}, {info["library"]})',
             lab('Duration:') + f'{info["duration_s"]:.9f}s',
             lab('Start:') + _stamp(info['start_ns']),
             lab('End:') + _stamp(info['end_ns']),
             lab('Messages:') + str(info['message_count'])]
    topics = [f'Topic: {n} | Type: {t["type"]} | Count: {t["count"]} | '
              f'Serialization Format: {t["serialization_format"]}'
              for n, t in info['topics'].items()] or ['(none)']
    lines.append(lab('Topic information:') + ('\n' + ' ' * 19).join(topics))
    s = info['setup']
    if s['source'] == 'none':
        text = 'none'
        if s.get('note'):
            text += f' ({s["note"]})'
        if s.get('error'):
            text += f'\n{"":19s}{s["error"]}'
        lines.append(lab('Setup:') + text)
    else:
        est = f', estimated: {", ".join(s["estimated"])}' if s.get('estimated') else ''
        lines.append(lab('Setup:') + f'{s["source"]}{est}; frame {s["frame"]!r}')
        lines.append(lab('  entry point:') + ' '.join(f'{v:.6g}' for v in s['entry_point'])
                     + ' m')
        lines.append(lab('  axis:') + ' '.join(f'{v:.6g}' for v in s['axis']))
        lines.append(lab('  topics:') + ', '.join(f'{k} {v}' for k, v in s['topics'].items()
                                                  if v))
        for w in s.get('warnings', []):
            lines.append(lab('  warning:') + w)
    lines.append(lab('Insertions:') + str(len(info['insertions'])))
    if info['insertions']:
        lines.append(f'{"":19s}{"#":>3s} {"start s":>10s} {"end s":>10s} {"max depth mm":>13s} '
                     f'{"peak force N":>13s}  segments')
        for k, ins in enumerate(info['insertions']):
            seg = ' '.join(g['label'] for g in ins.get('segments', []))
            lines.append(f'{"":19s}{k:3d} {ins["t_start"]:10.3f} {ins["t_end"]:10.3f} '
                         f'{ins["max_depth_m"] * 1e3:13.3f} {ins["peak_force_n"]:13.3f}  {seg}')
    for d in info.get('damage', []):
        lines.append(lab('Damage:') + f'byte {d["offset"]}: {d["what"]}')
    return '\n'.join(lines)
