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

"""One diagnosis over a real LocalCluster of 2 worker processes (issue 27 item 2)."""

import json
from pathlib import Path
import time

import pytest

from tissue_force_ros.diagnose import mapping
from tissue_force_ros.diagnose.failures import collected, record_failure
from tissue_force_ros.diagnose.mapping import DaskMapper

#: the committed friction bag (five insertions, c_f = 2000 N/m hidden)
BAG = Path(__file__).resolve().parents[1] / 'bags' / 'sheep_friction.mcap'
CANDIDATES = ['shaft_friction', 'sensor_bias_drift']


@pytest.fixture(scope='module')
def client():
    """Yield a client of a LocalCluster of 2 worker processes, one thread each (the CLI's)."""
    from tissue_force_ros.batch.runner import dask_client
    with dask_client(workers=2, quiet=True) as c:
        yield c


def _first_last(k):
    """Item 0 finishes last."""
    time.sleep(0.4 if k == 0 else 0.0)
    return k * k


def _fails_at_two(k):
    if k == 2:
        raise FloatingPointError('fold 2')
    return k


def _records(k):
    time.sleep(0.3 if k == 0 else 0.0)
    record_failure('fold', f'e{k}', ValueError(k))
    return mapping.current() is mapping.serial   # a task maps nothing further


def test_the_mapper_keeps_the_items_order(client):
    """Results, a task's error and the failures it records come in the items' order."""
    m = DaskMapper(client)
    assert list(m(_first_last, range(5))) == [0, 1, 4, 9, 16]
    out = m(_fails_at_two, range(4))
    assert next(out) == 0 and next(out) == 1
    with pytest.raises(FloatingPointError, match='fold 2'):
        next(out)
    with collected() as failures:
        assert list(m(_records, range(3))) == [True] * 3
    assert [f['effect'] for f in failures] == ['e0', 'e1', 'e2']
    assert m.tasks == 12
    # the serial mapper is the builtin map: lazy, each item when the loop reaches it
    assert mapping.current() is mapping.serial is map
    with mapping.using(m):
        assert mapping.current() is m
    assert mapping.current() is map


def test_one_diagnosis_over_two_workers_concludes_as_one_process(client):
    """Same verdict, effects, parameters within their standard errors, failures."""
    from tissue_force_ros.bag.trials import load_trials
    from tissue_force_ros.diagnose.engine import diagnose_trials
    trials = load_trials([str(BAG)])[::2]    # three of its five insertions: 4 s in one process
    kw = {'candidates': CANDIDATES, 'calibration_sets': 2}
    one = diagnose_trials(trials, **kw)
    m = DaskMapper(client)
    spread = diagnose_trials(trials, mapper=m, **kw)
    assert m.tasks >= 6           # two screenings, joint fits and clean sets (one fold scored)
    assert spread['verdict'] == one['verdict'] == 'missing_physics'
    assert [f['effect'] for f in spread['findings']] == \
        [f['effect'] for f in one['findings']] == ['shaft_friction']
    for a, b in zip(one['findings'], spread['findings']):
        for key, se in a['parameter_stderr'].items():
            p = key.split('.', 1)[1]
            assert abs(b['parameters'][p] - a['parameters'][p]) <= se, key
        assert b['confidence'] > 0.5
    assert spread['failures'] == one['failures']
    assert [n['effect'] for n in spread['identifiability']] == \
        [n['effect'] for n in one['identifiability']]


def test_cli_diagnose_on_a_running_scheduler(client, tmp_path, capsys):
    """``diagnose --scheduler ADDRESS`` names the hidden friction."""
    from tissue_force_ros.cli.main import main as cli
    out = tmp_path / 'd.json'
    # (the screening, joint fits and the three scored held-out folds as tasks; no clean set)
    assert cli(['diagnose', str(BAG), '--json', str(out), '--candidates', ','.join(CANDIDATES),
                '--calibration-sets', '0', '--scheduler', client.scheduler.address,
                '--quiet']) == 0
    doc = json.loads(out.read_text())
    assert doc['verdict'] == 'missing_physics'
    assert doc['findings'][0]['effect'] == 'shaft_friction'
    assert doc['findings'][0]['parameters']['c_f'] == pytest.approx(2000.0, rel=0.10)
    assert doc['heldout'] == 'leave-one-insertion-out'
    assert cli(['diagnose', str(BAG), '--json', str(out), '--scheduler', 'tcp://x:1',
                '--workers', '2']) == 2
    assert '--workers sizes the LocalCluster' in capsys.readouterr().err
