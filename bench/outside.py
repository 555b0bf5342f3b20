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
Outside-style evaluation of identification and diagnosis (issue 22 item 5).

Cases come from the reference simulator ``bench/refsim.py`` (SPEC sections 2 and 4 in plain
numpy, nothing imported from the package): random specimens around ``sheep_cof_2019``, random
protocols, noise 0.2-2 N, 100-1000 Hz, the nine library effects from just detectable (chi^2 ~ 500)
to large, pairs, clean cases and three effects outside the library. Case ``i`` has a fixed seed;
cases 0-49 are the tuning split, the rest the unseen split.

The package is run as a user would, through its CLI exactly as SPEC section 6 states it:

    tissue-force identify BAGS --model three_phase --out P.yaml
    tissue-force diagnose BAGS --model three_phase --json OUT.json

Each case's result goes to ``WORK/results/<case>.json``; a case whose result exists is skipped
(resume). Crashes and timeouts of the CLI count as wrong and keep their stderr tail.

Run:  .venv/bin/python bench/outside.py [--split tuning|unseen|all] [--limit N] [--jobs N]
                                        [--work DIR] [--n-cases 200] [--cases 0,3,17]
Writes bench/results/outside.json (``--out``) and prints the table.

``--family layered`` runs the layered family instead: cases ``l000``, ``l001``, ... from
``bench/refsim_layered.py`` (the layered model of docs/layered_model.md in plain numpy,
specimens around the six presets of paper 001, probe protocols at 0.2-2 mm/s), 40 cases by
default, the first 20 the tuning split, through ``--model layered``; written to
bench/results/outside_layered.json. The three-phase cases, their indices and seeds are unchanged.
"""

import argparse
from collections import defaultdict
import json
import math
import os
import shutil
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import refsim  # noqa: E402  (the reference simulator beside this file)
import refsim_layered  # noqa: E402  (the layered model's reference simulator)

N_TUNING = 50
#: Case families: name prefix, split, CLI model, generator, default output.
FAMILIES = {
    'three_phase': {'prefix': 'c', 'n_tuning': N_TUNING, 'n_cases': 200,
                    'model': 'three_phase', 'generator': 'bench/refsim.py',
                    'out': 'outside.json'},
    'layered': {'prefix': 'l', 'n_tuning': 20, 'n_cases': 40, 'model': 'layered',
                'generator': 'bench/refsim_layered.py', 'out': 'outside_layered.json'},
}


def family_of(truth_or_row):
    """Family of a truth or result row (rows written before families: three_phase)."""
    return truth_or_row.get('family') or 'three_phase'


DEFAULT_WORK = '/tmp/tissue_force_outside'
TOL_XF = 0.5e-3      # m
TOL_REL = 0.08       # G and F_S
TOL_PARAM = 0.25     # strict: effect parameters
NAMED_CONFIDENCE = 0.5


# ---------------------------------------------------------------------------------------------
# Running the CLI

def _cli():
    exe = shutil.which('tissue-force', path=os.path.dirname(sys.executable) + os.pathsep +
                       os.environ.get('PATH', ''))
    return [exe] if exe else [sys.executable, '-m', 'tissue_force_ros.cli.main']


def _run(cmd, log_path, timeout):
    t0 = time.time()
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        rc, out, err = p.returncode, p.stdout, p.stderr
    except subprocess.TimeoutExpired as e:
        rc = 'timeout'
        out = e.stdout.decode() if isinstance(e.stdout, bytes) else (e.stdout or '')
        err = e.stderr.decode() if isinstance(e.stderr, bytes) else (e.stderr or '')
    elapsed = time.time() - t0
    with open(log_path, 'w') as fh:
        fh.write(' '.join(cmd) + f'\n--- rc {rc}, {elapsed:.1f} s\n--- stdout\n' + out +
                 '\n--- stderr\n' + err)
    tail = err[-2000:] if rc != 0 else ''
    if isinstance(rc, int) and rc < 0:
        tail += f'\n(killed by signal {-rc})'
    return {'rc': rc, 'time_s': elapsed, 'stderr_tail': tail,
            'load_avg_1min': os.getloadavg()[0]}


def _plain(o):
    """JSON for numpy scalars and arrays."""
    if hasattr(o, 'tolist'):
        return o.tolist()
    raise TypeError(f'{type(o).__name__} is not JSON serializable')


def ensure_case(index, work, quick=False, kind=None, chi2_level=None, family='three_phase'):
    """Generate case ``index`` under WORK/cases unless its truth.json is there; return truth."""
    cases = os.path.join(work, 'cases')
    os.makedirs(cases, exist_ok=True)
    if family == 'layered':
        tag = f'l{index:03d}_'
    else:
        tag = ('q' if quick else 'c') + f'{index:03d}_'
    for d in sorted(os.listdir(cases)):
        if d.startswith(tag) and os.path.exists(os.path.join(cases, d, 'truth.json')) and \
                os.path.exists(os.path.join(cases, d, 'noise_free.npz')):
            with open(os.path.join(cases, d, 'truth.json')) as fh:
                return json.load(fh), os.path.join(cases, d)
    if family == 'layered':
        truth = refsim_layered.make_case(index, cases, n_tuning=FAMILIES['layered']['n_tuning'],
                                         kind=kind, chi2_level=chi2_level)
    else:
        truth = refsim.make_case(index, cases, n_tuning=N_TUNING, quick=quick, kind=kind,
                                 chi2_level=chi2_level)
    folder = os.path.join(cases, truth['case'])
    with open(os.path.join(folder, 'truth.json')) as fh:   # plain JSON types, as on a resume
        return json.load(fh), folder


def run_case(index, work, timeout=3600.0, diagnose=True, quick=False, kind=None,
             chi2_level=None, family='three_phase', left=True):
    """Generate, identify, diagnose and score one case; write and return its result row."""
    t0 = time.time()
    truth, folder = ensure_case(index, work, quick, kind, chi2_level, family)
    model = FAMILIES[family]['model']
    t_gen = time.time() - t0
    bags = [os.path.join(folder, b['bag']) for b in truth['bags']]
    out_dir = os.path.join(work, 'runs', truth['case'])
    os.makedirs(out_dir, exist_ok=True)
    params = os.path.join(out_dir, 'P.yaml')
    diag = os.path.join(out_dir, 'OUT.json')
    for p in (params, diag):
        if os.path.exists(p):
            os.remove(p)
    ident = _run(_cli() + ['identify'] + bags + ['--model', model, '--out', params],
                 os.path.join(out_dir, 'identify.log'), timeout)
    dg = None
    if diagnose:
        dg = _run(_cli() + ['diagnose'] + bags + ['--model', model, '--json', diag],
                  os.path.join(out_dir, 'diagnose.log'), timeout)
    row = score_case(truth, params if os.path.exists(params) else None,
                     diag if (diagnose and os.path.exists(diag)) else None, ident, dg)
    row['time_generate_s'] = t_gen
    row['package'] = package_state()
    t1 = time.time()
    row['left'] = chi2_left(truth, folder) if left else None
    row['time_chi2_left_s'] = time.time() - t1
    res_dir = os.path.join(work, 'results')
    os.makedirs(res_dir, exist_ok=True)
    with open(os.path.join(res_dir, truth['case'] + '.json.part'), 'w') as fh:
        json.dump(row, fh, indent=1, default=_plain)
    os.replace(os.path.join(res_dir, truth['case'] + '.json.part'),
               os.path.join(res_dir, truth['case'] + '.json'))
    return row


# ---------------------------------------------------------------------------------------------
# What the base model leaves of a hidden effect

def chi2_left(truth, folder):
    """
    Return the hidden effects' chi^2 that the package's base refit leaves.

    Sum over every fitted sample of (noise-free recorded force - base model fitted to the noisy
    recording)^2 / noise^2.

    The generator sizes an effect by its chi^2 against the base model at the TRUE base
    parameters; a refit of the base parameters (specimen spread, entry point, rupture forces)
    absorbs part of it, and what it absorbs no diagnosis can see. The refit is the one
    ``diagnose`` starts from (``run_diagnosis`` with no effect round, ``max_effects=0``), so
    the figure is an upper bound of what any base refit leaves (a better fit would leave less).
    On a clean case it is the refit's own error (parameter estimation and any model difference
    from refsim): the floor an effect must rise above. Also returned: the same sum against the
    noise-free recording without the effects (``chi2_vs_base``: how far the refit is from the
    true base model).
    """
    import numpy as np
    from tissue_force_ros.diagnose import run_diagnosis
    bags = [os.path.join(folder, b['bag']) for b in truth['bags']]
    ref = np.load(os.path.join(folder, 'noise_free.npz'))
    fits = {}
    doc = run_diagnosis(bags, model=FAMILIES[family_of(truth)]['model'], candidates=[],
                        max_effects=0, loo=False, calibration_sets=0, fits=fits)
    trials, base = fits['trials'], fits['baseline']
    noise = truth['noise_n']
    left = vs_base = 0.0
    n = 0
    names = [os.path.basename(b) for b in bags]
    for tr, sim in zip(trials, base.predict(trials)):
        k = names.index(os.path.basename(tr.bag))
        t = ref[f't_{k}']
        i = np.clip(np.searchsorted(t, tr.t - 0.5e-6), 0, len(t) - 1)
        if np.max(np.abs(t[i] - tr.t)) > 1e-5:
            raise RuntimeError(f"{tr.bag}: trial stamps do not match the generator's")
        left += float(np.sum((ref[f'y_{k}'][i] - sim.force) ** 2)) / noise ** 2
        vs_base += float(np.sum((ref[f'y_base_{k}'][i] - sim.force) ** 2)) / noise ** 2
        n += len(i)
    return {'chi2_left': left, 'chi2_vs_base': vs_base, 'samples_fitted': n,
            'base_verdict': doc.get('verdict')}


# ---------------------------------------------------------------------------------------------
# Scoring

def read_params(path):
    """Return the three_phase namespace (and the extra flat keys) of a ROS 2 parameter file."""
    import yaml
    with open(path) as fh:
        doc = yaml.safe_load(fh)
    top = doc.get('/**') or doc.get('force_node') or next(iter(doc.values()))
    rp = top['ros__parameters']
    return rp


def _flat(d, prefix=''):
    out = {}
    for k, v in (d or {}).items():
        key = f'{prefix}{k}'
        if isinstance(v, dict):
            out.update(_flat(v, key + '.'))
        else:
            out[key] = v
    return out


def curve_errors(truth, rp):
    """X_f, G at the recorded insertion speeds and F_S over the recorded deformation depths."""
    tp = rp.get('three_phase', rp)
    sp = truth['specimen']
    ins = [t for t in truth['trials'] if t['kind'] == 'insert']
    speeds = sorted({t['speed_mm_min'] * refsim.MM_MIN for t in ins})
    xfs = [t['fracture']['x_m'] for t in truth['trials'] if t.get('fracture')]
    x_hi = max(xfs) if xfs else max(t['depth_m'] for t in truth['trials'])
    x_lo = max(2e-3, 0.15 * x_hi)
    depths = [x_lo + (x_hi - x_lo) * k / 7 for k in range(8)]
    e_xf = [abs(refsim.poly(tp['xf_coeffs'], v) - refsim.poly(sp['xf_coeffs'], v))
            for v in speeds]
    e_g = [abs(refsim.poly(tp['ff_coeffs'], v) / refsim.poly(sp['ff_coeffs'], v) - 1.0)
           for v in speeds]
    e_fs = [abs(refsim.fs_of({'fs_coeffs': tp['fs_coeffs']}, x) / refsim.fs_of(sp, x) - 1.0)
            for x in depths]
    ok = [e <= TOL_XF for e in e_xf] + [e <= TOL_REL for e in e_g] + \
        [e <= TOL_REL for e in e_fs]
    return {
        'xf_max_err_mm': max(e_xf) * 1e3, 'g_max_rel_err': max(e_g), 'fs_max_rel_err': max(e_fs),
        'xf_ok': all(e <= TOL_XF for e in e_xf), 'g_ok': all(e <= TOL_REL for e in e_g),
        'fs_ok': all(e <= TOL_REL for e in e_fs),
        'points_ok': sum(ok), 'points': len(ok), 'all_ok': all(ok),
        'f_floor': [tp.get('f_floor'), sp['f_floor']],
        'delta_back': [tp.get('delta_back'), sp['delta_back']],
        'K1': [tp.get('K1'), sp['K1']], 'tau_s': [tp.get('tau_s'), sp['tau_s']],
    }


def layered_errors(truth, rp):
    """
    Identification errors of a layered parameter file against the specimen.

    ``xf_ok``: every interface found, each depth within TOL_XF; ``g_ok``: each puncture peak
    A_c sigma_mn (A_c = pi d_minor h_f, the identifiable product) within TOL_REL; ``fs_ok``:
    the cutting force f_cut and the indentation each muscle layer reaches at its bottom,
    8 mu_i I(h_i) (the last layer at the deepest insertion), each within TOL_REL or the noise
    level, whichever is larger. Coverage: cutting_G_c, friction_coefficient, the moduli and
    the interface depths within two reported standard errors.
    """
    import numpy as np
    ly = rp.get('layered', rp)
    sp = truth['specimen']
    noise = truth['noise_n']
    tool = refsim_layered.Tool(sp['tool_tip_radius'], sp['tool_minor_diameter'],
                               sp['tool_major_diameter'], sp['tool_taper_length'])
    zt = np.asarray(sp['interface_depths'])
    zf = np.asarray(ly.get('interface_depths') or [])
    e_z, e_peak = [], []
    for j, z in enumerate(zt):
        if len(zf) == 0:
            e_z.append(float('inf'))
            e_peak.append(float('inf'))
            continue
        k = int(np.argmin(np.abs(zf - z)))
        e_z.append(float(abs(zf[k] - z)))
        hf_f = np.broadcast_to(ly['interface_thickness'], zf.shape)[k]
        pk_f = math.pi * ly['tool_minor_diameter'] * hf_f * \
            np.broadcast_to(ly['interface_sigma_mn'], zf.shape)[k]
        pk_t = math.pi * sp['tool_minor_diameter'] * sp['interface_thickness'][j] * \
            sp['interface_sigma_mn'][j]
        e_peak.append(float(abs(pk_f / pk_t - 1.0)))
    n_extra = max(0, len(zf) - len(zt))
    deepest = max(t['depth_m'] for t in truth['trials'])
    e_front = []
    fc_t = sp['cutting_G_c'] * sp['tool_minor_diameter']
    fc_f = ly['cutting_G_c'] * ly['tool_minor_diameter']
    e_front.append(('f_cut', fc_f, fc_t))
    nl = len(sp['layer_tops'])
    for i in range(nl):
        top, h = sp['layer_tops'][i], sp['layer_thicknesses'][i]
        d = h if i < nl - 1 else deepest - top
        if d <= 0:
            continue
        ft = 8.0 * sp['layer_mu'][i] * tool.I(d)
        # the fit's layer holding the same tissue: the one whose span contains the middle
        mid = top + 0.5 * min(d, h)
        tops_f = np.asarray(ly['layer_tops'])
        kf = int(np.clip(np.searchsorted(tops_f, mid, side='right') - 1, 0, len(tops_f) - 1))
        df = ly['layer_thicknesses'][kf] if kf < len(tops_f) - 1 else deepest - tops_f[kf]
        ff = 8.0 * ly['layer_mu'][kf] * tool.I(max(df, 0.0))
        e_front.append((f'indentation_{i}', ff, ft))
    e_front = [(k, float(f), float(t)) for k, f, t in e_front]
    ok_front = [bool(abs(f - t) <= max(TOL_REL * abs(t), noise)) for _, f, t in e_front]
    ok = [e <= TOL_XF for e in e_z] + [e <= TOL_REL for e in e_peak] + ok_front
    curves = {
        'interface_depth_err_mm': [e * 1e3 for e in e_z], 'puncture_peak_rel_err': e_peak,
        'extra_interfaces': n_extra,
        'front_n': {k: [f, t] for k, f, t in e_front},
        'friction_coefficient': [ly.get('friction_coefficient'), sp['friction_coefficient']],
        'xf_max_err_mm': max(e_z) * 1e3, 'g_max_rel_err': max(e_peak),
        'fs_max_rel_err': max(abs(f / t - 1.0) if t else 0.0 for _, f, t in e_front),
        'xf_ok': bool(all(e <= TOL_XF for e in e_z) and n_extra == 0),
        'g_ok': bool(all(e <= TOL_REL for e in e_peak)), 'fs_ok': bool(all(ok_front)),
        'points_ok': int(sum(ok)), 'points': len(ok), 'all_ok': bool(all(ok) and n_extra == 0)}
    flat = _flat(rp)
    cov = {}
    pairs = [('cutting_G_c', ly.get('cutting_G_c'), sp['cutting_G_c']),
             ('friction_coefficient', ly.get('friction_coefficient'),
              sp['friction_coefficient'])]
    if len(zf) == len(zt):
        pairs += [(f'interface_depths_{j}', float(zf[j]), float(zt[j])) for j in range(len(zt))]
    if len(ly.get('layer_mu', [])) == nl:
        pairs += [(f'layer_mu_{i}', ly['layer_mu'][i], sp['layer_mu'][i]) for i in range(nl)]
    for name, fv, tv in pairs:
        se = flat.get(f'stderr.{name}')
        if isinstance(se, (int, float)) and se > 0 and isinstance(fv, (int, float)):
            cov[name] = bool(abs(fv - tv) <= 2.0 * se)
    return curves, cov


def _informed(effect, key, truth):
    """Return False for a parameter the recording cannot inform (v_s far below every speed)."""
    if effect == 'shaft_friction' and key == 'v_s':
        vmin = min(t['speed_mm_min'] for t in truth['trials']) * refsim.MM_MIN
        return vmin < 3.0 * truth['effects'][effect]['v_s']
    if effect == 'tissue_motion' and key == 'phi':
        return False
    return True


def param_errors(effect, true_p, fit_p, truth):
    """Relative error of each truth parameter the finding reports (None when not reported)."""
    errs = {}
    for k, tv in true_p.items():
        fv = fit_p.get(k)
        if fv is None or not isinstance(fv, (int, float)) or not _informed(effect, k, truth):
            errs[k] = None
            continue
        if tv == 0.0:
            if effect == 'shaft_friction' and k == 'b_f':
                vmax = max(t['speed_mm_min'] for t in truth['trials']) * refsim.MM_MIN
                errs[k] = abs(fv) * vmax / max(abs(true_p.get('c_f', 0.0)), 1e-12)
            else:
                errs[k] = abs(fv)
            continue
        errs[k] = abs(fv / tv - 1.0)
    return errs


def _stderr_of(finding, key):
    se = finding.get('parameter_stderr') or finding.get('stderr') or {}
    for k in (f"{finding['effect']}.{key}", key):
        if k in se and isinstance(se[k], (int, float)):
            return float(se[k])
    return None


#: An effect is sized when the reference simulator's sizing ended within this factor of the
#: chi^2 it aimed at (refsim.size_effect).
SIZED_FACTOR = 3.0


def unsized(truth):
    """
    Return the hidden library effects of ``truth`` whose sizing did not reach its chi^2.

    The sizing scales an effect until its chi^2 over the recording meets a target. Where the
    chi^2 jumps (a depth remap of picometres moves a fracture or a contact across one sample,
    and one sample at a 700 N drop is chi^2 ~ 1e6 under 1 N noise) it ends far from the target
    on either side: a 2 pm contact offset at chi^2 1.5e6 for 2000 aimed at, or 0.02 for 2000.
    Such an effect is one sample's timing, not a size any recording shows.
    """
    out = set()
    for name, c in (truth.get('chi2') or {}).items():
        target, got = float(c['target']), float(c['achieved'])
        if name in truth['expect'] and not target / SIZED_FACTOR <= got <= target * SIZED_FACTOR:
            out.add(name)
    return out


def score_case(truth, params_path, diag_path, ident, dg):
    """Return the result row of one case."""
    row = {'case': truth['case'], 'index': truth['index'], 'split': truth['split'],
           'family': family_of(truth),
           'kind': truth['kind'], 'expect': truth['expect'], 'expect_verdict': truth['verdict'],
           'hidden': sorted(truth['effects']), 'chi2': truth['chi2'],
           'protocol': truth['protocol'], 'noise_n': truth['noise_n'],
           'rate_hz': truth['rate_hz'], 'n_bags': len(truth['bags']),
           'samples': sum(b['samples'] for b in truth['bags']),
           'identify': ident, 'diagnose': dg}
    # identification
    row['ident_ok'] = False
    if params_path and ident['rc'] == 0 and family_of(truth) == 'layered':
        try:
            rp = read_params(params_path)
            row['curves'], row['ident_coverage'] = layered_errors(truth, rp)
            row['ident_ok'] = True
        except Exception as e:
            row['curves'] = None
            row['ident_error'] = f'{type(e).__name__}: {e}'
    elif params_path and ident['rc'] == 0:
        try:
            rp = read_params(params_path)
            row['curves'] = curve_errors(truth, rp)
            row['ident_ok'] = True
            flat = _flat(rp)
            cov = {}
            for name in ('K1', 'tau_s', 'f_floor', 'delta_back'):
                se = flat.get(f'stderr.{name}')
                fv = row['curves'][name][0]
                if isinstance(se, (int, float)) and isinstance(fv, (int, float)) and se > 0:
                    cov[name] = abs(fv - truth['specimen'][name]) <= 2.0 * se
            row['ident_coverage'] = cov
        except Exception as e:  # a parameter file the bench cannot read is the package's fault
            row['curves'] = None
            row['ident_error'] = f'{type(e).__name__}: {e}'
    # diagnosis
    row['verdict'] = None
    row['named'], row['named_expected'] = [], []
    row['right'] = row['strict'] = False
    row['false_claims'] = []
    row['params'] = {}
    row['coverage'] = {}
    if dg is None:
        row['verdict'] = 'not_run'
        return row
    if isinstance(dg['rc'], int) and dg['rc'] < 0 or \
            isinstance(ident['rc'], int) and ident['rc'] < 0:
        # a signal from outside the bench (our own timeout is 'timeout'): not the package's
        # doing; the case is run again on the next resume
        row['verdict'] = 'killed'
        return row
    if diag_path is None or dg['rc'] != 0:
        row['verdict'] = 'crash' if dg['rc'] != 'timeout' else 'timeout'
        return row
    try:
        with open(diag_path) as fh:
            doc = json.load(fh)
    except Exception as e:
        row['verdict'] = 'crash'
        row['diagnose']['stderr_tail'] += f'\nunreadable JSON: {e}'
        return row
    row['schema_ok'] = _schema_ok(doc)
    row['verdict'] = doc.get('verdict')
    findings = doc.get('findings') or []
    # named = what the diagnosis claims: findings above confidence 0.5 (SPEC section 6: a clean
    # recording yields no finding above 0.5; weaker ones may be listed without being claims)
    claims = [f for f in findings if (f.get('confidence') or 0.0) > NAMED_CONFIDENCE]
    named = [f.get('effect') for f in claims]
    row['named'] = named
    row['listed_low_confidence'] = [f.get('effect') for f in findings if f not in claims]
    row['confidence'] = {f.get('effect'): f.get('confidence') for f in findings}
    row['baseline'] = doc.get('baseline')
    row['n_unexplained'] = len(doc.get('unexplained') or [])
    generated = set(truth['expect'])
    row['right_as_generated'] = row['verdict'] == truth['verdict'] and set(named) == generated
    # an effect whose sizing never reached its chi^2 has no size to find (unsized): neither
    # expected nor a false claim when named
    row['unsized'] = sorted(unsized(truth))
    expect = generated - set(row['unsized'])
    verdict = truth['verdict'] if expect or not generated else None
    row['right'] = ((row['verdict'] == verdict if verdict else
                     row['verdict'] in ('no_significant_mismatch', 'missing_physics'))
                    and set(named) - set(row['unsized']) == expect)
    row['named_expected'] = sorted(expect & set(named))
    row['false_claims'] = sorted({n for n in named if n not in generated})
    row['missed'] = sorted(expect - set(named))
    strict = row['right'] and len(named) == len(set(named))
    for f in claims:
        e = f.get('effect')
        if e not in truth['effects']:
            continue
        errs = param_errors(e, truth['effects'][e], f.get('parameters') or {}, truth)
        row['params'][e] = {'true': truth['effects'][e], 'fit': f.get('parameters'),
                            'rel_err': errs}
        for k, err in errs.items():
            informed = _informed(e, k, truth)
            if informed and (err is None or err > TOL_PARAM):
                strict = False   # an informed parameter not reported, or off by > 25 %
            se = _stderr_of(f, k)
            fv = (f.get('parameters') or {}).get(k)
            if se is not None and se > 0 and isinstance(fv, (int, float)) and informed:
                row['coverage'][f'{e}.{k}'] = abs(fv - truth['effects'][e][k]) <= 2.0 * se
    row['params_ok'] = bool(row['right'] and strict)
    row['strict'] = bool(strict)
    return row


def _schema_ok(doc):
    path = os.path.join(HERE, '..', '..', 'shared', 'schemas', 'diagnosis-1.schema.json')
    if not os.path.exists(path):
        path = '/work/shared/schemas/diagnosis-1.schema.json'
    try:
        import jsonschema
        with open(path) as fh:
            jsonschema.validate(doc, json.load(fh))
        return True
    except ImportError:
        return None
    except Exception:
        return False


# ---------------------------------------------------------------------------------------------
# refsim against the independent recordings of ../shared/outside

OUTSIDE_DIR = os.path.join(HERE, '..', '..', 'shared', 'outside')


def _spec_of(truth):
    return {k: v for k, v in truth['specimen'].items()
            if k not in ('units', 'trial_spread', 'spread')}


def check_bag(path, spec, effects, kind, noise):
    """
    Replay one outside bag through refsim and fit the trial's own spread.

    The depth is the twist integrated (trapezoid) and placed on the pose by its mean offset:
    the pose carries ~2 um of noise, which a difference quotient would turn into a speed noise
    of the order of the insertion speed. The unknowns are the trial's F_S scale and G scale
    (least squares) and its h0 shift (the fracture sample: each of the samples around the
    force drop is tried). Returns the residual statistics by region.
    """
    from scipy.optimize import least_squares
    import numpy as np
    b = refsim.read_bag(path)
    t, x, v, F = b['t'], b['x'], b['v'], b['F']
    xi = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
    xs = xi + np.mean(x - xi)
    cands = [None]
    if kind == 'insert':
        drop = np.nonzero(F < np.maximum.accumulate(F) - 10.0 * noise)[0]
        i0 = int(drop[0]) if len(drop) else int(np.argmax(F))
        cands = range(max(2, i0 - 4), i0 + 4)
    best = None
    for ic in cands:
        dh0 = 0.0 if ic is None else xs[ic] - refsim.poly(spec['xf_coeffs'], v[ic]) - 1e-12

        def res(p, dh0=dh0):
            return refsim.replay(spec, t, xs, v, {'fs_scale': p[0], 'g_scale': p[1],
                                                  'dh0': dh0}, effects)[0] - F
        r = least_squares(res, [1.0, 1.0], diff_step=1e-4)
        if best is None or r.cost < best[0].cost:
            best = (r, dh0)
    r, dh0 = best
    Fs, site = refsim.replay(spec, t, xs, v, {'fs_scale': r.x[0], 'g_scale': r.x[1],
                                              'dh0': dh0}, effects)
    e = F - Fs
    t_f = site.events[0][1] if site.events else float('inf')
    regions = {'free': xs <= 0.0, 'deformation': (xs > 0.0) & (t < t_f),
               'cutting': (xs > 0.0) & (t >= t_f) & (v > 0.0),
               'hold_after_fracture': (xs > 0.0) & (t >= t_f) & (v == 0.0),
               'retraction_after_fracture': (xs > 0.0) & (t >= t_f) & (v < 0.0)}
    lat = b['force'] - np.outer(b['force'] @ b['u'], b['u'])
    return {'bag': os.path.basename(path), 'samples': len(t),
            'fs_scale': float(r.x[0]), 'g_scale': float(r.x[1]), 'dh0_mm': float(dh0 * 1e3),
            'fracture': ({'t_s': float(site.events[0][1]), 'x_mm': float(site.events[0][2] * 1e3),
                          'F_n': float(site.events[0][4])} if site.events else None),
            'pose_noise_um': float(np.std(x - xs) * 1e6),
            'lateral_noise_n': float(np.std(lat) * math.sqrt(1.5)),
            'rms_n': float(np.sqrt(np.mean(e ** 2))), 'max_abs_n': float(np.max(np.abs(e))),
            'rms_by_region_n': {k: (float(np.sqrt(np.mean(e[m] ** 2))) if m.any() else None)
                                for k, m in regions.items()},
            'mean_by_region_n': {k: (float(np.mean(e[m])) if m.any() else None)
                                 for k, m in regions.items()}}


def check_refsim(outside_dir=OUTSIDE_DIR, cases=None):
    """Check ``refsim`` against every case of ``outside_dir``: per bag residual against noise."""
    out = {}
    for case in sorted(os.listdir(outside_dir)):
        tp = os.path.join(outside_dir, case, 'truth.json')
        if not os.path.exists(tp) or (cases and case not in cases):
            continue
        with open(tp) as fh:
            truth = json.load(fh)
        spec = _spec_of(truth)
        rows = [check_bag(os.path.join(outside_dir, case, tr['bag']), spec, truth['effects'],
                          tr['kind'], truth['noise_n']) for tr in truth['trials']]
        out[case] = {'noise_n': truth['noise_n'], 'effects': truth['effects'], 'bags': rows,
                     'worst_rms_over_noise': max(r['rms_n'] for r in rows) / truth['noise_n']}
        print(f'{case}: ' + ', '.join(f'{r["rms_n"]:.3f}' for r in rows) +
              f' N rms (noise {truth["noise_n"]} N)', flush=True)
    return out


# ---------------------------------------------------------------------------------------------
# Tables

# chi^2 left by the base refit: at the clean cases' floor, a region test's reach (a few times
# sqrt(2n) of a region's n samples), a whole-recording one, far beyond
CHI2_LEFT_BINS = ((0.0, 100.0), (100.0, 1000.0), (1000.0, 1.0e4), (1.0e4, float('inf')))


def _rate(rows, pred):
    n = len(rows)
    k = sum(1 for r in rows if pred(r))
    return {'n': n, 'k': k, 'rate': (k / n) if n else None}


def kind_group(row):
    """Table row of a case: clean, pair, unknown, or the one hidden library effect."""
    if row['kind'] in ('clean', 'pair'):
        return row['kind']
    if row['kind'] in refsim.UNKNOWN_EFFECTS:
        return 'unknown'
    return row['hidden'][0] if len(row['hidden']) == 1 else row['kind']


def kind_rates(rows):
    """Right verdict / named effects / parameters, crashes, timeouts and times of ``rows``."""
    dg = [r['diagnose']['time_s'] for r in rows if r['diagnose']]
    return {'right_verdict': _rate(rows, lambda r: r['verdict'] == r['expect_verdict']),
            'named_right': _rate(rows, lambda r: set(r['named']) == set(r['expect'])),
            'right': _rate(rows, lambda r: r['right']),
            'params_ok': _rate(rows, lambda r: r['strict']),
            'any_false_claim': _rate(rows, lambda r: bool(r['false_claims'])),
            'crash': _rate(rows, lambda r: r['verdict'] == 'crash'),
            'timeout': _rate(rows, lambda r: r['verdict'] == 'timeout'),
            'identify_fail': _rate(rows, lambda r: r['identify']['rc'] != 0),
            'curves_all_ok': _rate(rows, lambda r: bool(r.get('curves') and
                                                        r['curves']['all_ok'])),
            'diagnose_time_mean_s': sum(dg) / len(dg) if dg else None,
            'diagnose_time_max_s': max(dg) if dg else None}


def summarize(rows):
    """Rates over ``rows`` (one split)."""
    ran = [r for r in rows if r['verdict'] not in ('not_run', 'killed')]
    out = {'cases': len(rows),
           'killed_from_outside': sum(1 for r in rows if r['verdict'] == 'killed'),
           'right': _rate(ran, lambda r: r['right']),
           'right_as_generated': _rate(ran, lambda r: r.get('right_as_generated', r['right'])),
           'with_unsized': _rate(ran, lambda r: bool(r.get('unsized'))),
           'strict': _rate(ran, lambda r: r['strict']),
           'crash': _rate(ran, lambda r: r['verdict'] in ('crash', 'timeout')),
           'any_false_claim': _rate(ran, lambda r: bool(r['false_claims'])),
           'identify_crash': _rate(rows, lambda r: r['identify']['rc'] != 0),
           'curves_all_ok': _rate(rows, lambda r: bool(r.get('curves') and
                                                       r['curves']['all_ok'])),
           'xf_ok': _rate(rows, lambda r: bool(r.get('curves') and r['curves']['xf_ok'])),
           'g_ok': _rate(rows, lambda r: bool(r.get('curves') and r['curves']['g_ok'])),
           'fs_ok': _rate(rows, lambda r: bool(r.get('curves') and r['curves']['fs_ok']))}
    cov = [v for r in ran for v in r['coverage'].values()]
    out['coverage_2se'] = {'n': len(cov), 'k': sum(cov), 'rate': sum(cov) / len(cov) if cov
                           else None}
    icov = [v for r in rows for v in (r.get('ident_coverage') or {}).values()]
    out['identify_coverage_2se'] = {'n': len(icov), 'k': sum(icov),
                                    'rate': sum(icov) / len(icov) if icov else None}
    per_effect = {}
    for e in refsim.EFFECTS + refsim.UNKNOWN_EFFECTS:
        hid = [r for r in ran if e in r['hidden']]
        not_hid = [r for r in ran if e not in r['hidden']]
        per_effect[e] = {'hidden_in': len(hid),
                         'right': _rate(hid, lambda r: r['right']),
                         'strict': _rate(hid, lambda r: r['strict']),
                         'named_when_hidden': (None if e in refsim.UNKNOWN_EFFECTS else
                                               _rate(hid, lambda r: e in r['named'])),
                         'false_claim': (None if e in refsim.UNKNOWN_EFFECTS else
                                         _rate(not_hid, lambda r: e in r['named']))}
    out['per_effect'] = per_effect
    kinds = defaultdict(list)
    for r in ran:
        kinds[kind_group(r)].append(r)
    out['per_kind'] = {k: kind_rates(v) for k, v in sorted(kinds.items())}
    levels = defaultdict(list)
    for r in ran:
        for e, c in r['chi2'].items():
            levels[f'{c["target"]:g}'].append((r, e))
    out['per_chi2_level'] = {lv: {'n': len(v), 'named': sum(1 for r, e in v if e in r['named'])}
                             for lv, v in sorted(levels.items(), key=lambda kv: float(kv[0]))}
    out['per_chi2_left'] = {}
    for lo, hi in CHI2_LEFT_BINS:
        w = [r for r in ran if r['hidden'] and r.get('left') and
             lo <= r['left']['chi2_left'] < hi]
        out['per_chi2_left'][f'{lo:g}-{hi:g}'] = {
            'right': _rate(w, lambda r: r['right']),
            'missed_all': _rate(w, lambda r: bool(r['expect']) and not r['named_expected']),
            'any_false_claim': _rate(w, lambda r: bool(r['false_claims']))}
    floor = [r['left']['chi2_left'] for r in ran if not r['hidden'] and r.get('left')]
    out['chi2_left_clean'] = {'n': len(floor), 'max': max(floor) if floor else None}
    feats = sorted({f for r in rows for f in r['protocol']})
    out['per_feature'] = {}
    for f in feats:
        w = [r for r in ran if r['protocol'].get(f)]
        out['per_feature'][f] = {'right': _rate(w, lambda r: r['right']),
                                 'any_false_claim': _rate(w, lambda r: bool(r['false_claims'])),
                                 'crash': _rate(w, lambda r: r['verdict'] in ('crash',
                                                                              'timeout')),
                                 'curves_all_ok': _rate(w, lambda r: bool(
                                     r.get('curves') and r['curves']['all_ok']))}
    t_id = [r['identify']['time_s'] for r in rows]
    t_dg = [r['diagnose']['time_s'] for r in ran if r['diagnose']]
    out['time_s'] = {'identify_mean': sum(t_id) / len(t_id) if t_id else None,
                     'identify_max': max(t_id) if t_id else None,
                     'diagnose_mean': sum(t_dg) / len(t_dg) if t_dg else None,
                     'diagnose_max': max(t_dg) if t_dg else None}
    return out


def _fmt(r):
    if not r or r['n'] == 0:
        return '   -   '
    return f'{r["k"]:3d}/{r["n"]:<3d}'


def print_table(summary, rows):
    print(f'\n{"case":44s} {"expect":30s} {"verdict":24s} {"named":30s} R S  id  curves  '
          f'id_s  dg_s  left')
    for r in sorted(rows, key=lambda r: r['index']):
        c = r.get('curves')
        cur = f'{c["points_ok"]:2d}/{c["points"]:<2d}' if c else '  -  '
        dgt = r['diagnose']['time_s'] if r['diagnose'] else float('nan')
        exp = ','.join(e + ('?' if e in r.get('unsized', ()) else '') for e in r['expect'])
        print(f'{r["case"][:44]:44s} {exp or "-":30s} '
              f'{str(r["verdict"]):24s} {",".join(r["named"]) or "-":30s} '
              f'{"Y" if r["right"] else "n"} {"Y" if r["strict"] else "n"}  '
              f'{"ok" if r["identify"]["rc"] == 0 else "XX"}  {cur:6s} '
              f'{r["identify"]["time_s"]:5.1f} {dgt:5.0f} '
              f'{(r.get("left") or {}).get("chi2_left", float("nan")):7.0f}')
    for split, s in summary.items():
        if not s['cases']:
            continue
        print(f'\n== {split}: {s["cases"]} cases')
        print('  (? after an expected effect: unsized, its chi^2 never reached: see unsized())')
        for k in ('right', 'right_as_generated', 'with_unsized', 'strict', 'crash',
                  'any_false_claim', 'identify_crash',
                  'curves_all_ok', 'xf_ok', 'g_ok', 'fs_ok', 'coverage_2se',
                  'identify_coverage_2se'):
            print(f'  {k:24s} {_fmt(s[k])}')
        print(f'  {"kind of case":20s} {"verdict":>8s} {"named":>8s} {"right":>8s} '
              f'{"params":>8s} {"false":>8s} {"crash":>8s} {"timeout":>8s} {"curves":>8s} '
              f'{"dg_s":>6s}')
        for k, p in s['per_kind'].items():
            print(f'  {k:20s} {_fmt(p["right_verdict"]):>8s} {_fmt(p["named_right"]):>8s} '
                  f'{_fmt(p["right"]):>8s} {_fmt(p["params_ok"]):>8s} '
                  f'{_fmt(p["any_false_claim"]):>8s} {_fmt(p["crash"]):>8s} '
                  f'{_fmt(p["timeout"]):>8s} {_fmt(p["curves_all_ok"]):>8s} '
                  f'{p["diagnose_time_mean_s"] or 0:6.0f}')
        print(f'  {"effect":20s} {"hidden":>6s} {"right":>8s} {"strict":>8s} {"named":>8s} '
              f'{"false":>8s}')
        for e, p in s['per_effect'].items():
            print(f'  {e:20s} {p["hidden_in"]:6d} {_fmt(p["right"]):>8s} '
                  f'{_fmt(p["strict"]):>8s} {_fmt(p["named_when_hidden"]):>8s} '
                  f'{_fmt(p["false_claim"]):>8s}')
        floor = s['chi2_left_clean']['max']
        print(f'  {"chi2 left by base refit":24s} {"right":>8s} {"missed":>8s} {"false":>8s}'
              f'   (clean cases: max {"-" if floor is None else f"{floor:.0f}"})')
        for b, p in s['per_chi2_left'].items():
            print(f'  {b:24s} {_fmt(p["right"]):>8s} {_fmt(p["missed_all"]):>8s} '
                  f'{_fmt(p["any_false_claim"]):>8s}')
        print(f'  {"protocol feature":24s} {"right":>8s} {"false":>8s} {"crash":>8s} '
              f'{"curves":>8s}')
        for f, p in s['per_feature'].items():
            print(f'  {f:24s} {_fmt(p["right"]):>8s} {_fmt(p["any_false_claim"]):>8s} '
                  f'{_fmt(p["crash"]):>8s} {_fmt(p["curves_all_ok"]):>8s}')
        t = s['time_s']
        print(f'  time per case: identify {t["identify_mean"] or 0:.1f} s (max '
              f'{t["identify_max"] or 0:.1f}), diagnose {t["diagnose_mean"] or 0:.0f} s (max '
              f'{t["diagnose_max"] or 0:.0f})')


def rescore(row, work):
    """Score one finished case again from its files; rewrite its result row."""
    cases = os.path.join(work, 'cases')
    with open(os.path.join(cases, row['case'], 'truth.json')) as fh:
        truth = json.load(fh)
    out_dir = os.path.join(work, 'runs', row['case'])
    params = os.path.join(out_dir, 'P.yaml')
    diag = os.path.join(out_dir, 'OUT.json')
    new = score_case(truth, params if os.path.exists(params) else None,
                     diag if os.path.exists(diag) and row['diagnose'] else None,
                     row['identify'], row['diagnose'])
    new['time_generate_s'] = row.get('time_generate_s')
    for key in ('left', 'package', 'time_chi2_left_s'):   # what scoring does not recompute
        if key in row:
            new[key] = row[key]
    path = os.path.join(work, 'results', row['case'] + '.json')
    with open(path + '.part', 'w') as fh:
        json.dump(new, fh, indent=1, default=_plain)
    os.replace(path + '.part', path)
    return new


def package_state():
    """Return the checkout's commit and whether tissue_force_ros/ has uncommitted changes."""
    try:
        git = ['git', '-C', os.path.join(HERE, '..')]
        commit = subprocess.run(git + ['rev-parse', 'HEAD'], capture_output=True,
                                text=True).stdout.strip()
        dirty = bool(subprocess.run(git + ['status', '--porcelain', '--', 'tissue_force_ros'],
                                    capture_output=True, text=True).stdout.strip())
        return {'commit': commit, 'dirty': dirty}
    except Exception:
        return {'commit': None, 'dirty': None}


def _job(args):
    index, work, timeout, diagnose, family, left = args
    try:
        row = run_case(index, work, timeout, diagnose, family=family, left=left)
        print(f'[{time.strftime("%H:%M:%S")}] {row["case"]}: {row["verdict"]} right='
              f'{row["right"]} named={row["named"]}', flush=True)
        return row
    except Exception as e:  # a failure of the bench itself: report, do not hide
        import traceback
        print(f'bench error on case {index}: {e}\n{traceback.format_exc()}', flush=True)
        return None


def selected(split, n_cases, limit, cases, n_tuning=N_TUNING):
    if cases:
        idx = [int(c) for c in cases.split(',')]
    elif split == 'tuning':
        idx = list(range(0, min(n_tuning, n_cases)))
    elif split == 'unseen':
        idx = list(range(n_tuning, n_cases))
    else:
        idx = list(range(n_cases))
    return idx[:limit] if limit else idx


def load_results(work, idx, family='three_phase'):
    res_dir = os.path.join(work, 'results')
    rows = []
    if not os.path.isdir(res_dir):
        return rows
    pre = FAMILIES[family]['prefix']
    want = {f'{pre}{i:03d}_' for i in idx}
    for f in sorted(os.listdir(res_dir)):
        if f.endswith('.json') and f[:5] in want:
            with open(os.path.join(res_dir, f)) as fh:
                rows.append(json.load(fh))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--work', default=DEFAULT_WORK, help='cases, runs and results (cache)')
    ap.add_argument('--split', choices=('tuning', 'unseen', 'all'), default='all')
    ap.add_argument('--limit', type=int, default=0, help='first N cases of the split')
    ap.add_argument('--cases', default='', help='comma-separated case indices')
    ap.add_argument('--family', choices=sorted(FAMILIES), default='three_phase',
                    help='three_phase (cases c000..., bench/refsim.py) or layered (cases '
                    'l000..., bench/refsim_layered.py, --model layered)')
    ap.add_argument('--n-cases', type=int, default=None,
                    help='cases in the family (default 200 three-phase, 40 layered)')
    ap.add_argument('--no-chi2-left', action='store_true',
                    help='skip the base refit that measures the chi^2 an effect leaves')
    ap.add_argument('--jobs', type=int, default=1)
    ap.add_argument('--timeout', type=float, default=3600.0, help='per CLI call, s')
    ap.add_argument('--no-diagnose', action='store_true', help='identify only')
    ap.add_argument('--generate-only', action='store_true')
    ap.add_argument('--rerun', action='store_true', help='ignore existing results')
    ap.add_argument('--rescore', action='store_true',
                    help='score the existing runs again (after a change of the scorer)')
    ap.add_argument('--chi2-left', action='store_true',
                    help='measure the chi^2 the base refit leaves for the existing runs')
    ap.add_argument('--out', default=None,
                    help='default bench/results/outside.json (outside_layered.json for the '
                    'layered family)')
    ap.add_argument('--check-refsim', action='store_true',
                    help='replay ../shared/outside through refsim, write '
                    'bench/results/outside_refsim_check.json and stop')
    args = ap.parse_args(argv)
    if args.check_refsim:
        doc = {'what': 'refsim replayed on the measured motion of each ../shared/outside bag, '
               'the trial spread (F_S scale, G scale, h0 shift) fitted; residual = measured - '
               'refsim axial force', 'cases': check_refsim()}
        path = os.path.join(HERE, 'results', 'outside_refsim_check.json')
        with open(path, 'w') as fh:
            json.dump(doc, fh, indent=1)
        print(f'wrote {path}')
        return 0
    fam = FAMILIES[args.family]
    n_cases = args.n_cases or fam['n_cases']
    out_path = args.out or os.path.join(HERE, 'results', fam['out'])
    idx = selected(args.split, n_cases, args.limit, args.cases, fam['n_tuning'])
    work = os.path.abspath(args.work)
    os.makedirs(work, exist_ok=True)
    if args.generate_only:
        for i in idx:
            t0 = time.time()
            truth, _ = ensure_case(i, work, family=args.family)
            print(f'{truth["case"]}: {time.time() - t0:.1f} s', flush=True)
        return 0
    if args.rescore:
        for r in load_results(work, idx, args.family):
            rescore(r, work)
    if args.chi2_left:
        for r in load_results(work, idx, args.family):
            truth, folder = ensure_case(r['index'], work, family=args.family)
            r['left'] = chi2_left(truth, folder)
            path = os.path.join(work, 'results', r['case'] + '.json')
            with open(path + '.part', 'w') as fh:
                json.dump(r, fh, indent=1, default=_plain)
            os.replace(path + '.part', path)
            print(f'{r["case"]}: chi2 left {r["left"]["chi2_left"]:.0f}', flush=True)
    done = {r['index'] for r in load_results(work, idx, args.family)
            if r['verdict'] != 'killed' and (args.no_diagnose or r['verdict'] != 'not_run')
            } if not args.rerun else set()
    todo = [i for i in idx if i not in done]
    print(f'{len(idx)} cases selected, {len(done & set(idx))} done, {len(todo)} to run '
          f'(work {work})', flush=True)
    jobs = [(i, work, args.timeout, not args.no_diagnose, args.family, not args.no_chi2_left)
            for i in todo]
    t0 = time.time()
    if args.jobs > 1 and len(jobs) > 1:
        import multiprocessing as mp
        with mp.get_context('spawn').Pool(args.jobs) as pool:
            for _ in pool.imap_unordered(_job, jobs):
                pass
    else:
        for j in jobs:
            _job(j)
    wall = time.time() - t0
    rows = load_results(work, idx, args.family)
    summary = {'tuning': summarize([r for r in rows if r['split'] == 'tuning']),
               'unseen': summarize([r for r in rows if r['split'] == 'unseen'])}
    print_table(summary, rows)
    state = package_state()
    engine, dirty = state['commit'], state['dirty']
    doc = {'bench': 'bench/outside.py', 'family': args.family, 'generator': fam['generator'],
           'package_commit': engine, 'package_worktree_dirty': dirty,
           'selection': {'split': args.split, 'limit': args.limit, 'cases': idx,
                         'n_cases': n_cases, 'n_tuning': fam['n_tuning']},
           'tolerances': {'xf_m': TOL_XF, 'g_rel': TOL_REL, 'fs_rel': TOL_REL,
                          'param_rel': TOL_PARAM},
           'wall_s_this_run': wall, 'summary': summary,
           'cases': sorted(rows, key=lambda r: r['index'])}
    os.makedirs(os.path.dirname(os.path.abspath(out_path)), exist_ok=True)
    with open(out_path, 'w') as fh:
        json.dump(doc, fh, indent=1, default=str)
    print(f'\nwrote {out_path}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
