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
A change in an inlined kernel recompiles its callers in another module.

numba's cache follows a function's own file only (numba issue #1833): the layered kernels,
which inline the three-phase module's helpers, would run old code after a change there.
``kernels.clear_stale_cache`` removes their cache when the helpers' source changed. Shown on two
small modules compiled with the package's kernel options in fresh interpreters.
"""

import os
import subprocess
import sys
import textwrap

HELPER = """
from tissue_force_ros.model.kernels import kernel


@kernel
def gain():
    return {value}
"""

CALLER = """
from tissue_force_ros.model.kernels import clear_stale_cache, kernel
import helper
{guard}

@kernel
def scaled(x):
    return helper.gain() * x
"""


def _run(folder):
    out = subprocess.run([sys.executable, '-c', 'import caller; print(caller.scaled(1.0))'],
                         cwd=folder, capture_output=True, text=True, timeout=300,
                         env={**os.environ, 'PYTHONPATH': os.pathsep.join(
                             [str(folder)] + sys.path)})
    assert out.returncode == 0, out.stderr
    return float(out.stdout.split()[-1])


def _write(folder, value, guard):
    (folder / 'helper.py').write_text(textwrap.dedent(HELPER.format(value=value)))
    (folder / 'caller.py').write_text(textwrap.dedent(CALLER.format(guard=guard)))


def test_a_changed_helper_recompiles_its_caller(tmp_path):
    plain, guarded = tmp_path / 'plain', tmp_path / 'guarded'
    for folder, guard in ((plain, ''), (guarded, 'clear_stale_cache(__file__, helper.__file__)')):
        folder.mkdir()
        _write(folder, 2.0, guard)
        assert _run(folder) == 2.0
        assert any(name.startswith('caller.') and name.endswith('.nbi')
                   for name in os.listdir(folder / '__pycache__'))
        _write(folder, 3.0, guard)      # only the helper changes; the caller's file is rewritten
        os.utime(folder / 'caller.py', ns=(1, 1))   # ... with its old stamp, as a pull leaves it
    # numba alone: the caller still runs the old helper (the limitation the guard exists for)
    assert _run(plain) == 2.0
    assert _run(guarded) == 3.0
    assert _run(guarded) == 3.0         # the cache is written again and kept


def test_an_unchanged_helper_keeps_the_cache(tmp_path):
    from tissue_force_ros.model.kernels import clear_stale_cache

    (tmp_path / '__pycache__').mkdir()
    helper, caller = tmp_path / 'helper.py', tmp_path / 'caller.py'
    helper.write_text('x = 1\n')
    caller.write_text('y = 2\n')
    cached = tmp_path / '__pycache__' / 'caller.scaled-7.py311.nbi'
    cached.write_text('')
    assert clear_stale_cache(str(caller), str(helper))        # no digest yet: cleared
    cached.write_text('')
    assert not clear_stale_cache(str(caller), str(helper)) and cached.exists()
    helper.write_text('x = 2\n')
    assert clear_stale_cache(str(caller), str(helper)) and not cached.exists()
