"""``foxglove_bridge``: the race graph's topics live in Foxglove, over the SDK's WebSocket server.

The C++ foxglove_bridge is not a PyPI wheel; this node does its job for our graph with the
``foxglove-sdk`` package: raw subscriptions (CDR bytes, never deserialised) to the graph topics,
relayed to a Foxglove WebSocket server (``ws://host:port``, default ``127.0.0.1:8765``: loopback
unless told otherwise; another address needs ``allow_remote`` and is warned about) on channels
that carry exactly what the MCAP recorder writes: the fully qualified topic, message encoding
``cdr``, schema ``pkg/msg/Type`` encoded ``ros2msg`` with rosbag2's schema text
(:func:`fe_strategy_ros.io.bag.schema_text`), ``/diagnostics`` included. So the shipped layout
works on the live connection as on a bag.

The SDK's server listens on a loopback port of its own; clients reach it through
:class:`~fe_strategy_ros.nodes.ws_front.WsFront` on ``host:port``, which accepts the
``foxglove.sdk.v1`` and ``foxglove.websocket.v1`` subprotocols and, when the bridge stops,
closes each connection with code 1001 and a reason ("race finished", or why it stopped).
``serverInfo`` advertises the ``time`` capability and ``cdr``. The server time and the messages'
log times come from one clock, as the protocol asks: with ``race_clock`` (timed pacing) the
race clock, each ``/clock`` message (wall time, and no server time, before the first); without
(lockstep races have no ``/clock``) the wall clock, sent with each message.

Topics: ``topics`` (relative names, resolved in this node's namespace) are advertised at start;
with ``discover`` the graph is scanned every ``discovery_period_s`` for any topic under this
node's namespace whose last name is a graph topic (``/car7/car_state``: other cars'
namespaces) with the graph's type, and each is added when it appears. With
``strip_namespace`` (default) channel names are relative to the node's namespace, like the
recorder's bag names under a launcher's per-run root, so the layout's ``/car_state`` fits.

The latched topics (car_state, safety_car, race_result) go to each subscribed client on its
own (the SDK's per-sink log; a client's sink id is its client id, both drawn together): a client
that subscribes gets the last message at once, as DDS gives a late reader, and only that
client: the others never see a message twice.

The live view trusts what the race trusts (:mod:`fe_strategy_ros.nodes.trust`): a race topic
(``/clock`` included) is relayed only from its peer, ``/diagnostics`` only from the race's
nodes (``trusted_nodes``); what else comes goes to ``/untrusted/<channel>``, never to the race's
channel (nor, for ``/clock``, to the server time), and each foreign publisher is named on the
console and in an ERROR status on ``/diagnostics``, which this node also sends straight to
its viewers (a foreign ``/diagnostics`` publisher cannot hide it).

``wait_for_client_s`` > 0: the DDS subscriptions are made only once a client has subscribed to a
channel (or that many seconds passed), so a plant that waits for its subscribers (launcher
``--live``) holds the race until someone watches.
"""

from __future__ import annotations

import sys
import threading
import time

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile
from rclpy.serialization import deserialize_message, serialize_message

from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.io.bag import schema_text, type_name_of
from fe_strategy_ros.nodes import common as c
from fe_strategy_ros.nodes.live_server import REMOTE_WARNING, is_loopback
from fe_strategy_ros.nodes.trust import make_guard
from fe_strategy_ros.nodes.ws_front import WsFront

LATCHED = {c.CAR_STATE, c.SAFETY_CAR, c.RACE_RESULT}
DEFAULT_TOPICS = [*c.GRAPH_TOPICS, c.DIAGNOSTICS]
#: channel names of what a foreign publisher's presence kept off a race channel
UNTRUSTED = "/untrusted"


class FoxgloveBridge(Node):
    """Raw graph subscriptions -> foxglove-sdk channels on one WebSocket server."""

    def __init__(self, **kwargs):
        super().__init__("foxglove_bridge", **kwargs)
        import foxglove
        from foxglove.websocket import Capability

        self._fox = foxglove
        p = self._declare()
        self.discover, self.strip, self.wait_s = p["discover"], p["strip"], p["wait_s"]
        self.race_clock = p["race_clock"]
        remote = not is_loopback(p["host"])
        if remote and not p["allow_remote"]:
            raise ConfigError(f"host = {p['host']!r}: not a loopback address; set "
                              f"allow_remote to serve the telemetry to other machines")
        self.fox_context = foxglove.Context()
        self._lock = threading.Lock()
        self._client_seen = threading.Event()
        self.channels: dict[str, object] = {}  # DDS topic name -> channel
        self._by_channel: dict[str, str] = {}  # channel topic -> DDS topic name
        self._last: dict[str, tuple[bytes, int]] = {}
        self._watchers: dict[str, set[int]] = {}  # latched DDS topic -> client (sink) ids
        self._subs: dict[str, object] = {}
        self._wanted: dict[str, tuple[str, type]] = {}
        self.clock_ns = 0  # the race clock (last /clock), 0 before the first
        self.results = 0
        self._untrusted: dict[str, object] = {}  # DDS topic name -> its /untrusted channel
        self._own_diag: list[bytes] = []  # our trust reports, sent to the viewers directly
        self.pub_diag = self.create_publisher(c.DiagnosticArray, c.DIAGNOSTICS,
                                              c.DIAGNOSTICS_QOS)
        self.guard = make_guard(self, _TrustReports(self))
        self.server = foxglove.start_server(
            name="fe_strategy_ros", host="127.0.0.1", port=0, context=self.fox_context,
            server_listener=_Listener(self), capabilities=[Capability.Time],
            supported_encodings=["cdr"])
        try:
            self.front = WsFront(p["host"], p["port"], self.server.port)
        except BaseException:
            self.server.stop()
            raise
        self.url = f"ws://{p['host']}:{self.front.port}"
        if remote:
            self.get_logger().warning(REMOTE_WARNING.format(url=self.url, port=self.front.port))
        self._since = time.monotonic()
        for t in p["topics"]:
            if t not in c.RECORDABLE:
                raise ConfigError(f"topics: {t!r} is not a topic of the race graph "
                                  f"({', '.join(c.RECORDABLE)})")
            self._add(self.resolve_topic_name(t), t)
        # wall-clock timer: a sim clock (use_sim_time) stands still until the race starts
        self.create_timer(p["period"], self._tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._tick()
        self.get_logger().info(f"Foxglove WebSocket server on {self.url}")

    def _declare(self) -> dict:
        d = c.declare
        return {
            "host": d(self, "host", "127.0.0.1", "address the WebSocket server binds to "
                      "(loopback; another one only with allow_remote)", read_only=True),
            "allow_remote": d(self, "allow_remote", False, "allow a non-loopback host: anyone "
                              "who can reach the port sees the telemetry", read_only=True),
            "port": d(self, "port", 8765, "WebSocket port (0: any free port)", 0, 65535,
                      read_only=True),
            "topics": d(self, "topics", DEFAULT_TOPICS, "graph topics advertised at start "
                        "(relative names, this node's namespace; /diagnostics absolute)",
                        read_only=True),
            "discover": d(self, "discover", True, "add graph topics of any namespace as "
                          "they appear", read_only=True),
            "period": d(self, "discovery_period_s", 0.5, "how often the graph is scanned [s]",
                        0.05, 60.0, read_only=True),
            "strip": d(self, "strip_namespace", True, "channel names relative to this node's "
                       "namespace (a launcher's per-run root), as the recorder's "
                       "strip_namespace names the bag's topics, so the layout fits",
                       read_only=True),
            "race_clock": d(self, "race_clock", True, "server time and log times from /clock "
                            "(timed pacing); false: the wall clock, sent with each message "
                            "(lockstep races have no /clock)", read_only=True),
            "wait_s": d(self, "wait_for_client_s", 0.0, "hold the DDS subscriptions until a "
                        "client subscribed, at most this long [s] (0: subscribe at once)", 0.0,
                        3600.0, read_only=True),
        }

    # -- channels and subscriptions -------------------------------------------------------
    def local_name(self, name: str) -> str | None:
        """The channel name of DDS topic ``name``: relative to this node's namespace with
        ``strip_namespace``; None for a topic outside it (another run's)."""
        own = self.get_namespace().rstrip("/")
        if not own:
            return name
        if not name.startswith(own + "/"):
            return None
        return name[len(own):] if self.strip else name

    def _add(self, name: str, key: str) -> None:
        """Advertise ``name`` (graph topic ``key``) now; subscribe once clients may watch."""
        local = self.local_name(name)
        if name in self.channels or local is None:
            return
        msg_type = c.RECORDABLE[key][0]
        self.channels[name] = self._channel(local, msg_type)
        self._by_channel[local] = name
        self._wanted[name] = (key, msg_type)
        if key in LATCHED:
            self._watchers[name] = set()

    def _channel(self, topic: str, msg_type):
        """A CDR channel with rosbag2's schema text of ``msg_type``."""
        type_name = type_name_of(msg_type)
        schema = self._fox.Schema(name=type_name, encoding="ros2msg",
                                  data=schema_text(type_name).encode())
        return self._fox.Channel(topic, schema=schema, message_encoding="cdr",
                                 context=self.fox_context)

    def _subscribe(self, name: str) -> None:
        key, msg_type = self._wanted[name]
        offered = c.RECORDABLE[key][1]
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=offered.reliability,
                         durability=offered.durability if offered.durability ==
                         DurabilityPolicy.TRANSIENT_LOCAL else DurabilityPolicy.VOLATILE)
        def on_message(data: bytes, info) -> None:
            self.relay(name, data, info)

        def on_reject(data: bytes, info) -> None:
            self.relay_untrusted(name, data)

        self._subs[name] = self.guard.subscribe(
            msg_type, name, on_message, qos, raw=True, with_info=True, on_reject=on_reject,
            allowed=self.guard.trusted if key == c.DIAGNOSTICS else None)

    def _tick(self) -> None:
        if self.discover:
            for name, types in self.get_topic_names_and_types():
                local = self.local_name(name)
                key = local if local == c.CLOCK else name.rsplit("/", 1)[-1]
                if key in c.GRAPH_TOPICS and type_name_of(c.GRAPH_TOPICS[key][0]) in types:
                    self._add(name, key)
        ready = self.wait_s <= 0 or self._client_seen.is_set() or \
            time.monotonic() - self._since > self.wait_s
        if ready:
            for name in self._wanted:
                if name not in self._subs:
                    self._subscribe(name)

    def relay(self, name: str, data: bytes, info=None) -> None:
        """One CDR message to the channel, log time = the race clock now (wall time before
        the first /clock); latched topics to each watching client on its own."""
        key, msg_type = self._wanted[name]
        data = bytes(data)
        if self._own(key, data):
            return
        if key == c.CLOCK and self.race_clock:
            clock = deserialize_message(data, msg_type).clock
            self.clock_ns = max(self.clock_ns, clock.sec * 1_000_000_000 + clock.nanosec)
            self.server.broadcast_time(self.clock_ns)
        log_ns = self.clock_ns or time.time_ns()
        if not self.race_clock:  # the server time is the source of the log times: one clock
            self.server.broadcast_time(log_ns)
        if key not in LATCHED:
            self.channels[name].log(data, log_time=log_ns)
            return
        self.results += key == c.RACE_RESULT
        with self._lock:  # against on_client_subscribe: each client gets each message once
            self._last[name] = (data, log_ns)
            for client_id in self._watchers[name]:
                self.channels[name].log(data, log_time=log_ns, sink_id=client_id)

    def relay_untrusted(self, name: str, data: bytes) -> None:
        """A message the guard refused: to ``/untrusted/<channel>`` (made when first needed)."""
        if self._own(self._wanted[name][0], bytes(data)):
            return
        if name not in self._untrusted:
            self._untrusted[name] = self._channel(UNTRUSTED + self.local_name(name),
                                                  self._wanted[name][1])
        self._untrusted[name].log(bytes(data), log_time=time.time_ns())

    def _own(self, key: str, data: bytes) -> bool:
        """Our own trust report coming back from DDS (already sent by send_own_diagnostics)."""
        if key != c.DIAGNOSTICS or data not in self._own_diag:
            return False
        self._own_diag.remove(data)
        return True

    def send_own_diagnostics(self, msg) -> None:
        """Our trust report: on /diagnostics (the recorder), and to the viewers at once."""
        self.pub_diag.publish(msg)
        data = bytes(serialize_message(msg))
        self._own_diag = [*self._own_diag[-19:], data]
        for name, (key, _type) in self._wanted.items():
            if key == c.DIAGNOSTICS:
                self.channels[name].log(data, log_time=self.clock_ns or time.time_ns())

    def on_client_subscribe(self, client_id: int, topic: str) -> None:
        """(SDK thread) ``client_id`` subscribed to channel ``topic``: a latched topic's last
        message goes to it alone, and every later one (relay)."""
        name = self._by_channel.get(topic)
        if name in self._watchers:
            with self._lock:
                self._watchers[name].add(client_id)
                if name in self._last:
                    data, log_ns = self._last[name]
                    self.channels[name].log(data, log_time=log_ns, sink_id=client_id)
        self._client_seen.set()

    def on_client_unsubscribe(self, client_id: int, topic: str) -> None:
        name = self._by_channel.get(topic)
        if name in self._watchers:
            with self._lock:
                self._watchers[name].discard(client_id)

    def destroy_node(self):
        reason = ("race finished" if self.results else "race graph stopped before a result") \
            + ": fe_strategy_ros live relay closing"
        self.front.close_all(reason)
        self.server.stop()
        self.front.stop()
        return super().destroy_node()


class _TrustReports:
    """What the guard publishes its /diagnostics on: :meth:`FoxgloveBridge.send_own_diagnostics`."""

    def __init__(self, bridge: FoxgloveBridge):
        self.bridge = bridge

    def publish(self, msg) -> None:
        self.bridge.send_own_diagnostics(msg)


class _Listener:
    """foxglove-sdk ServerListener: forwards subscriptions to the bridge."""

    def __init__(self, bridge: FoxgloveBridge):
        self.bridge = bridge

    def on_subscribe(self, client, channel) -> None:
        self.bridge.on_client_subscribe(client.id, channel.topic)

    def on_unsubscribe(self, client, channel) -> None:
        self.bridge.on_client_unsubscribe(client.id, channel.topic)


def main(args=None) -> int:
    return c.run_node("foxglove_bridge", FoxgloveBridge, args)


if __name__ == "__main__":
    sys.exit(main())
