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
Bag layer: MCAP (ROS 2 profile) writing and fast reading, setup and insertion segmentation.

Pure Python and numpy; no rclpy. The public API::

    BagWriter(path, compression='zstd')          # write_pose / write_twist / write_wrench /
                                                 # write_setup / write_serialized / close
    read_bag(path, topics=None, recover=False)   # -> BagData (topics, metadata, arrays)
    load_trials(paths, setup=None, topics=None)  # -> list[Trial] (the fitters' data contract)
    BagError                                     # the one documented exception (a ValueError)
"""

from .errors import BagError
from .reader import BagData, read_bag, TopicData, TopicInfo
from .trials import load_trials, Trial
from .writer import BagWriter, SETUP_RECORD

__all__ = ['BagData', 'BagError', 'BagWriter', 'load_trials', 'read_bag', 'SETUP_RECORD',
           'TopicData', 'TopicInfo', 'Trial']
