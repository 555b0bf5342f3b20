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

"""The one conversion of paper units to SI."""

import pytest

from tissue_force_ros.model.units import poly_to_si, si_factor, to_si


@pytest.mark.parametrize('unit, factor', [
    ('mm', 1e-3), ('mm/min', 1e-3 / 60), ('kPa', 1e3), ('MPa/mm', 1e9), ('kJ/m^2', 1e3),
    ('N/mm', 1e3), ('N/mm^3', 1e9), ('N*s/m', 1.0), ('N.mm', 1e-3), ('us', 1e-6), ('', 1.0),
    ('MPa', 1e6), ('kJ/m²', 1e3), ('µs', 1e-6),
])
def test_factors(unit, factor):
    assert si_factor(unit) == pytest.approx(factor, rel=1e-14)


def test_unknown_unit_is_an_error():
    with pytest.raises(ValueError, match='furlong'):
        to_si(1.0, 'furlong/s')


def test_kpa_and_cohesive_units_of_paper_001():
    # Table 2, L1-L2-L: K = 11.1 MPa/mm, sigma = 2.3 MPa, G_c = 2.71 kJ/m^2, delta0 = 0.21 mm
    assert to_si(11.1, 'MPa/mm') == pytest.approx(1.11e10)
    assert to_si(2.71, 'kJ/m^2') == pytest.approx(2710.0)
    # G_c = 1/2 sigma delta' holds in SI as in paper units: 1 MPa*mm = 1 kJ/m^2
    assert to_si(1.0, 'MPa') * to_si(1.0, 'mm') == pytest.approx(to_si(1.0, 'kJ/m^2'))


def test_polynomial_in_paper_units_evaluates_the_same_in_si():
    # eq. 27 of paper 000: X_f(v) = 0.0001 v^2 - 0.0575 v + 19.21 (mm, v in mm/min)
    c = poly_to_si([19.21, -0.0575, 0.0001], 'mm', 'mm/min')
    v_mm_min = 137.0
    v = v_mm_min / 60000.0
    x_paper = 0.0001 * v_mm_min ** 2 - 0.0575 * v_mm_min + 19.21
    assert c[0] + c[1] * v + c[2] * v * v == pytest.approx(x_paper * 1e-3, rel=1e-13)
    # f_s(x) starts at x^1
    a = poly_to_si([8.766, 2.087, 0.008], 'N', 'mm', first_power=1)
    x_mm = 7.5
    f_paper = 0.008 * x_mm ** 3 + 2.087 * x_mm ** 2 + 8.766 * x_mm
    x = x_mm * 1e-3
    assert a[0] * x + a[1] * x ** 2 + a[2] * x ** 3 == pytest.approx(f_paper, rel=1e-13)
