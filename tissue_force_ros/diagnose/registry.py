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
The name -> backend table of the diagnosis (:data:`BACKENDS`) and its look-up.

The engine asks :func:`backend` for the model's side of the diagnosis by the model's name
(``--model``, a parameter file's ``model``), as ``mcap``'s ``make_reader`` picks the reader
class for a stream: the caller names what it has and gets the object that handles it, without
knowing its class. Each backend module defines its class and instance and knows nothing of
this table, so no module of the diagnosis imports back the one that imports it.
"""

from .backend import Backend
from .layered import LAYERED
from .three_phase import THREE_PHASE

#: model name -> its backend, in the order the CLI offers them
BACKENDS = {b.name: b for b in (THREE_PHASE, LAYERED)}


def backend_names() -> tuple:
    """
    Return the names of the registered backends (the models the diagnosis knows).

    Returns
    -------
    tuple of str
        The names, in the order of :data:`BACKENDS`.

    """
    return tuple(BACKENDS)


def backend(name: str) -> Backend:
    """
    Return the :class:`.backend.Backend` of the model ``name``.

    Parameters
    ----------
    name : str
        The model's name (``--model``, a parameter file's ``model``).

    Returns
    -------
    Backend
        Its backend.

    Raises
    ------
    ValueError
        For a name without a backend (the message lists the known ones).

    """
    try:
        return BACKENDS[name]
    except (KeyError, TypeError):
        raise ValueError(f'unknown model {name!r}: {" or ".join(BACKENDS)}') from None


def register_backend(be: Backend, replace: bool = False) -> Backend:
    """
    Add ``be`` to :data:`BACKENDS` under ``be.name`` and return it.

    Parameters
    ----------
    be : Backend
        An instance of a concrete :class:`.backend.Backend` subclass with its ``name`` set.
    replace : bool
        Allow a backend of that name to be replaced (off by default: a second model of one
        name is an error).

    Returns
    -------
    Backend
        ``be`` itself.

    Raises
    ------
    TypeError
        When ``be`` is not a :class:`.backend.Backend`.
    ValueError
        When it has no name, or the name is taken and ``replace`` is off.

    """
    if not isinstance(be, Backend):
        raise TypeError(f'a backend must be a Backend instance, got {type(be).__name__}')
    if not be.name:
        raise ValueError(f'{type(be).__name__} has no name')
    if be.name in BACKENDS and not replace:
        raise ValueError(f'a backend named {be.name!r} is registered already')
    BACKENDS[be.name] = be
    return be
