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

"""The held-out evidence of a fit: each insertion predicted by a fit on the others."""

from . import mapping


def predictions(be, trials, fit, chosen, sigma, loo):
    """
    Return the force ``fit`` predicts for each insertion, N, held out or in-sample.

    Leave-one-insertion-out by the backend ``be`` (None for a fold it does not score) when
    ``loo``; in-sample otherwise. The folds run as tasks with a cluster (:mod:`.mapping`).
    """
    if not loo:
        return [s.force for s in fit.predict(trials)]
    return be.heldout(trials, fit, chosen, sigma, **mapping.fold_kwargs())
