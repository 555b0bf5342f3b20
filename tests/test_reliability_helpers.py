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
Helpers of the reliability tests (issue 23): the CLI run in-process, small bags, variants.

No test lives here. :func:`cli` runs ``tissue-force`` through ``main(argv)`` and returns the
exit code with what it printed; :func:`small_bag` simulates one short insertion (100 Hz,
about 750 samples per topic) so that a fit takes about a second; :func:`variant` rewrites a
bag with its samples changed (NaN, inf, out of order), as a faulty rig would record them.
"""

import contextlib
import hashlib
import io
import os

import numpy as np
from tissue_force_ros.bag import cdr
from tissue_force_ros.bag.reader import read_bag
from tissue_force_ros.bag.writer import BagWriter
from tissue_force_ros.cli.main import main

#: one short insertion: 5 mm/s to 15 mm, a short hold, back out
MOTION = """\
rate_hz: 100
approach: 0.002
insertions:
  - {speed: '5 mm/s', depth: '15 mm', hold: 0.3, pause: 0.2}
repeats: 1
"""


class Result:
    """Exit code and output of one in-process ``tissue-force`` run."""

    def __init__(self, code, out, err):
        self.code = code
        self.out = out
        self.err = err

    @property
    def text(self):
        """Return stdout and stderr together."""
        return self.out + self.err

    def __repr__(self):
        """Return the code and the output, for assertion messages."""
        return f'Result(code={self.code}, out={self.out[-800:]!r}, err={self.err[-800:]!r})'


def cli(*argv):
    """Run ``tissue-force ARGV`` in this process; return its :class:`Result`."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return Result(code, out.getvalue(), err.getvalue())


def sha(path):
    """Return the SHA-256 of a file's bytes, or of a folder's files (names and bytes)."""
    h = hashlib.sha256()
    path = os.fspath(path)
    if os.path.isdir(path):
        for root, dirs, files in os.walk(path):
            dirs.sort()
            for name in sorted(files):
                p = os.path.join(root, name)
                h.update(os.path.relpath(p, path).encode())
                with open(p, 'rb') as fh:
                    h.update(fh.read())
        return h.hexdigest()
    with open(path, 'rb') as fh:
        h.update(fh.read())
    return h.hexdigest()


def small_bag(folder, name='run.mcap', noise=0.05, extra=()):
    """Simulate the short insertion of :data:`MOTION` into ``folder/name``; return the path."""
    motion = os.path.join(folder, 'motion.yaml')
    with open(motion, 'w') as fh:
        fh.write(MOTION)
    out = os.path.join(folder, name)
    res = cli('simulate', '--params', 'sheep_cof_2019', '--motion', motion, '--out', out,
              '--noise', noise, *extra)
    assert res.code == 0, res
    return out


def variant(src, dst, mutate=None, chunk_size=None):
    """
    Write ``src`` again as ``dst`` with ``mutate(topic, values, stamps)`` applied first.

    ``values`` maps each field (``position``, ``force``, ...) to a float array that
    ``mutate`` may change in place, ``stamps`` the header stamps (ns). Non-finite values are
    written as they are (``allow_nonfinite``). :return: ``dst``
    """
    bag = read_bag(src, topics=None)
    kwargs = {'allow_nonfinite': True}
    if chunk_size:
        kwargs['chunk_size'] = chunk_size
    with BagWriter(dst, **kwargs) as w:
        for name, mapping in bag.metadata.items():
            w.write_metadata(name, mapping)
        for topic, d in sorted(bag.data.items()):
            values = {f: np.array(d.fields[f], dtype=np.float64)
                      for f, _ in cdr.LAYOUTS[d.type]}
            stamps = np.array(d.stamp_ns)
            if mutate:
                mutate(topic, values, stamps)
            w.write_stamped(d.type, topic, stamps, values, str(d.frame_id[0]),
                            log_time_ns=np.array(d.log_time))
    return dst


def chunk_offsets(path):
    """Return the byte offsets of the chunk records of a bag (from its summary)."""
    from mcap.reader import make_reader
    with open(path, 'rb') as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    return sorted((int(ci.chunk_start_offset), int(ci.chunk_length)) for ci in chunks)


def no_traceback(res):
    """Assert the run printed no Python traceback and no internal error."""
    assert 'Traceback' not in res.text, res
    assert 'internal error' not in res.err, res


__all__ = ['MOTION', 'Result', 'chunk_offsets', 'cli', 'no_traceback', 'sha', 'small_bag',
           'variant']
