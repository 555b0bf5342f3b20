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
A one-line progress display for long fits (``tissue-force identify``), on stderr.

One line, rewritten in place (carriage return, erase to the end of the line)::

    identify: joint refinement 14/30 [#########...........] 8.2 s

with the stage names the fits report (``progress=``) and the counts they tick (``tick=``:
trials done, model evaluations, bootstrap resamples). It is shown only when the stream is a
terminal and not ``quiet``, so logs, pipes and CI output stay clean; updates are throttled to
ten a second and may come from worker threads. No dependency: tqdm, the field's usual choice,
is not among the package's dependencies, and a line this small does not justify adding it.
"""

from __future__ import annotations

import sys
import threading
import time
from typing import Callable, TextIO


class Progress:
    """
    Stage names and ``done/total`` counts on one rewritten line of ``stream``.

    Parameters
    ----------
    label : str, default 'identify'
        What the line starts with (``identify: ...``).
    stream : file-like, optional
        Where the line is written (default ``sys.stderr``).
    quiet : bool, default False
        Show nothing.
    enabled : bool, optional
        Show the line (default: when ``stream`` is a terminal); ``quiet`` wins.
    width : int, default 20
        Characters of the bar.
    interval : float, default 0.1
        Least time between two updates, s (the last count of a stage is always shown).

    """

    def __init__(self, label: str = 'identify', stream: TextIO | None = None,
                 quiet: bool = False, enabled: bool | None = None, width: int = 20,
                 interval: float = 0.1) -> None:
        self.stream = stream if stream is not None else sys.stderr
        if enabled is None:
            isatty = getattr(self.stream, 'isatty', None)
            enabled = bool(isatty and isatty())
        self.enabled = bool(enabled) and not quiet
        self.label = label
        self.width = width
        self.interval = interval
        self.t0 = time.monotonic()
        self._stage = ''
        self._last = 0.0
        self._shown = False
        self._lock = threading.Lock()

    def stage(self, name: str) -> None:
        """
        Start stage ``name`` (the ``progress=`` callable of the fits).

        Parameters
        ----------
        name : str
            The stage, as the fits name it.

        """
        with self._lock:
            self._stage = str(name)
            self._draw(self._stage, force=True)

    def tick(self, stage: str, done: int, total: int) -> None:
        """
        Show ``done`` of ``total`` in ``stage`` (the ``tick=`` callable of the fits).

        Parameters
        ----------
        stage : str
            The stage, as the fits name it.
        done : int
            Items done (trials, model evaluations, resamples), clipped to ``0..total``.
        total : int
            Items in the stage (at least 1 is shown).

        """
        with self._lock:
            self._stage = str(stage)
            total = max(int(total), 1)
            done = min(max(int(done), 0), total)
            filled = int(round(self.width * done / total))
            bar = '#' * filled + '.' * (self.width - filled)
            self._draw(f'{self._stage} {done}/{total} [{bar}]', force=done == total)

    def count(self, stage: str) -> Callable[[int, int], None]:
        """
        Return a callable(done, total) that ticks ``stage`` (e.g. bootstrap resamples).

        Parameters
        ----------
        stage : str
            The stage its counts are shown under.

        Returns
        -------
        callable
            ``f(done, total)``, calling :meth:`tick` with ``stage``.

        """
        return lambda done, total: self.tick(stage, done, total)

    def _draw(self, text, force=False):
        if not self.enabled:
            return
        now = time.monotonic()
        if not force and now - self._last < self.interval:
            return
        self._last = now
        self.stream.write(f'\r{self.label}: {text} {now - self.t0:.1f} s\x1b[K')
        self.stream.flush()
        self._shown = True

    def close(self) -> None:
        """End the line (call once the fit is done, before printing anything else)."""
        with self._lock:
            if self.enabled and self._shown:
                self.stream.write('\r\x1b[K')
                self.stream.flush()
            self._shown = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
