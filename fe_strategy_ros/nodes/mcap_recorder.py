"""``mcap_recorder``: records the race graph's topics to a rosbag2 bag (or one MCAP file).

Raw subscriptions (CDR bytes, no deserialisation) to ``topics`` (+ ``/clock`` with
``record_clock``), written by :class:`fe_strategy_ros.io.bag.BagWriter` (``output`` ending in
``.mcap``: one file; otherwise a bag directory DIR/DIR_0.mcap + metadata.yaml): log_time = receive
time, publish_time = the publisher's source timestamp (send time). A byte-identical repeat of the
previous message on a stamped topic (the plant republishing its grid state, or a latched sample
delivered again) is written once.

SIGINT / SIGTERM: stop, take what DDS has already delivered, write the summary and the
``rosbag2`` metadata record, exit 0. SIGKILL: every message received so far is in a complete
chunk (``chunk_size_bytes: 1``) of the ``*.mcap.part`` file; ``python -m fe_strategy_ros.io.bag
recover`` restores the file. With ``stop_on_race_result`` it closes and exits by itself after
the race result and the final CarState are recorded.
"""

from __future__ import annotations

import signal
import sys
import time

import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.io.bag import BagWriter, qos_yaml, type_name_of
from fe_strategy_ros.nodes import common as c
from fe_strategy_ros.nodes.rosenv import force_loopback

DEFAULT_TOPICS = [c.CAR_STATE, c.STRATEGY_COMMAND, c.SAFETY_CAR, c.RACE_RESULT]
STAMPED = {c.CAR_STATE, c.STRATEGY_COMMAND, c.RACE_RESULT}


class McapRecorder(Node):
    """Raw subscriptions -> BagWriter. Closes the file in ``destroy_node``."""

    def __init__(self, **kwargs):
        super().__init__("mcap_recorder", **kwargs)
        d = c.declare
        out = d(self, "output", "out/race.mcap", "PATH.mcap (one MCAP file) or a rosbag2 bag "
                "directory (DIR/DIR_0.mcap + metadata.yaml); overwritten",
                read_only=True)
        topics = d(self, "topics", DEFAULT_TOPICS, "graph topics to record (relative names)",
                   read_only=True)
        clock = d(self, "record_clock", False, "also record /clock (timed pacing)",
                  read_only=True)
        chunk = d(self, "chunk_size_bytes", 1, "MCAP chunk size: a chunk is closed and flushed "
                  "once it holds this many bytes (1 = after every message)", 1, 2**30,
                  read_only=True)
        d(self, "stop_on_race_result", False, "close the file and exit once race_result and "
          "the final car_state are recorded")
        d(self, "stop_grace_s", 0.3, "after the race result, keep recording this long for "
          "stragglers [s]", 0.0, 10.0)
        topics = list(topics) + ([c.CLOCK] if clock and c.CLOCK not in topics else [])
        for t in topics:
            if t not in c.GRAPH_TOPICS:
                raise ConfigError(f"topics: {t!r} is not a topic of the race graph "
                                  f"({', '.join(c.GRAPH_TOPICS)})")
        self.bag = BagWriter(out, chunk_size=chunk)
        self.finished = Future()
        self.duplicates = 0
        self._last: dict[str, bytes] = {}
        self._final_state = False
        self._result_at: float | None = None
        self._subs = []
        for t in topics:
            msg_type, offered = c.GRAPH_TOPICS[t]
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                             reliability=offered.reliability,
                             durability=offered.durability if offered.durability ==
                             DurabilityPolicy.TRANSIENT_LOCAL else DurabilityPolicy.VOLATILE)
            sub = self.create_subscription(msg_type, t, self._callback(t, msg_type), qos,
                                           raw=True)
            self._subs.append(sub)
        self.create_timer(0.05, self._check_stop)
        self.get_logger().info(f"recording {', '.join(topics)} to {out}")

    def _callback(self, topic: str, msg_type):
        def on_message(data: bytes, info) -> None:
            self.on_message(topic, msg_type, data, info)
        return on_message

    def on_message(self, topic: str, msg_type, data: bytes, info) -> None:
        if self.bag.closed:
            return
        recv_ns = int(info.get("received_timestamp") or 0) or time.time_ns()
        send_ns = int(info.get("source_timestamp") or 0) or recv_ns
        if topic in STAMPED and self._last.get(topic) == data:
            self.duplicates += 1
            return
        self._last[topic] = data
        name = self.resolve_topic_name(topic)
        if name not in self.bag.channels:
            self.bag.add_topic(name, type_name_of(msg_type), self._offered_qos(name, topic))
        self.bag.write(name, data, recv_ns, send_ns)
        if topic == c.CAR_STATE:
            self._final_state |= bool(deserialize_message(data, msg_type).race_finished)
        elif topic == c.RACE_RESULT and self._result_at is None:
            self._result_at = time.monotonic()

    def _offered_qos(self, name: str, topic: str) -> str:
        """The QoS the topic's publishers offer (from the graph), else the graph's design."""
        try:
            infos = self.get_publishers_info_by_topic(name)
        except Exception:
            infos = []
        profiles = [i.qos_profile for i in infos] or [c.GRAPH_TOPICS[topic][1]]
        return qos_yaml(profiles)

    def _check_stop(self) -> None:
        if self._result_at is None or not self.get_parameter("stop_on_race_result").value:
            return
        waited = time.monotonic() - self._result_at
        if (self._final_state and waited >= self.get_parameter("stop_grace_s").value) \
                or waited > 5.0:
            self.close()
            if not self.finished.done():
                self.finished.set_result(True)

    def close(self) -> None:
        if not self.bag.closed:
            self.bag.close()
            self.get_logger().info(f"closed {self.bag.path}: {self.bag.count} messages "
                                   f"({self.duplicates} repeats skipped)")

    def destroy_node(self):
        self.close()
        return super().destroy_node()


def main(args=None) -> int:
    """Own signal handling: SIGINT/SIGTERM stop spinning, then the delivered backlog is taken."""
    force_loopback()
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:
        print(f"mcap_recorder: error: {exc}", file=sys.stderr)
        return 2
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, _frame: stop.append(signum))
    node = None
    try:
        node = McapRecorder()
        while not stop and not node.finished.done():
            rclpy.spin_once(node, timeout_sec=0.05)
        end = time.monotonic() + 0.2  # drain what DDS already holds
        while not node.finished.done() and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.02)
    except (ConfigError, rclpy.exceptions.ParameterException) as exc:
        print(f"mcap_recorder: error: {exc}", file=sys.stderr)
        return 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
