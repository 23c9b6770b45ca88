"""``mcap_recorder``: records the race graph's topics to a rosbag2 bag (or one MCAP file).

Raw subscriptions (CDR bytes, no deserialisation) to ``topics`` (+ ``/clock`` with
``record_clock``), written by :class:`fe_strategy_ros.io.bag.BagWriter` (``output`` ending in
``.mcap``: one file; otherwise a bag directory DIR/DIR_0.mcap + metadata.yaml): log_time = the
time the recorder takes the message (its callback's wall clock, never before the previous
message's: the file is in log-time order, ``mcap doctor --strict-message-order`` passes),
publish_time = the publisher's source timestamp (send time). A byte-identical repeat of the
previous message on a stamped topic (the plant republishing its grid state, or a latched sample
delivered again) is written once.

One recorder can record several cars: ``namespaces`` (e.g. ``[car1, car2]``) subscribes each
topic under each namespace (relative to the recorder's own namespace), plus ``/diagnostics``
once. With ``strip_namespace`` the bag's topic names are relative to the recorder's namespace
(the launcher's per-run root), so the Foxglove layout fits every run.

SIGINT / SIGTERM: stop, take what DDS has already delivered, write the summary and the
``rosbag2`` metadata record, exit 0. SIGKILL: every message received so far is in a complete
chunk (``chunk_size_bytes: 1``) of the ``*.mcap.part`` file; ``python -m fe_strategy_ros.io.bag
recover`` restores the file. With ``stop_on_race_result`` it closes and exits by itself after
the race result and the final CarState are recorded.

Race topics are taken from their peer only (:mod:`fe_strategy_ros.nodes.trust`), ``/diagnostics``
from the run's nodes only (``trusted_nodes``; anyone's when started by hand); once a foreign
publisher shows up on one, what is not the peer's (and, through a second best-effort volatile
subscription that matches any writer, what the foreign one sends) is written under
``/untrusted/<topic>``, so the bag shows what happened without mixing it into the race.
"""

from __future__ import annotations

import sys
import time

from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.task import Future

from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.io.bag import (
    RACE_METADATA,
    BagWriter,
    qos_yaml,
    track_metadata,
    type_name_of,
)
from fe_strategy_ros.nodes import common as c
from fe_strategy_ros.nodes.trust import make_guard

#: every recordable topic but /clock (recorded with record_clock)
DEFAULT_TOPICS = [t for t in c.RECORDABLE if t != c.CLOCK]
STAMPED = {c.CAR_STATE, c.STRATEGY_COMMAND, c.RACE_RESULT}
#: bag names of what came while a foreign publisher was on a race topic: /untrusted/<topic>
UNTRUSTED = "/untrusted"
#: matches every writer (a transient-local reader does not match a volatile one)
WATCH_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                       reliability=ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.VOLATILE)


def team_cars(namespaces, profiles, seeds, profiles_json=None) -> dict[str, str]:
    """A team's real cars for the bag metadata: ``<namespace>/car_profile``,
    ``<namespace>/car_profile_json`` (the resolved profile) and ``<namespace>/car_seed`` of
    every namespace with a profile (a replay of that car reads them as a single race's)."""
    profiles, seeds = list(profiles or []), list(seeds or [])
    jsons = list(profiles_json or [])
    if not profiles and not seeds and not jsons:
        return {}
    spaces = list(namespaces or [])
    if len(profiles) != len(spaces) or len(seeds) != len(spaces) or \
            len(jsons) not in (0, len(spaces)):
        raise ConfigError(f"car_profiles = {profiles}, car_seeds = {seeds}: expected one of "
                          f"each per namespace ({len(spaces)}: {spaces}), and as many "
                          f"car_profiles_json or none")
    out = {}
    for i, (ns, prof, seed) in enumerate(zip(spaces, profiles, seeds, strict=True)):
        if prof:
            out[f"{ns.strip('/')}/car_profile"] = str(prof)
            if jsons and jsons[i]:
                out[f"{ns.strip('/')}/car_profile_json"] = str(jsons[i])
            out[f"{ns.strip('/')}/car_seed"] = str(int(seed))
    return out


class McapRecorder(Node):
    """Raw subscriptions -> BagWriter. Closes the file in ``destroy_node``."""

    def __init__(self, **kwargs):
        super().__init__("mcap_recorder", **kwargs)
        p = self._declare()
        self.bag = BagWriter(p["output"], chunk_size=p["chunk_size_bytes"])
        if p["track_file"]:  # the track, and the real car a replay can race again
            car = {k: str(p[k]) for k in ("car_profile", "car_profile_json", "car_seed")
                   if p[k] not in ("", -1)}
            car.update(team_cars(p["namespaces"], p["car_profiles"], p["car_seeds"],
                                 p["car_profiles_json"]))
            self.bag.add_metadata(RACE_METADATA, {**track_metadata(p["track_file"]), **car})
        self.finished = Future()
        self.duplicates = 0
        self._last: dict[str, bytes] = {}
        self._final_state: set[str] = set()
        self._result_at: dict[str, float] = {}
        self._subs = []
        self._untrusted: dict[str, set[bytes]] = {}  # bag name -> messages written there
        self._where: dict[str, tuple] = {}  # resolved topic -> (ns, topic, sub_name)
        self._watched: set[str] = set()
        self.pub_diag = self.create_publisher(c.DiagnosticArray, c.DIAGNOSTICS,
                                              c.DIAGNOSTICS_QOS)
        self.guard = make_guard(self, self.pub_diag, on_foreign=self._watch)
        plan = self._plan(p)
        for item in plan:
            if item[1] != c.CAR_STATE:
                self._subscribe(*item)
        # car_state last: the plant starts lap 1 only once car_state's readers are in, so
        # subscribing to it once our strategy_command reader has met its strategist means no
        # command is missed (the strategist keeps only the last 10 for late readers)
        self._gated = [item for item in plan if item[1] == c.CAR_STATE]
        self._gate_until = time.monotonic() + p["gate_timeout_s"]
        self._gate_timer = self.create_timer(0.01, self._open_gate)
        self.create_timer(0.05, self._check_stop)
        self.get_logger().info(f"recording {', '.join(s[2] for s in plan)} to {p['output']}")

    def _subscribe(self, ns: str, topic: str, sub_name: str):
        msg_type, offered = c.RECORDABLE[topic]
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=offered.reliability,
                         durability=offered.durability if offered.durability ==
                         DurabilityPolicy.TRANSIENT_LOCAL else DurabilityPolicy.VOLATILE)
        on_message = self._callback(ns, topic, msg_type)
        # a race topic: its peer's messages; /diagnostics: the run's nodes' (any node's when
        # started by hand); the others to /untrusted/...
        sub = self.guard.subscribe(msg_type, sub_name, on_message, qos, raw=True,
                                   with_info=True,
                                   on_reject=self._untrusted_callback(ns, topic, msg_type),
                                   allowed=self.guard.trusted if topic == c.DIAGNOSTICS
                                   else None)
        self._where[sub.topic_name] = (ns, topic, msg_type)
        self._subs.append(sub)
        return sub

    def _watch(self, resolved: str) -> None:
        """A foreign publisher on a race topic: also subscribe with the QoS that matches any
        writer (best effort, volatile), so its messages reach the bag (``/untrusted/...``)."""
        if resolved in self._watched or resolved not in self._where:
            return
        self._watched.add(resolved)
        ns, topic, msg_type = self._where[resolved]
        self.create_subscription(msg_type, resolved,
                                 self._untrusted_callback(ns, topic, msg_type), WATCH_QOS,
                                 raw=True)

    def _untrusted_callback(self, ns: str, topic: str, msg_type):
        def on_untrusted(data: bytes, info) -> None:
            if self.bag.closed or (topic == c.DIAGNOSTICS and not self.guard.in_taint(
                    self.resolve_topic_name(topic))):
                return  # the watch copy of the run's own diagnostics: in /diagnostics
            sub_name = f"{ns}/{topic.lstrip('/')}" if ns else topic
            name = UNTRUSTED + self.bag_name(sub_name)
            seen = self._untrusted.setdefault(name, set())
            if data in seen or data == self._last.get(f"{ns}/{topic}"):
                return  # the watch copy of a message already written
            seen.add(data)
            if name not in self.bag.channels:
                self.bag.add_topic(name, type_name_of(msg_type),
                                   self._offered_qos(self.resolve_topic_name(sub_name), topic))
            recv_ns = max(time.time_ns(), self.bag.last_ns or 0)  # the bag's log-time order
            self.bag.write(name, data, recv_ns, int(info.get("source_timestamp") or 0) or recv_ns)
        return on_untrusted

    def _open_gate(self) -> None:
        """Subscribe each namespace's car_state once its strategy_command has a publisher."""
        commands = {s.topic_name: s for s in self._subs}
        late = time.monotonic() > self._gate_until
        for item in list(self._gated):
            ns = item[0]
            cmd = commands.get(self.resolve_topic_name(f"{ns}/{c.STRATEGY_COMMAND}" if ns
                                                       else c.STRATEGY_COMMAND))
            if late or cmd is None or cmd.get_publisher_count() > 0:
                self._subscribe(*item)
                self._gated.remove(item)
        if not self._gated:
            self._gate_timer.cancel()

    def _declare(self) -> dict:
        d, s = c.declare, c.Shipped("mcap_recorder")

        def shipped(name, *args, **kwargs):  # its default from config/race_params.yaml
            return d(self, name, s[name], *args, **kwargs)

        p = {
            "output": shipped("output", "PATH.mcap (one MCAP file) or a rosbag2 bag directory "
                              "(DIR/DIR_0.mcap + metadata.yaml); overwritten", read_only=True),
            "topics": d(self, "topics", DEFAULT_TOPICS, "graph topics to record (relative "
                        "names; /diagnostics absolute)", read_only=True),
            "namespaces": d(self, "namespaces", [""], "record the topics under each of these "
                            "namespaces (relative; '' = the recorder's own)", read_only=True),
            "strip_namespace": d(self, "strip_namespace", False, "bag topic names relative "
                                 "to the recorder's namespace", read_only=True),
            "record_clock": shipped("record_clock", "also record /clock (timed pacing; one per "
                                    "namespace)", read_only=True),
            "track_file": d(self, "track_file", "", "track YAML of the race, recorded in the "
                            "bag (metadata fe_strategy_race) for replays; empty: none",
                            read_only=True),
            "car_profile": d(self, "car_profile", "", "the real car's name (a config/cars/ "
                             "profile as shipped, else a label), recorded for replays; empty: "
                             "the model", read_only=True),
            "car_profile_json": d(self, "car_profile_json", "", "the real car's resolved "
                                  "profile (JSON, overrides applied), recorded beside its name "
                                  "for replays; empty: none", read_only=True),
            "car_seed": d(self, "car_seed", -1, "the seed of its draws; -1: none", -1,
                          2**31 - 1, read_only=True),
            "car_profiles": d(self, "car_profiles", Parameter.Type.STRING_ARRAY, "a team: "
                              "each namespace's car_profile (one per namespace, '' = the "
                              "model), recorded as <namespace>/car_profile", read_only=True),
            "car_profiles_json": d(self, "car_profiles_json", Parameter.Type.STRING_ARRAY,
                                   "a team: each namespace's car_profile_json (one per "
                                   "namespace, or none)", read_only=True),
            "car_seeds": d(self, "car_seeds", Parameter.Type.INTEGER_ARRAY, "a team: each "
                           "namespace's car_seed (one per namespace)", read_only=True),
            "chunk_size_bytes": shipped("chunk_size_bytes", "MCAP chunk size: a chunk is closed "
                                        "and flushed once it holds this many bytes (1 = after "
                                        "every message)", 1, 2**30, read_only=True),
        }
        shipped("stop_on_race_result", "close the file and exit once every namespace's "
                "race_result and final car_state are recorded")
        p["gate_timeout_s"] = d(self, "gate_timeout_s", 10.0, "subscribe car_state at the "
                                "latest this long after start, strategist or not [s]", 0.0,
                                3600.0, read_only=True)
        shipped("stop_grace_s", "after the race result, keep recording this long for "
                "stragglers [s]", 0.0, 10.0)
        for t in p["topics"]:
            if t not in c.RECORDABLE or t == c.CLOCK:
                raise ConfigError(f"topics: {t!r} is not a topic of the race graph "
                                  f"({', '.join(x for x in c.RECORDABLE if x != c.CLOCK)})")
        return p

    @staticmethod
    def _plan(p: dict) -> list[tuple[str, str, str]]:
        """(namespace, graph topic, name to subscribe) for every subscription."""
        spaces = [ns.strip("/") for ns in p["namespaces"]] or [""]
        out = []
        for topic in [*p["topics"], *([c.CLOCK] if p["record_clock"] else [])]:
            if topic.startswith("/") and not (topic == c.CLOCK and spaces != [""]):
                out.append(("", topic, topic))  # one per run (remapped by the launcher)
                continue
            rel = topic.lstrip("/")
            out += [(ns, topic, f"{ns}/{rel}" if ns else rel) for ns in spaces]
        return out

    def _callback(self, ns: str, topic: str, msg_type):
        def on_message(data: bytes, info) -> None:
            self.on_message(ns, topic, msg_type, data, info)
        return on_message

    def bag_name(self, sub_name: str) -> str:
        name = self.resolve_topic_name(sub_name)
        own = self.get_namespace().rstrip("/")
        if self.get_parameter("strip_namespace").value and own and name.startswith(own + "/"):
            name = name[len(own):]
        return name

    def on_message(self, ns: str, topic: str, msg_type, data: bytes, info) -> None:
        if self.bag.closed:
            return
        # log time: when we take the message (rosbag2 stamps so under use_sim_time); DDS's
        # receive stamps of different topics come up to tens of ms out of order, and a bag
        # is written in log-time order (a wall clock stepping back is held at the last time)
        recv_ns = max(time.time_ns(), self.bag.last_ns)
        send_ns = int(info.get("source_timestamp") or 0) or recv_ns
        key = f"{ns}/{topic}"
        if topic in STAMPED and self._last.get(key) == data:
            self.duplicates += 1
            return
        self._last[key] = data
        sub_name = f"{ns}/{topic.lstrip('/')}" if ns else topic
        name = self.bag_name(sub_name)
        if name not in self.bag.channels:
            self.bag.add_topic(name, type_name_of(msg_type),
                               self._offered_qos(self.resolve_topic_name(sub_name), topic))
        self.bag.write(name, data, recv_ns, send_ns)
        if topic == c.CAR_STATE and deserialize_message(data, msg_type).race_finished:
            self._final_state.add(ns)
        elif topic == c.RACE_RESULT and ns not in self._result_at:
            self._result_at[ns] = time.monotonic()

    def _offered_qos(self, name: str, topic: str) -> str:
        """The QoS the topic's publishers offer (from the graph), else the graph's design."""
        try:
            infos = self.get_publishers_info_by_topic(name)
        except Exception:
            infos = []
        profiles = [i.qos_profile for i in infos] or [c.RECORDABLE[topic][1]]
        return qos_yaml(profiles)

    def _check_stop(self) -> None:
        spaces = {ns.strip("/") for ns in self.get_parameter("namespaces").value} or {""}
        if not self.get_parameter("stop_on_race_result").value or \
                set(self._result_at) < spaces:
            return
        waited = time.monotonic() - max(self._result_at.values())
        if (self._final_state >= spaces and waited >= self.get_parameter("stop_grace_s").value) \
                or waited > 5.0:
            self.close()
            if not self.finished.done():
                self.finished.set_result(True)

    def drain(self, executor) -> None:
        """After a stop: take what DDS already holds (0.2 s), then close."""
        end = time.monotonic() + 0.2
        while not self.finished.done() and not self.bag.closed and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
        self.close()

    def close(self) -> None:
        if not self.bag.closed:
            self.guard.flush_unnamed()
            self.bag.close()
            self.get_logger().info(f"closed {self.bag.path}: {self.bag.count} messages "
                                   f"({self.duplicates} repeats skipped)")

    def destroy_node(self):
        self.close()
        return super().destroy_node()


def main(args=None) -> int:
    return c.run_node("mcap_recorder", McapRecorder, args)


if __name__ == "__main__":
    sys.exit(main())
