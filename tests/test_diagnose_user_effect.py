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

"""A user-registered effect term joins the diagnosis candidates and is found when present."""

import numpy as np
import pytest

from tissue_force_ros.cases.concealed import Case, write_case
from tissue_force_ros.diagnose import run_diagnosis
from tissue_force_ros.model.effects import (EffectSpec, ParamSpec, register_effect,
                                            unregister_effect)

CABLE = EffectSpec('cable_drag', (ParamSpec('k_c', 200.0, 0.0, 1.0e5, 'N/m',
                                            'drag of the sensor cable per metre of depth'),),
                   ('retract',), False,
                   'A cable pulls back with {k_c:.3g} N per metre of depth while the tool '
                   'retracts.', {'k_c': 0.0})


def _cable(ctx, k_c):
    return np.where((ctx.v < 0) & (ctx.x > 0), -k_c * ctx.x, 0.0)


def _starts(trials, sims, sigma):
    return [{'k_c': 500.0}]


@pytest.fixture
def cable_drag():
    register_effect(CABLE, _cable, starts=_starts,
                    separate='retractions at several depths separate it from shaft friction')
    yield 'cable_drag'
    unregister_effect('cable_drag')


MOTION = {'rate_hz': 200, 'accel': 0.05, 'approach': 0.003, 'repeats': 2, 'insertions': [
    {'speed': f'{v} mm/min', 'depth': '18 mm', 'hold': 1.0, 'pause': 0.5}
    for v in (150, 250, 500)]}


def test_registered_effect_is_named_and_fitted(cable_drag, tmp_path):
    """Cable drag (k_c = 1500 N/m, 27 N at 18 mm) hidden in a recording: named, k_c within 10 %."""
    case = Case('cable', {'cable_drag': {'k_c': 1500.0}}, ('cable_drag',), 'missing_physics',
                motion=MOTION)
    truth = write_case(case, str(tmp_path), seed=5)
    doc = run_diagnosis([truth['bag']], candidates=['sensor_bias_drift', 'cable_drag'],
                        calibration_sets=0, max_effects=2)
    assert doc['verdict'] == 'missing_physics', doc
    first = doc['findings'][0]
    assert first['effect'] == 'cable_drag'
    assert first['parameters']['k_c'] == pytest.approx(1500.0, rel=0.10)
    assert 'retracts' in first['explanation']
    assert first['heldout_nrmsd_after'] < first['heldout_nrmsd_before']


TREND = EffectSpec('offset_trend', (ParamSpec('c0', 0.0, -1.0e3, 1.0e3, 'N', 'offset'),
                                    ParamSpec('c1', 0.0, -1.0e2, 1.0e2, 'N/s', 'trend')),
                   ('free', 'deformation', 'cutting', 'hold', 'retract'), True,
                   'The force reads {c0:.3g} N high, rising by {c1:.3g} N/s.',
                   {'c0': 0.0, 'c1': 0.0})


@pytest.fixture
def offset_trend():
    """Yield a user term that is sensor_bias_drift under another name: the same correction."""
    register_effect(TREND, lambda ctx, c0, c1: c0 + c1 * ctx.t,
                    starts=lambda trials, sims, sigma: [{'c0': 1.0, 'c1': 0.0}])
    yield 'offset_trend'
    unregister_effect('offset_trend')


def test_two_terms_that_explain_one_residual_alike_are_not_named(offset_trend, tmp_path):
    """
    A user term of sensor_bias_drift's form: neither is named, and the note says why.

    A bias drift (2 N + 0.02 N/s) hidden, with a user term of the same form registered beside
    sensor_bias_drift: both pass every gate with the same correction, so the recordings cannot
    tell them apart and neither is named; the note says so and the residual stays unexplained.
    """
    case = Case('drift', {'sensor_bias_drift': {'b0': 2.0, 'b1': 0.02}}, ('sensor_bias_drift',),
                'missing_physics', motion=MOTION)
    truth = write_case(case, str(tmp_path), seed=5)
    doc = run_diagnosis([truth['bag']], candidates=['sensor_bias_drift', 'offset_trend'],
                        calibration_sets=0, max_effects=2)
    assert doc['findings'] == [], doc['findings']
    assert doc['verdict'] == 'unexplained_mismatch'
    notes = [n for n in doc['identifiability'] if n['parameter'] == 'force correction']
    assert len(notes) == 1, doc['identifiability']
    assert {notes[0]['effect'], notes[0]['correlated_with']} == {'sensor_bias_drift',
                                                                 'offset_trend'}
    assert notes[0]['correlation'] > 0.99
    assert 'neither is named' in notes[0]['note']
    # the control: with the library term alone, the drift is named
    doc = run_diagnosis([truth['bag']], candidates=['sensor_bias_drift'], calibration_sets=0,
                        max_effects=1)
    assert [f['effect'] for f in doc['findings']] == ['sensor_bias_drift']
    assert doc['findings'][0]['parameters']['b1'] == pytest.approx(0.02, rel=0.1)
