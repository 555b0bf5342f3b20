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
Bootstrap over trials (``tissue_force_ros.identify.bootstrap``, ``identify --bootstrap N``).

Simulated set: preset ``sheep_cof_2019`` at 70, 100, 150, 250 and 500 mm/min to 20 mm (its
degree-4 ``a(v)`` needs five speeds), two insertions per speed (10 trials) and the first five
of them (one per speed), 100 Hz, noise
0.5 N, specimen variability 5 % in force and 2 % in fracture depth (seed 5). The intervals
must hold the true curves ``F_S(x)`` (4, 8, 11 mm), ``G(v)`` and ``a(v)`` at the recorded
speeds, and every interval must be wider with five trials than with ten.

Measured (16 resamples, 5 evaluations each; fits with ``blas_threads=1``, about 3 s for the
12 trials): 95 % intervals of ``F_S`` and ``G`` 3.2 % wide with 12 trials, 8.2-8.6 % with 4
(ratio 2.5-2.7; sqrt(3) = 1.7 expected for a mean, the percentile interval of 16 resamples
is coarse); ``a(v)`` 3-6 % and 10-125 %.

Not asserted, in words: ``X_f(v)`` at one speed is the mean of that speed's one to three
fracture points (2 % scatter); a percentile bootstrap of a mean of three values is too narrow
(by sqrt(2/3), and lumpy), and in this set the truth lies just outside the interval at 70 and
500 mm/min with 12 trials and at 250 mm/min with 4. ``K1`` and ``tau_s`` trade along a valley
(only ``K1 tau_s`` matters at these speeds) that warm-started refits do not settle, so their
intervals say more about the optimiser than about the data (the report marks a full-fit value
outside its interval with ``*``).
"""


import numpy as np
import pytest
from tissue_force_ros.cli.main import main as cli
from tissue_force_ros.identify.bootstrap import (bootstrap_extra, bootstrap_report,
                                                 bootstrap_three_phase)
from tissue_force_ros.identify.three_phase_fit import fit_three_phase, param_names
from tissue_force_ros.model import ThreePhaseModel
from tissue_force_ros.model.paramfile import load_params
from tissue_force_ros.model.presets import sheep_cof_2019
from tissue_force_ros.recording import synthesize
import yaml

MM_MIN = 1e-3 / 60.0
SPEEDS = (70, 100, 150, 250, 500)   # five: a(v) of degree 4 needs five speeds
DEPTHS = np.array([4e-3, 8e-3, 11e-3])
N_BOOT = 16


def trials_of(rec):
    """Split a synthesised recording into trial records (the fitter's data contract)."""
    return rec.trials()


@pytest.fixture(scope='module')
def truth():
    return sheep_cof_2019()


@pytest.fixture(scope='module')
def boots(truth):
    """Fit and bootstrap 10 trials and their first 5: {n: (trials, fit, BootstrapResult)}."""
    motion = {'rate_hz': 100, 'accel': 0.05, 'approach': 0.002, 'repeats': 2, 'insertions': [
        {'speed': f'{v} mm/min', 'depth': '20 mm', 'hold': 1.0, 'pause': 0.5} for v in SPEEDS]}
    rec = synthesize(ThreePhaseModel(truth), motion, noise_n=0.5, stiffness_cv=0.05,
                     fracture_cv=0.02, seed=5)
    trials = trials_of(rec)
    out = {}
    for sub in (trials, trials[:5]):
        # blas_threads=1: the quickest fit on a loaded 2-core machine (identify/blas.py)
        fit = fit_three_phase(sub, blas_threads=1)
        out[len(sub)] = (sub, fit, bootstrap_three_phase(sub, fit, n=N_BOOT, seed=1,
                                                         max_nfev=5))
    return out


QUANTITIES = {
    'F_S(x)': lambda p: p.f_static(DEPTHS),
    'G(v)': lambda p: p.f_fracture(np.array(SPEEDS) * MM_MIN),
    'a(v)': lambda p: p.cut_slope(np.array(SPEEDS) * MM_MIN),
}


@pytest.mark.parametrize('n_trials', [10, 5])
def test_intervals_contain_the_truth(truth, boots, n_trials):
    _, fit, boot = boots[n_trials]
    assert boot.n_ok == N_BOOT and boot.n_failed == 0
    assert boot.samples.shape == (N_BOOT, len(param_names()))
    for name, fn in QUANTITIES.items():
        lo, hi = boot.interval_of(fn)
        true = np.asarray(fn(truth))
        print(f'{n_trials} trials {name}: truth {true} in [{lo}, {hi}]')
        assert np.all((lo <= true) & (true <= hi)), (name, lo, true, hi)


def test_intervals_are_wider_with_fewer_trials(boots):
    width = {}
    for n_trials, (_, _, boot) in boots.items():
        for name, fn in dict(QUANTITIES, **{
                'X_f(v)': lambda p: p.x_fracture(np.array(SPEEDS) * MM_MIN)}).items():
            lo, hi = boot.interval_of(fn)
            width[n_trials, name] = hi - lo
    for name in QUANTITIES:
        ratio = width[5, name] / width[10, name]
        print(f'{name}: width with 5 trials / with 10 = {np.round(ratio, 2)}')
        assert np.all(ratio > 1.0), (name, ratio)
    assert np.all(width[5, 'X_f(v)'] > width[10, 'X_f(v)'])


def test_report_and_parameter_file_keys(boots):
    _, fit, boot = boots[10]
    text = bootstrap_report(boot)
    assert f'{N_BOOT} resamples refitted' in text and '95% percentile intervals' in text
    assert 'curves at the recorded speeds' in text and '500.0 mm/min' in text
    extra = bootstrap_extra(boot)['bootstrap']
    assert extra['resamples'] == N_BOOT and extra['level'] == 0.95
    for name in param_names():
        key = name.replace('[', '_').replace(']', '')
        assert extra['lower'][key] <= extra['upper'][key]
    lo, hi = boot.interval('fs_coeffs[0]')
    assert (lo, hi) == (extra['lower']['fs_coeffs_0'], extra['upper']['fs_coeffs_0'])


def test_same_seed_same_intervals_and_errors(boots):
    trials, fit, boot = boots[5]
    again = bootstrap_three_phase(trials, fit, n=3, seed=1, max_nfev=5)
    np.testing.assert_array_equal(again.samples, boot.samples[:3])
    with pytest.raises(ValueError, match='at least two insertions'):
        bootstrap_three_phase(trials[:1], fit, n=3)
    with pytest.raises(ValueError, match='differ in number'):
        bootstrap_three_phase(trials[:3], fit, n=3)


def test_cli_bootstrap_writes_intervals_into_the_parameter_file(tmp_path, capsys):
    motion = tmp_path / 'motion.yaml'
    motion.write_text(yaml.safe_dump({
        'rate_hz': 200, 'accel': 0.05, 'approach': 0.001,
        'insertions': [{'speed': f'{v} mm/min', 'depth': '16 mm', 'hold': 0.3, 'pause': 0.2}
                       for v in (100, 250, 500)]}))
    bag = tmp_path / 'sheep3.mcap'
    assert cli(['simulate', '--params', 'sheep_cof_2019', '--motion', str(motion), '--out',
                str(bag), '--noise', '1.0', '--stiffness-cv', '0.03', '--fracture-cv', '0.03',
                '--seed', '11']) == 0
    out = tmp_path / 'PARAMS.yaml'
    report = tmp_path / 'report'
    assert cli(['identify', str(bag), '--out', str(out), '--bootstrap', '4',
                '--bootstrap-nfev', '3', '--report', str(report)]) == 0
    captured = capsys.readouterr()
    assert '[[Bootstrap over trials]] 4 resamples refitted' in captured.out
    assert '\r' not in captured.err                  # no progress line: stderr is not a tty
    model, params, effects, extra = load_params(str(out))
    assert model == 'three_phase'
    boot = extra['bootstrap']
    assert boot['resamples'] == 4 and boot['level'] == 0.95
    assert boot['lower']['fs_coeffs_0'] <= boot['upper']['fs_coeffs_0']
    assert 'Bootstrap over trials' in (report / 'report.txt').read_text()
    # the layered model has no bootstrap: a clear error
    assert cli(['identify', str(bag), '--model', 'layered', '--out', str(out),
                '--bootstrap', '4']) == 1
    assert 'three_phase only' in capsys.readouterr().err
