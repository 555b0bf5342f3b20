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

"""``tissue-force simulate``: simulated insertions written to an MCAP bag as a rig records them."""

DESCRIPTION = """\
Simulate insertions of a parameter set (ROS 2 parameter file or preset) driven by a motion file
and write what a rig would record to an MCAP bag (ros2 profile): /tool/pose (PoseStamped),
/tool/twist (TwistStamped) and /tool/wrench (WrenchStamped, the measured force of the tissue on
the tool), plus the tissue_force_setup metadata record (with --specimen also the
tissue_force_specimen record, docs/batch.md). Effects of SPEC section 4 are added with --effect
NAME=k=v,... (SI values; parameters not given take their defaults). The truth (parameters,
effects, per-insertion specimen scales) goes into a 'tissue_force_simulation' metadata record,
which the analysis commands never read.

motion file (numbers SI; strings like '100 mm/min' are converted):
  rate_hz: 1000
  accel: 0.05            # m/s^2
  approach: 0.002        # m of free space before the surface
  insertions:
    - {speed: '100 mm/min', depth: '20 mm', hold: 2.0, pause: 0.5}
  repeats: 1

examples:
  tissue-force simulate --params sheep_cof_2019 --motion motion.yaml --out run.mcap
  tissue-force simulate --params fit.yaml --motion motion.yaml --out run.mcap \\
      --effect shaft_friction=c_f=2000 --noise 1.0 --stiffness-cv 0.05 --seed 3
"""


def add_arguments(parser):
    """Add the options of ``simulate``."""
    parser.add_argument('--params', required=True, metavar='P.yaml|PRESET',
                        help='parameter file (force_node: ros__parameters: ...) or preset name')
    parser.add_argument('--motion', required=True, metavar='M.yaml', help='motion file')
    parser.add_argument('--out', required=True, metavar='OUT.mcap',
                        help='bag to write (an existing file is replaced only when the new bag '
                             'is complete, and never when it is an input)')
    parser.add_argument('--effect', action='append', default=[], metavar='NAME=k=v,...',
                        help='add an effect (repeatable); canonical names of SPEC section 4')
    parser.add_argument('--noise', type=float, default=0.0, metavar='N',
                        help='standard deviation of white force noise per axis, N')
    parser.add_argument('--rate', type=float, metavar='HZ',
                        help='sample rate, Hz (overrides rate_hz of the motion file)')
    parser.add_argument('--stiffness-cv', type=float, default=0.0,
                        help='specimen variability: coefficient of variation of the '
                             'per-insertion force scale')
    parser.add_argument('--fracture-cv', type=float, default=0.0,
                        help='specimen variability: coefficient of variation of the '
                             'per-insertion fracture-depth scale')
    parser.add_argument('--seed', type=int, default=0, help='random seed (noise, variability)')
    parser.add_argument('--axis', default='0 0 -1', metavar='"ux uy uz"',
                        help='insertion axis in the pose frame')
    parser.add_argument('--entry', default='0 0 0', metavar='"x y z"',
                        help='entry point in the pose frame, m')
    parser.add_argument('--spacing', type=float, default=0.005,
                        help='lateral distance between insertion sites, m')
    parser.add_argument('--frame', default='tissue', help='pose frame_id')
    parser.add_argument('--wrench-frame', choices=('pose', 'tool'), default='pose',
                        help="wrench in the pose frame, or in the tool frame ('tool')")
    parser.add_argument('--no-setup', action='store_true',
                        help='omit the tissue_force_setup record (entry and axis must then be '
                             'estimated from the data)')
    parser.add_argument('--specimen', metavar='ID',
                        help='write the tissue_force_specimen record (id ID): the specimen '
                             'the bag belongs to, read by batch --group-by specimen-metadata')
    parser.add_argument('--no-twist', action='store_true', help='do not record /tool/twist')
    parser.add_argument('--compression', choices=('zstd', 'lz4', 'none'), default='zstd',
                        help='chunk compression')
    parser.add_argument('--start-time', type=float, default=1.7e9,
                        help='header stamp of the first sample, s since the epoch')


def _quat_rotate_inverse(q, vec):
    """Rotate vectors (n, 3) by the inverse of unit quaternions q (n, 4, xyzw)."""
    import numpy as np
    u = -q[:, :3]
    w = q[:, 3:4]
    t = 2.0 * np.cross(u, vec)
    return vec + w * t + np.cross(u, t)


def run(args):
    """Check every input, simulate and write the bag; return 0."""
    import json
    import os

    import numpy as np

    from ..bag.writer import BagWriter
    from ..model.motion import load_motion, validate_motion
    from ..model.paramfile import load_params, model_class
    from ..recording import synthesize
    from ..bag.specimen import write_specimen
    from .inputs import effect_options, number, specimen_option, vector, warn
    from .safe_io import CliError, check_output_file, refuse_input_overwrite

    # every check before any work, and the output last touched
    inputs = [p for p in (args.params, args.motion) if os.path.exists(p)]
    refuse_input_overwrite(inputs, [('--out', args.out)])
    check_output_file(args.out, '--out')
    noise = number(args.noise, '--noise', low=0.0)
    stiffness_cv = number(args.stiffness_cv, '--stiffness-cv', low=0.0, high=1.0)
    fracture_cv = number(args.fracture_cv, '--fracture-cv', low=0.0, high=1.0)
    spacing = number(args.spacing, '--spacing', low=0.0, high=1.0)
    start_time = number(args.start_time, '--start-time', low=0.0, high=9.2e9)
    axis = vector(args.axis, '--axis', nonzero=True)
    entry = vector(args.entry, '--entry')
    specimen = None if args.specimen is None else specimen_option(args.specimen)
    model_name, params, effects, _ = load_params(args.params, warn=warn)
    extra = effect_options(args.effect)
    for name in extra:
        effects.add(name, **extra[name])
    for problem in effects.validate(getattr(params, 'tau_s', None)):
        warn(f'--effect: {problem}')
    motion, _ = load_motion(args.motion)
    if args.rate is not None:
        motion['rate_hz'] = number(args.rate, '--rate', low=0.0, strict_low=True)
    validate_motion(motion, args.motion)
    model = model_class(model_name)(params, effects)
    rec = synthesize(model, motion, noise_n=noise, stiffness_cv=stiffness_cv,
                     fracture_cv=fracture_cv, seed=args.seed, axis=axis, entry_point=entry,
                     spacing=spacing, frame=args.frame)
    if not (np.all(np.isfinite(rec.force)) and np.all(np.isfinite(rec.position))):
        raise CliError('the simulation produced non-finite forces or positions (NaN/inf): '
                       'the parameter set or an effect is out of its range',
                       hint=f'tissue-force check-params {args.params}')
    t_ns = np.int64(round(start_time * 1e9)) + np.round(rec.t * 1e9).astype(np.int64)
    force = rec.force
    wframe = args.frame
    if args.wrench_frame == 'tool':
        force = _quat_rotate_inverse(rec.orientation, force)
        wframe = 'tool'
    with BagWriter(args.out, compression=args.compression) as bag:
        if not args.no_setup:
            bag.write_setup(args.frame, rec.entry_point, rec.axis)
        if specimen is not None:
            write_specimen(bag, specimen)
        bag.write_metadata('tissue_force_simulation', {
            'truth': json.dumps(rec.truth), 'motion': json.dumps(motion),
            'seed': str(args.seed)})
        bag.write_pose('/tool/pose', t_ns, rec.position, rec.orientation, args.frame)
        if not args.no_twist:
            bag.write_twist('/tool/twist', t_ns, rec.linear, None, args.frame)
        bag.write_wrench('/tool/wrench', t_ns, force, rec.torque, wframe)
    n_ins = int(rec.insertion.max()) + 1
    print(f'{args.out}: {rec.t.size} samples x 3 topics, {n_ins} insertion(s), '
          f'{rec.t[-1]:.2f} s, peak axial force {rec.axial_force.max():.4g} N, '
          f'effects: {", ".join(effects) or "none"}')
    return 0
