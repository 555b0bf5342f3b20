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
Diagnosis of real needle insertions (issue 6 item 8), on three of the 15 recordings.

The CSVs (WillEStokes; skin phantom with an incision over a fluid-filled 3 mm artery tube;
25 mm stroke, 5 s hold, retraction) are read by path from ``/work/shared/realdata`` (or
``../shared/realdata``), imported into a temporary folder and never copied; the tests skip,
saying so, when the folder is absent. Trial 1 at each of 1, 2, 3 mm/s is diagnosed without
leave-one-out and calibration (for time: about 15 s), with three candidates and up to two effects:
``shaft_friction`` and ``slow_relaxation`` (what the recordings show) and ``sensor_bias_drift``
(what they exclude). The full run and its discussion: ``bench/diagnose_realdata.py``,
``docs/realdata.md``.

What is asserted, established on the data (docs/realdata.md):

* the diagnosis JSON validates against the shared schema;
* the base three-phase model fits these three to an NRMSD of 10.8 % (measured at commits
  3ae2102 and d2683e2), asserted below 12 %;
* it cannot be "no significant mismatch": the measured force relaxes by 30-41 % during every
  hold (single exponential, time constant 1.4-2.1 s), which the base model cannot do after
  the fracture (a stopped tool holds the front force), and the needle is pulled (-1.6 to
  -2.4 N) while retracting, where the base model's force is never negative;
* with up to two effects, the holds' relaxation is named: ``slow_relaxation`` is a finding
  (measured on three insertions: K2 178 N/m, tau2 2.8 s, confidence 0.46 by region gain
  without calibration sets; the full diagnosis of all 15 gives K2 206 N/m, tau2 5.4 s,
  docs/realdata.md), with a time constant of the order of the holds' (0.5-10 s); the pull
  while retracting is named first as ``shaft_friction``, which must pull (c_f > 0);
* the sensor offset is the same before contact and after the needle leaves (within 30 mN), so
  no finding may claim an offset drift of more than 50 mN over a recording.
"""

import glob
import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest

from tissue_force_ros.cli.main import main

REPO = Path(__file__).resolve().parents[1]
REAL = next((p for p in (Path('/work/shared/realdata'), REPO.parent / 'shared' / 'realdata')
             if p.is_dir()), None)
NEEDLE = REAL / 'needle-insertion-phantom-stokes' if REAL else None
SCHEMA = next((p / 'schemas' / 'diagnosis-1.schema.json'
               for p in (Path('/work/shared'), REPO.parent / 'shared')
               if (p / 'schemas' / 'diagnosis-1.schema.json').is_file()), None)
pytestmark = pytest.mark.skipif(
    NEEDLE is None or not NEEDLE.is_dir(),
    reason='real recordings not found at /work/shared/realdata or ../shared/realdata '
           '(they are read by path, never copied)')

BASELINE_NRMSD = 0.12       # measured 10.8 % on these three insertions
CANDIDATES = ['shaft_friction', 'slow_relaxation', 'sensor_bias_drift', 'contact_offset']


@pytest.fixture(scope='module')
def diagnosed(tmp_path_factory):
    from tissue_force_ros.diagnose import run_diagnosis
    from tissue_force_ros.diagnose.summary import summary_text
    csvs = [sorted(glob.glob(str(NEEDLE / f'*_{v}_0_5_1_*.csv')))[0] for v in (1, 2, 3)]
    out = tmp_path_factory.mktemp('needle3')
    assert main(['import-csv', *csvs, '--out', str(out), '--preset', 'stokes-needle']) == 0
    bags = [str(out / (Path(c).stem + '.mcap')) for c in csvs]
    fits = {}
    doc = run_diagnosis(bags, candidates=CANDIDATES, max_effects=3, loo=False,
                        calibration_sets=0, fits=fits)
    print(summary_text(doc))
    return doc, fits


def _segment(tr, label):
    (a, b), = [(a, b) for lab, a, b in tr.segments if lab == label]
    return slice(a, b)


def test_json_is_schema_valid(diagnosed):
    doc, _ = diagnosed
    if SCHEMA is None:
        pytest.skip('the shared schema diagnosis-1.schema.json is absent')
    jsonschema.validate(json.loads(json.dumps(doc)), json.loads(SCHEMA.read_text()))
    assert doc['n_trials'] == 3


def test_baseline_fit_and_the_mismatch_it_leaves(diagnosed):
    doc, fits = diagnosed
    assert 0.0 < doc['baseline']['nrmsd'] < BASELINE_NRMSD
    assert doc['verdict'] != 'no_significant_mismatch'
    trials = fits['trials']
    base = fits['baseline'].predict(trials)
    for tr, sim in zip(trials, base):
        hold, ret = _segment(tr, 'hold'), _segment(tr, 'retract')
        f = tr.f[hold]
        assert 0.25 < 1.0 - f[-20:].mean() / f[:5].mean() < 0.45       # the hold relaxes
        assert np.ptp(sim.force[hold][5:]) < 0.05 * np.ptp(f)          # the model's does not
        assert tr.f[ret].min() < -1.5                                  # the needle is pulled
        assert sim.force[ret].min() > -1e-9                            # base model: never
    regions = {r['region']: r for r in doc['located']}
    assert regions['retract']['significant'] and regions['retract']['bias_z'] < -10
    assert regions['hold']['significant']


def test_findings_are_physical(diagnosed):
    doc, fits = diagnosed
    trials = fits['trials']
    drift_limit = 0.05   # N over a recording: the offset before contact and after exit agree
    for tr in trials:
        # the needle in air: the first and last 2 mm of the stroke (contact at 3.4-4.4 mm)
        k, hold = np.arange(tr.t.size), _segment(tr, 'hold')
        before = tr.f[(tr.x < 2e-3) & (k < hold.start)]
        after = tr.f[(tr.x < 2e-3) & (k >= hold.stop)]
        assert before.size > 50 and after.size > 50
        assert abs(after.mean() - before.mean()) < 0.03
    assert 'slow_relaxation' in [f['effect'] for f in doc['findings']]
    for f in doc['findings']:
        p = f['parameters']
        if f['effect'] == 'shaft_friction':
            assert p['c_f'] > 0.0
        if f['effect'] == 'slow_relaxation':
            assert p['K2'] > 0.0 and 0.5 < p['tau2'] < 10.0
        if f['effect'] == 'sensor_bias_drift':
            assert abs(p['b1']) * max(tr.t[-1] for tr in trials) < drift_limit
