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
The diagnosis backends as classes, and the name -> backend table the engine looks them up in.

The abstract :class:`Backend` cannot be instantiated without its model's steps; each model has
one subclass, registered under the model's name, which is also the name the CLI offers and a
parameter file carries.
"""

import argparse

import pytest

from tissue_force_ros.cli import batch, diagnose
from tissue_force_ros.diagnose import layered, registry, three_phase
from tissue_force_ros.diagnose.backend import Backend
from tissue_force_ros.model.layered import LayeredModel
from tissue_force_ros.model.three_phase import ThreePhaseModel


def test_each_model_has_its_backend_by_name():
    assert registry.backend_names() == ('three_phase', 'layered')
    tp, lay = registry.backend('three_phase'), registry.backend('layered')
    assert isinstance(tp, three_phase.ThreePhaseBackend) and tp is three_phase.THREE_PHASE
    assert isinstance(lay, layered.LayeredBackend) and lay is layered.LAYERED
    # the registry's name is the model's own (a parameter file's ``model``)
    assert (tp.model, tp.name) == (ThreePhaseModel, ThreePhaseModel.name)
    assert (lay.model, lay.name) == (LayeredModel, LayeredModel.name)


def test_an_unknown_model_is_refused_with_the_known_ones():
    with pytest.raises(ValueError, match=r"unknown model 'spring': three_phase or layered"):
        registry.backend('spring')


def test_the_base_class_needs_the_model_steps():
    with pytest.raises(TypeError, match='abstract'):
        Backend()

    class Partial(Backend):

        def baseline(self, trials):
            return None
    with pytest.raises(TypeError, match='heldout'):
        Partial()


def test_the_defaults_are_the_steps_a_model_without_them_takes():
    calls = []

    class Minimal(Backend):
        name = 'minimal'

        def baseline(self, trials):
            return None

        def refine(self, trials, params, held=None, effects=None, **options):
            return None

        def warm_start(self, trials, fit, effects, sigma, extra_per_bag=None, params=None):
            return None

        def settle(self, trials, fit, fit_effects, per_bag, sigma, max_nfev, rounds=3):
            calls.append(('settle', fit_effects, max_nfev))
            return 'settled'

        def heldout(self, trials, fit, chosen, sigma, max_nfev=5):
            return []

        def fit_extra(self, fit, trials):
            return {}

    class Fit:
        params, held = 'p', 'h'

    be, trials = Minimal(), ['t']
    assert be.remap(trials, Fit(), 'contact_offset', {'x0': 1e-3}) == ('p', 'h')
    assert be.starts('shaft_friction', trials, Fit()) == []
    assert be.restage(trials, 'fit', ['a'], [], 1.0, 10) == 'fit'
    assert be.scan(trials, 'fit', [], 'tissue_motion', 1.0, 10) is None
    assert be.refine_entries(trials) == (trials, {})
    assert be.refine_entries(trials)[0] is trials
    assert be.specimen_options(trials) == {}
    # converge is settle, final is converge
    assert be.converge(trials, 'fit', ['a'], [], 1.0, 10) == 'settled'
    assert be.final(trials, 'fit', ['a'], [], 1.0, 30) == 'settled'
    assert calls == [('settle', ['a'], 10), ('settle', ['a'], 30)]


def test_a_backend_is_registered_once_by_its_name(monkeypatch):
    monkeypatch.setattr(registry, 'BACKENDS', dict(registry.BACKENDS))

    class Another(three_phase.ThreePhaseBackend):
        pass
    with pytest.raises(ValueError, match='registered already'):
        registry.register_backend(Another())
    other = registry.register_backend(Another(), replace=True)
    assert registry.backend('three_phase') is other
    with pytest.raises(TypeError, match='Backend instance'):
        registry.register_backend(object())

    class Nameless(three_phase.ThreePhaseBackend):
        name = ''
    with pytest.raises(ValueError, match='no name'):
        registry.register_backend(Nameless())


@pytest.mark.parametrize('module', [diagnose, batch], ids=lambda m: m.__name__)
def test_the_cli_offers_the_registered_models(module):
    # the CLI keeps its own tuple (the registry imports the fits, seconds the --help should not
    # wait for): it must name the same models
    parser = argparse.ArgumentParser()
    module.add_arguments(parser)
    model = next(a for a in parser._actions if a.dest == 'model')
    assert tuple(model.choices) == registry.backend_names()
