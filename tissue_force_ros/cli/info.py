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

"""``tissue-force info``: what a bag holds, the setup used and the insertions found."""

DESCRIPTION = """\
Describe bags like `ros2 bag info` (files, size, duration, start/end, topics with type and
count), plus the insertion setup (from the tissue_force_setup record, from --entry/--axis, or
estimated from the data) and the insertions found (start/end time in s from the bag's first
sample, max depth, peak axial force). A bag is an .mcap file or a rosbag2 folder of split
parts. With --json, prints a list of objects (schema tissue_force.info/1).
"""


def add_arguments(parser):
    """Add the info options to ``parser``."""
    parser.add_argument('bags', nargs='+', metavar='BAG', help='.mcap file or rosbag2 folder')
    parser.add_argument('--json', action='store_true', help='print JSON (info-1 schema)')
    parser.add_argument('--recover', action='store_true',
                        help='read damaged bags like `ros2 bag reindex`: keep intact messages')
    parser.add_argument('--entry', metavar='"X Y Z"', help='entry point (m), overrides the bag')
    parser.add_argument('--axis', metavar='"UX UY UZ"', help='insertion axis, overrides the bag')
    parser.add_argument('--pose-topic', help='PoseStamped topic (default /tool/pose or the '
                                             'only one)')
    parser.add_argument('--twist-topic', help='TwistStamped topic (default /tool/twist)')
    parser.add_argument('--wrench-topic', help='WrenchStamped topic (default /tool/wrench)')
    parser.add_argument('--position-unit', choices=['m', 'mm'],
                        help='unit of the pose positions when they are not metres')


def _strict(value):
    """Return ``value`` with every non-finite float replaced by ``None`` (strict JSON)."""
    import math
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(v) for v in value]
    return value


def _checked_samples(path, info, args, setup, topics):
    """
    Add each topic's sample check to ``info``; analyse the good samples when some are bad.

    ``samples[topic]`` holds the counts and first index of the messages with NaN or
    inf, implausible magnitudes and stamps out of order (``tissue_force_ros.bag.samples``);
    ``samples_left_out`` lists them in words. The setup and insertions then come from the
    good samples, as ``identify`` and ``diagnose`` see them.
    """
    import os
    import shutil
    import tempfile

    from tissue_force_ros.bag.errors import BagError
    from tissue_force_ros.bag.info import bag_info
    from tissue_force_ros.bag.reader import read_bag
    from tissue_force_ros.bag.samples import sample_report, write_clean_copy

    if not info['topics']:
        return info
    try:
        bag = read_bag(path, topics=None, recover=args.recover)
    except BagError as exc:
        if exc.offset is not None and not args.recover:
            _raise_if_damaged(path)        # damage the summary read did not reach
        return info
    report = sample_report(bag)
    info['samples'] = {name: rep.as_dict() for name, rep in report.items()}
    bad = [rep for rep in report.values() if rep.bad]
    if not bad:
        return info
    info['samples_left_out'] = [rep.text() for rep in bad]
    if info['setup'].get('note') and info['setup']['source'] == 'none' \
            and not info['setup'].get('error'):
        return info                      # no pose or no wrench topic: nothing to analyse
    work = tempfile.mkdtemp(prefix='tissue-force-info-')
    try:
        copy = os.path.join(work, 'good_samples.mcap')
        try:
            write_clean_copy(bag, copy)
        except BagError as exc:
            info['setup'] = {'source': 'none', 'note': 'insertion analysis failed',
                             'error': exc.reason}
            info['insertions'] = []
            return info
        clean = bag_info(copy, setup=setup, topics=topics,
                         position_unit=args.position_unit)
        info['setup'] = clean['setup']
        info['insertions'] = clean['insertions']
        if info['setup'].get('error'):
            info['setup']['error'] = info['setup']['error'].replace(copy, path)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return info


def _raise_if_damaged(path):
    """Raise the consistent damage error when a recover scan finds damage in ``path``."""
    from tissue_force_ros.bag.errors import BagError
    from tissue_force_ros.bag.samples import damaged_bag_error, scan_damage
    try:
        places, _ = scan_damage(path)
    except BagError:
        return
    if places:
        raise damaged_bag_error(BagError('damaged', path, offset=places[0][0])) from None


def _one(path, args, setup, topics):
    """Return the info object of one bag (a damaged bag: the consistent damage message)."""
    from tissue_force_ros.bag.errors import BagError
    from tissue_force_ros.bag.info import bag_info
    from tissue_force_ros.bag.samples import damaged_bag_error
    import warnings
    from .inputs import warn
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        try:
            info = bag_info(path, setup=setup, topics=topics, recover=args.recover,
                            position_unit=args.position_unit)
        except BagError as exc:
            if exc.offset is not None and not args.recover:
                raise damaged_bag_error(exc) from None
            raise
    if not args.recover and info['setup'].get('note') == 'insertion analysis failed':
        _raise_if_damaged(path)            # damage the summary read did not reach
    if info.get('damage'):
        from tissue_force_ros.bag.samples import damage_places
        files = {d['offset']: d['file'] for d in info['damage']}
        info['damage'] = [{'file': files[off], 'offset': off, 'what': what} for off, what in
                          damage_places([(d['file'], d['offset'], d['what'])
                                         for d in info['damage']])]
    info = _checked_samples(path, info, args, setup, topics)
    if 'samples_left_out' not in info:     # else the analysis was of the good samples
        for w in dict.fromkeys(str(c.message) for c in caught):
            warn(f'{path}: {w}')
    return _strict(info)


def run(args) -> int:
    """Print the report of every bag; return 0 when every bag could be read."""
    import json

    from tissue_force_ros.bag.info import format_info
    from .inputs import vector
    from .safe_io import check_input_files

    check_input_files(args.bags, 'bag')
    if args.entry:
        vector(args.entry, '--entry')
    if args.axis:
        vector(args.axis, '--axis', nonzero=True)
    setup = {k: v for k, v in (('entry_point', args.entry), ('axis', args.axis)) if v}
    topics = {k: v for k, v in (('pose', args.pose_topic), ('twist', args.twist_topic),
                                ('wrench', args.wrench_topic)) if v}
    infos = [_one(b, args, setup or None, topics or None) for b in args.bags]
    if args.json:
        print(json.dumps(infos, indent=2, allow_nan=False))
    else:
        print('\n\n'.join(_format(i, format_info) for i in infos))
    return 0


def _format(info, format_info):
    """Return the text report of one bag: ``format_info`` plus the samples left out."""
    shown = dict(info, insertions=[
        {k: (float('nan') if v is None and k in ('t_start', 't_end', 'max_depth_m',
                                                 'peak_force_n') else v)
         for k, v in ins.items()} for ins in info['insertions']])
    text = format_info(shown).replace(' nan ', ' -   ')
    for line in info.get('samples_left_out', []):
        text += f'\n{"Bad samples:":19s}{line} (left out of the analysis)'
    return text
