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

"""Chunk compression codecs (zstd, lz4 frame, none) as MCAP names them."""

#: user-facing names -> MCAP chunk compression strings
NAMES = {'zstd': 'zstd', 'lz4': 'lz4', 'none': '', '': ''}


def mcap_name(name):
    """Return the MCAP compression string for ``'zstd'``, ``'lz4'`` or ``'none'``."""
    try:
        return NAMES[name]
    except KeyError:
        raise ValueError(f'unknown compression {name!r}: use zstd, lz4 or none') from None


def compressor(name):
    """Return a function bytes -> bytes for an MCAP compression string."""
    if name == 'zstd':
        import zstandard
        cctx = zstandard.ZstdCompressor(level=3, write_content_size=True)
        return cctx.compress
    if name == 'lz4':
        import lz4.frame
        return lz4.frame.compress
    if name == '':
        return bytes
    raise ValueError(f'unknown compression {name!r}')


class Decompressor:
    """Decompress MCAP chunks; one instance keeps its codec contexts."""

    def __init__(self):
        self._zstd = None

    def __call__(self, name, data, size):
        """
        Return the ``size`` uncompressed bytes of ``data``.

        :raises ValueError: on an unknown codec, corrupt data or a size mismatch
        """
        if name == '':
            out = bytes(data)
        elif name == 'zstd':
            import zstandard
            if self._zstd is None:
                self._zstd = zstandard.ZstdDecompressor()
            try:
                declared = zstandard.frame_content_size(data)
                if declared >= 0 and declared != size:
                    raise ValueError(f'frame holds {declared} bytes, the chunk says {size}')
                out = self._zstd.decompress(data, max_output_size=size)
            except Exception as exc:  # noqa: B902 - any codec failure means a damaged chunk
                raise ValueError(f'zstd: {exc}') from None
        elif name == 'lz4':
            import lz4.frame
            try:
                out = lz4.frame.decompress(data)
            except Exception as exc:  # noqa: B902 - any codec failure means a damaged chunk
                raise ValueError(f'lz4: {exc}') from None
        else:
            raise ValueError(f'unsupported chunk compression {name!r}')
        if len(out) != size:
            raise ValueError(f'chunk decompressed to {len(out)} bytes, its header says {size}')
        return out
