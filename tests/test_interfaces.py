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
Tests of the interface package tissue_force_msgs and of interfaces/topics.yaml.

The ROS tests run on a live graph (rmw_fastrtps_cpp) in the session's own ROS domain
(tests/conftest.py); nothing is mocked.
"""

import importlib.resources
import os
import pathlib
import shutil
import subprocess
import sys
import time
import uuid

import pytest
from tissue_force_ros import interfaces
import yaml

REPO = pathlib.Path(__file__).resolve().parent.parent
TIMEOUT_S = 15.0

PHASE_CONSTANTS = [
    ('FREE', 0), ('DEFORMATION', 1), ('CUTTING', 2), ('BEHIND_FRONT', 3), ('EXITED', 4),
    ('PUNCTURING', 5), ('STALE', 6),
]
EVENT_CONSTANTS = [
    ('FRACTURE', 0), ('PUNCTURE', 1), ('EXIT', 2), ('RESET', 3), ('FAULT', 4), ('STALE', 5),
    ('RECOVERED', 6), ('CONTACT', 7),
]
PHASE_FIELDS = {
    'header': 'std_msgs/Header', 'phase': 'uint8', 'phase_name': 'string', 'model': 'string',
    'layer': 'int32', 'depth': 'double', 'velocity': 'double', 'force': 'double',
}
EVENT_FIELDS = {
    'header': 'std_msgs/Header', 'kind': 'uint8', 'kind_name': 'string', 'layer': 'int32',
    'depth': 'double', 'velocity': 'double', 'force': 'double', 'detail': 'string',
}

# (node, key, name, type, direction, reliability, durability, history, depth): the brief's table.
EXPECTED_ENTRIES = [
    ('force_node', 'pose', 'tool/pose', 'geometry_msgs/msg/PoseStamped', 'in',
     'best_effort', 'volatile', 'keep_last', 10),
    ('force_node', 'twist', 'tool/twist', 'geometry_msgs/msg/TwistStamped', 'in',
     'best_effort', 'volatile', 'keep_last', 10),
    ('force_node', 'wrench', 'tissue_force/wrench', 'geometry_msgs/msg/WrenchStamped', 'out',
     'reliable', 'volatile', 'keep_last', 10),
    ('force_node', 'phase', 'tissue_force/phase', 'tissue_force_msgs/msg/Phase', 'out',
     'reliable', 'transient_local', 'keep_last', 1),
    ('force_node', 'events', 'tissue_force/events', 'tissue_force_msgs/msg/Event', 'out',
     'reliable', 'volatile', 'keep_last', 100),
    ('force_node', 'diagnostics', '/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', 'out',
     'reliable', 'volatile', 'keep_last', 10),
    ('force_node', 'reset', '~/reset', 'std_srvs/srv/Trigger', 'in',
     'reliable', 'volatile', 'keep_last', 10),
    ('force_node', 'set_preset', '~/set_preset', 'tissue_force_msgs/srv/SetPreset', 'in',
     'reliable', 'volatile', 'keep_last', 10),
    ('identify_node', 'fit', '~/fit', 'std_srvs/srv/Trigger', 'in',
     'reliable', 'volatile', 'keep_last', 10),
    ('identify_node', 'diagnose', '~/diagnose', 'std_srvs/srv/Trigger', 'in',
     'reliable', 'volatile', 'keep_last', 10),
    ('identify_node', 'result', '~/result', 'std_msgs/msg/String', 'out',
     'reliable', 'transient_local', 'keep_last', 1),
    ('replay', 'clock', '/clock', 'rosgraph_msgs/msg/Clock', 'out',
     'reliable', 'volatile', 'keep_last', 10),
    ('replay', 'wrench', 'tool/wrench', 'geometry_msgs/msg/WrenchStamped', 'out',
     'reliable', 'volatile', 'keep_last', 10),
]


# --- tissue_force_msgs ---------------------------------------------------------------------------

def test_msgs_import_with_c_typesupport():
    from rclpy.type_support import check_for_type_support
    from tissue_force_msgs.msg import Event, Phase
    from tissue_force_msgs.srv import SetPreset

    for cls in (Phase, Event, SetPreset):
        check_for_type_support(cls)  # raises UnsupportedTypeSupport without the compiled part


@pytest.mark.parametrize('name,value', PHASE_CONSTANTS, ids=[c[0] for c in PHASE_CONSTANTS])
def test_phase_constant(name, value):
    from tissue_force_msgs.msg import Phase

    assert getattr(Phase, name) == value


@pytest.mark.parametrize('name,value', EVENT_CONSTANTS, ids=[c[0] for c in EVENT_CONSTANTS])
def test_event_constant(name, value):
    from tissue_force_msgs.msg import Event

    assert getattr(Event, name) == value


def test_message_fields():
    from tissue_force_msgs.msg import Event, Phase

    assert Phase.get_fields_and_field_types() == PHASE_FIELDS
    assert Event.get_fields_and_field_types() == EVENT_FIELDS


def test_set_preset_fields():
    from tissue_force_msgs.srv import SetPreset

    assert SetPreset.Request.get_fields_and_field_types() == {'preset': 'string'}
    assert SetPreset.Response.get_fields_and_field_types() == {
        'success': 'boolean', 'message': 'string'}


# --- live graph ----------------------------------------------------------------------------------

@pytest.fixture
def context():
    """Yield an initialised rclpy context of its own, shut down afterwards."""
    import rclpy

    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


def _spin_until(executor, predicate, timeout_s=TIMEOUT_S):
    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    return predicate()


def _phase_message(frame_id):
    from tissue_force_msgs.msg import Phase

    msg = Phase(phase=Phase.CUTTING, phase_name='CUTTING', model='three_phase', layer=-1,
                depth=0.0042, velocity=0.0015, force=12.5)
    msg.header.frame_id = frame_id
    msg.header.stamp.sec = 17
    return msg


def test_phase_latched_for_late_subscriber(context):
    """A Phase published before a transient_local subscriber exists still reaches it."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from tissue_force_msgs.msg import Phase

    entry = interfaces.topic('force_node', 'phase')
    qos = interfaces.qos_profile(entry)
    tag = f'test_{uuid.uuid4().hex}'
    pub_node = rclpy.create_node('phase_pub_' + tag[-8:], context=context)
    sub_node = rclpy.create_node('phase_sub_' + tag[-8:], context=context)
    executor = SingleThreadedExecutor(context=context)
    try:
        pub = pub_node.create_publisher(Phase, entry['name'], qos)
        sent = _phase_message(tag)
        pub.publish(sent)

        latched, volatile = [], []
        sub_node.create_subscription(
            Phase, entry['name'],
            lambda m: latched.append(m) if m.header.frame_id == tag else None, qos)
        volatile_qos = interfaces.qos_profile(dict(interfaces.qos_profiles()['latched'],
                                                   durability='volatile'))
        sub_node.create_subscription(
            Phase, entry['name'],
            lambda m: volatile.append(m) if m.header.frame_id == tag else None, volatile_qos)
        executor.add_node(pub_node)
        executor.add_node(sub_node)

        assert _spin_until(executor, lambda: latched), 'latched Phase not received'
        assert latched[0] == sent
        _spin_until(executor, lambda: volatile, timeout_s=0.5)
        assert volatile == [], 'a volatile late subscriber must not get the old sample'
    finally:
        executor.shutdown()
        pub_node.destroy_node()
        sub_node.destroy_node()


PUBLISHER_SCRIPT = """
import sys, time
import rclpy
from tissue_force_ros import interfaces
from tissue_force_msgs.msg import Phase
rclpy.init()
node = rclpy.create_node('phase_pub_' + sys.argv[1][-8:])
entry = interfaces.topic('force_node', 'phase')
pub = node.create_publisher(Phase, entry['name'], interfaces.qos_profile(entry))
msg = Phase(phase=Phase.PUNCTURING, phase_name='PUNCTURING', model='layered', layer=2,
            depth=0.031, velocity=0.0005, force=8.25)
msg.header.frame_id = sys.argv[1]
pub.publish(msg)
print('published', flush=True)
deadline = time.monotonic() + float(sys.argv[2])
while time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.1)
node.destroy_node()
rclpy.try_shutdown()
"""


def test_phase_between_processes(context):
    """A Phase from another process arrives typed, after a late transient_local subscription."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from tissue_force_msgs.msg import Phase

    tag = f'test_{uuid.uuid4().hex}'
    proc = subprocess.Popen([sys.executable, '-c', PUBLISHER_SCRIPT, tag, str(TIMEOUT_S + 5)],
                            stdout=subprocess.PIPE, text=True, env=dict(os.environ))
    node = rclpy.create_node('phase_sub_' + tag[-8:], context=context)
    executor = SingleThreadedExecutor(context=context)
    try:
        assert proc.stdout.readline().strip() == 'published'
        got = []
        entry = interfaces.topic('monitor', 'phase')
        node.create_subscription(Phase, entry['name'],
                                 lambda m: got.append(m) if m.header.frame_id == tag else None,
                                 interfaces.qos_profile(entry))
        executor.add_node(node)
        assert _spin_until(executor, lambda: got), 'Phase from the other process not received'
        assert (got[0].phase, got[0].model, got[0].layer) == (Phase.PUNCTURING, 'layered', 2)
        assert got[0].depth == 0.031 and got[0].force == 8.25
    finally:
        executor.shutdown()
        node.destroy_node()
        proc.terminate()
        proc.wait(timeout=10)


def test_set_preset_service_round_trip(context):
    """The custom service type works end to end (server and client on the graph)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from tissue_force_msgs.srv import SetPreset

    entry = interfaces.topic('force_node', 'set_preset')
    suffix = uuid.uuid4().hex[:8]
    server = rclpy.create_node('preset_server_' + suffix, context=context)
    client_node = rclpy.create_node('preset_client_' + suffix, context=context)
    executor = SingleThreadedExecutor(context=context)

    def serve(request, response):
        response.success = request.preset == 'sheep_cof_2019'
        response.message = f'loaded {request.preset}'
        return response

    try:
        server.create_service(SetPreset, entry['name'], serve,
                              qos_profile=interfaces.qos_profile(entry))
        name = interfaces.full_name(dict(entry, node=server.get_name()))
        client = client_node.create_client(SetPreset, name,
                                           qos_profile=interfaces.qos_profile(entry))
        executor.add_node(server)
        executor.add_node(client_node)
        assert _spin_until(executor, client.service_is_ready), f'{name} not found'
        future = client.call_async(SetPreset.Request(preset='sheep_cof_2019'))
        assert _spin_until(executor, future.done)
        assert future.result().success is True
        assert future.result().message == 'loaded sheep_cof_2019'
    finally:
        executor.shutdown()
        server.destroy_node()
        client_node.destroy_node()


# --- topics.yaml and its loader ------------------------------------------------------------------

def test_topics_file_parses_and_is_shipped():
    shipped = importlib.resources.files('tissue_force_ros.interfaces') / 'topics.yaml'
    assert shipped.is_file()
    nodes = interfaces.load_topics()
    assert set(nodes) == {'force_node', 'identify_node', 'replay', 'monitor'}
    assert all(e['direction'] in ('in', 'out') for e in interfaces.entries())


@pytest.mark.parametrize('node,key,name,type_name,direction,reliability,durability,history,depth',
                         EXPECTED_ENTRIES, ids=[f'{e[0]}.{e[1]}' for e in EXPECTED_ENTRIES])
def test_entry(node, key, name, type_name, direction, reliability, durability, history, depth):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy

    entry = interfaces.topic(node, key)
    assert (entry['name'], entry['type'], entry['direction']) == (name, type_name, direction)
    assert (entry['reliability'], entry['durability'], entry['history'], entry['depth']) == (
        reliability, durability, history, depth)
    qos = interfaces.qos_profile(entry)
    assert qos.reliability == ReliabilityPolicy[reliability.upper()]
    assert qos.durability == DurabilityPolicy[durability.upper()]
    assert qos.history == HistoryPolicy[history.upper()]
    assert qos.depth == depth


@pytest.mark.parametrize('entry', interfaces.entries(), ids=lambda e: f'{e["node"]}.{e["key"]}')
def test_every_type_imports(entry):
    from rclpy.type_support import check_for_type_support

    cls = interfaces.msg_type(entry)
    check_for_type_support(cls)
    package, kind, name = entry['type'].split('/')
    assert (cls.__module__.split('.')[0], cls.__name__) == (package, name)
    assert hasattr(cls, 'Request') == (kind == 'srv') == (entry['kind'] == 'service')


@pytest.mark.parametrize('profile', sorted(interfaces.qos_profiles()))
def test_every_qos_name_maps_to_profile(profile):
    from rclpy.qos import QoSProfile

    qos = interfaces.qos_profile(profile)
    assert isinstance(qos, QoSProfile)
    assert qos.depth == interfaces.qos_profiles()[profile]['depth']


def test_every_entry_has_units_and_description():
    for e in interfaces.entries():
        assert isinstance(e['units'], dict), e
        assert e['description'], e
    assert interfaces.topic('force_node', 'phase')['units'] == {
        'depth': 'm', 'velocity': 'm/s', 'force': 'N'}


def test_full_name_expands_private_names():
    entry = interfaces.topic('force_node', 'reset')
    assert interfaces.full_name(entry) == '/force_node/reset'
    assert interfaces.full_name(entry, '/rig1') == '/rig1/force_node/reset'
    assert interfaces.full_name(interfaces.topic('replay', 'clock'), '/rig1') == '/clock'


def test_topic_names_are_relative_but_diagnostics_and_clock():
    """Every topic moves with the node's namespace; /diagnostics and /clock are graph-wide."""
    absolute = {(e['node'], e['key']) for e in interfaces.entries()
                if e['kind'] == 'topic' and e['name'].startswith('/')}
    assert absolute == {('force_node', 'diagnostics'), ('monitor', 'diagnostics'),
                        ('replay', 'clock')}
    assert all(e['name'] in ('/diagnostics', '/clock') for e in interfaces.entries()
               if (e['node'], e['key']) in absolute)
    assert all(e['name'].startswith('~/') for e in interfaces.entries()
               if e['kind'] == 'service')
    wrench = interfaces.topic('force_node', 'wrench')
    assert interfaces.full_name(wrench) == '/tissue_force/wrench'
    assert interfaces.full_name(wrench, '/psm1') == '/psm1/tissue_force/wrench'
    assert interfaces.full_name(interfaces.topic('force_node', 'diagnostics'),
                                '/psm1') == '/diagnostics'


def test_unknown_names_raise_key_error():
    with pytest.raises(KeyError, match='no node'):
        interfaces.topic('no_such_node', 'pose')
    with pytest.raises(KeyError, match='has no topic or service'):
        interfaces.topic('force_node', 'no_such_key')
    with pytest.raises(KeyError, match='no QoS profile'):
        interfaces.qos_profile('no_such_profile')


def test_loader_imports_no_rclpy():
    code = ('import sys, tissue_force_ros.interfaces as i; i.load_topics(); '
            "sys.exit('rclpy' in sys.modules)")
    assert subprocess.run([sys.executable, '-c', code], timeout=60).returncode == 0


def _mutate(doc, path, value):
    target = doc
    for part in path[:-1]:
        target = target[part]
    target[path[-1]] = value


BROKEN = [
    (('schema',), 'other/1', 'schema'),
    (('qos_profiles', 'latched', 'durability'), 'sticky', 'durability'),
    (('qos_profiles', 'events', 'depth'), 0, 'depth'),
    (('nodes', 'force_node', 'topics', 'pose', 'qos'), 'fast', 'unknown QoS profile'),
    (('nodes', 'force_node', 'topics', 'pose', 'direction'), 'both', 'direction'),
    (('nodes', 'force_node', 'topics', 'pose', 'type'), 'geometry_msgs/PoseStamped', 'form'),
    (('nodes', 'force_node', 'topics', 'pose', 'type'), 'std_srvs/srv/Trigger', 'does not fit'),
    (('nodes', 'force_node', 'topics', 'pose', 'units'), {'pose.position': None}, 'units'),
    (('nodes', 'force_node', 'topics', 'pose', 'topic'), '/x', 'unknown'),
]


@pytest.mark.parametrize('path,value,message', BROKEN, ids=['.'.join(b[0][-2:]) for b in BROKEN])
def test_invalid_file_is_rejected(tmp_path, path, value, message):
    doc = yaml.safe_load(pathlib.Path(interfaces.TOPICS_FILE).read_text())
    _mutate(doc, path, value)
    broken = tmp_path / 'topics.yaml'
    broken.write_text(yaml.safe_dump(doc))
    with pytest.raises(ValueError, match=message):
        interfaces.load_topics(broken)


# --- colcon --------------------------------------------------------------------------------------

COLCON = shutil.which('colcon', path=os.path.dirname(sys.executable))
needs_colcon = pytest.mark.skipif(
    COLCON is None, reason='colcon not installed in this venv (make venv installs it)')


@needs_colcon
def test_colcon_lists_both_packages():
    """Colcon finds the ament_python package at the root and, when named, msg_specs/."""
    out = subprocess.run([COLCON, 'list', '--base-paths', '.', 'msg_specs'], cwd=REPO,
                         capture_output=True, text=True, timeout=120, check=True).stdout
    listed = {line.split('\t')[0]: line.split('\t')[2] for line in out.splitlines() if line}
    assert listed == {'tissue_force_ros': '(ros.ament_python)',
                      'tissue_force_msgs': '(ros.ament_cmake)'}


@needs_colcon
def test_colcon_workspace_build(tmp_path):
    """The workspace command of docs/build.md builds both packages (about 20 s here)."""
    src = tmp_path / 'src' / 'tissue_force_ros'
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(
        '.venv', '.git', 'build', 'install', 'log', '*.egg-info', '__pycache__', '.*_cache',
        '.hypothesis', 'demo_out', 'out', 'bags'))
    env = dict(os.environ, AMENT_PREFIX_PATH=sys.prefix, CMAKE_PREFIX_PATH=sys.prefix)
    subprocess.run(
        [COLCON, 'build', '--base-paths', 'src', 'src/tissue_force_ros/msg_specs',
         '--cmake-args', f'-DPython3_EXECUTABLE={sys.executable}', '-DBUILD_TESTING=OFF'],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600, check=True)
    check = ('. install/setup.sh && "$0" -c "import tissue_force_msgs.msg as m, '
             'tissue_force_ros.interfaces as i; print(m.__file__); print(i.TOPICS_FILE); '
             'from rclpy.type_support import check_for_type_support; '
             'check_for_type_support(m.Phase)"')
    out = subprocess.run(['sh', '-c', check, sys.executable], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=120, check=True).stdout
    msgs_file, topics_file = out.split()
    assert msgs_file.startswith(str(tmp_path / 'install' / 'tissue_force_msgs'))
    assert topics_file.startswith(str(tmp_path / 'install' / 'tissue_force_ros'))
    # where ros2 launch / ros2 run look: share/<pkg>/launch, share/<pkg>/config, lib/<pkg>
    prefix = tmp_path / 'install' / 'tissue_force_ros'
    share = prefix / 'share' / 'tissue_force_ros'
    assert sorted(p.name for p in (share / 'launch').iterdir()) == [
        'force_node.launch.py', 'offline.launch.py', 'two_arms.launch.py']
    assert (share / 'config' / 'force_node.yaml').is_file()
    assert (share / 'LICENSE').is_file() and (share / 'package.xml').is_file()
    lib = prefix / 'lib' / 'tissue_force_ros'
    for exe in ('force_node', 'managed_force_node', 'identify_node', 'replay', 'tissue-force'):
        assert os.access(lib / exe, os.X_OK), exe
        assert not (prefix / 'bin' / exe).exists(), exe        # nothing generic on PATH
    # the launcher runs colcon's Python (read off tissue-force), with no venv on PATH
    run = ('. install/setup.sh && PATH=/usr/bin:/bin && '
           'install/tissue_force_ros/lib/tissue_force_ros/replay --help')
    out = subprocess.run(['sh', '-c', run], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.startswith('usage: replay'), out
