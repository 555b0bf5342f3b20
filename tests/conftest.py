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
Shared pytest fixtures.

ROS domain isolation: several ROS graphs may run on one machine at once (a test run, a benchmark,
an outside check). Each pytest session therefore gets its own random ``ROS_DOMAIN_ID`` in 0-101
(under pytest-xdist, ``make test``'s two workers: one draw per run from the run's id, the
workers on consecutive domains, so they never share a graph) and discovery limited to this host
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``; the older
``ROS_LOCALHOST_ONLY`` is deprecated in Jazzy and warns). The variables are set for the whole
session, before any test runs, so every ``rclpy.init()`` and every subprocess a test starts
share the session's domain. Tests must not call ``rclpy.init()`` at import time.
"""

import os
import random

import pytest


def _domain_id():
    """Return the session's ROS domain in 0-101: random; xdist worker k of a run gets base + k."""
    run, worker = os.environ.get('PYTEST_XDIST_TESTRUNUID'), os.environ.get('PYTEST_XDIST_WORKER')
    if not run or not worker:
        return random.SystemRandom().randint(0, 101)
    base = random.Random(run).randint(0, 101)
    return (base + int(worker.removeprefix('gw'))) % 102


#: The session's ROS domain, drawn once per pytest process (each xdist worker has its own).
ROS_DOMAIN_ID = _domain_id()


def pytest_report_header(config):
    """Show the ROS domain of this session in pytest's header."""
    return f'ROS_DOMAIN_ID={ROS_DOMAIN_ID}, ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST'


@pytest.fixture(scope='session', autouse=True)
def ros_domain():
    """Give the session its own ROS domain on localhost; restore the environment afterwards."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv('ROS_DOMAIN_ID', str(ROS_DOMAIN_ID))
        mp.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        mp.delenv('ROS_LOCALHOST_ONLY', raising=False)
        mp.delenv('ROS_STATIC_PEERS', raising=False)
        yield ROS_DOMAIN_ID


@pytest.fixture(scope='session')
def setup_kwargs():
    """Return the keyword arguments setup.py passes to setuptools.setup (run, not installed)."""
    import os
    import runpy
    import setuptools

    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    got, saved, cwd = {}, setuptools.setup, os.getcwd()
    setuptools.setup = lambda **kw: got.update(kw)
    try:
        os.chdir(repo)
        runpy.run_path(os.path.join(repo, 'setup.py'), run_name='__main__')
    finally:
        setuptools.setup = saved
        os.chdir(cwd)
    return got


#: Test files that run longest (a module fixture of diagnoses), longest first: collected first,
#: so that pytest-xdist's two workers start on them and end together instead of one worker
#: taking the last long file alone.
LONGEST_FIRST = ('test_outside_recordings.py', 'test_concealed.py', 'test_diagnose_layered.py',
                 'test_reliability_fuzz.py', 'test_motion_scan.py', 'test_replay.py',
                 'test_batch.py', 'test_diagnose.py', 'test_identify_actions.py')


def pytest_configure(config):
    """Register the ``live_timing`` marker and the lint markers of ament's linters."""
    config.addinivalue_line(
        'markers', 'live_timing: a live ROS graph timed against the wall clock; make test runs '
                   'these in a pytest run of their own before the rest, with nothing beside them')
    config.addinivalue_line('markers', 'linter: a lint check (tests/test_lint.py)')
    config.addinivalue_line('markers', 'flake8: the ament_flake8 rules')
    config.addinivalue_line('markers', 'pep257: the ament_pep257 rules')


def pytest_collection_modifyitems(session, config, items):
    """Put the files of :data:`LONGEST_FIRST` first (in that order), the rest as collected."""
    rank = {name: k for k, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))
