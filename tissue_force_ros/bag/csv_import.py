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
Lab rigs' CSV logs to MCAP bags (``tissue-force import-csv``).

A force CSV (time, force, optionally torque and position columns) becomes a bag with
``/tool/wrench`` (WrenchStamped) and, when positions are known, ``/tool/pose`` (PoseStamped at
the force stamps: positions logged in a separate CSV at another rate are interpolated to them).
Units are converted to SI; ``--force-sign tool-on-tissue`` negates force and torque, because a
WrenchStamped carries the force of the tissue on the tool (SPEC section 1); ``--axis`` and
``--entry`` become the ``tissue_force_setup`` record.

Column names match exactly, then case-insensitively, then after dropping ROS 1
``rostopic echo -p`` decorations (a leading ``%`` and a ``field.`` prefix), so the defaults
``time,fx,fy,fz,tx,ty,tz,px,py,pz`` also read ``%time,field.Fx,...,field.Tz``.
"""

from __future__ import annotations

from collections.abc import Sequence
import csv
from dataclasses import dataclass, fields, replace
import os
from pathlib import Path
import re
from typing import Any

import numpy as np

from .msgdefs import POSE_STAMPED
from .writer import BagWriter

TIME_UNITS_NS = {'s': 1_000_000_000, 'ms': 1_000_000, 'us': 1_000, 'ns': 1}
FORCE_UNITS = {'N': 1.0, 'mN': 1e-3}
TORQUE_UNITS = {'N.m': 1.0, 'N.mm': 1e-3}
POSITION_UNITS = {'m': 1.0, 'mm': 1e-3}
FORCE_SIGNS = ('tissue-on-tool', 'tool-on-tissue')


@dataclass
class CsvOptions:
    """
    How to read a rig's CSV (every field has the SPEC section 6 meaning).

    Attributes
    ----------
    time_col : str
        Time column of the force CSV.
    time_unit : str
        Unit of the time column, a key of :data:`TIME_UNITS_NS` (``s``, ``ms``, ``us``, ``ns``).
    force_cols : tuple of str
        The three force columns (x, y, z).
    force_unit : str
        Force unit, a key of :data:`FORCE_UNITS` (``N``, ``mN``); converted to N.
    torque_cols : tuple of str
        The three torque columns; zeros when they are absent and were not set explicitly.
    torque_unit : str
        Torque unit, a key of :data:`TORQUE_UNITS` (``N.m``, ``N.mm``); converted to N.m.
    position_cols : tuple of str
        Three position columns, or one column of a 1-D stage; no pose when they are absent
        (and neither set explicitly nor in a position CSV).
    position_unit : str
        Position unit, a key of :data:`POSITION_UNITS` (``m``, ``mm``); converted to m.
    position_csv : str or None
        Positions logged in their own CSV, interpolated to the force stamps; or
        ``'auto:OLD=NEW'``: the file named like the force CSV with its ending ``OLD`` replaced
        by ``NEW``, when it exists; None: positions in the force CSV.
    position_time_col : str or None
        Time column of the position CSV (None: :attr:`time_col`).
    position_time_unit : str or None
        Time unit of the position CSV (None: :attr:`time_unit`).
    position_axis : tuple of float or str
        Direction of a 1-D stage position in the pose frame (three numbers, or a string of
        them); normalized.
    force_sign : str
        What the CSV force is, one of :data:`FORCE_SIGNS`: the force of the tissue on the tool
        (``'tissue-on-tool'``, written as is) or of the tool on the tissue
        (``'tool-on-tissue'``, force and torque negated).
    axis : tuple of float or str or None
        Insertion axis for the ``tissue_force_setup`` record (not the zero vector), or None.
    entry : tuple of float or str or None
        Entry point, m, for the ``tissue_force_setup`` record, or None.
    frame : str
        ``frame_id`` of pose and wrench, and the frame of the setup record.
    wrench_frame : str or None
        ``frame_id`` of the wrench when it is not :attr:`frame` (None: :attr:`frame`).
    pose_topic : str
        Topic of the PoseStamped messages.
    wrench_topic : str
        Topic of the WrenchStamped messages.
    compression : str
        MCAP chunk compression.
    delimiter : str
        CSV field separator.
    specimen : str or None
        Specimen id for the tissue_force_specimen record (bag/specimen.py), or None.
    explicit : frozenset of str
        Which option fields were set explicitly (a preset does not override them).

    """

    time_col: str = 'time'
    time_unit: str = 's'
    force_cols: tuple[str, ...] = ('fx', 'fy', 'fz')
    force_unit: str = 'N'
    torque_cols: tuple[str, ...] = ('tx', 'ty', 'tz')
    torque_unit: str = 'N.m'
    position_cols: tuple[str, ...] = ('px', 'py', 'pz')
    position_unit: str = 'm'
    position_csv: str | None = None
    position_time_col: str | None = None
    position_time_unit: str | None = None
    position_axis: tuple[float, ...] | str = (0.0, 0.0, 1.0)
    force_sign: str = 'tissue-on-tool'
    axis: tuple[float, ...] | str | None = None
    entry: tuple[float, ...] | str | None = None
    frame: str = 'tissue'
    wrench_frame: str | None = None
    pose_topic: str = '/tool/pose'
    wrench_topic: str = '/tool/wrench'
    compression: str = 'zstd'
    delimiter: str = ','
    #: specimen id for the tissue_force_specimen record (bag/specimen.py), or None
    specimen: str | None = None
    #: which option fields were set explicitly (a preset does not override them)
    explicit: frozenset[str] = frozenset()


#: presets for the two real datasets of ../shared/realdata (see docs/bags.md)
PRESETS = {
    # WillEStokes/NeedleInsertionApp: time us, F N (fz + while inserting = tool on tissue),
    # T N.mm, stage position mm, pz is the insertion depth from 0 (SOURCE.md)
    'stokes-needle': {'time_unit': 'us', 'force_unit': 'N', 'torque_unit': 'N.mm',
                      'position_unit': 'mm', 'force_sign': 'tool-on-tissue',
                      'entry': (0.0, 0.0, 0.0), 'axis': (0.0, 0.0, 1.0)},
    # katyriojas/Magnetic-Guidance: rostopic echo -p, ns times, Nano17 F in N (Fz < 0 while
    # inserting along +z = tissue on tool), T N.mm; SmarAct stage log apart, field0 = insertion
    # axis position in mm; the partner file *_smaract.csv is found automatically
    'riojas-electrode': {'time_col': 'time', 'time_unit': 'ns', 'force_cols': ('Fx', 'Fy', 'Fz'),
                         'force_unit': 'N', 'torque_cols': ('Tx', 'Ty', 'Tz'),
                         'torque_unit': 'N.mm', 'position_cols': ('field0',),
                         'position_unit': 'mm', 'position_axis': (0.0, 0.0, 1.0),
                         'position_csv': 'auto:_force.csv=_smaract.csv',
                         'force_sign': 'tissue-on-tool'},
}


def apply_preset(options: CsvOptions, name: str | None) -> CsvOptions:
    """
    Return ``options`` with the preset's values for every field not set explicitly.

    Parameters
    ----------
    options : CsvOptions
        The options; the fields named in its ``explicit`` keep their values.
    name : str or None
        A key of :data:`PRESETS`, or None for no preset.

    Returns
    -------
    CsvOptions
        A new :class:`CsvOptions`, or ``options`` itself when ``name`` is None.

    Raises
    ------
    ValueError
        When ``name`` is not a preset.

    """
    if name is None:
        return options
    try:
        preset = PRESETS[name]
    except KeyError:
        raise ValueError(f'unknown preset {name!r}; presets: {", ".join(PRESETS)}') from None
    return replace(options, **{k: v for k, v in preset.items() if k not in options.explicit})


def _norm(name):
    n = name.strip().lower()
    n = n.lstrip('%')
    if n.startswith('field.'):
        n = n[len('field.'):]
    return n


def find_column(header: Sequence[str], name: str, path: str) -> int:
    """
    Return the index of column ``name`` in ``header`` (exact, case-blind, ROS 1 names).

    Parameters
    ----------
    header : sequence of str
        The column names.
    name : str
        The column wanted.
    path : str
        The CSV file, for the error messages.

    Returns
    -------
    int
        Index of the only column that matches at the first rule any column matches.

    Raises
    ------
    ValueError
        When no column matches, or more than one at the first rule that matches.

    """
    for match in (lambda h: h == name, lambda h: h.strip().lower() == name.strip().lower(),
                  lambda h: _norm(h) == _norm(name)):
        hits = [i for i, h in enumerate(header) if match(h)]
        if len(hits) == 1:
            return hits[0]
        if len(hits) > 1:
            raise ValueError(f'{path}: column {name!r} is ambiguous in header {header}')
    raise ValueError(f'{path}: no column {name!r}; the header has: {", ".join(header)}')


class Table:
    """
    A CSV file: header and the raw text cells of its rows.

    Blank rows are left out; a ``utf-8-sig`` byte-order mark is read as none.

    Parameters
    ----------
    path : str or os.PathLike
        The CSV file.
    delimiter : str, default ','
        CSV field separator.

    Attributes
    ----------
    path : str
        The CSV file.
    header : list of str
        The column names (first row), stripped.
    rows : list of list of str
        The raw text cells of each data row.

    Raises
    ------
    ValueError
        When the file is empty, has no data rows, or a row has fewer fields than the header.

    """

    def __init__(self, path: str | os.PathLike[str], delimiter: str = ',') -> None:
        self.path = str(path)
        with open(path, newline='', encoding='utf-8-sig') as f:
            rows = [r for r in csv.reader(f, delimiter=delimiter)
                    if r and any(c.strip() for c in r)]
        if not rows:
            raise ValueError(f'{path}: empty CSV file')
        self.header = [h.strip() for h in rows[0]]
        body = rows[1:]
        width = len(self.header)
        short = [k for k, r in enumerate(body) if len(r) < width]
        if short:
            raise ValueError(f'{path}: line {short[0] + 2} has {len(body[short[0]])} fields, '
                             f'the header {width}')
        self.rows = body
        if not body:
            raise ValueError(f'{path}: no data rows')

    def column(self, name: str) -> list[str]:
        """
        Return the raw strings of a column.

        Parameters
        ----------
        name : str
            The column, matched as :func:`find_column` does.

        Returns
        -------
        list of str
            The cells of the column, stripped, one per data row.

        Raises
        ------
        ValueError
            From :func:`find_column`, when no column or more than one matches.

        """
        i = find_column(self.header, name, self.path)
        return [r[i].strip() for r in self.rows]

    def floats(self, names: Sequence[str], scale: float = 1.0) -> np.ndarray:
        """
        Return the named columns as an (n, k) float64 array times ``scale``.

        Parameters
        ----------
        names : sequence of str
            The k columns.
        scale : float, default 1.0
            Factor applied to every value.

        Returns
        -------
        numpy.ndarray
            (n, k) float64; empty cells are NaN.

        Raises
        ------
        ValueError
            When a cell is not a number, or a column is not found (:meth:`column`).

        """
        cols = []
        for name in names:
            raw = self.column(name)
            try:
                cols.append(np.array([float(c) if c else np.nan for c in raw]))
            except ValueError as exc:
                raise ValueError(f'{self.path}: column {name!r}: {exc}') from None
        return np.column_stack(cols) * scale

    def has(self, name: str) -> bool:
        """
        Tell whether a column matches ``name``.

        Parameters
        ----------
        name : str
            The column, matched as :func:`find_column` does.

        Returns
        -------
        bool
            True when :func:`find_column` finds it (False when no column or more than one
            matches).

        """
        try:
            find_column(self.header, name, self.path)
            return True
        except ValueError:
            return False


_DECIMAL = re.compile(r'^([+-]?)(\d*)(?:\.(\d*))?$')


def parse_times(raw: Sequence[str], unit: str, path: str, col: str) -> np.ndarray:
    """
    Convert time strings to int64 ns exactly (no float rounding for integer or decimal text).

    Scientific notation falls back to float64.

    Parameters
    ----------
    raw : sequence of str
        The time cells.
    unit : str
        Their unit, a key of :data:`TIME_UNITS_NS`.
    path : str
        The CSV file, for the error messages.
    col : str
        The time column, for the error messages.

    Returns
    -------
    numpy.ndarray
        (n,) int64 ns.

    Raises
    ------
    ValueError
        When ``unit`` is not a time unit, or a cell is not a number.

    """
    try:
        scale = TIME_UNITS_NS[unit]
    except KeyError:
        raise ValueError(f'time unit must be one of {", ".join(TIME_UNITS_NS)}') from None
    out = np.empty(len(raw), dtype=np.int64)
    for k, text in enumerate(raw):
        m = _DECIMAL.match(text)
        if m and (m.group(2) or m.group(3)):
            whole = int(m.group(2) or 0) * scale
            frac = m.group(3) or ''
            digits = len(str(scale)) - 1
            part = int((frac + '0' * digits)[:digits] or 0) if digits else 0
            if digits and len(frac) > digits and frac[digits] >= '5':
                part += 1
            value = whole + part
            out[k] = -value if m.group(1) == '-' else value
        else:
            try:
                out[k] = int(round(float(text) * scale))
            except ValueError:
                raise ValueError(f'{path}: line {k + 2}: time {text!r} in column {col!r} is '
                                 'not a number') from None
    return out


def _vector(value, what):
    if value is None:
        return None
    if isinstance(value, str):
        parts = value.replace(',', ' ').split()
    else:
        parts = list(value)
    try:
        vec = np.array([float(p) for p in parts])
    except ValueError:
        raise ValueError(f'{what} must be three numbers, not {value!r}') from None
    if vec.shape != (3,) or not np.all(np.isfinite(vec)):
        raise ValueError(f'{what} must be three finite numbers, not {value!r}')
    return vec


def _position_source(csv_path, options):
    pos = options.position_csv
    if pos and pos.startswith('auto:'):
        old, new = pos[len('auto:'):].split('=')
        name = Path(csv_path).name
        if name.endswith(old):
            candidate = Path(csv_path).with_name(name[:-len(old)] + new)
            return str(candidate) if candidate.is_file() else None
        return None
    return pos


def _check_units(options):
    for value, table, what in ((options.force_unit, FORCE_UNITS, 'force unit'),
                               (options.torque_unit, TORQUE_UNITS, 'torque unit'),
                               (options.position_unit, POSITION_UNITS, 'position unit')):
        if value not in table:
            raise ValueError(f'{what} must be one of {", ".join(table)}, not {value!r}')
    if options.force_sign not in FORCE_SIGNS:
        raise ValueError(f'force sign must be one of {", ".join(FORCE_SIGNS)}')


def import_csv(csv_path: str | os.PathLike[str], out_path: str | os.PathLike[str],
               options: CsvOptions | None = None) -> dict[str, Any]:
    """
    Convert one CSV (and its optional position CSV) into an MCAP bag.

    Parameters
    ----------
    csv_path : str or os.PathLike
        The force CSV.
    out_path : str or os.PathLike
        The bag to write.
    options : CsvOptions, optional
        How to read the CSV (default: ``CsvOptions()``).

    Returns
    -------
    dict
        What was written (rows, topics, time span, setup).

    Raises
    ------
    ValueError
        On missing columns, bad numbers, bad units or non-monotonic time.

    """
    options = options or CsvOptions()
    _check_units(options)
    csv_path = os.fspath(csv_path)
    table = Table(csv_path, options.delimiter)
    t_ns = parse_times(table.column(options.time_col), options.time_unit, csv_path,
                       options.time_col)
    force = table.floats(options.force_cols, FORCE_UNITS[options.force_unit])
    if len(options.force_cols) != 3:
        raise ValueError('--force-cols needs three names')
    explicit_torque = 'torque_cols' in options.explicit
    if all(table.has(c) for c in options.torque_cols):
        torque = table.floats(options.torque_cols, TORQUE_UNITS[options.torque_unit])
    elif explicit_torque:
        table.floats(options.torque_cols)  # raises, naming the missing column
    else:
        torque = np.zeros_like(force)
    good = np.all(np.isfinite(force), axis=1) & np.all(np.isfinite(torque), axis=1)
    dropped = int((~good).sum())
    t_ns, force, torque = t_ns[good], force[good], torque[good]
    if len(t_ns) == 0:
        raise ValueError(f'{csv_path}: no row with finite force values')
    back = np.flatnonzero(np.diff(t_ns) < 0)
    if len(back):
        raise ValueError(f'{csv_path}: time goes backwards at data row {int(back[0]) + 2} '
                         f'(column {options.time_col!r})')
    if t_ns[0] < 0:
        raise ValueError(f'{csv_path}: negative times cannot be MCAP log times')
    if options.force_sign == 'tool-on-tissue':
        force, torque = -force, -torque
    # positions: same file, or a separate file at its own rate
    pos_path = _position_source(csv_path, options)
    pos_t, pos = None, None
    explicit_pos = 'position_cols' in options.explicit or pos_path is not None
    ncols = len(options.position_cols)
    if ncols not in (1, 3):
        raise ValueError('--position-cols needs one name (a 1-D stage) or three')
    scale = POSITION_UNITS[options.position_unit]
    if pos_path:
        ptable = Table(pos_path, options.delimiter)
        pos_t = parse_times(ptable.column(options.position_time_col or options.time_col),
                            options.position_time_unit or options.time_unit, pos_path,
                            options.position_time_col or options.time_col)
        pos = ptable.floats(options.position_cols, scale)
        if np.any(np.diff(pos_t) < 0):
            raise ValueError(f'{pos_path}: time goes backwards')
    elif all(table.has(c) for c in options.position_cols):
        pos_t = t_ns
        pos = table.floats(options.position_cols, scale)[good]
    elif explicit_pos:
        table.floats(options.position_cols)  # raises, naming the missing column
    if pos is not None and ncols == 1:
        axis = _vector(options.position_axis, 'position axis')
        pos = pos[:, :1] * (axis / np.linalg.norm(axis))
    entry = _vector(options.entry, 'entry point')
    axis = _vector(options.axis, 'axis')
    if axis is not None and not np.linalg.norm(axis) > 0:
        raise ValueError('axis must not be the zero vector')
    out_path = os.fspath(out_path)
    written = {'csv': csv_path, 'bag': out_path, 'rows': int(len(t_ns)),
               'dropped_rows': dropped, 'topics': {}, 'position_csv': pos_path}
    with BagWriter(out_path, compression=options.compression) as bag:
        if entry is not None or axis is not None:
            bag.write_setup(options.frame, entry, axis)
            written['setup'] = {'entry_point': None if entry is None else entry.tolist(),
                                'axis': None if axis is None else (axis / np.linalg.norm(axis))
                                .tolist()}
        if options.specimen is not None:
            from .specimen import write_specimen
            write_specimen(bag, options.specimen)
            written['specimen'] = options.specimen
        if pos is not None:
            finite = np.all(np.isfinite(pos), axis=1)
            pos_t, pos = pos_t[finite], pos[finite]
            base = int(t_ns[0])
            tp = (pos_t - base).astype(np.float64)
            tf = (t_ns - base).astype(np.float64)
            inside = (tf >= tp[0]) & (tf <= tp[-1]) if len(tp) else np.zeros(len(tf), bool)
            if inside.sum() < 2:
                raise ValueError(f'{pos_path or csv_path}: the position times do not overlap '
                                 'the force times (check the time columns and units)')
            p_f = np.column_stack([np.interp(tf[inside], tp, pos[:, k]) for k in range(3)])
            bag.write_pose(options.pose_topic, t_ns[inside], p_f, None, options.frame)
            written['topics'][options.pose_topic] = {'type': POSE_STAMPED,
                                                     'count': int(inside.sum())}
        bag.write_wrench(options.wrench_topic, t_ns, force, torque,
                         options.wrench_frame or options.frame)
        written['topics'][options.wrench_topic] = {'type': 'geometry_msgs/msg/WrenchStamped',
                                                   'count': int(len(t_ns))}
    written['duration_s'] = float((t_ns[-1] - t_ns[0]) * 1e-9)
    return written


def output_paths(csvs: Sequence[str | os.PathLike[str]],
                 out: str | os.PathLike[str]) -> list[Path]:
    """
    Return the bag path for each CSV: ``out`` itself, or ``out/<stem>.mcap`` for a folder.

    ``out`` is a folder when there is more than one CSV, or it is a directory, ends in the path
    separator or has no suffix.

    Parameters
    ----------
    csvs : sequence of str or os.PathLike
        The CSV files.
    out : str or os.PathLike
        The output file or folder.

    Returns
    -------
    list of pathlib.Path
        One bag path per CSV, in order.

    Raises
    ------
    ValueError
        When two CSVs have the same stem (their bags would overwrite each other).

    """
    out = Path(out)
    folder = len(csvs) > 1 or out.is_dir() or str(out).endswith(os.sep) or out.suffix == ''
    if not folder:
        return [out]
    stems = [Path(c).stem for c in csvs]
    if len(set(stems)) != len(stems):
        raise ValueError('two CSVs have the same name: their bags would overwrite each other')
    return [out / f'{s}.mcap' for s in stems]


def options_fields() -> list[str]:
    """
    Return the names of the :class:`CsvOptions` fields.

    Returns
    -------
    list of str
        The field names, ``explicit`` left out.

    """
    return [f.name for f in fields(CsvOptions) if f.name != 'explicit']
