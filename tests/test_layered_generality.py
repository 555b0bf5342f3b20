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
Layered identification on specimens away from paper 001's round numbers.

Recordings of the package's own :class:`LayeredModel` with drawn values the published cases
do not have (fascias of 0.75 and 1.12 mm, a noise at which the steps where the next layer
restarts are below 10 noise SDs), fitted with the default options.
"""

import math

import numpy as np
import pytest
from tissue_force_ros.identify.layered_fit import fit_layered
from tissue_force_ros.model.layered import layered_preset, LayeredModel, LayeredParams
from tissue_force_ros.recording import synthesize

NOISE = 0.25       # N: 10 noise SDs (2.5 N) exceed every restart step of L1-L2-R (1.0-1.9 N)
RATE = 100.0       # Hz: 5 um of depth per sample at 0.5 mm/s


def specimen(fascia, mu=None, case='L1-L2-R', bottom=50e-3):
    """Return ``case`` with the fascias ``fascia`` (m) and the layers moved to match."""
    d = layered_preset(case).to_dict()
    tops = [0.0] + [z + h for z, h in zip(d['interface_depths'], fascia)]
    d.update(interface_thickness=list(fascia), layer_tops=tops,
             layer_thicknesses=[z - a for z, a in zip(d['interface_depths'], tops[:-1])]
             + [bottom - tops[-1]])
    if mu is not None:
        d['layer_mu'] = list(mu)
    return LayeredParams(**d)


def record(truth, n=2, seed=5, noise=NOISE):
    """Return the trials of ``n`` insertions at 0.5 mm/s to 40 mm and back, noise ``noise``."""
    motion = {'rate_hz': RATE, 'accel': 0.05, 'approach': 0.002, 'insertions': [
        {'speed': '0.5 mm/s', 'depth': '40 mm', 'retract_speed': '1 mm/s', 'pause': 0.5}] * n}
    rec = synthesize(LayeredModel(truth), motion, noise_n=noise, stiffness_cv=0.02,
                     fracture_cv=0.02, seed=seed)
    return rec.trials()


def test_a_thin_fascia_is_estimated_where_its_step_is_below_ten_noise_sds():
    # Moving the restart step S by d changes the force by S on d/dx samples: at S = 1-1.9 N
    # against 0.25 N of noise, 0.1 mm (20 samples per insertion) is a chi^2 of 300-1100,
    # far above the BIC price ln(n) ~ 7 of the ~1600 samples an interface's window holds.
    truth = specimen([0.75e-3, 1.12e-3, 0.75e-3])
    assert all(truth.stiffness_force(j, truth.layer_thicknesses[j]) < 10 * NOISE
               for j in range(3))
    fit = fit_layered(record(truth))
    for j, h in enumerate(truth.interface_thickness):
        key = f'interface_thickness[{j}]'
        assert key in fit.free and key not in fit.held
        se = fit.stderr[key]
        assert se < 0.01e-3       # a few micrometres: the sample spacing / sqrt(12) and more
        # within two of its reported standard errors (the 95 % interval)
        assert fit.params.interface_thickness[j] == pytest.approx(h, abs=2.0 * se)
    # the crack area follows the fascia: the puncture peaks A_c sigma_mn of the truth
    peak = np.pi * truth.tool_minor_diameter * np.asarray(truth.interface_thickness) * \
        np.asarray(truth.interface_sigma_mn)
    got = np.pi * fit.params.tool_minor_diameter * \
        np.asarray(fit.params.interface_thickness) * np.asarray(fit.params.interface_sigma_mn)
    assert got == pytest.approx(peak, rel=0.05)


def test_a_fascia_below_a_layer_without_stiffness_is_held_and_the_report_says_why():
    # a 0.1 kPa iliocostalis leaves a restart step of 4 mN, 0.016 noise SDs: nothing places
    # the bottom of the fascia below it
    truth = specimen([0.75e-3, 1.12e-3, 0.75e-3], mu=[9.3e3, 100.0, 26.5e3, 7.6e3])
    fit = fit_layered(record(truth))
    assert 'interface_thickness[1]' in fit.held
    assert 'interface_thickness[1]' not in fit.free
    assert fit.params.interface_thickness[1] == pytest.approx(1e-3)
    assert 'restarts' in fit.held['interface_thickness[1]']
    for j in (0, 2):
        assert f'interface_thickness[{j}]' in fit.free


# --- an entry point without a setup record -------------------------------------------------
ENTRY_RATE = 100.0    # Hz
ENTRY_SPEED = 1e-3    # m/s: 10 um of depth per sample
ENTRY_NOISE = 0.22    # N: the onset threshold, 6 noise SDs = 1.3 N, is 3x L2-L3-R's f_cut


@pytest.fixture(scope='module')
def no_setup_bag(tmp_path_factory):
    """Return a bag of L2-L3-R, two insertions at 1 mm/s to 40 mm, without a setup record."""
    import yaml
    from tissue_force_ros.cli.main import main
    folder = tmp_path_factory.mktemp('layered_entry')
    motion = folder / 'motion.yaml'
    motion.write_text(yaml.safe_dump({
        'rate_hz': ENTRY_RATE, 'accel': 0.05, 'approach': 0.003,
        'insertions': [{'speed': '1 mm/s', 'depth': '40 mm', 'retract_speed': '2 mm/s',
                        'pause': 0.5}] * 2}))
    bag = folder / 'no_setup.mcap'
    assert main(['simulate', '--params', 'L2-L3-R', '--motion', str(motion), '--out',
                 str(bag), '--noise', str(ENTRY_NOISE), '--seed', '11', '--no-setup']) == 0
    return str(bag)


def test_an_estimated_entry_point_moves_to_the_layered_contact_step(no_setup_bag, tmp_path):
    import yaml
    from tissue_force_ros.bag.trials import load_trials
    from tissue_force_ros.cli.main import main
    from tissue_force_ros.identify.layered_entry import refine_layered_entries
    truth = layered_preset('L2-L3-R')
    trials = load_trials([no_setup_bag])
    axis = np.asarray(trials[0].setup['axis'], float)
    past = float(np.asarray(trials[0].setup['entry_point'], float) @ axis)   # true entry: 0
    # the force onset lies where the first layer's indentation has made up 6 noise SDs less
    # the 0.42 N contact step: millimetres past the surface
    assert past > 1e-3
    moved, shifts = refine_layered_entries(trials)
    got = float(np.asarray(moved[0].setup['entry_point'], float) @ axis)
    # How well a step S in noise sigma is placed (no pose noise here): moving it k samples
    # off changes the log-likelihood by a random walk of drift -S^2/(2 sigma^2) and variance
    # S^2/sigma^2 per sample, which ends above 0 with probability Phi(-(S / 2 sigma) sqrt(k)).
    # Below 0.1 % (3.1 SDs): k >= (6.2 sigma / S)^2, 11 samples for S = 0.42 N, i.e. 0.11 mm
    # (the loader's estimate was 9 mm off).
    f_cut = truth.cutting_G_c * truth.tool_minor_diameter
    tol = (6.2 * ENTRY_NOISE / f_cut) ** 2 * ENTRY_SPEED / ENTRY_RATE
    assert 0.05e-3 < tol < 0.15e-3
    assert abs(got) <= tol, got
    assert shifts[no_setup_bag] == pytest.approx(past, abs=tol)
    assert any('contact step' in w for w in moved[0].setup['warnings'])
    # identify stands on the moved surface: every interface where the truth has it
    out = tmp_path / 'fit.yaml'
    assert main(['identify', no_setup_bag, '--model', 'layered', '--out', str(out)]) == 0
    rp = next(iter(yaml.safe_load(out.read_text()).values()))['ros__parameters']
    assert rp['layered']['interface_depths'] == pytest.approx(truth.interface_depths,
                                                              abs=0.05e-3)
    assert rp['fit']['entry_refined_m'][0] == pytest.approx(past, abs=tol)


def test_a_known_entry_point_is_left_as_recorded():
    from tissue_force_ros.identify.layered_entry import refine_layered_entries
    trials = record(layered_preset('L2-L3-R'), n=1)
    moved, shifts = refine_layered_entries(trials)
    assert shifts == {} and moved[0] is trials[0]


# --- the cohesive stiffness K off the preset's ---------------------------------------------
K_NOISE = 0.1    # N


def with_k(truth, factors):
    """Return ``truth`` with each interface's K times ``factors`` (delta0 = sigma_mn/K)."""
    d = truth.to_dict()
    d['interface_K'] = [k * f for k, f in zip(d['interface_K'], factors)]
    d['interface_delta0'] = [s / k for s, k in zip(d['interface_sigma_mn'], d['interface_K'])]
    return LayeredParams(**d)


@pytest.fixture(scope='module')
def k_off():
    """
    Return ``(truth, fit, g_r)``: L1-L2-R with K 10 % below and above the preset's.

    ``g_r`` is the geometric mean of the drawn fracture scales (which multiply K as they do
    sigma_mn and G_c): what the fit's K, the specimens' mean, is to be compared with.
    """
    truth = with_k(layered_preset('L1-L2-R'), [0.9, 1.1, 0.9])
    motion = {'rate_hz': RATE, 'accel': 0.05, 'approach': 0.002, 'insertions': [
        {'speed': '0.5 mm/s', 'depth': '40 mm', 'retract_speed': '1 mm/s', 'pause': 0.5}] * 3}
    rec = synthesize(LayeredModel(truth), motion, noise_n=K_NOISE, stiffness_cv=0.02,
                     fracture_cv=0.02, seed=5)
    g_r = float(np.exp(np.mean(np.log(np.atleast_1d(rec.truth['fracture_scale'])))))
    return truth, fit_layered(rec.trials(), prior='L1-L2-R'), g_r


def test_a_cohesive_stiffness_off_the_prior_is_estimated_within_its_standard_error(k_off):
    # A K 10 % off steepens or softens the rise over delta0 = sigma_mn/K (0.13-0.16 mm,
    # 26-32 samples per insertion) by 2-3 N/mm of K A_c: far above the BIC price ln(n) ~ 8
    # of the samples each interface's window touches, so every K is freed, with its SE.
    truth, fit, g_r = k_off
    prior = layered_preset('L1-L2-R')
    for j in range(truth.n_interfaces):
        key = f'interface_K[{j}]'
        assert key in fit.free and key not in fit.held
        ev = fit.k_evidence[j]
        assert ev.informed and ev.dchi2 > math.log(ev.touched)
        assert ev.prior == pytest.approx(prior.interface_K[j])
        se = fit.stderr[key]
        assert 0 < se < 0.05 * truth.interface_K[j]
        # the specimens' mean within two of its reported standard errors (the 95 % interval)
        assert fit.params.interface_K[j] == pytest.approx(g_r * truth.interface_K[j],
                                                          abs=2.0 * se)


def test_a_cohesive_stiffness_at_the_prior_is_held_with_the_figures():
    # the preset's own K: freeing it takes off a chi^2 of 1 on average, below ln(n)
    fit = fit_layered(record(layered_preset('L1-L2-R'), n=2, noise=K_NOISE), prior='L1-L2-R')
    held = [j for j in range(3) if f'interface_K[{j}]' in fit.held]
    assert held, fit.free
    for j in held:
        why = fit.held[f'interface_K[{j}]']
        assert 'BIC price' in why and 'MPa/mm' in why
        assert fit.params.interface_K[j] == layered_preset('L1-L2-R').interface_K[j]


def test_fit_k_false_still_holds_every_cohesive_stiffness(k_off):
    truth = k_off[0]
    fit = fit_layered(record(truth, n=2, noise=K_NOISE), prior='L1-L2-R', fit_k=False)
    assert all(f'interface_K[{j}]' in fit.held for j in range(3))
    assert 'on request' in fit.held['interface_K[0]']
