"""Which publisher a node takes a race topic from, and what it does about any other.

Anyone on the DDS domain can publish on a race topic. Each node therefore takes a race topic
(``strategy_command`` for the plant, ``car_state`` for the strategist, every race topic for the
recorder) only from **its peer**, the one publisher it races with:

- started by the launcher, the node gets ``trusted_nodes`` (the fully qualified names of the
  nodes the launcher started); the peer of a topic is the one publisher of such a name, pinned
  by its GID at first sight (a trusted node that restarted is pinned again once the old one
  has left the graph);
- started by hand (``trusted_nodes`` empty), the peer is the first and only publisher the node
  sees on the topic (two at the start are both foreign); once it has left the graph, one
  publisher of the same node name is pinned again (a restarted strategist takes over).

rclpy (Jazzy) gives no publisher GID with a message (its message info holds the timestamps
and sequence numbers only), so a message is taken only while no publisher but the peer is in
the graph or matched (the peer itself may have left: its last messages are taken late), its
publication sequence number is above the last one taken (one DDS writer never repeats or goes
back), and it was received outside the time a foreign publisher was on the topic (give or
take ``TAINT_MARGIN_NS``: a message taken late may be the foreign one's). Everything else
is dropped. Every other publisher on the topic is foreign: named (node, topic, GID) once on
the console as ``foreign publisher: NODE on TOPIC ...`` (the line the launcher looks for, see
:func:`.trust_log.scan_log`) and every second on ``/diagnostics`` (ERROR). (rclpy is imported
only by the nodes: the launcher reads the logs with :mod:`.trust_log`, without it.)

A topic that many nodes publish (``/diagnostics``: every node of the run) has no one peer: it
is subscribed with ``allowed`` (the launcher's nodes), and a publisher of any other node is
foreign; while one is on the topic, what comes cannot be told apart and is dropped too. A topic
a node owns (the plant's ``/clock``) is watched with ``allowed`` = the node itself. With
``use_sim_time``, :func:`guard_sim_time` makes the node's ROS clock follow its peer's
``/clock`` only (rclpy's own clock reader takes anyone's).
"""

from __future__ import annotations

import time

from fe_strategy_ros.nodes.trust_log import FOREIGN_MARK, compromises

#: how long a message may wait for its publisher to show up in the graph (discovery) [s]
DISCOVERY_WAIT_S = 5.0
#: a writer still nameless after this long (node info not in the graph) is reported so [s]
UNNAMED_GRACE_S = 3.0
_UNKNOWN = "_NODE_NAME_UNKNOWN_"
UNNAMED_NODE = "(unnamed)"  # a publisher that left the graph before its node was named
#: a topic is tainted from this long before a foreign publisher was first seen on it until
#: this long after it was last seen: a message received then may be its (taken late) [ns]
TAINT_MARGIN_NS = 1_000_000_000
#: hand-started node: a publisher of its peer's node name replaces a peer silent this long
#: (a restarted strategist; the SIGKILLed one stays in the graph for its ~20 s lease) [s]
RESTART_SILENCE_S = 1.0


def make_guard(node, diag_pub, on_foreign=None) -> PeerGuard:
    """A node's guard, trusting the nodes of its ``trusted_nodes`` parameter (the launcher's)."""
    from rclpy.parameter import Parameter

    from fe_strategy_ros.nodes.common import declare

    trusted = declare(node, "trusted_nodes", Parameter.Type.STRING_ARRAY, "fully qualified "
                      "names of the nodes the launcher started; a race topic is taken only "
                      "from its one publisher of these (empty: the first and only publisher "
                      "seen)", read_only=True)
    return PeerGuard(node, diag_pub, trusted or (), on_foreign)


def guard_sim_time(node, guard) -> bool:
    """With ``use_sim_time``: rclpy's ``/clock`` reader (which takes any publisher's) is
    replaced by a guarded one, so the node's ROS clock follows its peer's clock only. True if
    so."""
    if not node.get_parameter("use_sim_time").value:
        return False
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.time_source import CLOCK_TOPIC, TimeSource
    from rosgraph_msgs.msg import Clock

    node._time_source.detach_node()  # noqa: SLF001 (rclpy has no public way to replace it)
    source = TimeSource()  # no node: it makes no reader of its own
    source.attach_clock(node.get_clock())
    source.ros_time_is_active = True
    guard.subscribe(Clock, CLOCK_TOPIC, source.clock_callback,
                    QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    guard.time_source = source
    return True


def node_fqn(info) -> str:
    """``/ns/name`` of a TopicEndpointInfo's node."""
    return f"{info.node_namespace.rstrip('/')}/{info.node_name}"


class PeerGuard:
    """Guarded subscriptions of one node (see the module doc)."""

    def __init__(self, node, diag_pub, trusted_nodes=(), on_foreign=None):
        self.node, self.diag_pub, self.on_foreign = node, diag_pub, on_foreign
        self.trusted = {str(n) for n in trusted_nodes if str(n)}
        self.peer: dict[str, str] = {}  # topic -> GID (hex) of its peer
        self.last_seq: dict[str, int] = {}
        self.foreign: dict[str, dict] = {}  # GID -> {node, topic, gid}
        self.dropped: dict[str, int] = {}
        self._topics: list[str] = []
        self._unnamed_since: dict[str, float] = {}
        self._unnamed_topic: dict[str, str] = {}
        self._named: dict[str, str] = {}  # GID -> the node the graph last named it with
        self.peer_name: dict[str, str] = {}  # topic -> node of the peer (hand-started node)
        self.retired: set[str] = set()  # GIDs of peers replaced by a restart (dead, in graph)
        self._last_ok: dict[str, float] = {}  # topic -> when the peer's last message came
        self._last_peer: dict[str, str] = {}  # topic -> the last peer pinned (may have left)
        self._subs: dict[str, object] = {}  # topic -> its guarded subscription
        self.tainted: dict[str, list[list]] = {}  # topic -> [[start_ns, end_ns or None]]
        self.allowed: dict[str, frozenset] = {}  # topic -> nodes that may publish (no peer)
        self.me = node.get_fully_qualified_name()  # this node may publish on those, too
        from rclpy.clock import Clock, ClockType

        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._held: list[tuple] = []  # messages waiting for their writer in the graph
        node.create_timer(0.1, self.scan, clock=steady)
        node.create_timer(0.02, lambda: self._held and self._release(), clock=steady)
        node.create_timer(1.0, self.publish_diagnostics, clock=steady)

    # -- subscriptions ----------------------------------------------------------------------
    def subscribe(self, msg_type, topic: str, callback, qos, raw: bool = False,
                  with_info: bool = False, on_reject=None, allowed=None):
        """``create_subscription`` whose ``callback`` sees only the peer's messages (the others
        go to ``on_reject(msg, info)`` if given). ``allowed``: no one peer, but publishers of
        these nodes (empty: anyone's)."""
        from rclpy.event_handler import SubscriptionEventCallbacks

        holder = []

        def deliver(msg, info, ok: bool) -> None:
            if ok:
                if with_info:
                    callback(msg, info)
                else:
                    callback(msg)
            elif on_reject is not None:
                on_reject(msg, info)

        def on_message(msg, info) -> None:
            topic = holder[0].topic_name
            self._held.append((time.monotonic() + DISCOVERY_WAIT_S, holder[0], msg, info,
                               deliver))
            if sum(h[1].topic_name == topic for h in self._held) == 1:
                self._release()

        events = SubscriptionEventCallbacks(matched=lambda st: self._on_matched(holder[0], st))
        sub = self.node.create_subscription(msg_type, topic, on_message, qos, raw=raw,
                                            event_callbacks=events)
        holder.append(sub)
        self._topics.append(sub.topic_name)
        self._subs[sub.topic_name] = sub
        if allowed is not None:
            self.allowed[sub.topic_name] = frozenset(allowed)
        return sub

    def watch(self, topic: str, allowed) -> None:
        """Report every publisher on ``topic`` (resolved name) of a node not in ``allowed``."""
        self.allowed[topic] = frozenset(allowed)
        self._topics.append(topic)

    def _on_matched(self, sub, status) -> None:
        """A writer matched or left: look at the graph; two matched at once taint the topic
        even if the second is gone before the graph names it."""
        if sub.topic_name not in self.allowed and status.current_count - len(self.retired) > 1:
            self._taint(sub.topic_name, True)
        self.scan()

    def _release(self) -> None:
        """Decide the held messages, in order per topic: a message waits (up to
        ``DISCOVERY_WAIT_S``) while its writer, or its writer's node name, is not yet in this
        node's graph cache (discovery can lag the match under load)."""
        waiting: set[str] = set()
        for item in list(self._held):
            deadline, sub, msg, info, deliver = item
            topic = sub.topic_name
            if topic in waiting:
                continue
            ok = self.accepts(sub, info, final=time.monotonic() >= deadline)
            if ok is None:
                waiting.add(topic)
                continue
            self._held.remove(item)
            deliver(msg, info, ok)

    def accepts(self, sub, info, final: bool = True) -> bool | None:
        """Is this message (just taken from ``sub``) the peer's? None: not decidable yet (its
        writer is not in the graph cache yet), unless ``final``. Notes foreign publishers."""
        topic = sub.topic_name
        if self.allowed.get(topic) == frozenset():
            return True  # anyone's (a hand-started node has no list of the race's nodes)
        pubs = self.scan_topic(topic)
        if topic in self.allowed:
            return self._accepts_allowed(sub, info, pubs, final)
        if not final and (len(pubs) < sub.get_publisher_count() or
                          (topic not in self.peer and self._unnamed(pubs))):
            return None
        info = info if isinstance(info, dict) else {}
        seq = info.get("publication_sequence_number")
        # the peer's, or its last one's (a message taken after its writer left the graph: the
        # plant's last states once it has exited); no other writer in the graph or matched
        peer = self.peer.get(topic) or self._last_peer.get(topic)
        alone = peer is not None and not set(pubs) - {peer} - self.retired
        ok = alone and self._matched(sub, pubs) <= (peer in pubs) and \
            (seq is None or seq > self.last_seq.get(topic, 0)) and \
            not self._in_taint(topic, int(info.get("received_timestamp") or time.time_ns()))
        if ok:
            self._last_ok[topic] = time.monotonic()
            if seq is not None:
                self.last_seq[topic] = seq
        else:
            self.dropped[topic] = self.dropped.get(topic, 0) + 1
        return ok

    def _accepts_allowed(self, sub, info, pubs, final: bool) -> bool | None:
        """A topic of many publishers: taken while every one in the graph (and matched) is of
        an allowed node and no foreign one was on the topic."""
        topic = sub.topic_name
        if not final and (len(pubs) < sub.get_publisher_count() or self._unnamed(pubs)):
            return None
        info = info if isinstance(info, dict) else {}
        ok = all(n in self.allowed[topic] or n == self.me for n in pubs.values()) and \
            sub.get_publisher_count() <= len(pubs) and \
            not self._in_taint(topic, int(info.get("received_timestamp") or time.time_ns()))
        if not ok:
            self.dropped[topic] = self.dropped.get(topic, 0) + 1
        return ok

    # -- the graph --------------------------------------------------------------------------
    def scan(self) -> None:
        for topic in self._topics:
            self.scan_topic(topic)

    def scan_topic(self, topic: str) -> dict[str, str]:
        """Publishers of ``topic`` (GID -> node); pins the peer, reports every other one."""
        pubs = self._publishers(topic)
        if pubs is None:
            return {}
        now = time.monotonic()
        for gid in [g for g, t in self._unnamed_topic.items() if t == topic and g not in pubs]:
            del self._unnamed_topic[gid]  # left the graph before it was named
            if self._unnamed_since.pop(gid, None) is not None and gid not in self.retired \
                    and gid not in self._last_peer.values() and \
                    self.allowed.get(topic) != frozenset():
                self._report(topic, gid, UNNAMED_NODE)
        unnamed = self._unnamed(pubs)
        if topic in self.allowed:
            others = [g for g, n in pubs.items() if self.allowed[topic] and g not in unnamed
                      and n not in self.allowed[topic] and n != self.me]
            for gid in others:
                self._report(topic, gid, pubs[gid])
            self._taint(topic, bool(others))
            return pubs
        peer = self.peer.get(topic)
        if peer is not None and peer not in pubs:  # the peer left: a restart is pinned again
            del self.peer[topic]
            self.last_seq.pop(topic, None)
            peer = None
        # who may be the peer: the launcher's nodes, else the node first pinned here, else
        # (a hand-started node's first look) the one publisher there is, named yet or not
        names = self.trusted or ({self.peer_name[topic]} if topic in self.peer_name else None)
        named = [g for g, n in pubs.items() if g not in unnamed and g not in self.foreign and
                 (names is None or n in names)]
        if peer is None:
            if names is None and len(pubs) == 1 and not set(pubs) & set(self.foreign):
                peer = next(iter(pubs))
            elif names is not None and len(named) == 1:
                peer = named[0]
            if peer is not None:
                self.peer[topic], self._last_ok[topic] = peer, now
                self._last_peer[topic] = peer
        elif not self.trusted and topic in self.peer_name:
            peer = self._restarted(topic, pubs, unnamed, peer, now)
        if peer is not None and peer not in unnamed and not self.trusted:
            self.peer_name[topic] = pubs[peer]
        others = [g for g in pubs if g != peer and g not in unnamed and g not in self.retired
                  and (peer is not None or names is None or pubs[g] not in names or
                       len(named) > 1)]
        for gid in others:
            self._report(topic, gid, pubs[gid])
        sub = self._subs.get(topic)
        self._taint(topic, bool(others) or (sub is not None and self._matched(sub, pubs) > 1))
        return pubs

    def _publishers(self, topic: str) -> dict[str, str] | None:
        """GID -> node of ``topic``'s writers (None: this node is going). A writer named once
        keeps its name: at shutdown a node's info can leave the graph before its writers."""
        try:
            infos = self.node.get_publishers_info_by_topic(topic)
        except Exception:  # noqa: BLE001 (a node being destroyed)
            return None
        pubs = {g: self._named.get(g, n) if _UNKNOWN in n else n
                for g, n in ((bytes(i.endpoint_gid).hex(), node_fqn(i)) for i in infos)}
        now = time.monotonic()
        for gid, name in pubs.items():
            if _UNKNOWN in name:
                self._unnamed_since.setdefault(gid, now)
                self._unnamed_topic[gid] = topic
            else:
                self._named[gid] = name
                self._unnamed_since.pop(gid, None)
                self._unnamed_topic.pop(gid, None)
        return pubs

    def _matched(self, sub, pubs) -> int:
        """Writers matched to ``sub``, less the dead peers a restart replaced."""
        return sub.get_publisher_count() - len(self.retired & set(pubs))

    def _restarted(self, topic, pubs, unnamed, peer, now) -> str:
        """A hand-started node's peer, silent ``RESTART_SILENCE_S``, and one new publisher of
        its node name: that one is the peer now (the old one is dead but in the graph)."""
        same = [g for g, n in pubs.items() if g != peer and g not in unnamed and
                g not in self.foreign and g not in self.retired and n == self.peer_name[topic]]
        if len(same) != 1 or now - self._last_ok.get(topic, now) < RESTART_SILENCE_S:
            return peer
        self.retired.add(peer)
        self.peer[topic], self._last_ok[topic] = same[0], now
        self._last_peer[topic] = same[0]
        self.last_seq.pop(topic, None)
        self.node.get_logger().warning(f"{topic}: {pubs[peer]} restarted (new publisher "
                                       f"{same[0]}): its messages are taken from now on")
        return same[0]

    def _taint(self, topic: str, foreign_now: bool) -> None:
        spans, now = self.tainted.setdefault(topic, []), time.time_ns()
        if foreign_now and not (spans and spans[-1][1] is None):
            spans.append([now - TAINT_MARGIN_NS, None])
        elif not foreign_now and spans and spans[-1][1] is None:
            spans[-1][1] = now + TAINT_MARGIN_NS

    def in_taint(self, topic: str, received_ns: int | None = None) -> bool:
        """Was a foreign publisher on ``topic`` (give or take the margin) at that time (now)?"""
        return self._in_taint(topic, time.time_ns() if received_ns is None else received_ns)

    def _in_taint(self, topic: str, received_ns: int) -> bool:
        return any(a <= received_ns and (b is None or received_ns <= b)
                   for a, b in self.tainted.get(topic, ()))

    def _unnamed(self, pubs: dict[str, str]) -> set[str]:
        """Publishers whose node the graph does not name yet (still within the grace)."""
        now = time.monotonic()
        return {g for g, n in pubs.items() if _UNKNOWN in n and
                now - self._unnamed_since.get(g, now) < UNNAMED_GRACE_S}

    def _report(self, topic: str, gid: str, name: str, at_end: bool = False) -> None:
        """Note a foreign publisher and name it on the console (``at_end``: the node is
        finishing, so nothing on /diagnostics and no new subscription)."""
        was = self.foreign.get(gid)  # reported again only to name one reported nameless
        if was is not None and (_UNKNOWN not in was["node"] or _UNKNOWN in name):
            return
        self.foreign[gid] = {"node": name, "topic": topic, "gid": gid}
        what = "not the peer this node races with: its messages are dropped" if \
            topic not in self.allowed else "not a node of this race: what comes on the " \
            "topic while it is there is dropped"
        what += " and the race is compromised" if compromises(topic) else ""
        self.node.get_logger().error(f"{FOREIGN_MARK} {name} on {topic} (gid {gid}) is {what}")
        if at_end:
            return
        self.publish_diagnostics()
        if self.on_foreign is not None:
            self.on_foreign(topic)

    def flush_unnamed(self) -> None:
        """At the end (race over, bag closing): a writer on a race topic still within its
        naming grace that is not the peer is foreign, reported nameless now rather than left
        out because the race ended first (the graph may name it later: then it is named).
        Only beside a peer: a topic whose peer was never pinned cannot tell who is foreign."""
        self.scan()
        for gid, topic in list(self._unnamed_topic.items()):
            if topic in self.allowed or not compromises(topic) or gid in self.retired or \
                    topic not in self._last_peer or gid in self._last_peer.values():
                continue
            self._report(topic, gid, f"/{_UNKNOWN}", at_end=True)

    # -- reports ----------------------------------------------------------------------------
    def report(self) -> list[str]:
        """``NODE on TOPIC`` for every foreign publisher seen."""
        return [f"{f['node']} on {f['topic']}" for f in self.foreign.values()]

    def publish_diagnostics(self) -> None:
        """/diagnostics ERROR naming every foreign publisher (nothing while there is none)."""
        if not self.foreign:
            return
        from fe_strategy_ros.nodes.common import diagnostics_msg

        values = {"foreign_publishers": len(self.foreign),
                  **{f"foreign_{i}": f"{f['node']} on {f['topic']} (gid {f['gid']})"
                     for i, f in enumerate(self.foreign.values())},
                  **{f"dropped {t}": n for t, n in self.dropped.items()}}
        race = [f"{f['node']} on {f['topic']}" for f in self.foreign.values()
                if compromises(f["topic"])]
        other = [r for r in self.report() if r not in race]
        text = "; ".join([*(["race compromised: " + "; ".join(race)] if race else []),
                          *(["untrusted publisher: " + "; ".join(other)] if other else [])])
        msg = diagnostics_msg(self.node, "trust", "error", text, values)
        self.diag_pub.publish(msg)
