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
Archives of recordings on Dask distributed (``tissue-force batch``, docs/batch.md).

- :mod:`.archive`: find the bags under the given paths and group them (bag, folder, specimen).
- :mod:`.tasks`: one step of one group (``identify`` or ``diagnose``, the command itself) as a
  Dask task, its result file and what ``--resume`` counts as complete.
- :mod:`.runner`: the Dask client (embedded ``LocalCluster`` or a running scheduler),
  submission, retries and collection.
- :mod:`.results`, :mod:`.summary`: what is kept of each step and the archive summary.

Dask is imported only inside :mod:`.runner`'s functions.
"""
