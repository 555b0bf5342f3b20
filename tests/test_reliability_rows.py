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
One test per row of issue 23's table: ordinary mistakes and damaged files, as new users meet them.

Each test runs ``tissue-force`` in-process on a short simulated insertion (100 Hz, one
insertion: a fit takes about a second) and checks the exit code, the message (file, key,
value or byte offset named), that no Python traceback is printed and that no input changed.
Every one of them failed before the reliability work (an input replaced, a traceback, a
silent acceptance or a misleading message, as the row says).
"""

import json
import os
import shutil

import numpy as np
import pytest
from test_reliability_helpers import chunk_offsets, cli, no_traceback, sha, small_bag, variant
import yaml


@pytest.fixture(scope='module')
def base(tmp_path_factory):
    """Return the short simulated insertion every test starts from (read only)."""
    return small_bag(str(tmp_path_factory.mktemp('base')))


@pytest.fixture
def bag(base, tmp_path):
    """Return a private copy of the base bag."""
    dst = tmp_path / 'bag.mcap'
    shutil.copyfile(base, dst)
    return str(dst)


def _wrench(fn):
    def mutate(topic, values, stamps):
        if topic == '/tool/wrench':
            fn(values['force'])
    return mutate


def _strict_json(text):
    def refuse(token):
        raise ValueError(f'non-standard JSON token {token}')
    return json.loads(text, parse_constant=refuse)


# --- outputs never destroy inputs ------------------------------------------------------------

def test_identify_out_equal_to_the_bag_is_refused(bag):
    before = sha(bag)
    res = cli('identify', bag, '--out', bag)
    assert res.code == 2 and 'is also an input' in res.err and 'refusing' in res.err, res
    assert sha(bag) == before
    no_traceback(res)


def test_diagnose_json_equal_to_the_bag_is_refused(bag):
    before = sha(bag)
    res = cli('diagnose', bag, '--json', bag)
    assert res.code == 2 and 'is also an input' in res.err, res
    assert sha(bag) == before
    no_traceback(res)


def test_import_csv_out_equal_to_the_csv_is_refused(tmp_path):
    csv = tmp_path / 'run.csv'
    csv.write_text('time,fx,fy,fz,px,py,pz\n0,0,0,1,0,0,0\n0.01,0,0,1,0,0,0.001\n'
                   '0.02,0,0,1,0,0,0.002\n')
    before = sha(csv)
    res = cli('import-csv', csv, '--out', csv)
    assert res.code == 2 and 'is also an input' in res.err, res
    assert sha(csv) == before
    no_traceback(res)


def test_simulate_bad_axis_leaves_an_existing_bag_untouched(bag, tmp_path):
    before = sha(bag)
    motion = tmp_path / 'm.yaml'
    motion.write_text('insertions:\n  - {speed: 5 mm/s, depth: 10 mm}\n')
    res = cli('simulate', '--params', 'sheep_cof_2019', '--motion', motion, '--axis', '0 0 0',
              '--out', bag)
    assert res.code == 2 and '--axis' in res.err and 'zero vector' in res.err, res
    assert sha(bag) == before and os.path.getsize(bag) > 10_000
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith('.')] == []  # no temp
    no_traceback(res)


def test_identify_missing_out_folder_fails_before_the_fit(bag, tmp_path):
    res = cli('identify', bag, '--out', tmp_path / 'nodir' / 'p.yaml')
    assert res.code == 1 and 'does not exist' in res.err and 'nodir' in res.err, res
    assert '[[Fit Statistics]]' not in res.out and 'insertion(s)' not in res.err
    no_traceback(res)


# --- bad values inside good files ------------------------------------------------------------

def test_nan_force_samples_are_reported_and_left_out(bag, tmp_path):
    bad = variant(bag, str(tmp_path / 'nan5.mcap'),
                  _wrench(lambda f: f.__setitem__((slice(300, 305), 2), np.nan)))
    res = cli('info', bad)
    assert res.code == 0 and 'Insertions:        1' in res.out, res
    assert ' nan ' not in res.out and ' -   ' not in res.out          # a finite peak force
    assert '5 with NaN or inf (first: message 300)' in res.out
    res = cli('info', '--json', bad)
    doc = _strict_json(res.out)                           # never bare NaN tokens
    assert doc[0]['samples']['/tool/wrench']['nonfinite'] == 5
    assert doc[0]['samples']['/tool/wrench']['first_nonfinite'] == 300
    assert doc[0]['insertions'] and doc[0]['insertions'][0]['peak_force_n'] > 100
    before = sha(bad)
    res = cli('identify', bad, '--out', tmp_path / 'p.yaml', '--quiet')
    assert res.code == 0 and 'left out' in res.err, res
    assert 'Initial guess' not in res.text and (tmp_path / 'p.yaml').exists()
    res = cli('diagnose', bad, '--json', tmp_path / 'd.json', '--no-heldout', '--quiet')
    assert res.code == 0 and 'left out' in res.err, res
    _strict_json((tmp_path / 'd.json').read_text())
    assert sha(bad) == before
    no_traceback(res)


def test_non_finite_info_json_is_null_not_nan(tmp_path):
    from tissue_force_ros.cli.info import _strict
    doc = _strict({'peak_force_n': float('nan'), 'x': [float('inf'), 1.0], 'n': 3})
    assert doc == {'peak_force_n': None, 'x': [None, 1.0], 'n': 3}
    json.dumps(doc, allow_nan=False)


@pytest.mark.parametrize('case', ['inf', 'all_nan'])
def test_inf_or_every_force_nan_gives_no_traceback(bag, tmp_path, case):
    if case == 'inf':
        fn = _wrench(lambda f: f.__setitem__((400, 2), np.inf))
    else:
        fn = _wrench(lambda f: f.__setitem__(slice(None), np.nan))
    bad = variant(bag, str(tmp_path / f'{case}.mcap'), fn)
    for argv in (('identify', bad, '--out', tmp_path / 'p.yaml', '--quiet'),
                 ('diagnose', bad, '--json', tmp_path / 'd.json', '--no-heldout', '--quiet')):
        res = cli(*argv)
        no_traceback(res)
        if case == 'inf':
            assert res.code == 0 and '1 with NaN or inf (first: message 400)' in res.err, res
        else:
            assert res.code == 1 and 'too few to analyse' in res.err, res
            assert 'topic /tool/wrench' in res.err and not (tmp_path / 'p.yaml').exists()


def test_two_nan_pose_samples_keep_the_insertion(bag, tmp_path):
    def mutate(topic, values, stamps):
        if topic == '/tool/pose':
            values['position'][500:502, 2] = np.nan
    bad = variant(bag, str(tmp_path / 'posnan.mcap'), mutate)
    res = cli('info', bad)
    assert res.code == 0 and 'Insertions:        1' in res.out, res
    assert '/tool/pose: ' in res.out and '2 with NaN or inf (first: message 500)' in res.out
    res = cli('identify', bad, '--out', tmp_path / 'p.yaml', '--quiet')
    assert res.code == 0 and '1 insertion(s) in 1 bag(s)' in res.err, res
    no_traceback(res)


def test_stamps_out_of_order_are_counted_per_topic(bag, tmp_path):
    def mutate(topic, values, stamps):
        if topic == '/tool/twist':
            stamps[200] -= 10 ** 9
    bad = variant(bag, str(tmp_path / 'order.mcap'), mutate)
    res = cli('info', '--json', bad)
    twist = _strict_json(res.out)[0]['samples']['/tool/twist']
    assert twist['out_of_order'] == 1 and twist['first_out_of_order'] == 200, twist


def test_the_writer_refuses_non_finite_values_unless_asked(tmp_path):
    from tissue_force_ros.bag.writer import BagWriter
    target = tmp_path / 'w.mcap'
    target.write_bytes(b'old')
    with pytest.raises(ValueError, match='NaN or inf'):
        with BagWriter(target) as w:
            w.write_wrench('/tool/wrench', [1, 2], [[0, 0, np.nan], [0, 0, 1]])
    assert target.read_bytes() == b'old'


# --- damaged files ---------------------------------------------------------------------------

def test_flipped_bytes_one_message_with_the_offset_and_recover_everywhere(bag, tmp_path):
    chunked = variant(bag, str(tmp_path / 'chunked.mcap'), chunk_size=8000)
    offsets = chunk_offsets(chunked)
    assert len(offsets) > 4
    start, length = offsets[len(offsets) // 2]
    data = bytearray(open(chunked, 'rb').read())
    for k in range(20):
        data[start + length // 2 + k] ^= 0xFF
    flipped = tmp_path / 'flipped.mcap'
    flipped.write_bytes(bytes(data))
    before = sha(flipped)
    seen = set()
    for argv in (('info', flipped),
                 ('identify', flipped, '--out', tmp_path / 'p.yaml', '--quiet'),
                 ('diagnose', flipped, '--json', tmp_path / 'd.json', '--quiet'),
                 ('replay', flipped, '--quiet')):
        res = cli(*argv)
        no_traceback(res)
        assert res.code == 1, res
        line = res.err.splitlines()[0]
        assert f'byte {start}' in line and 'chunk CRC mismatch' in line, res
        assert 'the chunks read are intact' not in res.err and 'recover=True' not in res.err
        assert f'tissue-force {argv[0]} --recover' in res.err
        seen.add(line.split(': error: ', 1)[1])
    assert len(seen) == 1                                  # one consistent message
    res = cli('info', '--recover', flipped)
    assert res.code == 0 and f'byte {start}: chunk CRC mismatch' in res.out, res
    res = cli('identify', flipped, '--recover', '--out', tmp_path / 'p.yaml', '--quiet')
    assert 'recover mode: 1 damaged place(s) skipped' in res.err, res
    assert res.code in (0, 1) and 'error' not in res.err.replace('NRMSD', ''), res
    res = cli('diagnose', flipped, '--recover', '--json', tmp_path / 'd.json', '--no-heldout',
              '--quiet')
    assert 'recover mode' in res.err and res.code in (0, 1), res
    no_traceback(res)
    assert sha(flipped) == before


def test_flipped_bytes_in_an_index_record_are_located_too(bag, tmp_path):
    """Damage between the chunks (a message index) gets the same one message, with its offset."""
    chunked = variant(bag, str(tmp_path / 'chunked.mcap'), chunk_size=8000)
    start, length = chunk_offsets(chunked)[2]
    index = start + length                    # the chunk's message index records follow it
    data = bytearray(open(chunked, 'rb').read())
    for k in range(20):
        data[index + 30 + k] ^= 0xFF
    flipped = tmp_path / 'index_flipped.mcap'
    flipped.write_bytes(bytes(data))
    before = sha(flipped)
    seen = set()
    for argv in (('info', flipped),
                 ('identify', flipped, '--out', tmp_path / 'p.yaml', '--quiet'),
                 ('diagnose', flipped, '--json', tmp_path / 'd.json', '--quiet'),
                 ('replay', flipped, '--quiet')):
        res = cli(*argv)
        no_traceback(res)
        assert res.code == 1, res
        line = res.err.splitlines()[0]
        assert f'byte {index}: damaged: message index of the chunk at byte {start}' in line, res
        assert 'the chunks read are intact' not in res.err and 'recover=True' not in res.err
        seen.add(line.split(': error: ', 1)[1])
    assert len(seen) == 1                                  # one consistent message
    res = cli('info', '--recover', flipped)
    assert res.code == 0 and f'byte {index}: message index' in res.out, res
    res = cli('identify', flipped, '--recover', '--out', tmp_path / 'p.yaml', '--quiet')
    assert res.code == 0 and 'recover mode: 1 damaged place(s) skipped' in res.err, res
    assert (tmp_path / 'p.yaml').exists() and sha(flipped) == before
    no_traceback(res)


def test_replay_has_recover():
    res = cli('replay', '--help')
    assert res.code == 0 and '--recover' in res.out and 'intact' in res.out


def test_replay_recover_of_a_bag_cut_before_its_first_chunk_is_an_error_line(bag, tmp_path):
    """Found by the property-based test: 'replay: ...: nothing to replay', no error line."""
    chunked = variant(bag, str(tmp_path / 'chunked.mcap'), chunk_size=8000)
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(open(chunked, 'rb').read()[:chunk_offsets(chunked)[0][0]])
    res = cli('replay', cut, '--recover', '--quiet')
    assert res.code == 1 and 'tissue-force replay: error: ' in res.err, res
    assert 'nothing to replay' in res.err
    no_traceback(res)


def test_the_replay_ros_executable_reports_errors_in_one_line(tmp_path):
    """``ros2 run tissue_force_ros replay``: the same one line as ``tissue-force replay``."""
    import contextlib
    import io
    from tissue_force_ros.cli.replay import main as replay_main
    for argv, code, words in (([str(tmp_path / 'missing.mcap')], 1, 'no such file'),
                              ([__file__, '--rate', '-1'], 2, '--rate -1.0: must be > 0')):
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            got = replay_main(argv)
        assert got == code and 'replay: error: ' in err.getvalue(), (argv, err.getvalue())
        assert words in err.getvalue() and 'Traceback' not in err.getvalue()


# --- quality gates ---------------------------------------------------------------------------

def test_no_contact_writes_no_parameter_file_and_no_verdict(bag, tmp_path):
    rng = np.random.default_rng(0)
    flat = variant(bag, str(tmp_path / 'flat.mcap'),
                   _wrench(lambda f: f.__setitem__(slice(None), rng.normal(0, 0.05, f.shape))))
    out = tmp_path / 'p.yaml'
    res = cli('identify', flat, '--out', out, '--quiet')
    assert res.code == 1 and 'no contact' in res.err and 'not written' in res.err, res
    assert not out.exists()
    res = cli('diagnose', flat, '--json', tmp_path / 'd.json', '--quiet')
    assert res.code == 1 and 'cannot judge' in res.err, res
    assert 'nothing is missing' not in res.text and not (tmp_path / 'd.json').exists()
    res = cli('identify', flat, '--out', out, '--force', '--quiet')
    assert res.code == 0 and '(forced)' in res.out, res
    doc = yaml.safe_load(out.read_text())
    fit = doc['force_node']['ros__parameters']['fit']
    assert fit['forced'] is True and any('no contact' in r for r in fit['forced_reasons'])
    no_traceback(res)


def test_gates_refuse_a_broken_rule_and_a_poor_fit():
    from tissue_force_ros.cli.quality import fit_problems
    from tissue_force_ros.model.presets import load_preset
    _, params = load_preset('sheep_cof_2019')
    assert fit_problems('three_phase', params, {}, [], nrmsd=0.01) == []
    bad = params.__class__(**{**params.to_dict(), 'fs_coeffs': [-8779.0, 0.0, 0.0]})
    problems = fit_problems('three_phase', bad, {}, [], nrmsd=0.9)
    assert any('rule broken' in p and 'a1' in p for p in problems), problems
    assert any('NRMSD 90.0 %' in p for p in problems), problems


def test_an_evaluation_budget_is_explained_not_a_failure():
    from types import SimpleNamespace
    from tissue_force_ros.cli.identify import _budget_note
    from tissue_force_ros.cli.identify import _budget_line
    msg = 'The maximum number of function evaluations is exceeded.'
    fit = SimpleNamespace(message=msg, nrmsd=0.01, noise_n=0.05)
    flat = SimpleNamespace(f=np.array([0.0, 4.0]))            # RMSD 0.04 N: at the noise
    note = _budget_note(fit, [flat])
    assert 'not a failure' in note and '1.00 %' in note and 'reached the noise' in note, note
    steep = SimpleNamespace(f=np.array([0.0, 40.0]))           # RMSD 0.4 N: 8 times the noise
    assert '8.0 times the noise' in _budget_note(fit, [steep])
    assert _budget_note(SimpleNamespace(message='`ftol` termination', nrmsd=0.01)) == ''
    line = _budget_line(f'    success    = False ({msg})', fit)
    assert 'False' not in line and 'evaluation budget reached' in line


# --- strict inputs ---------------------------------------------------------------------------

def _simulate(tmp_path, motion_text, *extra):
    motion = tmp_path / 'motion.yaml'
    motion.write_text(motion_text)
    out = tmp_path / 'out.mcap'
    res = cli('simulate', '--params', 'sheep_cof_2019', '--motion', motion, '--out', out,
              *extra)
    no_traceback(res)
    return res, out


@pytest.mark.parametrize('text,expected', [
    ("insertions:\n  - {speed: '5 mm/s', hold: 0.3}\n", 'depth is missing'),
    ('- 1\n- 2\n', 'not a list'),
    ('insertions: 7\n', 'insertions = 7'),
    ('insertions: [ {\n', 'not valid YAML'),
])
def test_motion_structure_errors_are_messages(tmp_path, text, expected):
    res, out = _simulate(tmp_path, text)
    assert res.code in (1, 2) and expected in res.err and 'motion.yaml' in res.err, res
    assert not out.exists()


@pytest.mark.parametrize('item,expected', [
    ("{speed: '5 N', depth: '15 mm'}", "'N' is not a unit of speed"),
    ("{speed: '5 mm/s', dpeth: '15 mm'}", "unknown key 'dpeth' (did you mean 'depth'?)"),
    ("{speed: '5 mm/s', depth: '15 mm', retract_speed: -5 mm/s}", 'retract_speed'),
])
def test_motion_values_accepted_silently_before_are_refused(tmp_path, item, expected):
    res, out = _simulate(tmp_path, f'insertions:\n  - {item}\n')
    assert res.code in (1, 2) and expected in res.err, res
    assert not out.exists()
    res, out = _simulate(tmp_path, 'repeats: 0\ninsertions:\n  - {speed: 5 mm/s, depth: 5 mm}\n')
    assert res.code in (1, 2) and 'repeats = 0' in res.err, res


@pytest.mark.parametrize('item,extra,expected', [
    ("{speed: fast, depth: '15 mm'}", (), "insertions[0]: speed = 'fast'"),
    ("{speed: .nan, depth: '15 mm'}", (), 'speed = nan: not a finite number'),
    ("{speed: 5 mm/s, depth: '15 mm'}", ('--noise', '-1'), '--noise -1.0: must be >= 0'),
])
def test_bad_values_name_the_file_key_or_option(tmp_path, item, extra, expected):
    res, _ = _simulate(tmp_path, f'insertions:\n  - {item}\n', *extra)
    assert res.code in (1, 2) and expected in res.err, res
    assert extra or 'motion.yaml: insertions[0]: speed = ' in res.err, res  # file and key
    assert 'could not convert' not in res.err and 'scale < 0' not in res.err


def test_unknown_candidates_and_effects_list_the_valid_names(bag, tmp_path):
    res = cli('diagnose', bag, '--json', tmp_path / 'd.json', '--candidates', 'bogus_effect')
    assert res.code == 2 and "unknown effect 'bogus_effect'" in res.err, res
    assert 'shaft_friction' in res.err and 'no starting values' not in res.err
    res, _ = _simulate(tmp_path, 'insertions:\n  - {speed: 5 mm/s, depth: 5 mm}\n',
                       '--effect', 'shaft_frction=c_f=1')
    assert res.code == 2 and "did you mean 'shaft_friction'?" in res.err, res


def test_a_parameter_file_holding_only_k1_is_refused(tmp_path):
    p = tmp_path / 'k1.yaml'
    p.write_text('force_node:\n  ros__parameters:\n    model: three_phase\n'
                 '    three_phase:\n      K1: 100.0\n')
    res = cli('check-params', p)
    assert res.code == 1 and 'missing parameter(s) fs_coeffs' in res.err, res
    assert 'No physical rule is broken' not in res.out
    p.write_text('force_node:\n  ros__parameters:\n    model: three_phase\n'
                 '    three_phase: {fs_coef: [1, 2, 3]}\n')
    res = cli('check-params', p)
    assert res.code == 1 and "did you mean 'fs_coeffs'" in res.err, res
    no_traceback(res)


@pytest.mark.parametrize('rows,code,expected', [
    (['0,0,0,1,0,0,0', '0.01,0,0,1,0,0,0.001', '0.01,0,0,1,0,0,0.002'], 1,
     'repeats at data row 4'),
    (['0,0,0,1,0,0,0', '0.01,0,0,1,0,0,nan', '0.02,0,0,1,0,0,0.002', '0.03,0,0,1,0,0,0.003'], 0,
     '1 of 4 rows with a missing or non-finite position (first: data row 3)'),
    (['0,0,0,1,0,0,0', '0.01,0,0,1,0,0,1e308', '0.02,0,0,1,0,0,0.002'], 1,
     "data row 3, column 'pz': position 1e+308 m is implausible"),
])
def test_csv_repeated_stamps_nan_and_huge_positions(tmp_path, rows, code, expected):
    csv = tmp_path / 'lab.csv'
    csv.write_text('time,fx,fy,fz,px,py,pz\n' + '\n'.join(rows) + '\n')
    out = tmp_path / 'lab.mcap'
    res = cli('import-csv', csv, '--out', out)
    assert res.code == code and expected in res.err, res
    assert out.exists() == (code == 0)
    no_traceback(res)


def test_effects_module_says_it_runs_code():
    res = cli('diagnose', '--help')
    text = ' '.join(res.out.split())
    assert res.code == 0 and "RUNS THE MODULE'S CODE" in text and 'trust' in text
    docs = os.path.join(os.path.dirname(__file__), '..', 'docs', 'custom_effects.md')
    with open(docs, encoding='utf-8') as fh:
        section = fh.read().split('## 4. In `tissue-force diagnose`')[1]
    section = ' '.join(section.split())
    assert 'Importing the module runs its code' in section and 'you trust' in section
