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

"""``tissue-force import-csv``: lab rigs' CSV logs to MCAP bags (SPEC section 6)."""

DESCRIPTION = """\
Convert CSV logs of a force/torque sensor (and a stage or tracker) into MCAP bags
(/tool/wrench WrenchStamped, /tool/pose PoseStamped at the force stamps), SI units.

Defaults read the header names time,fx,fy,fz,tx,ty,tz,px,py,pz; ROS 1 `rostopic echo -p`
headers (%time,field.Fx,...) match the same names. Positions logged in a separate CSV at
another rate (--position-csv) are interpolated to the force stamps. A WrenchStamped carries
the force of the tissue on the tool: use --force-sign tool-on-tissue when the sensor reads
positive while pushing into the tissue. --axis and --entry (metres) become the
tissue_force_setup record; without them `info` and the fitters estimate both.

Several CSVs make one bag per CSV when --out is a folder (OUT/<csv stem>.mcap).

Presets (explicit options still win):
  stokes-needle     needle insertion rig (time us, N, N.mm, stage mm, fz + while inserting,
                    pz = depth from 0: entry 0 0 0, axis 0 0 1)
  riojas-electrode  cochlear-implant electrode rig (rostopic echo -p, ns, N, N.mm; the stage
                    log <name>_smaract.csv beside <name>_force.csv, field0 = axis position mm)
"""

_OPTION_DEFAULTS = {
    'time_col': 'time', 'time_unit': 's', 'force_cols': 'fx,fy,fz', 'force_unit': 'N',
    'torque_cols': 'tx,ty,tz', 'torque_unit': 'N.m', 'position_cols': 'px,py,pz',
    'position_unit': 'm',
}


def add_arguments(parser):
    """Add the import-csv options to ``parser``."""
    parser.add_argument('csv', nargs='+', metavar='CSV', help='force CSV file(s)')
    parser.add_argument('--out', required=True,
                        help='output .mcap file, or a folder (one bag per CSV); written '
                             'atomically, an existing bag is replaced, never an input')
    parser.add_argument('--preset', choices=['stokes-needle', 'riojas-electrode'],
                        help='column names, units and sign of a known rig')
    parser.add_argument('--time-col', help='time column (default: time)')
    parser.add_argument('--time-unit', choices=['s', 'ms', 'us', 'ns'],
                        help='unit of the time column (default: s)')
    parser.add_argument('--force-cols', help='force columns FX,FY,FZ (default: fx,fy,fz)')
    parser.add_argument('--force-unit', choices=['N', 'mN'], help='force unit (default: N)')
    parser.add_argument('--torque-cols',
                        help='torque columns TX,TY,TZ (default: tx,ty,tz; zeros if absent)')
    parser.add_argument('--torque-unit', choices=['N.m', 'N.mm'],
                        help='torque unit (default: N.m)')
    parser.add_argument('--position-cols',
                        help='position columns PX,PY,PZ, or one column of a 1-D stage '
                             '(default: px,py,pz; no pose if absent)')
    parser.add_argument('--position-unit', choices=['m', 'mm'],
                        help='position unit (default: m)')
    parser.add_argument('--position-axis', metavar='"UX UY UZ"',
                        help='direction of a 1-D stage position in the pose frame '
                             '(default: "0 0 1")')
    parser.add_argument('--position-csv', action='append', metavar='FILE',
                        help='positions logged in their own CSV (once per force CSV, in order)')
    parser.add_argument('--position-time-col',
                        help='time column of the position CSV (default: --time-col)')
    parser.add_argument('--position-time-unit', choices=['s', 'ms', 'us', 'ns'],
                        help='time unit of the position CSV (default: --time-unit)')
    parser.add_argument('--force-sign', choices=['tissue-on-tool', 'tool-on-tissue'],
                        help='what the CSV force is: the force of the tissue on the tool '
                             '(written as is, default) or of the tool on the tissue (negated)')
    parser.add_argument('--axis', metavar='"UX UY UZ"',
                        help='insertion axis for the tissue_force_setup record')
    parser.add_argument('--entry', metavar='"X Y Z"',
                        help='entry point (m) for the tissue_force_setup record')
    parser.add_argument('--no-setup', action='store_true',
                        help='write no setup record, even when a preset has one')
    parser.add_argument('--frame', default='tissue', help='frame_id of pose and wrench')
    parser.add_argument('--specimen', metavar='ID',
                        help='write the tissue_force_specimen record (id ID) into every bag: '
                             'the specimen, read by batch --group-by specimen-metadata')
    parser.add_argument('--compression', default='zstd', choices=['zstd', 'lz4', 'none'],
                        help='MCAP chunk compression')
    parser.add_argument('--delimiter', default=',', help='CSV field separator')


def _options(args):
    from tissue_force_ros.bag.csv_import import apply_preset, CsvOptions
    given = {}
    for name in ('time_col', 'time_unit', 'force_unit', 'torque_unit', 'position_unit',
                 'position_time_col', 'position_time_unit', 'force_sign', 'axis', 'entry'):
        value = getattr(args, name)
        if value is not None:
            given[name] = value
    for name in ('force_cols', 'torque_cols', 'position_cols'):
        value = getattr(args, name)
        if value is not None:
            given[name] = tuple(c.strip() for c in value.split(',') if c.strip())
    if args.position_axis is not None:
        given['position_axis'] = args.position_axis
    from .inputs import specimen_option
    specimen = None if args.specimen is None else specimen_option(args.specimen)
    options = CsvOptions(frame=args.frame, compression=args.compression,
                         delimiter=args.delimiter, specimen=specimen,
                         explicit=frozenset(given), **given)
    options = apply_preset(options, args.preset)
    if args.no_setup:
        from dataclasses import replace
        options = replace(options, axis=None, entry=None)
    return options


def _check_csv(path, options, positions=True):
    """
    Refuse what a bag must not hold, before anything is written; warn about what is left out.

    Repeated time stamps and implausible magnitudes (beyond the limits of the bag reader's
    sample check, e.g. a position of 1e308 m) are refused with the row and column named; rows
    whose position is missing or not finite are counted in a warning (the pose is interpolated
    over them).
    """
    import numpy as np
    from tissue_force_ros.bag.csv_import import (FORCE_UNITS, parse_times, POSITION_UNITS,
                                                 Table)
    from tissue_force_ros.bag.samples import LIMITS
    from .inputs import warn
    from .safe_io import CliError
    table = Table(path, options.delimiter)
    if table.has(options.time_col):
        raw = table.column(options.time_col)
        try:
            t = parse_times(raw, options.time_unit, path, options.time_col)
        except OverflowError:
            raise CliError(f'{path}: column {options.time_col!r}: a time beyond what a bag '
                           'stamps (int64 nanoseconds: up to year 2262)',
                           hint='check --time-col and --time-unit') from None
        same = np.flatnonzero(np.diff(t) == 0)
        if len(same):
            k = int(same[0]) + 1
            raise CliError(f'{path}: time {raw[k]!r} (column {options.time_col!r}) repeats at '
                           f'data row {k + 2}: {len(same)} row(s) with the stamp of the row '
                           'before; a bag holds one sample per stamp',
                           hint='remove the repeated rows (or check --time-col and '
                                '--time-unit: a coarse unit merges stamps)')

    def magnitudes(cols, scale, limit, what, unit):
        if not cols or not all(table.has(c) for c in cols):
            return None
        with np.errstate(over='ignore', invalid='ignore'):
            arr = table.floats(cols, scale)
            big = np.isfinite(arr) & (np.abs(arr) > limit)
        if big.any():
            r, c = (int(v[0]) for v in np.nonzero(big))
            raise CliError(f'{path}: data row {r + 2}, column {cols[c]!r}: {what} '
                           f'{arr[r, c]:.6g} {unit} is implausible (|{what}| > {limit:g} {unit})',
                           hint=f'check the column and its unit (--{what}-unit)')
        return arr

    magnitudes(options.force_cols, FORCE_UNITS.get(options.force_unit, 1.0),
               LIMITS['force'], 'force', 'N')
    if positions:
        pos = magnitudes(options.position_cols, POSITION_UNITS.get(options.position_unit, 1.0),
                         LIMITS['position'], 'position', 'm')
        if pos is not None:
            bad = np.flatnonzero(~np.all(np.isfinite(pos), axis=1))
            if len(bad):
                warn(f'{path}: {len(bad)} of {len(pos)} rows with a missing or non-finite '
                     f'position (first: data row {int(bad[0]) + 2}): left out of the pose, '
                     'which is interpolated over them')


def run(args) -> int:
    """Check every input and output first, convert every CSV; print one line per bag written."""
    import os
    from dataclasses import replace
    from pathlib import Path

    from tissue_force_ros.bag.csv_import import _position_source, import_csv, output_paths
    from .safe_io import (CliError, check_input_files, check_output_file, check_output_folder,
                          refuse_input_overwrite)

    check_input_files(args.csv, 'CSV')
    if args.position_csv:
        check_input_files(args.position_csv, 'position CSV')
    if args.position_csv and len(args.position_csv) != len(args.csv):
        raise CliError(f'--position-csv given {len(args.position_csv)} times for '
                       f'{len(args.csv)} CSV files: give one per CSV, in order')
    options = _options(args)
    outs = output_paths(args.csv, args.out)
    inputs = list(args.csv) + list(args.position_csv or [])
    folder = len(outs) > 1 or outs[0].parent != Path(args.out).parent
    refuse_input_overwrite(inputs, [('--out', o) for o in outs])
    if folder:
        check_output_folder(args.out, '--out')
    else:
        check_output_file(outs[0], '--out')
    pos_opts = replace(options, time_col=options.position_time_col or options.time_col,
                       time_unit=options.position_time_unit or options.time_unit,
                       force_cols=())
    for k, csv_path in enumerate(args.csv):
        pos_csv = (args.position_csv[k] if args.position_csv
                   else _position_source(csv_path, options))
        _check_csv(csv_path, options, positions=not pos_csv)
        if pos_csv:
            _check_csv(pos_csv, pos_opts)
    if folder:
        os.makedirs(args.out, exist_ok=True)
    for k, (csv_path, out) in enumerate(zip(args.csv, outs)):
        opts = options
        if args.position_csv:
            opts = replace(options, position_csv=args.position_csv[k])
        info = import_csv(csv_path, out, opts)
        topics = ', '.join(f'{t} ({v["count"]})' for t, v in info['topics'].items())
        extra = f', {info["dropped_rows"]} rows with missing values left out' \
            if info['dropped_rows'] else ''
        print(f'{csv_path} -> {out}: {info["rows"]} rows, {info["duration_s"]:.3f} s, '
              f'{topics}{extra}')
    return 0
