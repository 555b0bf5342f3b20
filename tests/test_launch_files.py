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
The launch files of ``launch/``, without ``launch``/``launch_ros`` (not on PyPI).

Checked: each file compiles; ``setup.py``'s ``data_files`` install it (and every file it names)
to ``share/tissue_force_ros``; every executable it starts is installed to
``lib/tissue_force_ros`` (where ``ros2 run``/``launch_ros`` look). Then each file is *run* against
small stand-ins of the launch classes it imports (:class:`MiniLaunch`): arguments declared with
their defaults, ``OpaqueFunction`` called with the argument values, included files run with the
arguments passed to them, which must be declared there (``ros2 launch`` would silently ignore a
misspelt one), ``LaunchConfiguration`` names declared in their own file, and the resulting
nodes and processes compared with what the file promises (namespace, remappings, parameter
files, replay waiting for its subscriber in the namespace). The share and lib folders the
stand-in ``ament_index_python`` returns are built from ``setup.py`` itself, so a file the launch
files name but ``setup.py`` does not install is not found. ``launch/`` helpers:
:mod:`tissue_force_ros.nodes.launch_args`, tested here too, and live: a parameter file keyed
``force_node:`` re-keyed by the launch file loads into a force node in a namespace. Packaging:
``package.xml`` names every runtime dependency of ``setup.py`` (its rosdep key, or a comment
where none exists) and what the launch files import; ``LICENSE`` is the Apache-2.0 text.
"""

import ast
import glob
import os
import runpy
import shutil
import sys
import types

import pytest

from tissue_force_ros.nodes import launch_args

import yaml

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGE = 'tissue_force_ros'
LAUNCH_FILES = sorted(glob.glob(os.path.join(REPO, 'launch', '*.launch.py')))
NAMES = [os.path.basename(p) for p in LAUNCH_FILES]


def test_the_three_launch_files_exist():
    assert NAMES == ['force_node.launch.py', 'offline.launch.py', 'two_arms.launch.py']


@pytest.mark.parametrize('path', LAUNCH_FILES, ids=NAMES)
def test_launch_file_compiles_and_defines_its_description(path):
    with open(path, encoding='utf-8') as fh:
        source = fh.read()
    compile(source, path, 'exec')
    tree = ast.parse(source, path)
    functions = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert 'generate_launch_description' in functions
    assert ast.get_docstring(tree), 'the file says how to run it'


# --- setup.py ------------------------------------------------------------------------------------


def _installed(kwargs):
    """Return {destination relative to the prefix: source path} of setup.py's data_files."""
    out = {}
    for dest, files in kwargs['data_files']:
        for f in files:
            out[os.path.join(dest, os.path.basename(f)).replace(os.sep, '/')] = \
                os.path.join(REPO, f)
    return out


def _console_scripts(kwargs):
    return {line.split('=')[0].strip() for line in kwargs['entry_points']['console_scripts']}


def _executables(kwargs):
    """Names installed to ``lib/tissue_force_ros``: launchers (data_files), console scripts."""
    lib = f'lib/{PACKAGE}/'
    return {dest[len(lib):] for dest in _installed(kwargs) if dest.startswith(lib)} | \
        _console_scripts(kwargs)


def test_setup_installs_the_launch_files_config_and_license(setup_kwargs):
    installed = _installed(setup_kwargs)
    for name in NAMES:
        assert f'share/{PACKAGE}/launch/{name}' in installed, name
    assert f'share/{PACKAGE}/config/force_node.yaml' in installed
    assert f'share/{PACKAGE}/LICENSE' in installed
    assert all(os.path.isfile(src) for src in installed.values())


def _module_constants(path):
    with open(path, encoding='utf-8') as fh:
        tree = ast.parse(fh.read(), path)
    out = {}
    for stmt in tree.body:
        if isinstance(stmt, ast.Assign) and len(stmt.targets) == 1 and \
                isinstance(stmt.targets[0], ast.Name):
            try:
                out[stmt.targets[0].id] = ast.literal_eval(stmt.value)
            except ValueError:
                pass
    return out


@pytest.mark.parametrize('path', LAUNCH_FILES, ids=NAMES)
def test_named_executables_and_share_files_are_installed(path, setup_kwargs):
    """Executables (``*EXECUTABLE``) are in lib/tissue_force_ros; share files are installed."""
    constants = _module_constants(path)
    assert constants['PACKAGE'] == PACKAGE == setup_kwargs['name']
    scripts = _executables(setup_kwargs)
    installed = _installed(setup_kwargs)
    for name, value in constants.items():
        if name.endswith('EXECUTABLE'):
            assert value in scripts, (name, value)
        if isinstance(value, str) and value.startswith(('config/', 'launch/')):
            assert f'share/{PACKAGE}/{value}' in installed, (name, value)


#: install_requires name -> its rosdep key (ros/rosdistro rosdep/python.yaml); None: no key.
ROSDEP_KEYS = {'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'numba': 'python3-numba',
               'pyyaml': 'python3-yaml', 'matplotlib': 'python3-matplotlib',
               'mcap-ros2-support': 'mcap-ros2-support', 'mcap': 'mcap-ros2-support',
               'zstandard': None, 'lz4': None,
               'foxglove-sdk': None, 'dask': None}


def test_package_xml_names_every_runtime_dependency(setup_kwargs):
    """Each install_requires is an exec_depend (its rosdep key) or named in a comment."""
    import re
    import xml.etree.ElementTree as ET

    path = os.path.join(REPO, 'package.xml')
    with open(path, encoding='utf-8') as fh:
        text = fh.read()
    exec_depends = {e.text for e in ET.fromstring(text).iter('exec_depend')}
    comments = ' '.join(re.findall(r'<!--(.*?)-->', text, re.S))
    for requirement in setup_kwargs['install_requires']:
        name = re.split(r'[<>=!~ \[]', requirement)[0].lower()    # extras: dask[distributed]
        assert name in ROSDEP_KEYS, f'{name}: add its rosdep key (or None) to ROSDEP_KEYS'
        key = ROSDEP_KEYS[name]
        if key is None:
            assert name in comments, f'{name}: no rosdep key, so package.xml says so'
        else:
            assert key in exec_depends, (name, key)
    for module in ('launch', 'launch_ros', 'ament_index_python'):     # the launch files'
        assert module in exec_depends, module
    assert 'python3-mcap-pip' not in exec_depends          # no such rosdep key
    with open(os.path.join(REPO, 'LICENSE'), encoding='utf-8') as fh:
        license_text = fh.read()
    assert 'Apache License' in license_text and 'Version 2.0, January 2004' in license_text
    assert ET.fromstring(text).find('license').text == 'Apache-2.0' == setup_kwargs['license']


# --- the launch files run against stand-ins of launch / launch_ros -------------------------------

class Entity:
    """A launch action or substitution stand-in: keeps its arguments."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class LaunchConfiguration(Entity):

    def perform(self, context):
        name = self.args[0]
        assert name in context.configs, f'LaunchConfiguration({name!r}) is not declared'
        context.used.add(name)
        return context.configs[name]


class LaunchContext:

    def __init__(self, configs, file):
        self.configs, self.file, self.used = dict(configs), file, set()


class MiniLaunch:
    """Run launch files with stand-in launch classes; collect nodes, processes and handlers."""

    CLASSES = {
        'launch': ['LaunchDescription'],
        'launch.actions': ['DeclareLaunchArgument', 'OpaqueFunction', 'GroupAction',
                           'IncludeLaunchDescription', 'ExecuteProcess', 'EmitEvent',
                           'RegisterEventHandler'],
        'launch.launch_description_sources': ['PythonLaunchDescriptionSource'],
        'launch.event_handlers': ['OnProcessExit'],
        'launch.events': ['Shutdown'],
        'launch.substitutions': [],
        'launch_ros': [],
        'launch_ros.actions': ['Node'],
    }

    def __init__(self, monkeypatch, prefix):
        self.prefix = prefix
        self.nodes, self.processes, self.handlers, self.includes = [], [], [], []
        self.classes = {}
        for module, names in self.CLASSES.items():
            mod = types.ModuleType(module)
            for name in names:
                cls = self.classes.setdefault(name, type(name, (Entity,), {}))
                setattr(mod, name, cls)
            monkeypatch.setitem(sys.modules, module, mod)
        sys.modules['launch.substitutions'].LaunchConfiguration = LaunchConfiguration
        ament = types.ModuleType('ament_index_python.packages')
        ament.get_package_share_directory = self._share
        ament.get_package_prefix = self._prefix
        monkeypatch.setitem(sys.modules, 'ament_index_python', types.ModuleType('ament'))
        monkeypatch.setitem(sys.modules, 'ament_index_python.packages', ament)

    def _share(self, package):
        assert package == PACKAGE, package
        return os.path.join(self.prefix, 'share', package)

    def _prefix(self, package):
        assert package == PACKAGE, package
        return self.prefix

    def _is(self, entity, name):
        return type(entity) is self.classes[name]

    def run(self, path, arguments=None):
        """Run launch file ``path`` with ``arguments``; return its declared {name: default}."""
        module = runpy.run_path(path)
        description = module['generate_launch_description']()
        assert self._is(description, 'LaunchDescription')
        entities = list(description.args[0])
        declared = {}
        for e in entities:
            if self._is(e, 'DeclareLaunchArgument'):
                assert set(e.kwargs) <= {'default_value', 'description'}, e.kwargs
                assert e.kwargs.get('description'), e.args[0]
                declared[e.args[0]] = e.kwargs.get('default_value')
        unknown = sorted(set(arguments or {}) - set(declared))
        assert not unknown, f'{os.path.basename(path)} declares no argument {unknown}'
        configs = dict(declared, **(arguments or {}))
        missing = [k for k, v in configs.items() if v is None]
        assert not missing, f'{os.path.basename(path)}: required argument(s) {missing}'
        context = LaunchContext(configs, path)
        for e in entities:
            self._visit(e, context)
        return declared

    def _value(self, value, context):
        if isinstance(value, LaunchConfiguration):
            return value.perform(context)
        if isinstance(value, (list, tuple)):
            return type(value)(self._value(v, context) for v in value)
        return value

    def _visit(self, e, context):
        if self._is(e, 'DeclareLaunchArgument'):
            return
        if self._is(e, 'OpaqueFunction'):
            for sub in e.kwargs['function'](context) or []:
                self._visit(sub, context)
        elif self._is(e, 'GroupAction'):
            scoped = LaunchContext(context.configs, context.file)
            for sub in e.args[0]:
                self._visit(sub, scoped)
            context.used |= scoped.used
        elif self._is(e, 'IncludeLaunchDescription'):
            source = e.args[0]
            assert self._is(source, 'PythonLaunchDescriptionSource')
            path = source.args[0]
            assert os.path.isfile(path), f'included file not installed: {path}'
            passed = {k: str(self._value(v, context))
                      for k, v in e.kwargs.get('launch_arguments', [])}
            self.includes.append((os.path.basename(path), passed))
            self.run(path, passed)
        elif self._is(e, 'Node'):
            kw = {k: self._value(v, context) for k, v in e.kwargs.items()}
            exe = os.path.join(self.prefix, 'lib', kw['package'], kw['executable'])
            assert os.path.isfile(exe), f'no executable {exe}'
            self.nodes.append(kw)
        elif self._is(e, 'ExecuteProcess'):
            cmd = [self._value(c, context) for c in e.kwargs['cmd']]
            assert os.path.isfile(cmd[0]), f'no executable {cmd[0]}'
            self.processes.append(dict(e.kwargs, cmd=cmd))
        elif self._is(e, 'RegisterEventHandler'):
            self.handlers.append(e.args[0])
        else:
            raise AssertionError(f'unexpected launch entity {type(e).__name__}')


@pytest.fixture
def prefix(tmp_path, setup_kwargs):
    """
    Return an install prefix made from setup.py.

    Its data_files copied (the launchers in lib/ too), console scripts as files.
    """
    root = tmp_path / 'install'
    for dest, src in _installed(setup_kwargs).items():
        target = root / dest
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(src, target)
    lib = root / 'lib' / PACKAGE
    lib.mkdir(parents=True, exist_ok=True)
    for script in _console_scripts(setup_kwargs):
        (lib / script).write_text('#!/bin/sh\n')
    return str(root)


@pytest.fixture
def launch(monkeypatch, prefix):
    return MiniLaunch(monkeypatch, prefix)


def _launch_file(prefix, name):
    return os.path.join(prefix, 'share', PACKAGE, 'launch', name)


def test_force_node_launch_defaults(launch, prefix):
    declared = launch.run(_launch_file(prefix, 'force_node.launch.py'))
    assert {'params_file', 'namespace', 'remappings'} <= set(declared)
    (node,) = launch.nodes
    assert (node['package'], node['executable'], node['name']) == \
        (PACKAGE, 'force_node', 'force_node')
    assert node['namespace'] is None and node['remappings'] == []
    config = os.path.join(prefix, 'share', PACKAGE, 'config', 'force_node.yaml')
    assert node['parameters'] == [config, {'use_sim_time': False}]
    assert node['arguments'] == ['--executor', 'events']


def test_force_node_launch_namespace_params_file_and_remappings(launch, prefix, tmp_path):
    from tissue_force_ros.model.paramfile import load_params, write_params
    from tissue_force_ros.model.presets import sheep_cof_2019

    fitted = tmp_path / 'fitted.yaml'
    write_params(str(fitted), 'three_phase', sheep_cof_2019().scaled(1.2, 1.0))
    launch.run(_launch_file(prefix, 'force_node.launch.py'), {
        'namespace': 'psm1', 'params_file': str(fitted),
        'remappings': 'tool/pose:=/PSM1/tip_pose, tool/twist:=/PSM1/tip_twist'})
    (node,) = launch.nodes
    assert node['namespace'] == 'psm1'
    assert node['remappings'] == [('tool/pose', '/PSM1/tip_pose'),
                                  ('tool/twist', '/PSM1/tip_twist')]
    config, params, sim = node['parameters']
    assert sim == {'use_sim_time': False}
    with open(params) as fh:
        doc = yaml.safe_load(fh)
    if '/**' in yaml.safe_load(fitted.read_text()):
        assert params == str(fitted)               # keyed /** already: applies anywhere
    else:
        assert list(doc) == ['/**'] and params != str(fitted)
    assert load_params(params)[1] == load_params(str(fitted))[1]


@pytest.mark.parametrize('autostart', ['false', 'true'])
def test_force_node_launch_managed_starts_the_lifecycle_node(launch, prefix, autostart):
    launch.run(_launch_file(prefix, 'force_node.launch.py'),
               {'managed': 'true', 'autostart': autostart, 'namespace': 'psm1'})
    (node,) = launch.nodes
    assert (node['executable'], node['name'], node['namespace']) == \
        ('managed_force_node', 'force_node', 'psm1')
    assert node['arguments'] == ['--executor', 'events'] + \
        (['--autostart'] if autostart == 'true' else [])


def test_force_node_launch_autostart_without_managed_is_the_plain_node(launch, prefix):
    launch.run(_launch_file(prefix, 'force_node.launch.py'), {'autostart': 'true'})
    (node,) = launch.nodes
    assert (node['executable'], node['arguments']) == ('force_node', ['--executor', 'events'])


def test_two_arms_include_the_force_node_per_arm(launch, prefix, tmp_path):
    arm_file = tmp_path / 'psm2.yaml'
    arm_file.write_text('/**:\n  ros__parameters:\n    preset: sheep_cof_2019\n')
    launch.run(_launch_file(prefix, 'two_arms.launch.py'),
               {'psm2_params_file': str(arm_file), 'psm1_remappings': 'tool/pose:=/a/pose'})
    assert [name for name, _ in launch.includes] == ['force_node.launch.py'] * 2
    assert [n['namespace'] for n in launch.nodes] == ['psm1', 'psm2']
    assert launch.nodes[0]['remappings'] == [('tool/pose', '/a/pose')]
    assert launch.nodes[1]['remappings'] == []
    assert len(launch.nodes[0]['parameters']) == 2          # config, use_sim_time
    assert launch.nodes[1]['parameters'][1] == str(arm_file)


@pytest.mark.parametrize('autostart', ['false', 'true'])
def test_two_arms_pass_managed_and_autostart_through(launch, prefix, autostart):
    launch.run(_launch_file(prefix, 'two_arms.launch.py'),
               {'managed': 'true', 'autostart': autostart})
    assert [(n['executable'], n['name'], n['namespace']) for n in launch.nodes] == [
        ('managed_force_node', 'force_node', 'psm1'), ('managed_force_node', 'force_node', 'psm2')]
    for node in launch.nodes:
        assert node['arguments'] == ['--executor', 'events'] + \
            (['--autostart'] if autostart == 'true' else [])


def test_two_arms_default_to_the_plain_node(launch, prefix):
    launch.run(_launch_file(prefix, 'two_arms.launch.py'))
    assert [n['executable'] for n in launch.nodes] == ['force_node', 'force_node']


@pytest.mark.parametrize('namespace', ['', 'psm1'])
def test_offline_launch_replay_force_node_and_monitor(launch, prefix, namespace):
    with pytest.raises(AssertionError, match='required'):
        launch.run(_launch_file(prefix, 'offline.launch.py'))
    launch.nodes.clear()
    launch.run(_launch_file(prefix, 'offline.launch.py'),
               {'bag': '/data/run.mcap', 'namespace': namespace, 'rate': '0.5'})
    replay, force = sorted(launch.nodes, key=lambda n: n['executable'])[::-1]
    assert (replay['executable'], force['executable']) == ('replay', 'force_node')
    assert replay['namespace'] == force['namespace'] == (namespace or None)
    assert force['parameters'][-1] == {'use_sim_time': True}
    args = replay['arguments']
    assert args[:3] == ['/data/run.mcap', '--rate', '0.5'] and '--loop' not in args
    ns = f'/{namespace}' if namespace else ''
    wait = args[args.index('--wait-topics') + 1:args.index('--wait-timeout')]
    assert wait == [f'{ns}/tool/pose', '/clock']
    assert ('/tool/pose', 'tool/pose') in replay['remappings']
    (monitor,) = launch.processes
    assert monitor['cmd'][0] == os.path.join(prefix, 'lib', PACKAGE, 'tissue-force')
    assert monitor['cmd'][1:5] == ['monitor', '--plain', '--refresh', '1']
    assert monitor['cmd'][5:] == (['--remap', f'__ns:={ns}'] if ns else [])
    assert len(launch.handlers) == 1                    # the launch ends with the replay


def test_offline_launch_without_monitor_and_looping(launch, prefix):
    launch.run(_launch_file(prefix, 'offline.launch.py'),
               {'bag': 'b.mcap', 'monitor': 'false', 'loop': 'true', 'exit_at_end': 'false'})
    assert launch.processes == [] and launch.handlers == []
    replay = next(n for n in launch.nodes if n['executable'] == 'replay')
    assert '--loop' in replay['arguments']


# --- launch_args ---------------------------------------------------------------------------------

def test_parse_remappings():
    assert launch_args.parse_remappings('') == []
    assert launch_args.parse_remappings(' a:=b;c:=/d/e ,f:=g ') == \
        [('a', 'b'), ('c', '/d/e'), ('f', 'g')]
    for bad in ('a', 'a:=', ':=b', 'a:=b:=c'):
        with pytest.raises(ValueError, match='FROM:=TO'):
            launch_args.parse_remappings(bad)


def test_namespace_and_bool():
    assert [launch_args.normalize_namespace(t) for t in ('', '/', 'psm1', '/psm1/', 'a/b')] == \
        ['', '', '/psm1', '/psm1', '/a/b']
    assert [launch_args.as_bool(t) for t in ('true', 'True', '1', 'false', '0', '')] == \
        [True, True, True, False, False, False]
    with pytest.raises(ValueError, match='boolean'):
        launch_args.as_bool('maybe')


def test_params_for_namespace(tmp_path):
    body = {'ros__parameters': {'preset': 'sheep_cof_2019', 'stale_timeout': 0.25}}
    files = {}
    for key in ('force_node', '/**', '/psm1/force_node', 'other_node'):
        path = tmp_path / f'{key.strip("/").replace("/", "_").replace("*", "x") or "x"}.yaml'
        path.write_text(yaml.safe_dump({key: body}))
        files[key] = str(path)
    out = tmp_path / 'out'
    out.mkdir()
    f = launch_args.params_for_namespace
    assert f('', 'psm1') == ''
    for key in ('/**', '/psm1/force_node', 'other_node'):
        assert f(files[key], 'psm1', folder=str(out)) == files[key]
    assert f(files['force_node'], '', folder=str(out)) == files['force_node']
    assert f(files['force_node'], '/', folder=str(out)) == files['force_node']
    copy = f(files['force_node'], 'psm1', folder=str(out))
    assert os.path.dirname(copy) == str(out)
    assert yaml.safe_load(open(copy)) == {'/**': body}
    bad = tmp_path / 'bad.yaml'
    bad.write_text('- 1\n')
    with pytest.raises(ValueError, match='not a ROS 2 parameter file'):
        f(str(bad), 'psm1')


def test_a_rekeyed_identify_file_loads_into_a_namespaced_force_node(tmp_path):
    """The file the launch file passes a force node in /<ns> reaches it (live, in-process)."""
    from test_force_node import Graph   # noqa: I100 - sibling test module

    from tissue_force_ros.model.paramfile import write_params
    from tissue_force_ros.model.presets import sheep_cof_2019

    params = sheep_cof_2019().scaled(1.3, 1.0)
    written = tmp_path / 'written.yaml'
    write_params(str(written), 'three_phase', params, extra={'stale_timeout': 0.3})
    (section,) = yaml.safe_load(written.read_text()).values()
    fitted = tmp_path / 'fitted.yaml'           # keyed as identify wrote its files before /**
    fitted.write_text(yaml.safe_dump({'force_node': section}))
    # the copy is keyed /**: it applies in the graph's namespace (a random one) as in /psm1
    path = launch_args.params_for_namespace(str(fitted), '/psm1', folder=str(tmp_path))
    assert path != str(fitted)
    graph = Graph(cli_args=['--ros-args', '--params-file', path], namespaced=True)
    try:
        node = graph.node
        assert node.get_fully_qualified_name() == f'{graph.ns}/force_node'
        assert node.get_parameter('stale_timeout').value == 0.3
        assert node.get_parameter('three_phase.K1').value == pytest.approx(params.K1)
    finally:
        graph.close()
