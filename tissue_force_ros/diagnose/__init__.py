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
Discrepancy diagnosis (issue 6; SPEC sections 4 and 6): locate, name, model, prove.

``run_diagnosis(paths, model)`` loads the bags and returns the SPEC section 6 JSON document;
:func:`diagnose_trials` does the same on trials already in memory.
"""

from .engine import diagnose_trials, run_diagnosis

__all__ = ['diagnose_trials', 'run_diagnosis']
