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
Live ROS topics to Foxglove over its WebSocket protocol, with the ``foxglove-sdk`` package.

``tissue-force monitor --foxglove [--port P]`` serves the topics it monitors (the force node's
wrench, phase, events, ``/diagnostics`` and the measured ``tool/wrench``; names and QoS from
``interfaces/topics.yaml``, remaps applied) at ``ws://HOST:P``: in Foxglove, *Open connection*,
*Foxglove WebSocket*. Each topic is subscribed raw (``raw=True``: the CDR bytes, not a Python
message) and forwarded unchanged as a channel of encoding ``cdr`` with its ``ros2msg`` schema
(:func:`.bag.msgtext.definition`), so the viewer decodes it as it decodes a ROS 2 bag; the log
time is the receive time (ns). The SDK sends a channel's messages only to clients subscribed to
it, so an idle server costs one ``log`` call per message. Foxglove has no latching: the newest
message of a latched (transient local) topic, the phase, is sent again when a client subscribes
to it, so a viewer that connects mid-insertion shows the current phase at once.
"""

import time


class FoxgloveBridge:
    """
    A Foxglove WebSocket server fed by raw ROS subscriptions of ``node``.

    :param node: an rclpy node (its executor spins the subscriptions)
    :param entries: topic entries of :mod:`.interfaces` (``name``, ``type``, ``qos``)
    :param host: address to bind (``127.0.0.1``: this machine only; ``0.0.0.0``: every
        interface)
    :param port: TCP port (0: any free port; :attr:`port` says which)
    :param name: server name shown by Foxglove
    :raises ImportError: when ``foxglove-sdk`` is not installed
    :raises RuntimeError: when the server cannot start (e.g. the port is taken)
    """

    def __init__(self, node, entries, host: str = '127.0.0.1', port: int = 8765,
                 name: str = 'tissue_force_ros'):
        import foxglove

        from . import interfaces
        from .bag.msgtext import definition

        from foxglove.websocket import ServerListener

        bridge = self

        class Listener(ServerListener):

            def on_subscribe(self, client, channel):
                bridge._replay_latched(channel.id)

        self._latched = {}        # channel id -> newest message of a transient-local topic
        self._context = foxglove.Context()
        try:
            self.server = foxglove.start_server(name=name, host=host, port=int(port),
                                                context=self._context,
                                                server_listener=Listener())
        except Exception as exc:          # the SDK raises its own error types
            raise RuntimeError(f'cannot serve on {host}:{port}: {exc}') from None
        self.host = host
        self.channels = {}
        self.counts = {}
        self._subs = []
        for entry in entries:
            holder = []
            sub = node.create_subscription(
                interfaces.msg_type(entry), entry['name'], self._deferred(holder),
                interfaces.qos_profile(entry), raw=True)
            topic = sub.topic_name
            schema = foxglove.Schema(name=entry['type'], encoding='ros2msg',
                                     data=definition(entry['type']).encode('utf-8'))
            channel = foxglove.Channel(topic, schema=schema, message_encoding='cdr',
                                       context=self._context)
            self.channels[topic] = channel
            self.counts[topic] = 0
            latched = entry.get('durability') == 'transient_local'
            holder.append(self._forward(channel, topic, latched))
            self._subs.append((node, sub))

    @staticmethod
    def _deferred(holder):
        # one positional parameter: rclpy passes a MessageInfo to callbacks that take two
        def callback(raw):
            holder[0](raw)
        return callback

    def _forward(self, channel, topic, latched):
        def forward(raw):
            self.counts[topic] += 1
            data = bytes(raw)
            if latched:
                self._latched[channel.id()] = (channel, data)
            channel.log(data, log_time=time.time_ns())
        return forward

    def _replay_latched(self, channel_id):
        """Send a latched topic's newest message again when a client subscribes to it."""
        held = self._latched.get(channel_id)
        if held is not None:
            held[0].log(held[1], log_time=time.time_ns())

    @property
    def port(self) -> int:
        """Return the TCP port the server listens on."""
        return int(self.server.port)

    @property
    def url(self) -> str:
        """Return the ``ws://`` address to open in Foxglove."""
        return f'ws://{self.host}:{self.port}'

    def stop(self) -> None:
        """Stop the server and destroy the bridge's subscriptions (idempotent)."""
        for node, sub in self._subs:
            try:
                node.destroy_subscription(sub)
            except Exception:             # the node may already be destroyed
                pass
        self._subs = []
        for channel in self.channels.values():
            channel.close()
        if self.server is not None:
            self.server.stop()
            self.server = None


def monitor_bridge(node, args) -> 'FoxgloveBridge | None':
    """
    Start the bridge of ``tissue-force monitor --foxglove`` on its topics; None when not asked.

    :raises CliError: one line when foxglove-sdk is missing or the port cannot be served
    """
    if not getattr(args, 'foxglove', False):
        return None
    import sys

    from . import interfaces
    from .cli.safe_io import CliError
    try:
        import foxglove  # noqa: F401
    except ImportError:
        raise CliError('--foxglove needs the foxglove-sdk package',
                       hint='pip install "foxglove-sdk>=0.30"') from None
    keys = ('wrench', 'phase', 'events', 'diagnostics', 'measured_wrench')
    entries = [interfaces.topic('monitor', k) for k in keys]
    try:
        bridge = FoxgloveBridge(node, entries, host=args.host, port=args.port)
    except RuntimeError as exc:
        raise CliError(f'--foxglove: {exc}', hint='choose another --port') from None
    print(f'monitor: serving {", ".join(bridge.channels)} to Foxglove at {bridge.url}',
          file=sys.stderr, flush=True)
    return bridge


__all__ = ['FoxgloveBridge', 'monitor_bridge']
