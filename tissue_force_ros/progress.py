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
Progress people can read: the lines of ``identify`` and ``diagnose``, and where they go.

Formatting (used by the diagnosis' progress calls, no rclpy, no numpy needed):

- :class:`Step`: a progress line (a ``str``, so every ``progress=`` callable keeps working)
  that also carries its ``stage`` and its count ``done``/``total``, which ``identify_node``
  sends as action feedback;
- :func:`quantity`: a value with its SI unit, three significant digits and an SI prefix
  (``1.71 kN/m``, ``500 µm/s``, ``21 ms``); :func:`effect_values`: an effect's parameters so,
  with the units of its :class:`~tissue_force_ros.model.effects.ParamSpec`; :func:`explained`:
  what a candidate explains of each region;
- :func:`delta_bic`, :func:`percent`: a BIC change as a whole number, an NRMSD as a percentage.

Display (the command line): :func:`progress_display` returns the one rewritten line of
:class:`tissue_force_ros.identify.progress.Progress` on a terminal and :class:`StageLines`
(one plain line per stage, with counts and seconds) otherwise, so that a CI log or a pipe
sees each stage as it starts and what it did when it ends; :class:`StepLines` prints the
diagnosis' steps, one line each with the elapsed time. The module sits at the package's top
level, not in ``cli/``, since the diagnosis and ``identify_node`` format with it too.
"""

import math
import sys
import threading
import time

#: SI prefixes by power of 1000, from 1e-9 to 1e9
_PREFIXES = {-3: 'n', -2: 'µ', -1: 'm', 0: '', 1: 'k', 2: 'M', 3: 'G'}
#: units written without a prefix (a prefixed kilogram or radian reads wrongly)
_NO_PREFIX = ('', 'kg', 'rad', '1')


class Step(str):
    """
    One progress line, with its stage and count for machines.

    :ivar stage: the step's name, e.g. ``'screening'``
    :ivar done: items done in the step (0: no count)
    :ivar total: items in the step (0: no count)
    """

    def __new__(cls, text: str, stage: str = '', done: int = 0, total: int = 0) -> 'Step':
        self = super().__new__(cls, text)
        self.stage = stage or str(text).strip()
        self.done = int(done)
        self.total = int(total)
        return self

    def __reduce__(self):
        return (Step, (str(self), self.stage, self.done, self.total))


def step(stage: str, done: int = 0, total: int = 0, detail: str = '',
         indent: int = 0) -> Step:
    """
    Return the :class:`Step` ``'<stage> <done>/<total>: <detail>'`` (parts left out when empty).

    :param indent: 1 for a detail line under a step (two leading spaces)
    """
    text = stage
    if total:
        text += f' {int(done)}/{int(total)}'
    if detail:
        text += f': {detail}'
    return Step('  ' * indent + text, stage, done, total)


def quantity(value: float, unit: str = '', digits: int = 3) -> str:
    """
    Return ``value`` with ``digits`` significant digits and its SI ``unit``, prefixed.

    ``quantity(1707.7, 'N/m')`` is ``'1.71 kN/m'``, ``quantity(1e-4, 'm/s')`` ``'100 µm/s'``,
    ``quantity(0.021, 's')`` ``'21 ms'``; ``'N*s/m^2'`` is written ``N·s/m²``. Units in
    :data:`_NO_PREFIX` (kg, rad) and dimensionless values keep the plain number.
    """
    try:
        v = float(value)
    except (TypeError, ValueError):
        return f'{value} {unit}'.strip()
    text = _unit_text(unit)
    if not math.isfinite(v):
        return f'{v} {text}'.strip()
    if v == 0.0 or unit in _NO_PREFIX:
        return f'{_digits(v, digits)} {text}'.strip()
    power = int(math.floor(math.log10(abs(v)) / 3.0))
    power = max(min(power, 3), -3)
    if unit == 's':            # 21 ms, but 1500 s rather than 1.5 ks
        power = min(power, 0)
    elif unit == 'Hz':         # 0.25 Hz rather than 250 mHz
        power = max(power, 0)
    scaled = v / 1000.0 ** power
    top = 0 if unit == 's' else 3
    if float(_digits(scaled, digits)) >= 1000.0 and power < top:   # 999.7 rounds to 1000
        power += 1
        scaled = v / 1000.0 ** power
    return f'{_digits(scaled, digits)} {_PREFIXES[power]}{text}'


def _digits(v: float, digits: int) -> str:
    """Return ``v`` to ``digits`` significant digits; no exponent for |v| in [1e-3, 1e6)."""
    if v == 0.0:
        return '0'
    text = f'{v:.{digits}g}'
    if 'e' in text and 1e-3 <= abs(v) < 1e6:
        text = f'{float(text):f}'.rstrip('0').rstrip('.')
    return text


def _unit_text(unit: str) -> str:
    return (unit or '').replace('*', '·').replace('^2', '²').replace('^3', '³')


#: a value below this fraction of its parameter's range is written 0 (a fit's rounding noise)
ZERO_OF_RANGE = 1e-9


def _spec_params(effect: str) -> dict:
    """Return ``{parameter: ParamSpec}`` of a library or registered effect (empty if unknown)."""
    try:
        from .model import effects as fx
        spec = fx.SPECS.get(effect)
        if spec is None:
            spec = getattr(fx.user_effect(effect), 'spec', None)
        return {p.name: p for p in spec.params} if spec is not None else {}
    except Exception:  # noqa: B902 - progress text never stops a diagnosis
        return {}


def effect_values(effect: str, values) -> str:
    """
    Return an effect's parameters with their units: ``'c_f 1.71 kN/m, v_s 500 µm/s'``.

    A value within :data:`ZERO_OF_RANGE` of zero, relative to its parameter's bounds, is 0.

    :param values: mapping parameter -> value (SI), e.g. ``fit.effects[name]``
    """
    specs = _spec_params(effect)
    out = []
    for k, v in dict(values or {}).items():
        spec = specs.get(k)
        unit = spec.unit if spec is not None else ''
        try:
            if spec is not None and abs(float(v)) < ZERO_OF_RANGE * max(
                    abs(spec.lower), abs(spec.upper)):
                v = 0.0
        except (TypeError, ValueError):
            pass
        out.append(f'{k} {quantity(v, unit)}')
    return ', '.join(out)


def explained(fractions) -> str:
    """
    Return what a candidate explains of each located region.

    ``'100 % of cutting, 6 % of hold'``; a region it makes worse is ``'fracture worse'``; none:
    ``'nothing'``.

    :param fractions: mapping region -> fraction of its excess residual removed
    """
    parts = [f'{region} worse' if float(v) < 0 else f'{percent(v, 0)} of {region}'
             for region, v in dict(fractions or {}).items()]
    return ', '.join(parts) or 'nothing'


def delta_bic(value: float) -> str:
    """Return a BIC change as a signed whole number, ``'ΔBIC -12345'`` (decimals mean nothing)."""
    v = float(value)
    return f'ΔBIC {v:+.0f}' if math.isfinite(v) else f'ΔBIC {v}'


def percent(fraction: float, digits: int = 2) -> str:
    """Return a fraction as a percentage with ``digits`` decimals: ``0.0162`` -> ``'1.62 %'``."""
    v = float(fraction)
    return f'{100.0 * v:.{digits}f} %' if math.isfinite(v) else f'{v}'


def evidence(loo: bool) -> str:
    """Return what the diagnosis' figures are: ``'held-out'`` or ``'in-sample'``."""
    return 'held-out' if loo else 'in-sample'


#: what the fits count in their stages (``tick=``): how a stage's ``done/total`` reads
COUNTED = {'fracture points': '{done} of {total} trials',
           'fracture search': '{done} of {total} trials',
           'joint refinement': '{done} model evaluations (budget {total})',
           'bootstrap resamples': '{done} of {total} resamples'}


def count_text(stage: str, done: int, total: int) -> str:
    """Return a stage's count in words: ``'19 model evaluations (budget 30)'``."""
    return COUNTED.get(stage, '{done} of {total} done').format(done=int(done), total=int(total))


class StageLines:
    """
    One plain line per stage on ``stream`` (a pipe, a CI log).

    The stage when it starts, and for a counted stage its count and seconds when it ends; a counted
    stage that runs longer than ``heartbeat`` s prints its count again, so a log never stays silent
    for minutes.

    Same calls as :class:`tissue_force_ros.identify.progress.Progress`: ``stage(name)``,
    ``tick(stage, done, total)``, ``count(stage)``, ``close()``.
    """

    def __init__(self, label: str = 'identify', stream=None, quiet: bool = False,
                 heartbeat: float = 30.0, clock=time.monotonic):
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = not quiet
        self.label = label
        self.heartbeat = heartbeat
        self.clock = clock
        self.t0 = clock()
        self._lock = threading.Lock()
        self._stage = None            # name, started at, last count (done, total), last line
        self._started = 0.0
        self._count = None
        self._said = 0.0

    def _line(self, text: str) -> None:
        if self.enabled:
            self.stream.write(f'{self.label}: [{self.clock() - self.t0:6.1f} s] {text}\n')
            self.stream.flush()

    def _end(self) -> None:
        if self._stage is not None and self._count is not None:
            done, total = self._count
            self._line(f'  {self._stage}: {count_text(self._stage, done, total)} in '
                       f'{self.clock() - self._started:.1f} s')
        self._stage, self._count = None, None

    def stage(self, name: str) -> None:
        """Start stage ``name``: end the previous one, print the new one."""
        with self._lock:
            name = str(name)
            if name == self._stage:
                return
            self._end()
            self._stage, self._started, self._said = name, self.clock(), self.clock()
            self._line(name)

    def tick(self, stage: str, done: int, total: int) -> None:
        """Count ``done`` of ``total`` in ``stage`` (starting it when new)."""
        if str(stage) != self._stage:
            self.stage(stage)
        with self._lock:
            self._count = (int(done), max(int(total), 1))
            if self.clock() - self._said >= self.heartbeat:
                self._said = self.clock()
                self._line(f'  {self._stage}: {count_text(self._stage, done, total)} so far, '
                           f'{self.clock() - self._started:.1f} s')

    def count(self, stage: str):
        """Return a callable(done, total) that ticks ``stage`` (e.g. bootstrap resamples)."""
        return lambda done, total: self.tick(stage, done, total)

    def close(self) -> None:
        """End the last stage (its count line)."""
        with self._lock:
            self._end()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def progress_display(label: str = 'identify', stream=None, quiet: bool = False):
    """
    Return the progress display of a long fit on ``stream`` (default stderr).

    A terminal gets the one rewritten line (:class:`tissue_force_ros.identify.progress.Progress`);
    anything else (a pipe, a file, a CI log) gets :class:`StageLines`. ``quiet``: nothing.
    """
    from .identify.progress import Progress
    stream = stream if stream is not None else sys.stderr
    isatty = getattr(stream, 'isatty', None)
    if isatty is not None and isatty():
        return Progress(label, stream=stream, quiet=quiet)
    return StageLines(label, stream=stream, quiet=quiet)


class StepLines:
    """The diagnosis' steps on ``stream``, one line each: ``[  12.3 s] screening 3/9: ...``."""

    def __init__(self, stream=None, quiet: bool = False, clock=time.monotonic):
        self.stream = stream if stream is not None else sys.stderr
        self.quiet = quiet
        self.clock = clock
        self.t0 = clock()

    def __call__(self, msg: str) -> None:
        """Print ``msg`` (a :class:`Step` or a plain string) with the seconds since the start."""
        if not self.quiet:
            print(f'[{self.clock() - self.t0:6.1f} s] {msg}', file=self.stream, flush=True)


__all__ = ['COUNTED', 'Step', 'StageLines', 'StepLines', 'count_text', 'delta_bic',
           'effect_values', 'evidence', 'explained', 'percent', 'progress_display', 'quantity',
           'step']
