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

"""User effect terms (issue 6 item 4): registered, simulated in batch, validated, fitted."""

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from tissue_force_ros.model import EFFECT_NAMES, Effects, ThreePhaseModel
from tissue_force_ros.model import effects as fx
from tissue_force_ros.model.effects import (effect_names, EffectSpec, ParamSpec,
                                            register_effect, SPECS, unregister_effect,
                                            user_effect, user_effects)
from tissue_force_ros.model.layered import layered_preset, LayeredModel
from tissue_force_ros.model.presets import sheep_cof_2019

CABLE = EffectSpec(
    'cable_drag',
    (ParamSpec('k_c', 200.0, 0.0, 1.0e5, 'N/m', 'drag of the cable per metre of depth',
               aliases=('kc',)),),
    ('retract',), False,
    'A cable pulls back with {k_c:.3g} N per metre of depth while the tool retracts.',
    {'k_c': 0.0})

DAMPER = EffectSpec(
    'rig_damper',
    (ParamSpec('c', 10.0, -1.0e4, 1.0e4, 'N*s/m', 'viscous damping of the rig'),),
    ('free', 'deformation', 'cutting', 'retract'), True,
    'The rig damps the motion with {c:.3g} N*s/m.', {'c': 0.0})


def cable_term(ctx, k_c):
    """Cable drag opposing the retraction: ``-k_c x`` while ``v < 0`` and ``x > 0``."""
    return np.where((ctx.v < 0) & (ctx.x > 0), -k_c * ctx.x, 0.0)


def damper_term(ctx, c):
    """Linear in speed: ``c v`` everywhere."""
    return c * ctx.v


@pytest.fixture
def cable():
    user = register_effect(CABLE, cable_term,
                           separate='retractions at several depths separate the cable drag '
                                    'from shaft friction')
    yield user
    unregister_effect('cable_drag')


@pytest.fixture
def damper():
    yield register_effect(DAMPER, damper_term)
    unregister_effect('rig_damper')


def trajectory(n=4000, seed=3):
    """Approach, insert past fracture, retract out again; jittered time steps."""
    rng = np.random.default_rng(seed)
    dt = rng.uniform(0.8e-3, 1.2e-3, n)
    v = np.concatenate([np.full(n // 2, 12e-3), np.full(n - n // 2, -12e-3)])
    x = -2e-3 + np.cumsum(v * dt)
    return np.cumsum(dt), x, v


def test_registered_spec_joins_specs_and_iterates_after_the_nine(cable):
    assert SPECS['cable_drag'] is not None and SPECS['cable_drag'].params[0].name == 'k_c'
    assert EFFECT_NAMES == tuple(s.name for s in fx.EFFECT_SPECS) and len(EFFECT_NAMES) == 9
    assert effect_names() == EFFECT_NAMES + ('cable_drag',)
    assert user_effect('cable_drag') is cable and user_effects() == (cable,)
    assert user_effect('shaft_friction') is None and user_effect('nope') is None
    assert 'cable drag' in cable.separate
    eff = Effects({'cable_drag': {'kc': 900.0}, 'sensor_delay': {}})
    assert list(eff) == ['sensor_delay', 'cable_drag']
    assert eff['cable_drag'] == {'k_c': 900.0}
    assert eff.user_names() == ['cable_drag']
    assert Effects().add('cable_drag')['cable_drag'] == {'k_c': 200.0}
    assert Effects.parse(['cable_drag=k_c=3']).to_dict() == {'cable_drag': {'k_c': 3.0}}
    assert eff.copy().to_dict() == eff.to_dict()
    # the kernel arrays hold the nine only, unchanged by a user effect
    on, ep = eff.arrays()
    on0, ep0 = Effects({'sensor_delay': {}}).arrays()
    np.testing.assert_array_equal(on, on0)
    np.testing.assert_array_equal(ep, ep0)


def test_force_is_base_force_plus_term_exactly_three_phase(cable, damper):
    t, x, v = trajectory()
    base = ThreePhaseModel(sheep_cof_2019(), Effects({'tool_inertia': {'m': 0.3}}))
    both = base.effects.copy().add('cable_drag', k_c=1500.0).add('rig_damper', c=-40.0)
    ref = base.simulate(t, x, v)
    sim = ThreePhaseModel(sheep_cof_2019(), both).simulate(t, x, v)
    term = np.where((v < 0) & (x > 0), -1500.0 * x, 0.0) + -40.0 * v
    np.testing.assert_array_equal(sim.force, ref.force + term)
    np.testing.assert_array_equal(sim.tissue_force, ref.tissue_force)
    np.testing.assert_array_equal(sim.phase, ref.phase)
    assert np.any(term != 0) and np.min(term) < -10.0     # the drag shows while retracting


def test_force_is_base_force_plus_term_exactly_layered(cable):
    t, x, v = trajectory(seed=5)
    p = layered_preset('L1-L2-L')
    ref = LayeredModel(p).simulate(t, x, v)
    model = LayeredModel(p, Effects({'cable_drag': {'k_c': 800.0}}))
    sim = model.simulate(t, x, v)
    term = np.where((v < 0) & (x > 0), -800.0 * x, 0.0)
    np.testing.assert_array_equal(sim.force, ref.force + term)
    sim2, terms = model.simulate_terms(t, x, v)
    np.testing.assert_array_equal(sim2.force, ref.force + term)


def test_term_context_units_and_contents():
    seen = {}

    def spy(ctx, g):
        seen['ctx'] = ctx
        return np.zeros_like(ctx.t)

    spec = EffectSpec('spy', (ParamSpec('g', 1.0, 0.0, 2.0, '1', 'unused gain'),), ('free',),
                      True, 'Spy {g}.', {'g': 0.0})
    register_effect(spec, spy)
    try:
        t, x, v = trajectory(n=600)
        t = t + 5.0                         # recording time, not reset to 0
        v = v * (1.0 + 0.1 * np.sin(t))     # a non-constant speed: a != 0
        m = ThreePhaseModel(sheep_cof_2019(), Effects({'tool_inertia': {'m': 0.5}}))
        ref = m.simulate(t, x, v)
        ThreePhaseModel(sheep_cof_2019(), m.effects.copy().add('spy')).simulate(t, x, v)
        ctx = seen['ctx']
        np.testing.assert_array_equal(ctx.t, t)
        np.testing.assert_array_equal(ctx.x, x)
        np.testing.assert_array_equal(ctx.v, v)
        a = np.concatenate([[0.0], np.diff(v) / np.diff(t)])
        np.testing.assert_allclose(ctx.a, a, rtol=0, atol=1e-12)
        # the same acceleration as tool_inertia's m*a
        np.testing.assert_allclose(ref.force - ref.tissue_force, 0.5 * ctx.a, atol=1e-9)
        np.testing.assert_array_equal(ctx.force, ref.force)
        np.testing.assert_array_equal(ctx.tissue_force, ref.tissue_force)
        np.testing.assert_array_equal(ctx.phase, ref.phase)
        np.testing.assert_array_equal(ctx.events, ref.events)
        with pytest.raises(ValueError):
            ctx.force[0] = 1.0                  # read-only: a term cannot alter the model
    finally:
        unregister_effect('spy')


def test_bounds_are_validated(cable):
    with pytest.raises(ValueError, match=r'cable_drag\.k_c = -5 N/m is outside'):
        ThreePhaseModel(sheep_cof_2019(), Effects({'cable_drag': {'k_c': -5.0}}))
    assert Effects({'cable_drag': {'k_c': 2e5}}).validate() == [
        'cable_drag.k_c = 200000 N/m is outside [0, 100000]']
    with pytest.raises(ValueError, match="no parameter 'k'"):
        Effects({'cable_drag': {'k': 1.0}})
    assert cable.start_values(None, None, 1.0) == [{'k_c': 200.0}]


def test_name_clash_and_malformed_specs_are_refused(cable):
    with pytest.raises(ValueError, match='one of the nine built-in effects'):
        register_effect(replace(CABLE, name='shaft_friction'), cable_term)
    with pytest.raises(ValueError, match='already registered'):
        register_effect(CABLE, cable_term)
    assert register_effect(CABLE, cable_term, replace=True).term is cable_term
    q = CABLE.params[0]
    bad = {
        'default 200 N/m is outside': (replace(q, default=200.0, upper=100.0),),
        'must be finite': (replace(q, upper=float('inf')),),
        'unit is empty': (replace(q, unit=''),),
        'period must be': (replace(q, period=-1.0),),
        'must equal upper - lower': (replace(q, period=2.0 * (q.upper - q.lower)),),
    }
    for msg, params in bad.items():
        with pytest.raises(ValueError, match=msg):
            register_effect(replace(CABLE, name='other', params=params), cable_term)
    cases = {
        'neutral is empty': {'neutral': {}},
        "unknown phase.*'pulling'": {'phases': ('pulling',)},
        'does not format': {'sentence': '{K:.3g} N/m'},
        'must be an identifier': {'name': 'cable.drag'},
        'neutral names': {'neutral': {'kk': 0.0}},
    }
    for msg, change in cases.items():
        with pytest.raises(ValueError, match=msg):
            register_effect(replace(CABLE, **{'name': 'other', **change}), cable_term)
    with pytest.raises(ValueError, match='term must be callable'):
        register_effect(replace(CABLE, name='other'), None)
    assert 'other' not in SPECS and effect_names()[-1] == 'cable_drag'
    with pytest.raises(ValueError, match='built-in'):
        unregister_effect('tool_inertia')


def test_custom_starts_are_checked():
    spec = replace(CABLE, name='cable2')
    register_effect(spec, cable_term, starts=lambda trials, sims, sigma: [{'kc': 3e3}, {}])
    try:
        assert user_effect('cable2').start_values([], [], 0.5) == [{'k_c': 3e3},
                                                                   {'k_c': 200.0}]
    finally:
        unregister_effect('cable2')
    register_effect(spec, cable_term, starts=lambda trials, sims, sigma: [{'k_c': -1.0}])
    try:
        with pytest.raises(ValueError, match='outside'):
            user_effect('cable2').start_values([], [], 0.5)
    finally:
        unregister_effect('cable2')


def test_term_of_the_wrong_shape_is_a_clear_error():
    register_effect(replace(CABLE, name='bad_shape'), lambda ctx, k_c: np.zeros(3))
    try:
        t, x, v = trajectory(n=50)
        with pytest.raises(ValueError, match=r"'bad_shape'.*shape \(3,\), expected \(50,\)"):
            ThreePhaseModel(sheep_cof_2019(), Effects({'bad_shape': {}})).simulate(t, x, v)
    finally:
        unregister_effect('bad_shape')


def test_stepper_refuses_a_user_effect_without_a_stream_window(cable):
    model = ThreePhaseModel(sheep_cof_2019(), Effects({'cable_drag': {'k_c': 10.0}}))
    with pytest.raises(ValueError, match='cable_drag cannot stream.*stream_window'):
        model.stepper()
    with pytest.raises(ValueError, match='cannot stream'):
        LayeredModel(layered_preset('L1-L2-L'), Effects({'cable_drag': {}})).stepper()
    ThreePhaseModel(sheep_cof_2019(), Effects({'tool_inertia': {}})).stepper()  # nine: fine


MEAN5 = EffectSpec(
    'mean5_damper',
    (ParamSpec('c', 100.0, -1.0e4, 1.0e4, 'N*s/m', 'damping of the 5-sample mean speed'),),
    ('deformation', 'cutting'), False, 'Damping of {c:.3g} N*s/m on the mean speed.',
    {'c': 0.0})


def mean5_term(ctx, c):
    """Causal, four samples of memory: ``c`` times the mean of the last five speeds."""
    v = np.asarray(ctx.v)
    cs = np.concatenate([[0.0], np.cumsum(v)])
    i = np.arange(v.size)
    lo = np.maximum(0, i - 4)
    return c * (cs[i + 1] - cs[lo]) / (i + 1 - lo)


def _stream(model, t, x, v):
    st = model.stepper()
    return np.array([st.step(x[i], v[i], 0.0 if i == 0 else t[i] - t[i - 1], t[i])[0]
                     for i in range(t.size)])


@pytest.mark.parametrize('window', [5, 6, 64])
def test_stepper_streams_a_user_effect_with_its_window_as_the_batch(window):
    """The stepper runs the same term on the latest samples: equal to batch to rounding."""
    register_effect(CABLE, cable_term, stream_window=1)
    register_effect(DAMPER, lambda ctx, c: c * ctx.v + 0.01 * c * ctx.a, stream_window=2)
    register_effect(MEAN5, mean5_term, stream_window=window)
    try:
        t, x, v = trajectory(3000)
        on = {'cable_drag': {'k_c': 900.0}, 'rig_damper': {'c': 40.0},
              'mean5_damper': {'c': 300.0}, 'shaft_friction': {}, 'sensor_delay': {},
              'tissue_motion': {'phi': 0.4}}
        for name, model in (('three_phase', ThreePhaseModel(sheep_cof_2019(), Effects(on))),
                            ('layered', LayeredModel(layered_preset('L1-L2-L'), Effects(on)))):
            batch = model.simulate(t, x, v).force
            np.testing.assert_allclose(_stream(model, t, x, v), batch, rtol=0, atol=1e-9,
                                       err_msg=name)
            base = type(model)(model.params, Effects({k: on[k] for k in (
                'shaft_friction', 'sensor_delay', 'tissue_motion')})).simulate(t, x, v).force
            assert np.max(np.abs(batch - base)) > 1.0, name       # the terms act
        # a checkpoint carries the window: restored, the stream goes on as before
        model = ThreePhaseModel(sheep_cof_2019(), Effects(on))
        st = model.stepper()
        for i in range(1500):
            st.step(x[i], v[i], 0.0 if i == 0 else t[i] - t[i - 1], t[i])
        snap = st.snapshot()
        a = [st.step(x[i], v[i], t[i] - t[i - 1], t[i])[0] for i in range(1500, 1600)]
        st.restore(snap)
        b = [st.step(x[i], v[i], t[i] - t[i - 1], t[i])[0] for i in range(1500, 1600)]
        assert a == b
    finally:
        for name in ('cable_drag', 'rig_damper', 'mean5_damper'):
            unregister_effect(name)


def test_a_window_shorter_than_the_term_memory_departs_from_batch():
    """The contract: a term with four samples of memory needs ``stream_window >= 5``."""
    register_effect(MEAN5, mean5_term, stream_window=3)
    try:
        t, x, v = trajectory(3000)
        model = ThreePhaseModel(sheep_cof_2019(), Effects({'mean5_damper': {'c': 300.0}}))
        err = np.abs(_stream(model, t, x, v) - model.simulate(t, x, v).force)
        assert err.max() > 1e-3
    finally:
        unregister_effect('mean5_damper')


@pytest.mark.parametrize('window', [-1, 1.5, True, 10 ** 6, '2'])
def test_a_bad_stream_window_is_refused(window):
    with pytest.raises(ValueError, match='stream_window'):
        register_effect(CABLE, cable_term, stream_window=window)
    assert 'cable_drag' not in SPECS


def test_unregistered_effect_is_unknown_again():
    register_effect(CABLE, cable_term)
    model = ThreePhaseModel(sheep_cof_2019(), Effects({'cable_drag': {'k_c': 10.0}}))
    assert unregister_effect('cable_drag') and not unregister_effect('cable_drag')
    assert 'cable_drag' not in SPECS and effect_names() == EFFECT_NAMES
    with pytest.raises(ValueError, match="unknown effect 'cable_drag'"):
        Effects({'cable_drag': {}})
    t, x, v = trajectory(n=50)
    with pytest.raises(ValueError, match='no longer registered'):
        model.simulate(t, x, v)
    assert model.effects.validate() == ["effect 'cable_drag' is not registered any more"]


def test_refine_recovers_the_user_parameter(cable):
    """Joint fit (model coefficients, specimen scales and k_c) through the unchanged refine."""
    from tissue_force_ros.identify.three_phase_fit import refine
    from tissue_force_ros.recording import synthesize
    truth = sheep_cof_2019()
    motion = {'rate_hz': 250, 'accel': 0.05, 'approach': 0.002, 'insertions': [
        {'speed': f'{v} mm/min', 'depth': '20 mm', 'hold': 0.5, 'pause': 0.3}
        for v in (100, 250, 500)]}
    rec = synthesize(ThreePhaseModel(truth, Effects({'cable_drag': {'k_c': 1500.0}})), motion,
                     noise_n=0.5, seed=5)
    trials = []
    for k in range(int(rec.insertion.max()) + 1):
        m = rec.insertion == k
        trials.append(SimpleNamespace(bag='sim', index=k, t=rec.t[m], x=rec.depth[m],
                                      v=rec.speed[m], f=rec.axial_force[m]))
    assert rec.truth['effects'] == {'cable_drag': {'k_c': 1500.0}}
    res = refine(trials, truth, effects=Effects({'cable_drag': {}}),   # start: k_c = 200
                 fit_effects=['cable_drag'])
    assert res.success
    assert res.effects['cable_drag']['k_c'] == pytest.approx(1500.0, rel=0.05)
    assert 'cable_drag.k_c' in res.stderr
    assert res.noise_n == pytest.approx(0.5, rel=0.15)


MODULE = """
import numpy as np
from tissue_force_ros.model.effects import EffectSpec, ParamSpec, register_effect

register_effect(EffectSpec(
    'NAME', (ParamSpec('b', 0.5, -10.0, 10.0, 'N', 'constant offset'),), ('free',), True,
    'The sensor reads {b:.3g} N off.', {'b': 0.0}), lambda ctx, b: np.full(ctx.t.shape, b))
"""


def test_effects_module_registers_at_import(tmp_path, monkeypatch):
    from tissue_force_ros.model.effects import load_effects_module
    path = tmp_path / 'my_rig_effects.py'
    path.write_text(MODULE.replace('NAME', 'file_offset'))
    (tmp_path / 'my_dotted_effects.py').write_text(MODULE.replace('NAME', 'dotted_offset'))
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        assert load_effects_module(str(path)) == ('file_offset',)
        assert load_effects_module(str(path)) == ()            # imported once
        assert load_effects_module('my_dotted_effects') == ('dotted_offset',)
        assert effect_names()[-2:] == ('file_offset', 'dotted_offset')
        t, x, v = trajectory(n=50)
        m = ThreePhaseModel(sheep_cof_2019())
        sim = ThreePhaseModel(sheep_cof_2019(), Effects({'file_offset': {'b': 2.0}})).simulate(
            t, x, v)
        np.testing.assert_array_equal(sim.force, m.simulate(t, x, v).force + 2.0)
        with pytest.raises(ValueError, match='not found on the Python path'):
            load_effects_module('no_such_effects_module_xyz')
        with pytest.raises(ValueError, match='no such file'):
            load_effects_module(str(tmp_path / 'missing.py'))
    finally:
        import sys
        unregister_effect('file_offset')
        unregister_effect('dotted_offset')
        sys.modules.pop('my_dotted_effects', None)
        sys.modules.pop('tissue_force_user_effects_my_rig_effects', None)
