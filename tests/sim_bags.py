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

"""Small simulated recordings shared by tests: one insertion per bag, sheep preset."""

from tissue_force_ros.cli.main import main as cli

import yaml


def one_insertion_bags(folder, speeds, rate_hz, seed0):
    """
    Write one bag per speed (mm/min) with ``tissue-force simulate``.

    One insertion to 18 mm, 0.2 s hold, 0.5 N noise, seed ``seed0 + k``; return the bag paths.
    """
    bags = []
    for k, v in enumerate(speeds):
        motion = folder / f'motion_{v}.yaml'
        motion.write_text(yaml.safe_dump({
            'rate_hz': rate_hz, 'accel': 0.05, 'approach': 0.001,
            'insertions': [{'speed': f'{v} mm/min', 'depth': '18 mm', 'hold': 0.2,
                            'pause': 0.1}]}))
        bag = folder / f'sheep_{v}.mcap'
        assert cli(['simulate', '--params', 'sheep_cof_2019', '--motion', str(motion),
                    '--out', str(bag), '--noise', '0.5', '--seed', str(seed0 + k)]) == 0
        bags.append(bag)
    return bags
