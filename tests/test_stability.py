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
Stable conclusions (issue 22, item 4).

Identification and diagnosis do not hinge on the last bits of floating-point sums.

Another CPU (SIMD width, FMA) or another BLAS thread count sums in another order, which changes
results in the last bits; the fits end at a tolerance or a budget and the diagnosis branches on
them. Two changes of that kind are made here on one host and the conclusions compared:

- OpenBLAS with 1 and with 2 threads (a threaded dot product sums in another order): the
  identification with ``blas_threads`` 1 and 2; the diagnosis, which holds OpenBLAS at one
  thread itself, on a host whose pool is two threads;
- the forces perturbed by 1e-12 relative (a last-bits change of the input, as another CPU's
  reading of a bag or its simulation would make: ``tests/test_example_bags.py`` sees up to
  1.3e-15 of the range between hosts; 1e-12 is nearly a thousand times more).

What must not move is what a user reads as a conclusion: the set of held parameters, each
trial's fracture sample, the verdict and the named effects. A fitted value may move, but by
much less than the uncertainty the fit reports for it: within ``max(2 standard errors, 1e-6
relative)`` of the other run. The standard error is the fit's own (``covar = pinv(J^T J) *
redchi``); a numerical difference inside it is one the data cannot tell from zero, while a
difference of several standard errors would be a conclusion that depends on the machine. The
1e-6 relative floor covers values with no reported error (held at the prior, or read off the
staged fracture points, like the ``X_f(v)`` coefficients) and errors that are themselves
numerically zero. The per-trial specimen scales (stiffness, fracture depth, force at rupture,
cutting law) report no standard error; each is compared within two of the error it would have
from the trial's data were every other parameter known, ``sigma / |df/ds|`` over the trial's
samples (the sensitivity by central differences of the fitted model). That is the small end of
its error: a trial's cutting scale trades off against the cutting law's coefficients, some of
whose reported errors here exceed their values. The diagnosis' effect parameters must agree within
one of their reported standard errors (``parameter_stderr`` of each finding).
"""

from dataclasses import replace
import json
from types import SimpleNamespace

import numpy as np
import pytest

from tissue_force_ros.bag.trials import load_trials
from tissue_force_ros.cases.concealed import Case, write_case
from tissue_force_ros.diagnose import diagnose_trials
from tissue_force_ros.identify import blas
from tissue_force_ros.identify.three_phase_fit import fit_three_phase
from tissue_force_ros.model import ThreePhaseModel
from tissue_force_ros.model.presets import sheep_cof_2019
from tissue_force_ros.recording import synthesize

#: relative size of the input perturbation
PERTURBATION = 1e-12
#: relative floor of every comparison of a fitted value
REL_FLOOR = 1e-6
#: the flattened parameter names of ThreePhaseParams, in the order of ``_flat``
PARAM_NAMES = ([f'fs_coeffs[{i}]' for i in range(3)] + ['K1', 'tau_s']
               + [f'xf_coeffs[{i}]' for i in range(3)] + [f'ff_coeffs[{i}]' for i in range(3)]
               + [f'cut_slope_coeffs[{i}]' for i in range(5)] + ['f_floor', 'delta_back'])

#: OpenBLAS's dot product runs on one thread up to this many elements (``n <= 10000`` in its
#: threaded ddot), so a two-thread run on fewer samples is the one-thread run bit for bit; both
#: data sets below are larger, so that two threads do sum in another order (and a diagnosis
#: whose one-thread guard failed would not be the one-thread run)
BLAS_SPLIT = 10_000
#: identification: three speeds (so the cutting law's degrees 3 and 4 are held), 250 Hz,
#: 2 000-7 000 samples per trial (12 800 in all), 1 N noise, 3 % specimen spread
FIT_MOTION = {'rate_hz': 250, 'accel': 0.05, 'approach': 0.002, 'insertions': [
    {'speed': f'{v} mm/min', 'depth': '20 mm', 'hold': 1.0, 'pause': 0.5}
    for v in (100, 200, 400)]}
#: diagnosis: shaft friction at three speeds in one bag, 215 Hz (10 030 samples), and two
#: candidates, the hidden effect and a rival that also acts in the holds and retractions.
#: Named in 11-16 s on a loaded 2-core host; the whole library on the same bag takes several
#: times as long
DIAGNOSIS_CASE = Case(
    'stability_shaft_friction', {'shaft_friction': {'c_f': 3000.0}}, ('shaft_friction',),
    'missing_physics',
    motion={'rate_hz': 215, 'accel': 0.05, 'approach': 0.002, 'repeats': 1, 'insertions': [
        {'speed': f'{v} mm/min', 'depth': '20 mm', 'hold': 1.5, 'retract_speed': '500 mm/min',
         'pause': 0.5} for v in (70, 150, 300)]})
DIAGNOSIS_CANDIDATES = ('shaft_friction', 'slow_relaxation')
DIAGNOSIS_SEED = 3


def _perturbed(trials, seed=12):
    """Return copies of ``trials`` with each force sample times (1 + 1e-12 N(0, 1))."""
    rng = np.random.default_rng(seed)
    out = []
    for tr in trials:
        f = tr.f * (1.0 + PERTURBATION * rng.standard_normal(tr.f.size))
        assert np.any(f != tr.f)
        if isinstance(tr, SimpleNamespace):
            out.append(SimpleNamespace(**{**vars(tr), 'f': f}))
        else:
            out.append(replace(tr, f=f))
    return out


def _two_blas_threads():
    """Skip unless OpenBLAS here can run a pool of two threads."""
    libs = blas._libraries()
    if not libs:
        pytest.skip('no OpenBLAS library loaded: nothing to set to two threads')
    with blas.limit(2):
        if blas.threads() != [2] * len(libs):
            pytest.skip(f'OpenBLAS here runs at most {blas.threads()} thread(s)')


def _within(a, b, margin, what):
    """Assert ``|a - b| <= max(margin, 1e-6 relative)``."""
    tol = max(margin, REL_FLOOR * max(abs(a), abs(b)))
    assert abs(a - b) <= tol, (f'{what}: {a!r} against {b!r} (difference {abs(a - b):.3g}, '
                               f'allowed {tol:.3g})')


# ---------------------------------------------------------------------------------------------
# identification


@pytest.fixture(scope='module')
def fit_trials():
    rec = synthesize(ThreePhaseModel(sheep_cof_2019()), FIT_MOTION, noise_n=1.0,
                     stiffness_cv=0.03, fracture_cv=0.03, seed=7)
    trials = rec.trials()
    assert sum(tr.t.size for tr in trials) > BLAS_SPLIT
    return trials


def _fit(trials, blas_threads):
    pools = []
    fit = fit_three_phase(trials, blas_threads=blas_threads,
                          progress=lambda _: pools.append(blas.threads()))
    assert pools and all(p == pools[0] for p in pools), pools
    return fit, pools[0]


@pytest.fixture(scope='module')
def reference_fit(fit_trials):
    return _fit(fit_trials, 1)


def _flat(p):
    return (list(p.fs_coeffs) + [p.K1, p.tau_s] + list(p.xf_coeffs) + list(p.ff_coeffs)
            + list(p.cut_slope_coeffs) + [p.f_floor, p.delta_back])


SCALES = ('stiffness_scale', 'fracture_scale', 'fracture_force_scale', 'cutting_scale')


def _scale_stderr_bound(fit, trials, tf, attr, h=1e-4):
    """
    Return the standard error of a trial's specimen scale were every other parameter known.

    ``sigma / |df/ds|`` over the trial's samples (central differences of the fitted model).
    """
    tr = next(t for t in trials if t.index == tf.index)
    base = [getattr(tf, a) for a in SCALES]
    j = SCALES.index(attr)
    force = []
    for sign in (1.0, -1.0):
        scales = list(base)
        scales[j] = base[j] * (1.0 + sign * h)
        model = ThreePhaseModel(fit.params.scaled(*scales), fit.effects, check=False)
        force.append(model.simulate(tr.t, tr.x, tr.v).force)
    slope = np.linalg.norm((force[0] - force[1]) / (2.0 * h * base[j]))
    return fit.noise_n / slope if slope > 0 else np.inf


def _assert_same_fit(a, b, trials):
    assert a.held.keys() == b.held.keys(), (sorted(a.held), sorted(b.held))
    assert a.free == b.free
    assert a.stderr.keys() == b.stderr.keys()
    assert a.success == b.success, (a.message, b.message)
    for name, x, y in zip(PARAM_NAMES, _flat(a.params), _flat(b.params)):
        se = max(a.stderr.get(name, 0.0), b.stderr.get(name, 0.0))
        _within(x, y, 2.0 * se, name)
    assert len(a.trials) == len(b.trials)
    for ta, tb in zip(a.trials, b.trials):
        assert (ta.index, ta.kind) == (tb.index, tb.kind)
        assert (ta.fracture is None) == (tb.fracture is None), ta.index
        if ta.fracture is not None:
            assert ta.fracture.index == tb.fracture.index, ta.index
        for attr in SCALES:
            x, y = getattr(ta, attr), getattr(tb, attr)
            if x != y:
                se = _scale_stderr_bound(a, trials, ta, attr)
                _within(x, y, 2.0 * se, f'trial {ta.index} {attr}')


def test_identification_with_two_blas_threads(fit_trials, reference_fit):
    _two_blas_threads()
    one, pool_one = reference_fit
    two, pool_two = _fit(fit_trials, 2)
    assert set(pool_one) == {1} and set(pool_two) == {2}, (pool_one, pool_two)
    _assert_same_fit(two, one, fit_trials)


def test_identification_with_the_forces_perturbed_at_1e_12(fit_trials, reference_fit):
    one, _ = reference_fit
    perturbed, _ = _fit(_perturbed(fit_trials), 1)
    _assert_same_fit(perturbed, one, fit_trials)


# ---------------------------------------------------------------------------------------------
# diagnosis


@pytest.fixture(scope='module')
def diagnosis_trials(tmp_path_factory):
    truth = write_case(DIAGNOSIS_CASE, str(tmp_path_factory.mktemp('stability')),
                       DIAGNOSIS_SEED)
    trials = load_trials([truth['bag']])
    assert sum(tr.t.size for tr in trials) > BLAS_SPLIT
    return trials


def _diagnose(trials):
    pools = []
    doc = diagnose_trials(trials, calibration_sets=1, candidates=DIAGNOSIS_CANDIDATES,
                          progress=lambda _: pools.append(blas.threads()))
    return doc, pools


@pytest.fixture(scope='module')
def reference_diagnosis(diagnosis_trials):
    doc, pools = _diagnose(diagnosis_trials)
    assert doc['verdict'] == 'missing_physics', doc['findings']
    assert [f['effect'] for f in doc['findings']] == ['shaft_friction'], doc['findings']
    return doc, pools


def _assert_same_diagnosis(a, b):
    assert a['verdict'] == b['verdict'], (a['findings'], b['findings'])
    assert [f['effect'] for f in a['findings']] == [f['effect'] for f in b['findings']]
    assert a['final']['effects'] == b['final']['effects']
    assert a['final']['nuisance'] == b['final']['nuisance']
    assert bool(a['unexplained']) == bool(b['unexplained']), (a['unexplained'],
                                                              b['unexplained'])
    assert sorted(n['effect'] for n in a['identifiability']) == \
        sorted(n['effect'] for n in b['identifiability'])
    for fa, fb in zip(a['findings'], b['findings']):
        name = fa['effect']
        assert (fa['confidence'] > 0.5) == (fb['confidence'] > 0.5), (fa, fb)
        assert fa['parameters'].keys() == fb['parameters'].keys()
        assert fa['parameter_stderr'].keys() == fb['parameter_stderr'].keys()
        for key, se_a in fa['parameter_stderr'].items():
            se = max(se_a, fb['parameter_stderr'][key])          # within one standard error
            param = key.split('.', 1)[1]
            if '[' in param:                                     # one recording's value
                base, i = param[:-1].split('[')
                x = fa['parameters'][f'{base}_per_recording'][int(i)]
                y = fb['parameters'][f'{base}_per_recording'][int(i)]
            else:
                x, y = fa['parameters'][param], fb['parameters'][param]
            _within(x, y, se, f'{name}.{param}')
        reported = {k.split('.', 1)[1].split('[')[0] for k in fa['parameter_stderr']}
        for param, x in fa['parameters'].items():       # held or derived: the floor only
            if param not in reported and not param.endswith('_per_recording'):
                _within(x, fb['parameters'][param], 0.0, f'{name}.{param}')


@pytest.fixture(scope='module')
def two_thread_diagnosis(diagnosis_trials):
    """
    Return the diagnosis on a host whose OpenBLAS pool is two threads (its default on two cores).

    ``diagnose_trials`` holds the pool at one thread while it runs (engine docstring), so this
    is the one-thread diagnosis by construction; the test shows that the guard holds and that
    the pool is given back. (Run inside a caller's ``blas.limit(2)``, which the guard does not
    override, the same bag was diagnosed with two threads when this test was written: the same
    verdict and effect, c_f 2989.59 against 2989.48 +- 21.6 N/m, b_f 2631.6 against
    2655.3 +- 3356 N s/m, v_s 0.51390 against 0.51385 +- 0.016 mm/s; 40-95 s on a loaded 2-core
    host, too slow for the suite.)
    """
    _two_blas_threads()
    libs = blas._libraries()
    saved = [int(get()) for get, _ in libs]
    for _, put in libs:
        put(2)
    try:
        doc, pools = _diagnose(diagnosis_trials)
        after = blas.threads()
    finally:
        for (_, put), n in zip(libs, saved):
            put(n)
    return doc, pools, after


@pytest.fixture(scope='module')
def perturbed_diagnosis(diagnosis_trials):
    return _diagnose(_perturbed(diagnosis_trials))


def test_diagnosis_with_two_blas_threads(reference_diagnosis, two_thread_diagnosis):
    one, pools_one = reference_diagnosis
    two, pools_two, after = two_thread_diagnosis
    assert pools_one and all(set(p) == {1} for p in pools_one), pools_one
    assert pools_two and all(set(p) == {1} for p in pools_two), pools_two
    assert set(after) == {2}, after
    _assert_same_diagnosis(two, one)
    # the guard: the very same run (NaN-safe comparison)
    assert json.dumps(two, sort_keys=True) == json.dumps(one, sort_keys=True)


def test_diagnosis_with_the_forces_perturbed_at_1e_12(reference_diagnosis, perturbed_diagnosis):
    _assert_same_diagnosis(perturbed_diagnosis[0], reference_diagnosis[0])


#: held-out NRMSD: relative agreement asked of two runs. As a statistic of the N residuals of
#: a region (thousands here) it has a relative standard error of about 1 / sqrt(2 N), 1-2 %
HELDOUT_RTOL = 0.05


def test_diagnosis_held_out_evidence_is_stable(reference_diagnosis, perturbed_diagnosis):
    """
    The held-out figures agree under a 1e-12 perturbation of the forces.

    They did not while a left-out insertion kept the full fit's force at rupture and cutting scale
    against its fold's laws (2.276 -> 0.802 % as recorded, 1.840 -> 1.602 % perturbed); with its
    own (three_phase.heldout) they are 1.624 -> 0.186 % and 1.632 -> 0.186 %, baseline 1.033 and
    1.038 % (measured on the 2-core machine).
    """
    ref, other = reference_diagnosis[0], perturbed_diagnosis[0]
    pairs = [('baseline held-out NRMSD', ref['baseline']['heldout_nrmsd'],
              other['baseline']['heldout_nrmsd'])]
    for fa, fb in zip(ref['findings'], other['findings']):
        for key in ('heldout_nrmsd_before', 'heldout_nrmsd_after'):
            pairs.append((f'{fa["effect"]} {key}', fa[key], fb[key]))
    for label, x, y in pairs:
        print(f'{label}: {x:.4%} -> {y:.4%}')
        assert y == pytest.approx(x, rel=HELDOUT_RTOL), f'{label}: {x:.4%} -> {y:.4%}'
