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
Property-based test of every subcommand: whatever the input, a clear outcome (issue 23, item 6).

Hypothesis generates motion files, parameter files, effect strings, CSV logs and damaged bags
(truncated, bytes flipped, byte ranges or whole chunks removed, NaN/inf and out-of-order
samples) and runs ``simulate``, ``check-params``, ``import-csv``, ``info``, ``identify``,
``diagnose`` and ``replay`` on them in-process. For every generated input:

* the exit code is 0, 1 or 2, and a non-zero code comes with an ``error:`` line;
* nothing prints a Python traceback or an "internal error" (an unexpected exception);
* no input file changes (SHA-256 before and after) and no temporary file is left behind.

The generated values are drawn from lists of good and bad tokens (units, signs, NaN, inf,
huge numbers, wrong types, typos), so that most inputs are nearly right, as a user's are,
and the good ones stay short to simulate. Every damaged or faulty bag is given to every bag
command (``info``, ``identify``, ``diagnose``, ``replay``, with and without ``--recover``).

Time: the bags are one short insertion (a fit takes a fraction of a second), ``diagnose``
runs with cheap options (one candidate, one effect, no held-out proof, no calibration) and
``replay`` at ``--rate 1e9``, so that no header stamp, however far it was moved, paces the
run (a stamp moved back by 1e15 ns, 11.6 days, makes a replay at ``--rate 1000`` last
1,000 s; at ``1e9`` the whole int64 range of stamps plays in 9 s). A CLI run that takes
longer than :data:`RUN_LIMIT_S` is stopped and fails the property (a hang is no clear
outcome either). ``TISSUE_FORCE_FUZZ_SCALE`` multiplies the number of examples (default 1:
320 generated inputs, about 1,000 CLI runs in well under a minute);
``TISSUE_FORCE_FUZZ_REPORT`` names a JSON file for the counts (generated inputs, CLI runs,
exit codes, tracebacks, inputs changed, slowest run), the figures the README gives.
"""

import atexit
from collections import Counter
import contextlib
import json
import os
import shutil
import signal
import tempfile
import time

from hypothesis import given, HealthCheck, settings, strategies as st
import numpy as np
import pytest
from test_reliability_helpers import chunk_offsets, cli, sha, small_bag, variant
import yaml

SCALE = float(os.environ.get('TISSUE_FORCE_FUZZ_SCALE', '1'))
COUNTS = Counter()

#: longest wall time of one CLI run, s; every run here takes well under a second, so a run
#: that reaches this limit does not end (or waits on bag time) and fails the property
RUN_LIMIT_S = 60.0


def _examples(n):
    return max(1, int(round(n * SCALE)))


def _settings(n):
    return settings(max_examples=_examples(n), deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow,
                                           HealthCheck.function_scoped_fixture])


def _report():
    path = os.environ.get('TISSUE_FORCE_FUZZ_REPORT')
    if path and COUNTS:
        with open(path, 'w') as fh:
            json.dump(dict(sorted(COUNTS.items())), fh, indent=1)


atexit.register(_report)


class _TooSlow(BaseException):
    """Raised in a CLI run that reached :data:`RUN_LIMIT_S` (not an ``Exception``)."""


@contextlib.contextmanager
def _run_limit(seconds):
    """Stop the code inside after ``seconds`` of wall time (SIGALRM, then every second)."""
    expired = []

    def stop(signum, frame):
        expired.append(True)
        raise _TooSlow(f'stopped after {seconds:g} s')

    previous = signal.signal(signal.SIGALRM, stop)
    signal.setitimer(signal.ITIMER_REAL, seconds, 1.0)
    try:
        yield expired
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def count_input(kind):
    """Count one generated input (a file, a bag or a set of options) of ``kind``."""
    COUNTS['generated_inputs'] += 1
    COUNTS[f'generated_{kind}'] += 1


def check_run(inputs, outdir, *argv):
    """Run ``tissue-force ARGV`` and assert the property; return the result."""
    before = {p: sha(p) for p in inputs}
    t0 = time.monotonic()
    with _run_limit(RUN_LIMIT_S) as expired:
        res = cli(*argv)
    took = time.monotonic() - t0
    COUNTS['slowest_run_s'] = max(COUNTS['slowest_run_s'], round(took, 2))
    assert not expired, (f'tissue-force {" ".join(map(str, argv))}: no outcome within '
                         f'{RUN_LIMIT_S:g} s', res)
    command = str(argv[0])
    COUNTS['cli_runs'] += 1
    COUNTS[f'{command}'] += 1
    COUNTS[f'exit_{res.code}'] += 1
    COUNTS[f'{command}_exit_{res.code}'] += 1
    traceback = 'Traceback' in res.text or 'internal error' in res.err
    changed = [p for p in inputs if sha(p) != before[p]]
    COUNTS['tracebacks'] += int(traceback)
    COUNTS['inputs_changed'] += len(changed)
    assert not traceback, res
    assert not changed, (changed, res)
    assert res.code in (0, 1, 2), res
    if res.code:
        rejected = command == 'check-params' and 'REJECTED' in res.out   # the verdict itself
        assert (f'tissue-force {command}: error: ' in res.err or 'usage:' in res.err
                or rejected), res
    left = [n for n in os.listdir(outdir) if n.startswith('.')]
    assert not left, (left, res)                    # no temporary file left behind
    return res


# --- generated motion files, effect strings and parameter files -> simulate, check-params -----

BAD = [None, True, 'fast', '5 N', '-5 mm/s', '0', 0, -1, -0.002, float('nan'), float('inf'),
       1e308, '1e400 mm', '', 'mm', [], {}, [1, 2], '10 mm/min/s', '3 Hz', '1 kg']
GOOD = {
    'rate_hz': [100, 200, '100 Hz', 150.0],
    'accel': [0.05, '0.1 m/s^2', 1.0],
    'approach': [0.001, '2 mm', 0.0],
    'repeats': [1, 2],
    'speed': ['5 mm/s', 0.004, '300 mm/min', '1 cm/s'],
    'depth': ['6 mm', 0.008, '1 cm'],
    'hold': [0, 0.2, '100 ms'],
    'retract_speed': ['10 mm/s', 0.01],
    'pause': [0.1, '0.2 s', 0],
}
TYPOS = {'speed': 'sped', 'depth': 'dpeth', 'hold': 'holds', 'rate_hz': 'rate',
         'repeats': 'repeat', 'pause': 'Pause', 'approach': 'aproach'}


def _once_in(n):
    """Return a strategy that is True about once in ``n`` draws (and shrinks to False)."""
    return st.sampled_from([False] * (n - 1) + [True])


def _value(key):
    return _once_in(12).flatmap(
        lambda bad: st.sampled_from(BAD) if bad else st.sampled_from(GOOD[key]))


def _mostly(good, bad, one_in=6):
    """Return a strategy of ``good`` values, or of ``bad`` ones once in ``one_in``."""
    return _once_in(one_in).flatmap(
        lambda b: st.sampled_from(bad) if b else st.sampled_from(good))


@st.composite
def _mapping(draw, keys, needed=()):
    out = {}
    for key in keys:
        if key in needed and not draw(_once_in(10)) or draw(st.booleans()):
            name = TYPOS.get(key, key) if draw(_once_in(13)) else key
            out[name] = draw(_value(key))
    return out


@st.composite
def motion_texts(draw):
    """Return the text of a motion file: mostly a near-valid mapping, sometimes garbage."""
    kind = draw(st.sampled_from(['map'] * 14 + ['broken', 'text']))
    if kind == 'broken':
        return draw(st.sampled_from(['insertions: [ {', '- 1\n- 2\n', 'insertions: 7\n', '',
                                     ': :\n', '\x00\x01\x02', 'insertions:\n  - 5 mm/s\n',
                                     '---\n...\n', 'rate_hz: 100\n']))
    if kind == 'text':
        return draw(st.text(max_size=40))
    top = draw(_mapping(['rate_hz', 'accel', 'approach', 'repeats']))
    n = 0 if draw(_once_in(10)) else draw(st.integers(1, 3))
    ins = [draw(_mapping(['speed', 'depth', 'hold', 'retract_speed', 'pause'],
                         needed=('speed', 'depth'))) for _ in range(n)]
    if not draw(_once_in(10)):
        top['insertions'] = ins
    return yaml.safe_dump(top, allow_unicode=True)


EFFECTS = ['shaft_friction=c_f=2000', 'slow_relaxation', 'slow_relaxation=K2=5000,tau2=0.5',
           'sensor_delay=delay=0.005', 'shaft_frction=c_f=1', 'shaft_friction=c_f',
           'shaft_friction=cf=1', 'shaft_friction=c_f=nan', 'shaft_friction=c_f=-5',
           'tool_inertia=m=1e308', 'contact_offset=x0=0.001', 'tissue_motion=A=1e-3,f=2',
           'sensor_bias_drift=b0=0.1,b1=0.01', 'secondary_fracture=x2=0.004', '=', ',,',
           'tool_compliance=k_t=0', 'tool_compliance=k_t=1e3']


def effect_strings():
    """Return a strategy of ``--effect`` values: known, misspelt, malformed, random."""
    return _once_in(5).flatmap(
        lambda k: st.text(alphabet='abcdefhilmnorstu_=,.0123456789-e', max_size=30) if k
        else st.sampled_from(EFFECTS))


def _preset_values():
    from tissue_force_ros.model.presets import load_preset
    return load_preset('sheep_cof_2019')[1].to_dict()


PARAM_BAD = BAD + ['1e3', [1.0], [1.0, 2.0, 3.0, 4.0, 5.0, 6.0], [float('nan')] * 3]
PARAM_TYPOS = {'fs_coeffs': 'fs_coef', 'tau_s': 'tau', 'K1': 'k1', 'xf_coeffs': 'xf',
               'cut_slope_coeffs': 'cut_slope', 'f_floor': 'floor'}


@st.composite
def param_texts(draw):
    """Return the text of a parameter file: the preset's values, mutated."""
    if draw(_once_in(12)):
        return draw(st.sampled_from(['force_node: [', 'three_phase: 5\n', '', '- a\n',
                                     'force_node:\n  ros__parameters: 3\n', '\xff\xfe']))
    values = _preset_values()
    for key in list(values):
        op = draw(st.sampled_from([None] * 27 + [0, 1, 2, 3]))
        if op == 0:
            del values[key]
        elif op == 1:
            values[PARAM_TYPOS.get(key, key + '_x')] = values.pop(key)
        elif op == 2:
            values[key] = draw(st.sampled_from(PARAM_BAD))
        elif op == 3 and isinstance(values[key], list):
            values[key] = [-abs(v) * 10 for v in values[key]]
    body = {'model': draw(st.sampled_from(['three_phase'] * 6 + ['layered', 'thre_phase'])),
            'three_phase': values}
    if draw(_once_in(5)):
        body['effects'] = {draw(st.sampled_from(['shaft_friction', 'shaft_frictoin',
                                                 'sensor_delay'])):
                           {draw(st.sampled_from(['c_f', 'delay', 'cf'])):
                            draw(st.sampled_from([1.0, -1.0, float('nan'), 'x']))}}
    if draw(_once_in(5)):
        body[draw(st.sampled_from(['extra_note', 'modle', 'effect', 'stderr']))] = 1.0
    top = draw(st.sampled_from(['force_node', '/**', 'force_node', 'other_node', None]))
    doc = body if top is None else {top: {'ros__parameters': body}}
    return yaml.safe_dump(doc)


@pytest.fixture(scope='module')
def work():
    folder = tempfile.mkdtemp(prefix='tf-fuzz-')
    yield folder
    shutil.rmtree(folder, ignore_errors=True)


def _fresh(work, name):
    """Return an empty input folder and an empty output folder under ``work``."""
    folder = tempfile.mkdtemp(prefix=name + '-', dir=work)
    inp, out = os.path.join(folder, 'in'), os.path.join(folder, 'out')
    os.makedirs(inp)
    os.makedirs(out)
    return inp, out


def _write(path, text):
    with open(path, 'w', encoding='utf-8', errors='surrogatepass') as fh:
        fh.write(text)
    return path


@_settings(100)
@given(motion=motion_texts(), effects=st.lists(effect_strings(), max_size=2),
       noise=_mostly(['0', '0.05', '0.5'], ['-1', 'nan', 'inf', '1e308', 'x']),
       rate=_mostly([None, None, '100'], ['0', '-5', 'nan', '1e9', '1e6']),
       axis=_mostly(['0 0 -1', '0.6 0.8 0'], ['0 0 0', '1 0', 'a b c', '0 nan 1']))
def test_simulate_any_motion(work, motion, effects, noise, rate, axis):
    count_input('motion')
    inp, out = _fresh(work, 'sim')
    m = _write(os.path.join(inp, 'motion.yaml'), motion)
    argv = ['simulate', '--params', 'sheep_cof_2019', '--motion', m,
            '--out', os.path.join(out, 'sim.mcap'), '--noise', noise, '--axis', axis]
    if rate is not None:
        argv += ['--rate', rate]
    for e in effects:
        argv += ['--effect', e]
    res = check_run([m], out, *argv)
    if res.code == 0:
        check_run([os.path.join(out, 'sim.mcap')], out, 'info', os.path.join(out, 'sim.mcap'))


@_settings(80)
@given(params=param_texts(), simulate=_once_in(4))
def test_check_params_and_simulate_any_parameter_file(work, params, simulate):
    count_input('params')
    inp, out = _fresh(work, 'par')
    p = _write(os.path.join(inp, 'params.yaml'), params)
    check_run([p], out, 'check-params', p)
    if simulate:
        m = _write(os.path.join(inp, 'motion.yaml'),
                   'rate_hz: 100\ninsertions:\n  - {speed: 5 mm/s, depth: 6 mm}\n')
        check_run([p, m], out, 'simulate', '--params', p, '--motion', m,
                  '--out', os.path.join(out, 'sim.mcap'))


# --- generated CSV logs -> import-csv, then info on what it wrote ----------------------------

CELLS = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64).map(repr),
                  st.sampled_from(['', 'nan', 'inf', '-inf', '1e308', 'abc', '1,5', ' 2 ']))


@st.composite
def csv_texts(draw):
    """Return the text of a CSV log: a header of known or odd names, odd cells and times."""
    cols = draw(st.lists(st.sampled_from(['time', 'fx', 'fy', 'fz', 'tx', 'ty', 'tz', 'px',
                                          'py', 'pz', 'Fx', '%time', 'extra']),
                         min_size=1, max_size=10, unique=True))
    if not draw(_once_in(6)):
        cols = ['time', 'fx', 'fy', 'fz'] + [c for c in cols if c not in
                                             ('time', 'fx', 'fy', 'fz')]
    n = draw(_mostly(list(range(2, 26)), [0, 1]))
    step = draw(_mostly([0.01, 0.001, 0.005], [0.0, -0.01, 1e-12, 1e12]))
    odd_time = draw(_mostly([-1], list(range(n)) or [-1], one_in=4))   # one row's time odd
    odd_cells = draw(_mostly([0], [1, 2, 5], one_in=3))                # how many odd cells
    short = draw(_mostly([-1], list(range(n)) or [-1], one_in=20))     # a row too short
    grid = [[repr(k * step) if c == 'time' else repr(draw(st.floats(-0.05, 0.05)))
             for c in cols] for k in range(n)]
    if 0 <= odd_time and 'time' in cols:
        grid[odd_time][cols.index('time')] = draw(st.one_of(
            st.sampled_from([repr((odd_time - 1) * step), repr(-step), '', 'nan', '1e400']),
            CELLS))
    for _ in range(odd_cells if n else 0):
        grid[draw(st.integers(0, n - 1))][draw(st.integers(0, len(cols) - 1))] = draw(CELLS)
    if 0 <= short:
        grid[short] = grid[short][:-1]
    rows = [','.join(r) for r in grid]
    return ','.join(cols) + '\n' + '\n'.join(rows) + '\n'


@_settings(60)
@given(text=csv_texts(),
       options=st.lists(st.sampled_from([
           ('--time-unit', 'ms'), ('--time-unit', 'ns'), ('--position-unit', 'mm'),
           ('--force-unit', 'mN'), ('--axis', '0 0 1'), ('--axis', '0 0 0'),
           ('--entry', '0 0 nan'), ('--position-cols', 'pz'), ('--force-sign', 'tool-on-tissue'),
           ('--torque-cols', 'tx,ty'), ('--delimiter', ';'), ('--preset', 'stokes-needle')]),
           max_size=3, unique=True))
def test_import_csv_any_log(work, text, options):
    count_input('csv')
    inp, out = _fresh(work, 'csv')
    c = _write(os.path.join(inp, 'log.csv'), text)
    bag = os.path.join(out, 'log.mcap')
    argv = ['import-csv', c, '--out', bag]
    for opt in options:
        argv += list(opt)
    res = check_run([c], out, *argv)
    if res.code == 0:
        check_run([bag], out, 'info', bag)
        check_run([bag], out, 'info', '--json', bag)


# --- damaged bags -> info, identify, diagnose, replay ----------------------------------------

class Bags:
    """The short insertion, as simulated and rewritten in small chunks, and its chunk map."""

    def __init__(self, folder):
        self.base = small_bag(folder)
        self.chunked = variant(self.base, os.path.join(folder, 'chunked.mcap'), chunk_size=6000)
        with open(self.chunked, 'rb') as fh:
            self.raw = fh.read()
        self.chunks = chunk_offsets(self.chunked)

    def __repr__(self):
        """Return a short description (hypothesis prints the arguments of a failing case)."""
        return f'Bags({self.chunked}, {len(self.raw)} bytes, {len(self.chunks)} chunks)'


@pytest.fixture(scope='module')
def bags(work):
    """Return the :class:`Bags` of the module."""
    folder = os.path.join(work, 'bags')
    os.makedirs(folder)
    return Bags(folder)


@st.composite
def damages(draw, n_bytes, chunks):
    """Return a list of byte-level damages to apply, in order."""
    ops = []
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(['truncate', 'flip', 'flip', 'remove', 'chunk', 'zero',
                                     'append']))
        if kind == 'chunk':
            ops.append((kind, draw(st.integers(0, len(chunks) - 1))))
        elif kind == 'append':
            ops.append((kind, draw(st.binary(min_size=1, max_size=64))))
        else:
            a = draw(st.integers(0, n_bytes - 1))
            ops.append((kind, a, draw(st.integers(1, 64))))
    return ops


def _damaged(raw, chunks, ops):
    data = bytearray(raw)
    for op in ops:
        kind = op[0]
        if kind == 'chunk':
            start, length = chunks[op[1]]
            if start + length <= len(data):
                del data[start:start + length]
        elif kind == 'append':
            data += op[1]
        else:
            a, k = op[1] % max(len(data), 1), op[2]
            if kind == 'truncate':
                del data[a:]
            elif kind == 'flip':
                for i in range(a, min(a + k, len(data))):
                    data[i] ^= 0xFF
            elif kind == 'remove':
                del data[a:a + k]
            else:
                data[a:a + k] = bytes(len(data[a:a + k]))
    return bytes(data)


@st.composite
def sample_faults(draw):
    """Return ``(topic, field, rows, value)`` faults: NaN/inf/huge values, stamps moved."""
    faults = []
    for _ in range(draw(st.integers(1, 3))):
        topic, field = draw(st.sampled_from([('/tool/wrench', 'force'),
                                             ('/tool/wrench', 'torque'),
                                             ('/tool/pose', 'position'),
                                             ('/tool/pose', 'orientation'),
                                             ('/tool/twist', 'linear'),
                                             ('/tool/wrench', 'stamp'),
                                             ('/tool/pose', 'stamp')]))
        first = draw(st.integers(0, 740))
        count = draw(st.sampled_from([1, 2, 5, 50, 400, 751]))
        value = draw(st.sampled_from([float('nan'), float('inf'), -float('inf'), 1e308,
                                      -1e9, 0.0]))
        faults.append((topic, field, first, count, value))
    return faults


def _faulty(src, dst, faults):
    def mutate(topic, values, stamps):
        for t, field, first, count, value in faults:
            if t != topic:
                continue
            rows = slice(first, first + count)
            if field == 'stamp':
                stamps[rows] -= 10 ** 9 if np.isnan(value) else int(min(abs(value), 1e9) * 1e6)
            else:
                values[field][rows, -1] = value
    return variant(src, dst, mutate)


#: every bag command, each run on every generated bag; diagnose with cheap options (one
#: candidate, one effect, no held-out proof, no calibration), replay at a rate that makes even
#: a header stamp moved by years (faulty stamps, damage) replay in 9 s at most
DIAGNOSE = ('--no-heldout', '--quiet', '--max-effects', '1', '--calibration-sets', '0',
            '--candidates', 'shaft_friction')
COMMANDS = [('info',), ('info', '--json'), ('info', '--recover'),
            ('identify', '--quiet'), ('identify', '--recover', '--quiet'),
            ('diagnose', *DIAGNOSE), ('diagnose', '--recover', *DIAGNOSE),
            ('replay', '--rate', '1e9', '--no-clock', '--quiet'),
            ('replay', '--recover', '--rate', '1e9', '--no-clock', '--quiet')]


def _run_bag_command(bag, out, command):
    name = command[0]
    argv = [name, bag, *command[1:]]
    if name == 'identify':
        argv += ['--out', os.path.join(out, 'p.yaml')]
    elif name == 'diagnose':
        argv += ['--json', os.path.join(out, 'd.json')]
    res = check_run([bag], out, *argv)
    if name == 'info' and '--json' in command and res.code == 0:
        json.loads(res.out, parse_constant=lambda c: pytest.fail(f'bare {c} in info --json'))
    return res


def _every_bag_command(bag, out):
    for command in COMMANDS:
        _run_bag_command(bag, out, command)


@_settings(40)
@given(data=st.data())
def test_every_bag_command_on_a_damaged_bag(work, bags, data):
    ops = data.draw(damages(len(bags.raw), bags.chunks))
    count_input('damaged_bag')
    inp, out = _fresh(work, 'dmg')
    bag = os.path.join(inp, 'damaged.mcap')
    with open(bag, 'wb') as fh:
        fh.write(_damaged(bags.raw, bags.chunks, ops))
    _every_bag_command(bag, out)


@_settings(40)
@given(faults=sample_faults())
def test_every_bag_command_on_bad_samples(work, bags, faults):
    count_input('faulty_bag')
    inp, out = _fresh(work, 'smp')
    bag = _faulty(bags.base, os.path.join(inp, 'faulty.mcap'), faults)
    _every_bag_command(bag, out)


def test_the_property_held_for_every_input():
    """Print the counts (``pytest -s``); nothing traced back, no input changed."""
    print('reliability fuzz:', dict(sorted(COUNTS.items())))
    assert COUNTS['tracebacks'] == 0 and COUNTS['inputs_changed'] == 0
    assert COUNTS['slowest_run_s'] < RUN_LIMIT_S
