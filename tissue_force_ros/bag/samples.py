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
Bad samples inside good bags: non-finite values, implausible magnitudes, stamps out of order.

:func:`sample_report` counts, per topic, the messages holding NaN or inf (``nonfinite``), the
messages with a value beyond :data:`LIMITS` (``implausible``, e.g. a position of 1e308 m) and the
messages whose ``header.stamp`` goes back in time (``out_of_order``: the fewest messages whose
removal leaves the stamps non-decreasing), each with the index of the first one (message
order in the topic, 0-based).

:func:`prepare_bags` is what ``identify`` and ``diagnose`` call before a fit: every bag whose
stamped geometry topics hold such messages is copied, without them, into a temporary folder
(metadata records kept), so that the trial detection and the fits see only good samples; a
one-line note per topic says what was left out. When less than :data:`MIN_KEEP` of a topic
is left, it stops with a clear message instead. :func:`describe_damage` gives the one message
used for a damaged file: every damaged place, by byte offset, as a recover-mode scan finds it.
"""

from __future__ import annotations

from bisect import bisect_right
from collections.abc import Callable, Iterable
from dataclasses import dataclass
import os

import numpy as np
from numpy.typing import ArrayLike

from . import cdr
from .errors import BagError
from .reader import BagData, read_bag, TopicData

#: largest plausible magnitude of each field, SI (m, unitless, m/s, rad/s, N, N m)
LIMITS = {'position': 1.0e3, 'orientation': 10.0, 'linear': 1.0e3, 'angular': 1.0e6,
          'force': 1.0e6, 'torque': 1.0e6}

#: smallest fraction of a topic's messages that must be left for an analysis
MIN_KEEP = 0.5


@dataclass
class TopicSamples:
    """
    What is wrong with the samples of one topic (indices: message order, 0-based).

    Attributes
    ----------
    topic : str
        Topic name.
    count : int
        Messages on the topic.
    nonfinite : int
        Messages holding NaN or inf.
    first_nonfinite : int or None
        Index of the first of them.
    implausible : int
        Messages with a value beyond :data:`LIMITS`.
    first_implausible : int or None
        Index of the first of them.
    out_of_order : int
        The fewest messages whose removal leaves the stamps non-decreasing.
    first_out_of_order : int or None
        Index of the first of them.

    """

    topic: str
    count: int
    nonfinite: int = 0
    first_nonfinite: int = None
    implausible: int = 0
    first_implausible: int = None
    out_of_order: int = 0
    first_out_of_order: int = None

    @property
    def bad(self) -> int:
        """Return the number of messages that an analysis leaves out."""
        return self.nonfinite + self.implausible + self.out_of_order

    def text(self) -> str:
        """
        Return a one-line description, e.g. ``/tool/wrench: 5 of 2321 messages ...``.

        Returns
        -------
        str
            The description.

        """
        parts = []
        if self.nonfinite:
            parts.append(f'{self.nonfinite} with NaN or inf (first: message '
                         f'{self.first_nonfinite})')
        if self.implausible:
            parts.append(f'{self.implausible} with implausible magnitudes (first: message '
                         f'{self.first_implausible})')
        if self.out_of_order:
            parts.append(f'{self.out_of_order} with header stamps out of order (first: '
                         f'message {self.first_out_of_order})')
        return f'{self.topic}: {self.count} messages' + (', ' + '; '.join(parts)
                                                         if parts else ', all good')

    def as_dict(self) -> dict:
        """
        Return the counts as a JSON-ready dict (``None`` where there is no such message).

        Returns
        -------
        dict
            The counts and first indices by name.

        """
        return {'count': self.count, 'nonfinite': self.nonfinite,
                'first_nonfinite': self.first_nonfinite, 'implausible': self.implausible,
                'first_implausible': self.first_implausible, 'out_of_order': self.out_of_order,
                'first_out_of_order': self.first_out_of_order}


def _first(mask):
    idx = np.flatnonzero(mask)
    return int(idx[0]) if len(idx) else None


def nondecreasing_keep(stamps: ArrayLike) -> np.ndarray:
    """
    Return a bool mask of the longest non-decreasing subsequence of ``stamps``.

    Removing the others is the fewest removals that leave the stamps in order (one wild stamp
    costs one message, not every message after it). O(n log n); O(n) when already in order.

    Parameters
    ----------
    stamps : array_like
        (n,) stamps (any unit).

    Returns
    -------
    numpy.ndarray
        (n,) bool, True for the messages kept.

    """
    st = np.asarray(stamps)
    n = len(st)
    keep = np.ones(n, dtype=bool)
    if n < 2 or not np.any(np.diff(st) < 0):
        return keep
    tails, tail_idx = [], []
    prev = np.full(n, -1, dtype=np.int64)
    for i, s in enumerate(st.tolist()):
        j = bisect_right(tails, s)
        if j == len(tails):
            tails.append(s)
            tail_idx.append(i)
        else:
            tails[j] = s
            tail_idx[j] = i
        prev[i] = tail_idx[j - 1] if j else -1
    keep[:] = False
    i = tail_idx[-1]
    while i >= 0:
        keep[i] = True
        i = prev[i]
    return keep


def topic_masks(data: TopicData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return ``(nonfinite, implausible, out_of_order)`` bool masks of one :class:`TopicData`.

    Out of order is judged on the messages that are neither non-finite nor implausible.

    Parameters
    ----------
    data : TopicData
        One topic of a stamped geometry type.

    Returns
    -------
    nonfinite, implausible, out_of_order : numpy.ndarray
        (n,) bool masks (a message is in at most one of them).

    """
    n = len(data)
    nonfinite = np.zeros(n, dtype=bool)
    implausible = np.zeros(n, dtype=bool)
    for name, _ in cdr.LAYOUTS.get(data.type, ()):
        arr = np.asarray(data.fields[name], dtype=np.float64).reshape(n, -1)
        fin = np.isfinite(arr)
        nonfinite |= ~fin.all(axis=1)
        with np.errstate(invalid='ignore'):
            implausible |= (fin & (np.abs(arr) > LIMITS.get(name, np.inf))).any(axis=1)
    implausible &= ~nonfinite
    good = ~(nonfinite | implausible)
    out_of_order = np.zeros(n, dtype=bool)
    idx = np.flatnonzero(good)
    if len(idx) > 1:
        out_of_order[idx[~nondecreasing_keep(data.stamp_ns[idx])]] = True
    return nonfinite, implausible, out_of_order


def sample_report(bag: BagData) -> dict[str, TopicSamples]:
    """
    Return ``{topic: TopicSamples}`` for every stamped geometry topic read in ``bag``.

    Parameters
    ----------
    bag : BagData
        A bag as :func:`.read_bag` returns it.

    Returns
    -------
    dict of str to TopicSamples
        One report per stamped geometry topic, by name.

    """
    out = {}
    for name, d in sorted(bag.data.items()):
        if d.type not in cdr.LAYOUTS:
            continue
        nf, im, oo = topic_masks(d)
        out[name] = TopicSamples(name, len(d), int(nf.sum()), _first(nf), int(im.sum()),
                                 _first(im), int(oo.sum()), _first(oo))
    return out


def write_clean_copy(bag: BagData, out_path: str | os.PathLike[str]) -> dict[str, TopicSamples]:
    """
    Write the stamped geometry topics of ``bag`` without their bad messages to ``out_path``.

    Every metadata record is copied.

    Parameters
    ----------
    bag : BagData
        The bag read.
    out_path : str or os.PathLike
        The MCAP file to write.

    Returns
    -------
    dict of str to TopicSamples
        ``{topic: TopicSamples}`` of what was left out.

    Raises
    ------
    BagError
        When less than :data:`MIN_KEEP` of a topic (or fewer than 2 messages) would be left.

    """
    from .writer import BagWriter
    report = sample_report(bag)
    with BagWriter(out_path) as w:
        for name, mapping in bag.metadata.items():
            w.write_metadata(name, mapping)
        for topic, rep in report.items():
            d = bag.data[topic]
            nf, im, oo = topic_masks(d)
            keep = ~(nf | im | oo)
            left = int(keep.sum())
            if left < 2 or left < MIN_KEEP * len(d):
                raise BagError(f'{rep.text()}: only {left} good message(s) left, too few to '
                               'analyse', bag.path, topic)
            values = {f: np.asarray(d.fields[f])[keep] for f, _ in cdr.LAYOUTS[d.type]}
            w.write_stamped(d.type, topic, d.stamp_ns[keep], values,
                            [str(f) for f in np.asarray(d.frame_id)[keep]],
                            log_time_ns=d.log_time[keep], publish_time_ns=d.publish_time[keep])
    return report


def damage_places(damage: Iterable[tuple[str, int, str]]) -> list[tuple[int, str]]:
    """
    Return ``[(offset, what)]`` of a recover read's ``damage`` list, one entry per place.

    The reader notes where it resumed after a damaged place as an entry of its own at the
    same offset; it is folded into the place (``..., resumed at byte N``).

    Parameters
    ----------
    damage : iterable of tuple
        ``(file, byte offset, what)`` entries, as :attr:`BagData.damage`.

    Returns
    -------
    list of tuple
        ``(byte offset, what)``, one per damaged place.

    """
    places = []
    for _, off, what in damage:
        if places and places[-1][0] == off and what.startswith('resynchronised at byte '):
            places[-1] = (off, places[-1][1] + ', resumed at byte '
                          + what[len('resynchronised at byte '):])
        else:
            places.append((off, what))
    return places


def scan_damage(path: str | os.PathLike[str]) -> tuple[list[tuple[int, str]], int]:
    """
    Return ``(places, kept)`` of a recover-mode scan of ``path``.

    The damaged places (:func:`damage_places`) and the number of intact stamped messages it keeps.

    Parameters
    ----------
    path : str or os.PathLike
        The bag.

    Returns
    -------
    places : list of tuple
        ``(byte offset, what)`` of each damaged place.
    kept : int
        Intact stamped messages the scan keeps.

    Raises
    ------
    BagError
        When not even a recover read finds anything.

    """
    bag = read_bag(path, topics=None, recover=True)
    return damage_places(bag.damage), sum(len(d) for d in bag.data.values())


def describe_damage(path: str | os.PathLike[str], limit: int = 3) -> str:
    """
    Return one line naming every damaged place of a bag (byte offsets), from a recover scan.

    ``''`` when the scan finds no damage.

    Parameters
    ----------
    path : str or os.PathLike
        The bag.
    limit : int, default 3
        The most places named (the others are counted).

    Returns
    -------
    str
        The line; the scan's own reason when not even it finds anything.

    """
    try:
        places, kept = scan_damage(path)
    except BagError as exc:
        return exc.reason
    if not places:
        return ''
    parts = [f'byte {off}: {what}' for off, what in places[:limit]]
    more = f' (and {len(places) - limit} more)' if len(places) > limit else ''
    return (f'damaged at {"; ".join(parts)}{more}; a recover-mode read keeps {kept} intact '
            'stamped message(s)')


def damaged_bag_error(exc: BagError, recover_option: str = '--recover') -> BagError:
    """
    Return the consistent :class:`BagError` for a strict read that failed on damage ``exc``.

    The message names every damaged place by byte offset, as a recover-mode scan finds them
    (:func:`describe_damage`), and says that ``recover_option`` keeps the intact messages;
    its ``offset`` is the first damaged place. An error that is not damage (no offset) is
    returned as it is.

    Parameters
    ----------
    exc : BagError
        The strict read's error.
    recover_option : str, default '--recover'
        How the caller's user asks for recover mode, for the message.

    Returns
    -------
    BagError
        The error to raise (``exc`` itself when it is not damage).

    """
    if exc.offset is None or exc.path is None or not os.path.exists(exc.path):
        return exc
    try:
        places, kept = scan_damage(exc.path)
    except BagError as scan:
        return BagError(f'damaged: {exc.reason.split("; read with recover=True")[0]}; '
                        f'a recover-mode read keeps nothing ({scan.reason})', exc.path,
                        offset=exc.offset)
    if not places:
        return exc
    first, what = places[0]
    others = '; '.join(f'byte {off}: {w}' for off, w in places[1:4])
    more = f' (and {len(places) - 4} more)' if len(places) > 4 else ''
    return BagError(f'damaged: {what}' + (f'; also at {others}{more}' if others else '')
                    + f'; {recover_option} keeps the {kept} intact stamped message(s)',
                    exc.path, offset=first)


def prepare_bags(paths: Iterable[str | os.PathLike[str]], workdir: str | os.PathLike[str],
                 recover: bool = False, note: Callable[[str], object] | None = None
                 ) -> tuple[list[str], list[dict[str, TopicSamples]]]:
    """
    Return the paths to analyse: each bag as is, or a copy without its bad samples.

    Parameters
    ----------
    paths : iterable of str or os.PathLike
        The bags.
    workdir : str or os.PathLike
        Folder for the copies (temporary; the caller removes it).
    recover : bool, default False
        Read damaged bags in recover mode (the copies then hold only the intact messages, so
        that the analysis needs no recover mode of its own).
    note : callable, optional
        Called with one line per topic with bad samples (and per damaged bag).

    Returns
    -------
    paths : list of str
        The paths to analyse, in order.
    reports : list of dict
        ``reports[k]`` is ``{topic: TopicSamples}`` of bag ``k``.

    Raises
    ------
    BagError
        Damage in strict mode (the consistent message of :func:`damaged_bag_error`), or too
        few good samples left.

    """
    note = note or (lambda text: None)
    out, reports = [], []
    for k, path in enumerate(paths):
        path = os.fspath(path)
        try:
            bag = read_bag(path, topics=None, recover=recover)
        except BagError as exc:
            raise damaged_bag_error(exc) from None
        rep = sample_report(bag)
        reports.append(rep)
        for r in rep.values():
            if r.bad:
                note(f'{path}: {r.text()}: left out')
        if bag.damage:
            places = damage_places(bag.damage)
            note(f'{path}: recover mode: {len(places)} damaged place(s) skipped (first at '
                 f'byte {places[0][0]}: {places[0][1]})')
        if any(r.bad for r in rep.values()) or bag.damage:
            stem = os.path.splitext(os.path.basename(os.path.normpath(path)))[0]
            copy = os.path.join(workdir, f'{k:03d}_{stem}.mcap')
            write_clean_copy(bag, copy)
            out.append(copy)
        else:
            out.append(path)
    return out, reports


__all__ = ['LIMITS', 'MIN_KEEP', 'TopicSamples', 'damage_places', 'damaged_bag_error',
           'describe_damage', 'scan_damage',
           'nondecreasing_keep', 'prepare_bags', 'sample_report', 'topic_masks',
           'write_clean_copy']
