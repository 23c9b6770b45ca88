"""``foxglove_bridge``: the race graph's topics live in Foxglove, over the SDK's WebSocket server.

The C++ foxglove_bridge is not a PyPI wheel; this node does its job for our graph with the
``foxglove-sdk`` package: raw subscriptions (CDR bytes, never deserialised) to the graph topics,
relayed to a Foxglove WebSocket server (``ws://host:port``, default ``127.0.0.1:8765``: loopback
unless told otherwise) on channels that carry exactly what the MCAP recorder writes: the fully
qualified topic, message encoding ``cdr``, schema ``pkg/msg/Type`` encoded ``ros2msg`` with
rosbag2's schema text (:func:`fe_strategy_ros.io.bag.schema_text`). So the shipped layout works
on the live connection as on a bag. Clients speak the SDK's subprotocol (``foxglove.sdk.v1``).

Topics: ``topics`` (relative names, resolved in this node's namespace) are advertised at start;
with ``discover`` the graph is scanned every ``discovery_period_s`` for any topic under this
node's namespace whose last name is a graph topic (``/car7/car_state``: other cars'
namespaces) with the graph's type, and each is added when it appears. With
``strip_namespace`` (default) channel names are relative to the node's namespace, like the
recorder's bag names under a launcher's per-run root, so the layout's ``/car_state`` fits.

A Foxglove client that subscribes late gets the last message of the latched topics (car_state,
safety_car, race_result) at once, as a bag's reader would have.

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

from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.io.bag import schema_text, type_name_of
from fe_strategy_ros.nodes import common as c

LATCHED = {c.CAR_STATE, c.SAFETY_CAR, c.RACE_RESULT}


class FoxgloveBridge(Node):
    """Raw graph subscriptions -> foxglove-sdk channels on one WebSocket server."""

    def __init__(self, **kwargs):
        super().__init__("foxglove_bridge", **kwargs)
        import foxglove

        self._fox = foxglove
        d = c.declare
        host = d(self, "host", "127.0.0.1", "address the WebSocket server binds to (loopback; "
                 "0.0.0.0 only if told to serve other machines)", read_only=True)
        port = d(self, "port", 8765, "WebSocket port (0: any free port)", 0, 65535,
                 read_only=True)
        topics = d(self, "topics", [t for t in c.GRAPH_TOPICS], "graph topics advertised at "
                   "start (relative names, this node's namespace)", read_only=True)
        self.discover = d(self, "discover", True, "add graph topics of any namespace as they "
                          "appear", read_only=True)
        period = d(self, "discovery_period_s", 0.5, "how often the graph is scanned [s]", 0.05,
                   60.0, read_only=True)
        self.strip = d(self, "strip_namespace", True, "channel names relative to this node's "
                       "namespace (a launcher's per-run root), as the recorder's strip_namespace "
                       "names the bag's topics, so the layout fits", read_only=True)
        self.wait_s = d(self, "wait_for_client_s", 0.0, "hold the DDS subscriptions until a "
                        "client subscribed, at most this long [s] (0: subscribe at once)", 0.0,
                        3600.0, read_only=True)
        self.fox_context = foxglove.Context()
        self._lock = threading.Lock()
        self._client_seen = threading.Event()
        self.channels: dict[str, object] = {}  # DDS topic name -> channel
        self._by_channel: dict[str, str] = {}  # channel topic -> DDS topic name
        self._last: dict[str, tuple[bytes, int]] = {}
        self._resend: dict[str, tuple[bytes, int]] = {}
        self._subs: dict[str, object] = {}
        self._wanted: dict[str, tuple[str, type]] = {}
        self.server = foxglove.start_server(name="fe_strategy_ros", host=host, port=port,
                                            context=self.fox_context,
                                            server_listener=_Listener(self))
        self.url = f"ws://{host}:{self.server.port}"
        self._since = time.monotonic()
        for t in topics:
            if t not in c.GRAPH_TOPICS:
                raise ConfigError(f"topics: {t!r} is not a topic of the race graph "
                                    f"({', '.join(c.GRAPH_TOPICS)})")
            self._add(self.resolve_topic_name(t), t)
        # wall-clock timer: a sim clock (use_sim_time) stands still until the race starts
        self.create_timer(period, self._tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._tick()
        self.get_logger().info(f"Foxglove WebSocket server on {self.url}")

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
        msg_type = c.GRAPH_TOPICS[key][0]
        type_name = type_name_of(msg_type)
        schema = self._fox.Schema(name=type_name, encoding="ros2msg",
                                  data=schema_text(type_name).encode())
        self.channels[name] = self._fox.Channel(local, schema=schema, message_encoding="cdr",
                                                context=self.fox_context)
        self._by_channel[local] = name
        self._wanted[name] = (key, msg_type)

    def _subscribe(self, name: str) -> None:
        key, msg_type = self._wanted[name]
        offered = c.GRAPH_TOPICS[key][1]
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=offered.reliability,
                         durability=offered.durability if offered.durability ==
                         DurabilityPolicy.TRANSIENT_LOCAL else DurabilityPolicy.VOLATILE)
        def on_message(data: bytes, info) -> None:
            self.relay(name, data, info)

        self._subs[name] = self.create_subscription(msg_type, name, on_message, qos, raw=True)

    def _tick(self) -> None:
        self._resend_latched()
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
        """One CDR message to the channel: log time = receive time (as the recorder)."""
        recv_ns = int((info or {}).get("received_timestamp") or 0) or time.time_ns()
        with self._lock:
            if self._wanted[name][0] in LATCHED:
                self._last[name] = (bytes(data), recv_ns)
            self.channels[name].log(bytes(data), log_time=recv_ns)

    def on_client_subscribe(self, topic: str) -> None:
        """(SDK thread) A client subscribed to ``topic``: count it; the next tick re-sends the
        latched message logged before this moment (later ones reach the client anyway)."""
        name = self._by_channel.get(topic, topic)
        with self._lock:  # what was logged before now may have missed this client
            if name in self._last:
                self._resend[name] = self._last[name]
        self._client_seen.set()

    def _resend_latched(self) -> None:
        """A late viewer gets the last message of each latched topic, as DDS would."""
        with self._lock:
            todo, self._resend = self._resend, {}
            for topic, (data, log_ns) in todo.items():
                self.channels[topic].log(data, log_time=log_ns)

    def destroy_node(self):
        self.server.stop()
        return super().destroy_node()


class _Listener:
    """foxglove-sdk ServerListener: forwards subscriptions to the bridge."""

    def __init__(self, bridge: FoxgloveBridge):
        self.bridge = bridge

    def on_subscribe(self, client, channel) -> None:
        self.bridge.on_client_subscribe(channel.topic)

    def on_unsubscribe(self, client, channel) -> None:
        pass


def main(args=None) -> int:
    return c.run_node("foxglove_bridge", FoxgloveBridge, args)


if __name__ == "__main__":
    sys.exit(main())
