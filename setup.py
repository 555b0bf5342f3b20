from glob import glob
import os

from setuptools import find_packages, setup

package_name = 'tissue_force_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['tests', 'tests.*', 'bench']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml', 'LICENSE']),
        # config/: the force node's settings (*.yaml) and the Foxglove viewer layout (*.json)
        (os.path.join('share', package_name, 'config'),
         glob(os.path.join('config', '*.yaml')) + glob(os.path.join('config', '*.json'))),
        (os.path.join('share', package_name, 'launch'),
         glob(os.path.join('launch', '*.launch.py'))),
        # the ROS executables (ros2 run tissue_force_ros force_node): small launchers in
        # lib/tissue_force_ros only, so that generic names stay off the venv's bin/ (PATH)
        (os.path.join('lib', package_name), sorted(glob(os.path.join('scripts', '*')))),
    ],
    package_data={package_name: ['interfaces/*.yaml', 'presets/*.yaml']},
    include_package_data=True,
    python_requires='>=3.10',
    install_requires=[
        'numpy>=1.24',
        'scipy>=1.10',
        'numba>=0.58',
        'pyyaml>=6',
        'mcap>=1.1',
        'mcap-ros2-support>=0.5',
        'zstandard>=0.21',
        'lz4>=4',
        'matplotlib>=3.7',
        # tissue-force batch: archives of bags as tasks on a Dask cluster (an embedded
        # LocalCluster by default, any running scheduler with --scheduler)
        'dask[distributed]>=2024.1',
        # tissue-force monitor --foxglove: the Foxglove WebSocket server (one wheel, no
        # dependencies of its own; 0.30 is the API tests/test_foxglove_bridge.py runs against)
        'foxglove-sdk>=0.30',
    ],
    extras_require={
        'test': [
            'pytest>=7',
            # make test runs the suite on two workers (CI has two cores; most tests wait on
            # a ROS graph or a subprocess), one test file per worker (--dist loadfile: the
            # module fixtures that diagnose a file's cases run once)
            'pytest-xdist>=3.5',
            'hypothesis>=6',
            'jsonschema>=4',
            'rosbags>=0.9',
            # tests/test_lint.py: ament_flake8's rules (flake8 and the plugins ament_flake8
            # uses) and ament_pep257's (pydocstyle, run through flake8-docstrings), as ROS 2
            # Jazzy's colcon test would run them; flake8, not ruff: ruff lacks some of these
            # checks (continuation lines, class newlines, google import order)
            'flake8>=7',
            'flake8-blind-except>=0.2',
            'flake8-builtins>=2',
            'flake8-class-newline>=1.6',
            'flake8-comprehensions>=3',
            'flake8-deprecated>=2',
            'flake8-docstrings>=1.7',
            'flake8-import-order>=0.18',
            'flake8-quotes>=3.3',
            'pydocstyle>=6.3',
        ],
    },
    zip_safe=True,
    maintainer='tissue_force_ros maintainers',
    maintainer_email='maintainers@tissue-force-ros.org',
    description='Tool-tissue insertion force models, identification and diagnosis for ROS 2.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'tissue-force = tissue_force_ros.cli.main:main',
        ],
    },
)
