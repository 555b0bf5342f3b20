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
Command-line values checked before any work.

Numbers finite and in range, vectors of three, effect names and parameters known (a typo lists the
valid names and the nearest one).
"""

import math
import sys

from .safe_io import CliError, suggest


def warn(message: str) -> None:
    """Print a one-line warning on stderr."""
    print(f'warning: {message}', file=sys.stderr, flush=True)


def number(value, option: str, low: float = None, high: float = None,
           strict_low: bool = False) -> float:
    """
    Return ``value`` as a finite float within ``[low, high]`` (``(low, ...`` if ``strict_low``).

    :raises CliError: (code 2) naming ``option`` and the value
    """
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise CliError(f'{option} {value!r}: not a number', code=2) from None
    if not math.isfinite(x):
        raise CliError(f'{option} {value!r}: not a finite number', code=2)
    if low is not None and (x <= low if strict_low else x < low):
        raise CliError(f'{option} {value!r}: must be {">" if strict_low else ">="} {low:g}',
                       code=2)
    if high is not None and x > high:
        raise CliError(f'{option} {value!r}: must be <= {high:g}', code=2)
    return x


def vector(text, option: str, nonzero: bool = False) -> list:
    """Return three finite floats from ``"x y z"`` (commas allowed); raise CliError otherwise."""
    parts = str(text).replace(',', ' ').split()
    try:
        vals = [float(v) for v in parts]
    except ValueError:
        raise CliError(f'{option} {text!r}: needs three numbers', code=2) from None
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise CliError(f'{option} {text!r}: needs three finite numbers', code=2)
    if nonzero and not math.sqrt(sum(v * v for v in vals)) > 0.0:
        raise CliError(f'{option} {text!r}: the axis must not be the zero vector', code=2)
    return vals


def effect_options(texts, option: str = '--effect'):
    """
    Parse ``NAME=k=v,...`` strings into :class:`~tissue_force_ros.model.effects.Effects`.

    :raises CliError: (code 2) unknown effect or parameter (valid names listed, nearest
        suggested), malformed item, a value that is not a finite number
    """
    from ..model.effects import Effects, SPECS, effect_names
    names = list(effect_names())
    eff = Effects()
    for text in texts or ():
        name, _, rest = str(text).partition('=')
        name = name.strip()
        if name not in names:
            raise CliError(f'{option} {text!r}: unknown effect {name!r}{suggest(name, names)}',
                           hint=f'effects: {", ".join(names)}', code=2)
        spec = SPECS.get(name)
        valid = [] if spec is None else [n for p in spec.params for n in (p.name, *p.aliases)]
        params = {}
        for item in filter(None, (i.strip() for i in rest.split(','))):
            key, sep, val = item.partition('=')
            key = key.strip()
            if not sep:
                raise CliError(f'{option} {text!r}: expected k=v, got {item!r}',
                               hint=f'e.g. {option} {name}='
                                    + ','.join(f'{p}=...' for p in valid[:2]), code=2)
            if spec is not None and key not in valid:
                raise CliError(f'{option} {text!r}: {name} has no parameter {key!r}'
                               f'{suggest(key, valid)}',
                               hint=f'parameters of {name}: {", ".join(spec.param_names)}',
                               code=2)
            params[key] = number(val, f'{option} {name}: {key}')
        try:
            eff.add(name, **params)
        except ValueError as exc:
            raise CliError(f'{option} {text!r}: {exc}', code=2) from None
    return eff


def specimen_option(text, option: str = '--specimen') -> str:
    """Return a checked specimen id (``bag/specimen.py``); raise CliError (code 2) otherwise."""
    from ..bag.specimen import check_specimen_id
    try:
        return check_specimen_id(text)
    except ValueError as exc:
        raise CliError(f'{option}: {exc}', hint='one line of printable characters, e.g. '
                       'sheep-07-left', code=2) from None


def candidate_names(text, option: str = '--candidates') -> list:
    """Return the effect names of ``A,B,...``; raise CliError (code 2) on an unknown one."""
    from ..model.effects import effect_names
    from .safe_io import check_names
    names = check_names(str(text).split(','), effect_names(), 'effect', option)
    if not names:
        raise CliError(f'{option} {text!r}: no effect named', hint='effects: '
                       + ', '.join(effect_names()), code=2)
    return names


__all__ = ['candidate_names', 'effect_options', 'number', 'specimen_option', 'vector', 'warn']
