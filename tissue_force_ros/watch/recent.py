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
The last insertions the force node saw (poses and measured wrenches), and their diagnosis.

:class:`InsertionRing` keeps the raw input of the last ``n`` insertions (an insertion ends
when the tip leaves the tissue, or at a site reset; the free time after it opens the next, so
each has the out-of-contact samples the diagnosis measures the noise on). :func:`run_recent`
is the worker-process job of the node's ``~/diagnose_recent`` action: it writes them as one
bag (the package's MCAP form, with the node's setup record) and runs the offline diagnosis
with the node's own parameter file as the given model (``tissue-force diagnose BAG --params
FILE``, :func:`..jobs.run_diagnose`).
"""

from collections import deque
import os
import tempfile

import numpy as np


class InsertionRing:
    """
    Poses and measured wrenches of the last ``n`` insertions (plus the one under way).

    :param n: complete insertions kept
    :param max_samples: samples of one stream kept per insertion (the rest is dropped)
    """

    def __init__(self, n: int = 5, max_samples: int = 1_000_000) -> None:
        self.n = int(n)
        self.max_samples = int(max_samples)
        self.done = deque(maxlen=max(self.n, 1))
        self._new()

    def _new(self) -> None:
        self.touched = False    # the tip was in the tissue during this one
        self.poses = []         # (t_ns, px, py, pz, qx, qy, qz, qw)
        self.wrenches = []      # (t_ns, fx, fy, fz, tx, ty, tz) in the pose frame

    def pose(self, t_ns: int, p, q) -> None:
        """Add a pose: stamp ns, position m (pose frame), orientation xyzw."""
        if len(self.poses) < self.max_samples:
            self.poses.append((t_ns, p[0], p[1], p[2], q[0], q[1], q[2], q[3]))

    def wrench(self, t_ns: int, f, tq) -> None:
        """Add a measured wrench: stamp ns, force N and torque N m, both in the pose frame."""
        if len(self.wrenches) < self.max_samples:
            self.wrenches.append((t_ns, f[0], f[1], f[2], tq[0], tq[1], tq[2]))

    def contact(self) -> None:
        """Note that the tip is in the tissue (an insertion is under way)."""
        self.touched = True

    def cut(self) -> None:
        """End the insertion under way (kept when it touched and has both streams)."""
        if self.n > 0 and self.touched and self.poses and self.wrenches:
            self.done.append((np.asarray(self.poses, dtype=float),
                              np.asarray(self.wrenches, dtype=float)))
        self._new()

    def clear(self) -> None:
        """Forget everything (time went back: the stamps of a new time line)."""
        self.done.clear()
        self._new()

    def insertions(self) -> list:
        """Return ``[(poses (n, 8), wrenches (m, 7))]`` of the kept insertions, oldest first."""
        return list(self.done)

    def __len__(self) -> int:
        return len(self.done)


def write_recent_bag(path: str, insertions: list, frame: str, entry, axis) -> str:
    """
    Write ``insertions`` (:meth:`InsertionRing.insertions`) as one bag with a setup record.

    Stamps are the recorded ones; insertions overlapping an earlier one in time (a new time
    line after a jump back) are left out. Topics ``/tool/pose`` and ``/tool/wrench``.
    """
    from ..bag.writer import BagWriter
    poses, wrenches, last = [], [], None
    for p, w in insertions:
        if last is not None and p[0, 0] <= last:
            continue
        poses.append(p)
        wrenches.append(w)
        last = max(p[-1, 0], w[-1, 0])
    if not poses:
        raise ValueError('no insertion with poses and measured wrenches has been recorded yet')
    p = np.concatenate(poses)
    w = np.concatenate(wrenches)
    with BagWriter(path) as bag:
        bag.write_setup(frame, list(entry), list(axis))
        bag.write_pose('/tool/pose', p[:, 0].astype(np.int64), p[:, 1:4], p[:, 4:8], frame)
        bag.write_wrench('/tool/wrench', w[:, 0].astype(np.int64), w[:, 1:4], w[:, 4:7],
                         frame)
    return path


def run_recent(insertions: list, frame: str, entry, axis, params_text: str,
               model: str = 'three_phase', json_out: str = None, report_dir: str = None,
               bag_out: str = None, candidates: list = None, max_effects: int = 3,
               calibration_sets: int = 3, loo: bool = True, progress=None,
               tick=None) -> tuple:
    """
    Diagnose the node's recent insertions against its own model; the action's worker job.

    :param insertions: :meth:`InsertionRing.insertions`
    :param frame: the pose frame; :param entry: entry point, m; :param axis: unit axis
    :param params_text: the node's parameter file (``paramfile.write_params``), as text
    :param model: the node's model name
    :param json_out: file for the diagnosis document, or None
    :param report_dir: folder of the HTML report, or None
    :param bag_out: keep the bag of the insertions here (default: a temporary file, removed)
    :param candidates, max_effects, calibration_sets, loo: as ``tissue-force diagnose``
    :param progress: callable of the diagnosis' steps; ``tick`` is not used
    :return: ``(document, paths written)``; the document has ``given_model`` (the node's
        model held to the insertions) and ``recent`` (how many insertions, the bag)
    """
    from ..jobs import run_diagnose
    with tempfile.TemporaryDirectory(prefix='tissue_force_recent_') as tmp:
        bag = os.path.abspath(bag_out) if bag_out else os.path.join(tmp, 'recent.mcap')
        write_recent_bag(bag, insertions, frame, entry, axis)
        params = os.path.join(tmp, 'force_node_params.yaml')
        with open(params, 'w', encoding='utf-8') as fh:
            fh.write(params_text)
        if progress is not None:
            progress(f'{len(insertions)} recent insertion(s) written')
        doc, written = run_diagnose([bag], model, json_out=json_out, report_dir=report_dir,
                                    candidates=candidates, max_effects=max_effects,
                                    calibration_sets=calibration_sets, loo=loo,
                                    progress=progress, params=params)
    doc['recent'] = {'insertions': len(insertions), 'bag': bag if bag_out else None}
    if bag_out:
        written = [bag] + list(written)
    return doc, written
