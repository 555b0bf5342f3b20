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

"""Damage found inside one file, before the reader says where (:class:`..errors.BagError`)."""


class Damage(Exception):
    """
    The reason and byte offset of damage found while parsing (internal to the reader).

    The strict read turns it into a :class:`..errors.BagError`; the recovering scan lists it
    and resynchronises.

    :ivar reason: what is wrong, in words
    :ivar offset: byte offset in the file (or None where it is not known)
    :ivar topic: the topics concerned, or None
    """

    def __init__(self, reason, offset, topic=None):
        super().__init__(reason)
        self.reason = reason
        self.offset = offset
        self.topic = topic
