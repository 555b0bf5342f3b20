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
A WebSocket client of the Foxglove protocol, on the standard library only (tests).

foxglove-sdk brings the server, not a client, and no WebSocket package is installed, so this
speaks RFC 6455 itself over a real TCP socket: the upgrade handshake (its accept key checked),
masked client frames, fragmented and control frames from the server. On top, the Foxglove
WebSocket protocol's JSON ops (``serverInfo``, ``advertise``, ``subscribe``) and the binary
``MessageData`` frame (op 0x01, uint32 subscription id, uint64 log time ns, payload).
"""

import base64
import hashlib
import json
import os
import socket
import struct
import time

_GUID = '258EAFA5-E914-47DA-95CA-C5AB0DC85B11'
SUBPROTOCOLS = ('foxglove.sdk.v1', 'foxglove.websocket.v1')


class FoxgloveClient:
    """Connect to ``ws://host:port``; raise OSError when the handshake fails."""

    def __init__(self, host, port, timeout=10.0):
        self.sock = socket.create_connection((host, port), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((
            f'GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n'
            f'Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n'
            f'Sec-WebSocket-Protocol: {", ".join(SUBPROTOCOLS)}\r\n\r\n').encode())
        head = b''
        while b'\r\n\r\n' not in head:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise OSError('connection closed during the handshake')
            head += chunk
        head, self._buf = head.split(b'\r\n\r\n', 1)
        lines = head.decode('latin-1').split('\r\n')
        if ' 101 ' not in lines[0] + ' ':
            raise OSError(f'no upgrade: {lines[0]}')
        fields = {k.strip().lower(): v.strip() for k, _, v in (ln.partition(':')
                                                               for ln in lines[1:])}
        accept = base64.b64encode(hashlib.sha1((key + _GUID).encode()).digest()).decode()
        if fields.get('sec-websocket-accept') != accept:
            raise OSError('bad Sec-WebSocket-Accept')
        self.subprotocol = fields.get('sec-websocket-protocol')
        self.channels = {}          # id -> advertised channel (dict)
        self.server_info = None

    def _ensure(self, n):
        """Have at least ``n`` bytes buffered (a timeout leaves the buffer as it was)."""
        while len(self._buf) < n:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise OSError('connection closed')
            self._buf += chunk

    def _send(self, opcode, payload):
        mask = os.urandom(4)
        n = len(payload)
        head = bytes([0x80 | opcode])
        if n < 126:
            head += bytes([0x80 | n])
        elif n < 1 << 16:
            head += bytes([0x80 | 126]) + struct.pack('>H', n)
        else:
            head += bytes([0x80 | 127]) + struct.pack('>Q', n)
        body = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
        self.sock.sendall(head + mask + body)

    def _frame(self):
        """Return ``(fin, opcode, payload)`` of the next frame, consumed only once complete."""
        self._ensure(2)
        b0, b1 = self._buf[0], self._buf[1]
        n, pos = b1 & 0x7F, 2
        if n == 126:
            self._ensure(4)
            n, pos = struct.unpack_from('>H', self._buf, 2)[0], 4
        elif n == 127:
            self._ensure(10)
            n, pos = struct.unpack_from('>Q', self._buf, 2)[0], 10
        masked = bool(b1 & 0x80)
        self._ensure(pos + 4 * masked + n)
        mask = self._buf[pos:pos + 4] if masked else None
        pos += 4 * masked
        data = self._buf[pos:pos + n]
        self._buf = self._buf[pos + n:]
        if mask:
            data = bytes(b ^ mask[i % 4] for i, b in enumerate(data))
        return bool(b0 & 0x80), b0 & 0x0F, data

    def recv_frame(self):
        """Return the next data message as ``(opcode, bytes)`` (1 text, 2 binary)."""
        parts, first = [], None
        while True:
            fin, opcode, data = self._frame()
            if opcode == 0x9:                       # ping
                self._send(0xA, data)
                continue
            if opcode == 0xA:
                continue
            if opcode == 0x8:
                raise OSError('server closed the connection')
            if opcode:
                first = opcode
            parts.append(data)
            if fin:
                return first, b''.join(parts)

    def subscribe(self, channel_ids):
        """Subscribe to channels; subscription id = channel id."""
        self._send(0x1, json.dumps({'op': 'subscribe', 'subscriptions': [
            {'id': int(c), 'channelId': int(c)} for c in channel_ids]}).encode())

    def poll(self, timeout):
        """
        Read frames for up to ``timeout`` s; return ``[(subscription id, log time, payload)]``.

        Text ops update :attr:`server_info` and :attr:`channels` on the way.
        """
        out = []
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.sock.settimeout(max(0.01, end - time.monotonic()))
            try:
                opcode, data = self.recv_frame()
            except socket.timeout:
                break
            if opcode == 0x1:
                msg = json.loads(data)
                if msg.get('op') == 'serverInfo':
                    self.server_info = msg
                elif msg.get('op') == 'advertise':
                    for ch in msg['channels']:
                        self.channels[ch['id']] = ch
                elif msg.get('op') == 'unadvertise':
                    for cid in msg['channelIds']:
                        self.channels.pop(cid, None)
            elif opcode == 0x2 and data[:1] == b'\x01':
                sub, log_time = struct.unpack_from('<IQ', data, 1)
                out.append((sub, log_time, data[13:]))
        return out

    def close(self):
        """Send a close frame and close the socket."""
        try:
            self._send(0x8, struct.pack('>H', 1000))
        except OSError:
            pass
        self.sock.close()
