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

"""``tissue-force check-params``: facts in words, unphysical sets rejected with rule and value."""

import pytest

from tissue_force_ros.cli.main import main
from tissue_force_ros.model.paramfile import load_params, write_params
from tissue_force_ros.model.presets import sheep_cof_2019

import yaml


def test_preset_prints_the_inconsistency_facts(capsys):
    assert main(['check-params', 'sheep_cof_2019']) == 0
    out = capsys.readouterr().out
    assert '+37 %' in out and '-22 %' in out
    assert 'not self-consistent' in out
    assert 'minimum 10.94 mm at v = 287.5 mm/min' in out
    assert 'within 1.18 standard deviations' in out


def _write(tmp_path, **changes):
    p = sheep_cof_2019()
    d = {**p.to_dict(), **changes}
    path = tmp_path / 'p.yaml'
    write_params(path, 'three_phase', type(p)(**d))
    return str(path)


@pytest.mark.parametrize('change, rule', [
    ({'K1': -5.0}, 'negative stiffness: K1 = -5 N/m'),
    ({'tau_s': 0.0}, 'tau_s = 0 s must be > 0'),
    ({'fs_coeffs': [-1.0, 2.0e6, 8.0e6]}, 'negative stiffness: a1 = -1 N/m'),
    ({'xf_coeffs': [0.001, -1.0, 0.0]}, 'X_f(v) <= 0 inside the speed range'),
])
def test_unphysical_sets_are_rejected_with_rule_and_value(tmp_path, capsys, change, rule):
    path = _write(tmp_path, **change)
    assert main(['check-params', path]) == 1
    out = capsys.readouterr().out
    assert 'REJECTED' in out and rule in out


def test_speed_range_option_changes_the_verdict(tmp_path, capsys):
    # X_f = 5 mm - 1 s * v reaches 0 at 5 mm/s = 300 mm/min
    path = _write(tmp_path, xf_coeffs=[0.005, -1.0, 0.0])
    assert main(['check-params', path, '--speed-range', '10', '200']) == 0
    assert main(['check-params', path, '--speed-range', '10', '400']) == 1


def test_parameter_file_round_trip_is_a_ros2_file(tmp_path):
    p = sheep_cof_2019()
    path = tmp_path / 'p.yaml'
    write_params(path, 'three_phase', p, {'shaft_friction': {'c_f': 1200.0}},
                 extra={'fit': {'nrmsd': 0.05}})
    doc = yaml.safe_load(path.read_text())
    body = doc['force_node']['ros__parameters']
    assert body['model'] == 'three_phase'
    assert all(isinstance(c, float) for c in body['three_phase']['fs_coeffs'])
    name, q, eff, extra = load_params(str(path))
    assert name == 'three_phase' and q == p
    assert eff['shaft_friction']['c_f'] == 1200.0 and extra['fit']['nrmsd'] == 0.05


def test_missing_file_names_the_presets(capsys):
    assert main(['check-params', 'no_such.yaml']) == 1
    assert 'sheep_cof_2019' in capsys.readouterr().err
