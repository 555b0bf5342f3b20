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
Viewer bags: measured, model and corrected force, residuals and phase as an MCAP a viewer opens.

``identify --viewer-bag OUT.mcap`` and ``diagnose --viewer-bag OUT.mcap`` write, for every
sample of every insertion, the measured axial force and the fitted models' forces on standard
message types, stamped with the recording's own ``header.stamp`` (log and publish time too), so
that Foxglove or PlotJuggler shows them aligned with the recording (``config/foxglove_viewer.json``
is a layout for them; docs/viewer.md). Topics (:data:`TOPICS`):

- ``/viewer/measured``, ``/viewer/model``, ``/viewer/corrected``: ``geometry_msgs/WrenchStamped``
  in frame ``insertion`` (z along the insertion axis u, origin at the entry point): ``force.z``
  is the axial force F, N, positive when the tissue resists insertion (the tool's push on the
  tissue; the tissue's force on the tool, ``tissue_force/wrench``, is ``-F u``); x, y and the
  torque are 0.
- ``/viewer/residual`` (measured - model) and ``/viewer/corrected_residual`` (measured -
  corrected), the same way.
- ``/viewer/phase``: ``tissue_force_msgs/msg/Phase`` per sample: the corrected model's phase,
  the depth x (m), speed v (m/s) and measured F (N) at that sample.

``model`` is identify's fit, or diagnose's baseline (the model alone); ``corrected`` is
diagnose's final model (baseline refitted with the effects found); identify finds no effects,
so its ``corrected`` equals its ``model``. A metadata record ``tissue_force_viewer`` names the
command, the model, the effects and the recordings. One recording gives one bag; several give a
folder with one ``<recording>.viewer.mcap`` each (the recordings' clocks may overlap). No rclpy.
"""

import os

#: viewer topic per series
TOPICS = {
    'measured': '/viewer/measured', 'model': '/viewer/model', 'corrected': '/viewer/corrected',
    'residual': '/viewer/residual', 'corrected_residual': '/viewer/corrected_residual',
    'phase': '/viewer/phase',
}
#: header.frame_id of the viewer messages: z along the insertion axis, origin at the entry point
FRAME = 'insertion'
#: type of ``/viewer/phase``
PHASE_TYPE = 'tissue_force_msgs/msg/Phase'
#: name of the bag's metadata record
METADATA = 'tissue_force_viewer'
#: file name suffix of each recording's viewer bag inside an output folder
SUFFIX = '.viewer.mcap'


def recording_stamps(trial) -> 'numpy.ndarray':  # noqa: F821 - numpy is imported on call
    """Return the trial's ``header.stamp`` values, int64 ns (``setup['t0_ns'] + t``)."""
    import numpy as np
    t0 = int(trial.setup.get('t0_ns', 0))
    return t0 + np.rint(np.asarray(trial.t, dtype=np.float64) * 1e9).astype(np.int64)


def _align(n, a):
    return (n + a - 1) // a * a


def _phase_dtype(frame_len, name_len, model_len):
    """Return the structured dtype of a CDR (XCDR1, little endian) Phase payload."""
    import numpy as np
    names, formats, offsets = ['encapsulation'], [('u1', (4,))], [0]

    def put(name, fmt, size, align, pos):
        pos = 4 + _align(pos - 4, align)
        names.append(name)
        formats.append(fmt)
        offsets.append(pos)
        return pos + size

    pos = put('sec', '<i4', 4, 4, 4)
    pos = put('nanosec', '<u4', 4, 4, pos)
    pos = put('frame_len', '<u4', 4, 4, pos)
    pos = put('frame_id', ('S', frame_len + 1), frame_len + 1, 1, pos)
    pos = put('phase', 'u1', 1, 1, pos)
    pos = put('name_len', '<u4', 4, 4, pos)
    pos = put('phase_name', ('S', name_len + 1), name_len + 1, 1, pos)
    pos = put('model_len', '<u4', 4, 4, pos)
    pos = put('model', ('S', model_len + 1), model_len + 1, 1, pos)
    pos = put('layer', '<i4', 4, 4, pos)
    pos = put('depth', '<f8', 8, 8, pos)
    pos = put('velocity', '<f8', 8, 8, pos)
    pos = put('force', '<f8', 8, 8, pos)
    return np.dtype({'names': names, 'formats': formats, 'offsets': offsets, 'itemsize': pos})


def encode_phases(t_ns, code, model, layer, depth, velocity, force, frame_id=FRAME):
    """
    Encode n ``tissue_force_msgs/msg/Phase`` messages as CDR payloads, grouped by phase code.

    :param t_ns: (n,) int64 header stamps, ns
    :param code: (n,) phase codes of :mod:`.model.phases`
    :param model: ``'three_phase'`` or ``'layered'``
    :param layer: (n,) layer index (-1: none); ``depth`` m, ``velocity`` m/s, ``force`` N
    :return: list of ``(indices, (k, size) uint8 payloads)``, one per phase code present
    """
    import numpy as np

    from .bag import cdr
    from .model import phases as ph
    code = np.asarray(code, dtype=np.int64)
    sec, nsec = cdr.split_stamp(t_ns)
    out = []
    fid, mod = frame_id.encode(), model.encode()
    for c in np.unique(code):
        idx = np.flatnonzero(code == c)
        name = ph.PHASE_NAMES.get(int(c), 'unknown').upper().encode()
        dt = _phase_dtype(len(fid), len(name), len(mod))
        rec = np.zeros(len(idx), dtype=dt)
        rec['encapsulation'] = (0, 1, 0, 0)
        rec['sec'], rec['nanosec'] = sec[idx], nsec[idx]
        rec['frame_len'], rec['frame_id'] = len(fid) + 1, fid
        rec['phase'] = c
        rec['name_len'], rec['phase_name'] = len(name) + 1, name
        rec['model_len'], rec['model'] = len(mod) + 1, mod
        rec['layer'] = np.asarray(layer)[idx]
        rec['depth'] = np.asarray(depth)[idx]
        rec['velocity'] = np.asarray(velocity)[idx]
        rec['force'] = np.asarray(force)[idx]
        out.append((idx, rec.view(np.uint8).reshape(len(idx), dt.itemsize)))
    return out


def _layers(x, layer_tops):
    """Return the index of the layer whose span holds each depth (-1 out of the tissue)."""
    import numpy as np
    if layer_tops is None or len(layer_tops) == 0:
        return np.full(len(x), -1, dtype=np.int32)
    k = np.searchsorted(np.asarray(layer_tops, dtype=np.float64), x, side='right') - 1
    return np.where(x > 0, k, -1).astype(np.int32)


def _axial(values):
    import numpy as np
    v = np.asarray(values, dtype=np.float64)
    out = np.zeros((len(v), 3))
    out[:, 2] = v
    return out


def write_viewer_bag(path, trials, model, corrected=None, model_name='three_phase',
                     layer_tops=None, metadata=None) -> dict:
    """
    Write the viewer bag of ``trials`` to ``path`` (atomically: complete or not at all).

    :param trials: the insertions (:class:`..bag.trials.Trial`, SI; stamps from ``t0_ns``)
    :param model: one ``Simulation`` per trial (``.force`` N, ``.phase``): the model alone
    :param corrected: one ``Simulation`` per trial of the corrected model (None: ``model``)
    :param model_name: ``'three_phase'`` or ``'layered'`` (the Phase messages' ``model``)
    :param layer_tops: m, layered model: depth of each layer's top (for ``Phase.layer``)
    :param metadata: str -> str added to the ``tissue_force_viewer`` record
    :return: ``{topic: message count}``
    """
    import numpy as np

    from .bag.msgtext import definition
    from .bag.writer import BagWriter
    corrected = model if corrected is None else corrected
    if not (len(trials) == len(model) == len(corrected)):
        raise ValueError('one model and one corrected simulation per trial are needed')
    cols = {k: [] for k in ('t', 'f', 'm', 'c', 'code', 'x', 'v')}
    for tr, sm, sc in zip(trials, model, corrected):
        n = len(tr.t)
        if len(sm.force) != n or len(sc.force) != n:
            raise ValueError(f'{tr.bag} insertion {tr.index}: a simulation does not cover '
                             'its samples')
        for key, arr in (('t', recording_stamps(tr)), ('f', tr.f), ('m', sm.force),
                         ('c', sc.force), ('code', sc.phase), ('x', tr.x), ('v', tr.v)):
            cols[key].append(np.asarray(arr))
    col = {k: np.concatenate(v) if v else np.zeros(0) for k, v in cols.items()}
    t = col['t'].astype(np.int64)
    f = col['f'].astype(np.float64)
    series = {'measured': f, 'model': col['m'], 'corrected': col['c'],
              'residual': f - col['m'], 'corrected_residual': f - col['c']}
    counts = {}
    with BagWriter(path) as bag:
        record = {'model': model_name, 'frame': FRAME,
                  'force': 'wrench.force.z = axial force F, N, + when the tissue resists '
                           'insertion; residual = measured - model',
                  'stamps': "the recording's header.stamp (log and publish time too)",
                  'recordings': ' '.join(sorted({str(tr.bag) for tr in trials})),
                  'insertions': str(len(trials))}
        record.update({str(k): str(v) for k, v in (metadata or {}).items()})
        bag.write_metadata(METADATA, record)
        for key, values in series.items():
            bag.write_wrench(TOPICS[key], t, _axial(values), frame_id=FRAME)
            counts[TOPICS[key]] = len(t)
        text = definition(PHASE_TYPE)
        layer = _layers(col['x'], layer_tops)
        for idx, payloads in encode_phases(t, col['code'], model_name, layer, col['x'],
                                           col['v'], f):
            bag.write_serialized(TOPICS['phase'], PHASE_TYPE, text, t[idx], payloads)
        counts[TOPICS['phase']] = len(t)
    return counts


# -- command line ---------------------------------------------------------------------------

def add_argument(parser) -> None:
    """Add ``--viewer-bag`` to ``parser`` (``identify``, ``diagnose``)."""
    parser.add_argument('--viewer-bag', metavar='OUT.mcap|DIR',
                        help='also write an MCAP of measured, model and corrected force, '
                             "residuals and phase on the recording's own stamps, for Foxglove "
                             '(config/foxglove_viewer.json) or PlotJuggler; several bags: a '
                             'folder, one <bag>.viewer.mcap each (docs/viewer.md)')


def outputs(bags, out) -> dict:
    """
    Return ``{recording: viewer bag path}``.

    ``out`` itself for one recording, else ``out/<recording stem>.viewer.mcap`` each.

    :raises ValueError: when two recordings would share a viewer bag name
    """
    bags = [str(b) for b in bags]
    if len(set(bags)) == 1:
        return {bags[0]: os.fspath(out)}
    paths = {}
    for b in dict.fromkeys(bags):
        stem = os.path.basename(os.path.normpath(b))
        stem = stem[:-5] if stem.endswith('.mcap') else stem
        paths[b] = os.path.join(os.fspath(out), stem + SUFFIX)
    names = list(paths.values())
    for p in names:
        if names.count(p) > 1:
            raise ValueError(f'two recordings would both write {p}: give bags of different '
                             'names')
    return paths


def check_args(args) -> None:
    """
    Check ``args.viewer_bag`` before any work (CliError, one line): writable, not an input.

    One recording: a file; several: a folder (created when missing).
    """
    out = getattr(args, 'viewer_bag', None)
    if not out:
        return
    from .cli.safe_io import (CliError, check_output_file, check_output_folder,
                              refuse_input_overwrite)
    inputs = list(args.bags) + [p for p in (getattr(args, 'prior', None),
                                            getattr(args, 'params', None)) if p]
    refuse_input_overwrite(inputs, [('--viewer-bag', out)] + [
        (opt, getattr(args, name, None)) for opt, name in (
            ('--out', 'out'), ('--json', 'json'), ('--params-out', 'params_out'))])
    try:
        paths = outputs(args.bags, out)
    except ValueError as exc:
        raise CliError(f'--viewer-bag: {exc}', code=2) from None
    if len(paths) == 1:
        check_output_file(out, '--viewer-bag')
    else:
        check_output_folder(out, '--viewer-bag')
        for p in paths.values():
            refuse_input_overwrite(inputs, [('--viewer-bag', p)])


def _layer_tops(fit):
    import numpy as np
    tops = getattr(getattr(fit, 'params', None), 'layer_tops', None)
    return None if tops is None else np.asarray(tops, dtype=np.float64)


def write_for(args, trials, model_fit, corrected_fit=None, command='identify') -> list:
    """
    Write the viewer bag(s) asked for by ``args.viewer_bag`` (nothing when not asked).

    :param args: the command's options (``bags``, ``model``, ``viewer_bag``)
    :param trials: the insertions as fitted
    :param model_fit: a fit with ``predict(trials)`` (identify's fit, diagnose's baseline)
    :param corrected_fit: the corrected fit (diagnose's final), or None (= ``model_fit``)
    :param command: ``'identify'`` or ``'diagnose'`` (named in the metadata record)
    :return: the paths written (each also printed as ``wrote ... (viewer bag)``)
    """
    out = getattr(args, 'viewer_bag', None)
    if not out:
        return []
    model = model_fit.predict(trials)
    corrected = model if corrected_fit is None else corrected_fit.predict(trials)
    final = corrected_fit if corrected_fit is not None else model_fit
    meta = {'command': command,
            'model_source': 'identify fit' if command == 'identify' else 'diagnose baseline',
            'corrected_source': ('the model itself (identify adds no effects)'
                                 if corrected_fit is None else
                                 'diagnose final model: baseline refitted with the effects '
                                 'found'),
            'effects': ','.join(final.effects) or 'none'}
    paths = outputs(args.bags, out)
    if len(paths) > 1:
        os.makedirs(out, exist_ok=True)
    written = []
    for bag, path in paths.items():
        keep = [k for k, tr in enumerate(trials) if len(paths) == 1 or str(tr.bag) == bag]
        if not keep:
            print(f'note: {bag}: no insertion, no viewer bag written')
            continue
        write_viewer_bag(path, [trials[k] for k in keep], [model[k] for k in keep],
                         [corrected[k] for k in keep],
                         model_name=getattr(args, 'model', None) or 'three_phase',
                         layer_tops=_layer_tops(final), metadata=meta)
        print(f'wrote {path} (viewer bag)')
        written.append(path)
    return written


__all__ = ['FRAME', 'METADATA', 'PHASE_TYPE', 'TOPICS', 'add_argument', 'check_args',
           'encode_phases', 'outputs', 'recording_stamps', 'write_for', 'write_viewer_bag']
