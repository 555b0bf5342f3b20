#!/usr/bin/env bash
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
#
# Build the interface package msg_specs/ (tissue_force_msgs) with plain CMake and install it into
# the project's venv, which holds the PyPI ROS 2 Jazzy wheels (see docs/build.md and
# ../shared/ROS_WHEELS.md). Usage: tools/build_msgs.sh [VENV]   (default: <repo>/.venv)
# Environment: BUILD_DIR (default <repo>/build/msgs), JOBS (default: nproc).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$(cd "${1:-$ROOT/.venv}" && pwd)"
PY="$VENV/bin/python"
BUILD_DIR="${BUILD_DIR:-$ROOT/build/msgs}"
JOBS="${JOBS:-$(nproc 2>/dev/null || echo 2)}"

[ -x "$PY" ] || { echo "build_msgs: no python at $PY (run 'make venv')" >&2; exit 1; }
command -v cmake >/dev/null || { echo "build_msgs: cmake not found (apt-get install cmake, or pip install cmake)" >&2; exit 1; }
command -v c++ >/dev/null || { echo "build_msgs: no C++ compiler (apt-get install build-essential)" >&2; exit 1; }

start=$(date +%s)
# A build dir configured for another venv or source path (repo moved or copied) is started afresh.
cache="$BUILD_DIR/CMakeCache.txt"
if [ -f "$cache" ]; then
  if ! grep -qxF "CMAKE_INSTALL_PREFIX:PATH=$VENV" "$cache" \
     || ! grep -qxF "CMAKE_HOME_DIRECTORY:INTERNAL=$ROOT/msg_specs" "$cache"; then
    echo "build_msgs: $BUILD_DIR was configured for another venv or checkout; starting afresh"
    rm -rf "$BUILD_DIR"
  fi
fi
mkdir -p "$BUILD_DIR"

# 1. The prebuilt <venv>/share/*/cmake/*__rosidl_generator_pyExport.cmake files carry the wheel
#    builder's Python and numpy include dirs (/opt/python/cp3XX-cp3XX/...). Point them at this venv.
#    Idempotent: the property value is replaced whatever it holds; files are rewritten only on change.
"$PY" - "$VENV" <<'PYEOF'
import glob
import os
import re
import sys
import sysconfig

import numpy

venv = sys.argv[1]
wanted = '%s;%s' % (sysconfig.get_paths()['include'], numpy.get_include())
if not os.path.isfile(os.path.join(sysconfig.get_paths()['include'], 'Python.h')):
    sys.exit('build_msgs: Python.h not found in %s (apt-get install python3-dev)'
             % sysconfig.get_paths()['include'])
pattern = re.compile(r'(INTERFACE_INCLUDE_DIRECTORIES\s+")[^"]*(")')
changed = 0
files = glob.glob(os.path.join(venv, 'share', '*', 'cmake', '*__rosidl_generator_pyExport.cmake'))
for path in files:
    with open(path) as f:
        text = f.read()
    new = pattern.sub(lambda m: m.group(1) + wanted + m.group(2), text)
    if new != text:
        with open(path, 'w') as f:
            f.write(new)
        changed += 1
print('build_msgs: %d of %d rosidl_generator_py export files patched' % (changed, len(files)))
PYEOF

# 2. Configure, build, install. AMENT_PREFIX_PATH must name the venv while configuring, or
#    rosidl finds no typesupport ("No 'rosidl_typesupport_c' found").
export AMENT_PREFIX_PATH="$VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
cmake -S "$ROOT/msg_specs" -B "$BUILD_DIR" \
  -DCMAKE_BUILD_TYPE=Release \
  -DBUILD_TESTING=OFF \
  -DPython3_EXECUTABLE="$PY" \
  -DCMAKE_PREFIX_PATH="$VENV" \
  -DCMAKE_INSTALL_PREFIX="$VENV" \
  > "$BUILD_DIR/configure.log" 2>&1 || { cat "$BUILD_DIR/configure.log" >&2; exit 1; }
cmake --build "$BUILD_DIR" -j "$JOBS" > "$BUILD_DIR/build.log" 2>&1 \
  || { tail -n 60 "$BUILD_DIR/build.log" >&2; exit 1; }
cmake --install "$BUILD_DIR" > "$BUILD_DIR/install.log" 2>&1 \
  || { cat "$BUILD_DIR/install.log" >&2; exit 1; }

# 3. Verify: the types import and carry their compiled C typesupport (actions too).
"$PY" -c "
from rclpy.type_support import check_for_type_support
from tissue_force_msgs.action import Diagnose, Identify
from tissue_force_msgs.msg import Event, Finding, Mismatch, Phase
from tissue_force_msgs.srv import SetPreset
for t in (Phase, Event, Finding, Mismatch, SetPreset, Identify, Diagnose):
    check_for_type_support(t)
"

echo "build_msgs: tissue_force_msgs built, installed into $VENV and verified in $(( $(date +%s) - start )) s"
