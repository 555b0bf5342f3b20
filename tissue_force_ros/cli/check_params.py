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

"""``tissue-force check-params``: the consistency facts of a parameter set, in words."""

DESCRIPTION = """\
Print the consistency facts of a parameter file or preset (SPEC sections 2 and 3) and reject
unphysical sets (negative stiffness, tau <= 0, a cohesive law broken by more than 5 %, X_f <= 0
inside the speed range), naming the rule broken and the value. Exit code 0 when usable,
1 when rejected.

examples:
  tissue-force check-params sheep_cof_2019
  tissue-force check-params L1-L2-L
  tissue-force check-params fitted.yaml --speed-range 0.2 8 --speed-unit mm/s
"""


def add_arguments(parser):
    """Add the options of ``check-params``."""
    parser.add_argument('params', metavar='P.yaml|PRESET',
                        help='ROS 2 parameter file (force_node: ros__parameters: ...) or preset')
    parser.add_argument('--speed-range', nargs=2, type=float, metavar=('LOW', 'HIGH'),
                        help='insertion speeds the set must cover (default: 10 500 mm/min, the '
                             'range of paper 000)')
    parser.add_argument('--speed-unit', default='mm/min', help='unit of --speed-range')


def run(args):
    """Print the report; return 0 when the set is usable, 1 when rejected."""
    from ..model.consistency import check
    from ..model.paramfile import load_params
    from .inputs import number, warn
    from .safe_io import CliError
    from ..model.units import to_si

    model_name, params, effects, _ = load_params(args.params, warn=warn)
    speed_range = None
    if args.speed_range:
        low, high = (number(v, '--speed-range', low=0.0, strict_low=True)
                     for v in args.speed_range)
        if not low <= high:
            raise CliError(f'--speed-range {low:g} {high:g}: LOW must not exceed HIGH', code=2)
        speed_range = tuple(to_si(v, args.speed_unit) for v in (low, high))
    rep = check(model_name, params, effects, speed_range)
    print(f'{args.params}: {model_name} model')
    print(rep.text())
    return 0 if rep.ok else 1
