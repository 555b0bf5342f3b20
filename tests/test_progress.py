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
Readable progress (``tissue_force_ros/progress.py``) and where it goes.

Exact strings for the number formatting (values with SI units and prefixes, a BIC change,
percentages, an effect's parameters); :class:`Step` as a str with its count; the plain
line-per-stage display off a terminal (fake clock: counts with their units, seconds, the
heartbeat of a long stage); and the commands as a pipe sees them: ``identify`` prints a
line per stage, the diagnosis' steps carry counts and units and no dict dump, and
``diagnose --no-heldout`` says in-sample everywhere (stderr, summary, JSON, report).
"""

import io
import json
import pickle
import subprocess
import sys

import pytest

from tissue_force_ros.cli.main import main as cli
from tissue_force_ros.diagnose.engine import run_diagnosis
from tissue_force_ros.diagnose.summary import summary_text
from tissue_force_ros.identify.progress import Progress
from tissue_force_ros.progress import (count_text, delta_bic, effect_values, explained,
                                       percent, progress_display, quantity, StageLines, Step,
                                       step, StepLines)

import yaml

EXE = [sys.executable, '-m', 'tissue_force_ros.cli.main']


@pytest.mark.parametrize('value, unit, text', [
    (1707.711255788141, 'N/m', '1.71 kN/m'),
    (9.3e4, 'N*s/m^2', '93 kN·s/m²'),
    (1.0e-4, 'm/s', '100 µm/s'),
    (0.021, 's', '21 ms'),
    (1500.0, 's', '1500 s'),
    (0.25, 'Hz', '0.25 Hz'),
    (0.2, 'kg', '0.2 kg'),
    (1.2345, 'rad', '1.23 rad'),
    (-2.0123, 'N', '-2.01 N'),
    (0.0404, 'N/s', '40.4 mN/s'),
    (4.57e-3, 'm', '4.57 mm'),
    (999.7, 'N', '1 kN'),
    (0.0, 'N', '0 N'),
    (1.0e10, 'N/m', '10 GN/m'),
    (3.14159, '', '3.14'),
], ids=lambda v: str(v))
def test_quantity(value, unit, text):
    assert quantity(value, unit) == text


def test_effect_values_bic_percent_and_explained():
    assert effect_values('shaft_friction', {'c_f': 1707.7, 'b_f': 7.56e-11,
                                            'v_s': 9.96e-5}) == \
        'c_f 1.71 kN/m, b_f 0 N·s/m², v_s 99.6 µm/s'      # 7.6e-11 of a 1e8 range: 0
    assert effect_values('slow_relaxation', {'K2': 216.0, 'tau2': 4.3}) == 'K2 216 N/m, tau2 4.3 s'
    assert effect_values('not_an_effect', {'a': 12345.0}) == 'a 12300'
    assert delta_bic(-12345.67) == 'ΔBIC -12346' and delta_bic(9.2) == 'ΔBIC +9'
    assert percent(0.016243) == '1.62 %' and percent(0.91, 0) == '91 %'
    assert explained({'cutting': 0.995, 'fracture': -82.8}) == '100 % of cutting, fracture worse'
    assert explained({}) == 'nothing'
    assert count_text('joint refinement', 19, 30) == '19 model evaluations (budget 30)'
    assert count_text('fracture points', 3, 8) == '3 of 8 trials'


def test_step_is_a_string_with_its_count():
    s = step('screening', 3, 9, 'shaft_friction, ΔBIC -5')
    assert s == 'screening 3/9: shaft_friction, ΔBIC -5' and isinstance(s, str)
    assert (s.stage, s.done, s.total) == ('screening', 3, 9)
    again = pickle.loads(pickle.dumps(s))
    assert again == s and (again.stage, again.done, again.total) == ('screening', 3, 9)
    detail = step('c_f', detail='x', indent=1)
    assert detail == '  c_f: x' and (detail.stage, detail.total) == ('c_f', 0)
    assert Step('baseline fit').stage == 'baseline fit'


class Clock:
    """A clock the test moves by hand."""

    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def test_stage_lines_one_line_per_stage_with_counts_and_seconds():
    clock, out = Clock(), io.StringIO()
    with StageLines('identify', stream=out, heartbeat=30.0, clock=clock) as bar:
        bar.stage('fracture points')
        for k in range(1, 4):
            clock.now += 0.5
            bar.tick('fracture points', k, 3)
        bar.stage('deformation stage')
        clock.now += 2.0
        bar.stage('joint refinement')
        for k in range(1, 20):
            clock.now += 2.0            # 38 s: one heartbeat line after 30 s
            bar.tick('joint refinement', k, 30)
    assert out.getvalue().splitlines() == [
        'identify: [   0.0 s] fracture points',
        'identify: [   1.5 s]   fracture points: 3 of 3 trials in 1.5 s',
        'identify: [   1.5 s] deformation stage',
        'identify: [   3.5 s] joint refinement',
        'identify: [  33.5 s]   joint refinement: 15 model evaluations (budget 30) so far, 30.0 s',
        'identify: [  41.5 s]   joint refinement: 19 model evaluations (budget 30) in 38.0 s',
    ]
    quiet = io.StringIO()
    with StageLines(stream=quiet, quiet=True) as bar:
        bar.stage('fracture points')
        bar.tick('fracture points', 1, 1)
    assert quiet.getvalue() == ''


class Tty(io.StringIO):

    def isatty(self):
        return True


def test_progress_display_is_the_bar_on_a_terminal_and_lines_elsewhere():
    assert isinstance(progress_display(stream=Tty()), Progress)
    assert isinstance(progress_display(stream=io.StringIO()), StageLines)


def test_step_lines_prefix_the_seconds():
    clock, out = Clock(), io.StringIO()
    say = StepLines(stream=out, clock=clock)
    clock.now += 12.34
    say(step('round', 1, 3, 'null refit'))
    assert out.getvalue() == '[  12.3 s] round 1/3: null refit\n'
    StepLines(stream=out, quiet=True)('nothing')
    assert out.getvalue().count('\n') == 1


@pytest.fixture(scope='module')
def friction_bag(tmp_path_factory):
    """Three insertions at 200 Hz with shaft friction (c_f 3000 N/m), 0.5 N noise."""
    folder = tmp_path_factory.mktemp('progress')
    motion = folder / 'motion.yaml'
    motion.write_text(yaml.safe_dump({
        'rate_hz': 200, 'accel': 0.05, 'approach': 0.001,
        'insertions': [{'speed': f'{v} mm/min', 'depth': '16 mm', 'hold': 0.3, 'pause': 0.2}
                       for v in (100, 250, 500)]}))
    bag = folder / 'friction.mcap'
    assert cli(['simulate', '--params', 'sheep_cof_2019', '--motion', str(motion), '--out',
                str(bag), '--noise', '0.5', '--seed', '3',
                '--effect', 'shaft_friction=c_f=3000']) == 0
    return bag


def test_identify_through_a_pipe_prints_each_stage(friction_bag, tmp_path):
    out = subprocess.run(EXE + ['identify', str(friction_bag), '--out',
                                str(tmp_path / 'p.yaml')],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    lines = [ln for ln in out.stderr.splitlines() if ln.startswith('identify: [')]
    assert '\r' not in out.stderr
    assert lines[0].endswith('] fracture points')
    assert any(ln.endswith('fracture points: 3 of 3 trials in ' + ln.rsplit(' in ', 1)[-1])
               for ln in lines)
    assert any('joint refinement: ' in ln and 'model evaluations (budget' in ln for ln in lines)
    assert any(ln.endswith('] uncertainty') for ln in lines)


def test_diagnosis_steps_carry_counts(friction_bag):
    steps = []
    doc = run_diagnosis([str(friction_bag)], progress=steps.append,
                        candidates=['shaft_friction', 'sensor_delay'], calibration_sets=1)
    assert doc['verdict'] == 'missing_physics'
    assert all(isinstance(s, Step) for s in steps)
    assert [s.stage for s in steps[:3]] == ['baseline fit', 'baseline held-out predictions',
                                            'round']
    assert (steps[2].done, steps[2].total) == (1, 3)
    assert [(s.done, s.total) for s in steps if s.stage == 'screening'] == [(1, 2), (2, 2)]
    assert [(s.done, s.total) for s in steps if s.stage == 'clean set'] == [(1, 1)]
    assert steps[0] == 'baseline fit: 3 insertion(s), 6942 samples'
    assert 'held-out proof: shaft_friction' in steps
    assert not any('{' in s for s in steps), [s for s in steps if '{' in s]
    text = summary_text(doc)
    assert ', held-out ' in text and 'held-out NRMSD in ' in text and 'c_f ' in text
    assert 'in-sample' not in text


def test_diagnose_cli_no_heldout_says_in_sample_everywhere(friction_bag, tmp_path):
    report = tmp_path / 'report'
    out = subprocess.run(EXE + ['diagnose', str(friction_bag), '--json', str(tmp_path / 'd.json'),
                                '--candidates', 'shaft_friction', '--calibration-sets', '1',
                                '--report', str(report), '--no-heldout'],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    err = out.stderr
    assert '[   0.' in err and 'round 1/3: null refit' in err
    assert 'screening 1/1: shaft_friction, ΔBIC -' in err
    assert 'kN/m' in err and 'µm/s' in err and "{'" not in err
    assert 'in-sample proof: shaft_friction' in err
    assert 'baseline NRMSD ' in out.stdout and ', in-sample ' in out.stdout
    assert 'in-sample NRMSD in ' in out.stdout
    page = (report / 'index.html').read_text()
    assert 'in-sample NRMSD before' in page
    assert json.loads((tmp_path / 'd.json').read_text())['heldout'] == 'in-sample (--no-heldout)'
    for text in (err, out.stdout, page):
        assert 'held-out' not in text
