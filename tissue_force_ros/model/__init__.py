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
The physics core: pure Python/numpy (numba-compiled kernels), no ROS import, SI units.

- :mod:`.three_phase` deformation, fracture and cutting (paper 000; SPEC section 2)
- :mod:`.layered` layered cohesive-derived insertion profile (paper 001; SPEC section 3)
- :mod:`.effects` the nine candidate effects of SPEC section 4
- :mod:`.presets` published parameter sets, converted by :mod:`.units`
"""

from .base import Simulation, Stepper
from .effects import EFFECT_NAMES, Effects
from .three_phase import ThreePhaseModel, ThreePhaseParams

__all__ = ['EFFECT_NAMES', 'Effects', 'Simulation', 'Stepper', 'ThreePhaseModel',
           'ThreePhaseParams']
