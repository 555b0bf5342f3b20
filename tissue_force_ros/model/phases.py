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
Phase and event codes shared by the models, the nodes and the reports.

The numbers equal the constants of ``tissue_force_msgs/msg/Phase`` and ``Event``.
Events of one step are returned as a bit mask: bit ``k`` set means event ``k`` happened.
"""

FREE = 0            # x <= 0, site intact: F = 0
DEFORMATION = 1     # in contact, no fracture yet (three-phase) / loading a layer (layered)
CUTTING = 2         # after fracture, tip at the crack front
BEHIND_FRONT = 3    # after fracture, tip behind the front: elastic unloading (+ friction)
EXITED = 4          # x <= 0 after fracture: F = 0, the site stays fractured until reset
PUNCTURING = 5      # layered model: the tip loads a fascia interface (cohesive zone)
STALE = 6           # node only: input stale, output ramping to zero

PHASE_NAMES = {
    FREE: 'free', DEFORMATION: 'deformation', CUTTING: 'cutting',
    BEHIND_FRONT: 'behind_front', EXITED: 'exited', PUNCTURING: 'puncturing', STALE: 'stale',
}

EV_FRACTURE = 0
EV_PUNCTURE = 1
EV_EXIT = 2
EV_RESET = 3
EV_FAULT = 4
EV_STALE = 5
EV_RECOVERED = 6
EV_CONTACT = 7

EVENT_NAMES = {
    EV_FRACTURE: 'fracture', EV_PUNCTURE: 'puncture', EV_EXIT: 'exit', EV_RESET: 'reset',
    EV_FAULT: 'fault', EV_STALE: 'stale', EV_RECOVERED: 'recovered', EV_CONTACT: 'contact',
}


def event_list(mask: int) -> list[str]:
    """
    Return the names of the events set in bit mask ``mask``.

    Parameters
    ----------
    mask : int
        Event bit mask (bits ``EV_*``).

    Returns
    -------
    list of str
        The names of :data:`EVENT_NAMES` whose bit is set.

    """
    mask = int(mask)
    return [name for code, name in EVENT_NAMES.items() if mask >> code & 1]
