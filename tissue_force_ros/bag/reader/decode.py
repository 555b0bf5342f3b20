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
Decoding of message records: the stamped geometry types vectorised, the others one by one.

The fixed-layout stamped geometry messages of a whole chunk are decoded at once through numpy
structured dtypes (:mod:`..cdr`): no per-message Python. Other message types go through
``mcap_ros2``'s generic CDR decoder. :func:`assemble` joins the decoded pieces of a topic into
one :class:`.data.TopicData` in log-time order. The byte helpers (:func:`window`, :func:`rows`,
:func:`stride`, :func:`gather`) read fixed-width fields at many record offsets at once.
"""

import numpy as np

from .damage import Damage
from .data import TopicData
from .. import cdr

#: types decoded vectorised
GEOMETRY_TYPES = frozenset(cdr.LAYOUTS)


def window(buf, width):
    """Return a read-only (len(buf) - width + 1, width) sliding view of ``buf``."""
    n = max(len(buf) - width + 1, 0)
    return np.lib.stride_tricks.as_strided(buf, shape=(n, width), strides=(1, 1),
                                           writeable=False)


def rows(buf, offs, width):
    """Copy ``width`` bytes at each offset into an (m, width) uint8 array."""
    return window(buf, width)[offs]


def stride(offs):
    """Return the common step of evenly spaced offsets, or 0."""
    if len(offs) < 2:
        return 0
    step = int(offs[1] - offs[0])
    if step > 0 and int(offs[-1] - offs[0]) == step * (len(offs) - 1) and np.all(
            np.diff(offs) == step):
        return step
    return 0


def gather(buf, offs, nbytes, dtype):
    """Read one integer of ``nbytes`` (``dtype``, e.g. ``'<u8'``) at each offset."""
    if len(offs) == 0:
        return np.zeros(0, dtype=dtype)
    step = stride(offs)
    if step >= nbytes:
        return np.ndarray(len(offs), dtype=dtype, buffer=buf, offset=int(offs[0]),
                          strides=(step,)).copy()
    return rows(buf, offs, nbytes).view(dtype).ravel()


def decode_geometry(type_name, buf, offs):
    """
    Decode stamped geometry messages at record offsets ``offs`` of ``buf``.

    :return: (dict of arrays, list of frame names, bad mask)
    """
    m = len(offs)
    head_len = cdr.RECORD_HEAD
    rec_len = gather(buf, offs + 1, 8, '<u8').astype(np.int64)
    out = {'log_time': np.empty(m, np.int64), 'publish_time': np.empty(m, np.int64),
           'sec': np.empty(m, np.int64), 'nanosec': np.empty(m, np.int64),
           'frame': np.zeros(m, np.int32)}
    for name, k in cdr.LAYOUTS[type_name]:
        out[name] = np.empty((m, k), np.float64)
    bad = rec_len - 22 < 16
    frames = []
    ok = np.flatnonzero(~bad)
    if len(ok) == 0:
        return out, frames, bad
    head = rows(buf, offs[ok] + head_len, 16)
    enc = head[:, 1].astype(np.int64)
    fl_le = head[:, 12:16].copy().view('<u4').ravel().astype(np.int64)
    fl_be = head[:, 12:16].copy().view('>u4').ravel().astype(np.int64)
    flen = np.where((enc & 1) == 1, fl_le, fl_be)
    key = ((enc | (head[:, 0].astype(np.int64) << 8)) << 48) | (np.minimum(flen, 1 << 23) << 24) \
        | np.minimum(rec_len[ok], (1 << 24) - 1)
    if np.all(key == key[0]):
        uniq, inv = key[:1], None
    else:
        uniq, inv = np.unique(key, return_inverse=True)
    frame_index = {}
    full = len(uniq) == 1 and len(ok) == m
    for g, kv in enumerate(uniq):
        idx = slice(None) if full else (ok if inv is None else ok[inv == g])
        e = int(kv >> 48)
        fl = int((kv >> 24) & ((1 << 24) - 1))
        rl = int(kv & ((1 << 24) - 1))
        if e not in cdr.ENCAPSULATIONS or fl < 1 or fl >= 1 << 23:
            bad[idx] = True
            continue
        order, align = cdr.ENCAPSULATIONS[e]
        expected = cdr.payload_size(type_name, fl - 1, align)
        if rl - 22 < expected:
            bad[idx] = True
            continue
        dt = cdr.message_dtype(type_name, fl - 1, order, align, record=True)
        o = offs[idx]
        step = stride(o)
        if len(o) == 1 or step >= dt.itemsize:
            view = np.ndarray(len(o), dtype=dt, buffer=buf, offset=int(o[0]),
                              strides=(step or dt.itemsize,))
        else:
            view = rows(buf, o, dt.itemsize).view(dt).ravel()
        out['log_time'][idx] = view['log_time']
        out['publish_time'][idx] = view['publish_time']
        out['sec'][idx] = view['sec']
        out['nanosec'][idx] = view['nanosec']
        for name, _ in cdr.LAYOUTS[type_name]:
            out[name][idx] = view[name]
        if fl > 1:
            fr = view['frame_id']
            first = fr[0]
            if np.all(fr == first):
                names, codes = [first], np.zeros(len(fr), np.int64)
            else:
                names, codes = np.unique(fr, return_inverse=True)
        else:
            names, codes = [b''], np.zeros(len(o), np.int64)
        remap = []
        for nm in names:
            s = bytes(nm).decode('utf-8', errors='replace')
            if s not in frame_index:
                frame_index[s] = len(frames)
                frames.append(s)
            remap.append(frame_index[s])
        if len(remap) == 1:
            out['frame'][idx] = remap[0]
        else:
            out['frame'][idx] = np.asarray(remap, np.int32)[codes]
    return out, frames, bad


def decode_generic(channel, schema, buf, offs, factory):
    """Decode messages one by one with mcap_ros2; return (arrays, messages)."""
    from mcap.records import Schema as McapSchema
    if schema is None:
        raise Damage(f'no schema for channel {channel.id}', None)
    try:
        decoder = factory.decoder_for(channel.message_encoding, McapSchema(
            id=schema.id, name=schema.name, encoding=schema.encoding, data=schema.data))
    except Exception as exc:  # noqa: B902 - the schema text comes from the file
        raise Damage(f'schema {schema.name} does not parse: {exc}', None) from None
    if decoder is None:
        raise Damage(f'no decoder for message encoding {channel.message_encoding!r} with '
                     f'schema encoding {schema.encoding!r}', None)
    m = len(offs)
    rec_len = gather(buf, offs + 1, 8, '<u8').astype(np.int64)
    log = gather(buf, offs + 15, 8, '<u8').astype(np.int64)
    pub = gather(buf, offs + 23, 8, '<u8').astype(np.int64)
    msgs = []
    stamp = np.zeros(m, np.int64)
    frames = np.empty(m, dtype=object)
    raw = buf.data if isinstance(buf, np.ndarray) else buf
    for i in range(m):
        a = int(offs[i]) + cdr.RECORD_HEAD
        b = int(offs[i]) + 9 + int(rec_len[i])
        try:
            msg = decoder(bytes(raw[a:b]))
        except Exception as exc:  # noqa: B902 - any decode failure is a malformed message
            raise Damage(f'message {i} does not decode: {exc}', int(offs[i])) from None
        msgs.append(msg)
        header = getattr(msg, 'header', None)
        st = getattr(header, 'stamp', None)
        if st is not None:
            stamp[i] = int(st.sec) * 1_000_000_000 + int(st.nanosec)
        frames[i] = str(getattr(header, 'frame_id', ''))
    return {'log_time': log, 'publish_time': pub, 'stamp_ns': stamp, 'frame_id': frames}, msgs


def assemble(topic, parts):
    type_name = parts[0][1]
    if parts[0][0] == 'geometry':
        cat = {k: np.concatenate([p[2][k] for p in parts]) for k in parts[0][2] if k != 'frame'}
        names = list(dict.fromkeys(f for p in parts for f in p[3])) or ['']
        lookup = {f: i for i, f in enumerate(names)}
        codes = []
        for p in parts:
            remap = np.asarray([lookup[f] for f in p[3]] or [0], np.int32)
            codes.append(remap[p[2]['frame']])
        frames = np.concatenate(codes)
        loc = np.concatenate([p[4] for p in parts])
        order = None
        if len(cat['log_time']) > 1 and np.any(np.diff(cat['log_time']) < 0):
            order = np.argsort(cat['log_time'], kind='stable')
            cat = {k: v[order] for k, v in cat.items()}
            frames = frames[order]
            loc = loc[order]
        fields = {name: cat[name] for name, _ in cdr.LAYOUTS[type_name]}
        stamp_ns = cat['sec'] * 1_000_000_000 + cat['nanosec']
        frame_arr = np.asarray(names)[frames]
        return TopicData(topic, type_name, cat['log_time'], cat['publish_time'], stamp_ns,
                         frame_arr, loc, fields, sec=cat['sec'], nanosec=cat['nanosec'])
    cat = {k: np.concatenate([p[2][k] for p in parts]) for k in parts[0][2]}
    msgs = [m for p in parts for m in p[3]]
    loc = np.concatenate([p[4] for p in parts])
    order = np.argsort(cat['log_time'], kind='stable')
    cat = {k: v[order] for k, v in cat.items()}
    msgs = [msgs[i] for i in order]
    return TopicData(topic, type_name, cat['log_time'], cat['publish_time'], cat['stamp_ns'],
                     cat['frame_id'].astype(str), loc[order], {}, messages=msgs)
