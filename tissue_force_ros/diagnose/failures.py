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
The failures a diagnosis records and goes on from (the JSON's ``failures``).

A candidate's fit, a calibration set or a held-out fold that fails numerically is noted with
:func:`record_failure` and left out; only a failed baseline ends the diagnosis. The notes of
one diagnosis are collected by :func:`collected` (a context variable: concurrent diagnoses in
threads or tasks keep their own lists).
"""

from __future__ import annotations

import contextlib
import contextvars
from typing import Callable, Iterator, Optional

import numpy as np

from .backend import say

#: what a candidate, a calibration set or a held-out fold may raise when its fit fails
#: numerically; the diagnosis records it and goes on (only a failed baseline ends it)
NUMERICAL = (ValueError, ArithmeticError, np.linalg.LinAlgError)
_FAILURES = contextvars.ContextVar('diagnosis_failures', default=None)


def record_failure(step: str, effect: str, exc: BaseException,
                   progress: Optional[Callable[[str], None]] = None) -> None:
    """
    Note that ``step`` of ``effect`` failed with ``exc`` (the JSON's ``failures``).

    Parameters
    ----------
    step : str
        What failed (a candidate's fit, a calibration set, a held-out fold).
    effect : str
        The effect (candidate) whose step it was.
    exc : BaseException
        What it raised; its type and message are the entry's ``reason``.
    progress : callable, optional
        Told that the step failed and the diagnosis goes on without it.

    """
    entry = {'step': step, 'effect': effect, 'reason': f'{type(exc).__name__}: {exc}'}
    failures = _FAILURES.get()
    if failures is not None:
        failures.append(entry)
    say(progress, f'  {step} of {effect} failed ({entry["reason"]}); going on without it')


def replay(entries):
    """Add failure ``entries`` recorded elsewhere (a task on a Dask worker) to the current list."""
    failures = _FAILURES.get()
    if failures is not None:
        failures.extend(entries)


@contextlib.contextmanager
def collected() -> Iterator[list]:
    """
    Collect the failures recorded inside the ``with`` block into the list it yields.

    Yields
    ------
    list of dict
        The failures recorded inside the block (``step``, ``effect``, ``reason`` each).

    """
    failures = []
    token = _FAILURES.set(failures)
    try:
        yield failures
    finally:
        _FAILURES.reset(token)
