"""The peer guard's reading of the graph, without a graph: a fake node whose publishers the
test sets (what rclpy's get_publishers_info_by_topic returns)."""

from types import SimpleNamespace

from fe_strategy_ros.nodes import trust
from fe_strategy_ros.nodes.trust_log import compromises, scan_log

UNKNOWN = SimpleNamespace(node_namespace="/", node_name="_NODE_NAME_UNKNOWN_")


class _Log:
    def __init__(self):
        self.lines = []

    def error(self, text):
        self.lines.append(text)

    warning = info = error


class _Node:
    def __init__(self):
        self.pubs, self.log = {}, _Log()

    def get_fully_qualified_name(self):
        return "/fe/mcap_recorder"

    def create_timer(self, *_a, **_k):
        return None

    def get_logger(self):
        return self.log

    def get_publishers_info_by_topic(self, topic):
        return [SimpleNamespace(endpoint_gid=bytes([g]), node_namespace=n.node_namespace,
                                node_name=n.node_name) for g, n in self.pubs.get(topic, {}).items()]


def _guard():
    node = _Node()
    guard = trust.PeerGuard(node, diag_pub=None, trusted_nodes=["/fe/plant_simulator"])
    guard.publish_diagnostics = lambda: None
    guard.watch("/fe/diagnostics", ["/fe/plant_simulator"])
    return node, guard


def test_a_race_node_whose_name_leaves_the_graph_before_its_writer_is_not_foreign():
    """At shutdown a node's info can leave the graph a scan before its writers: the writer,
    named before, is still that node, not an unnamed foreign publisher."""
    node, guard = _guard()
    plant = SimpleNamespace(node_namespace="/fe", node_name="plant_simulator")
    node.pubs["/fe/diagnostics"] = {1: plant}
    guard.scan()
    node.pubs["/fe/diagnostics"] = {1: UNKNOWN}  # its node info gone first
    guard.scan()
    node.pubs["/fe/diagnostics"] = {}  # then the writer
    guard.scan()
    assert guard.report() == [] and node.log.lines == []


def test_a_nameless_writer_that_comes_and_goes_is_still_reported():
    node, guard = _guard()
    node.pubs["/fe/diagnostics"] = {2: UNKNOWN}
    guard.scan()
    node.pubs["/fe/diagnostics"] = {}
    guard.scan()
    assert guard.report() == [f"{trust.UNNAMED_NODE} on /fe/diagnostics"], guard.report()


def test_a_writer_reported_nameless_is_named_once_the_graph_names_it(monkeypatch):
    """A foreign writer still nameless after the grace is reported so; when its node info
    arrives later (discovery under load), the report names it (a pit wall wants to know who),
    once."""
    node, guard = _guard()
    clock = [100.0]
    monkeypatch.setattr(trust.time, "monotonic", lambda: clock[0])
    node.pubs["/fe/diagnostics"] = {3: UNKNOWN}
    guard.scan()
    clock[0] += trust.UNNAMED_GRACE_S + 0.1
    guard.scan()
    assert guard.report() == ["/_NODE_NAME_UNKNOWN_ on /fe/diagnostics"], guard.report()
    node.pubs["/fe/diagnostics"] = {3: SimpleNamespace(node_namespace="/fe", node_name="rogue")}
    guard.scan()
    guard.scan()
    assert guard.report() == ["/fe/rogue on /fe/diagnostics"], guard.report()
    assert sum("/fe/rogue on /fe/diagnostics" in line for line in node.log.lines) == 1


def test_a_foreign_writer_still_nameless_when_the_race_ends_is_reported_then(tmp_path):
    """A lockstep race can end within a writer's naming grace: at the end (the plant's race
    JSON, the recorder's close) it is reported nameless, so the launcher calls the race
    compromised; the peer, unnamed writers of /diagnostics (the run's own nodes, late in the
    graph), a topic with no peer yet and a race with no other writer are not."""
    node, guard = _guard()
    plant = SimpleNamespace(node_namespace="/fe", node_name="plant_simulator")
    guard._topics.append("/fe/car_state")  # noqa: SLF001 (a subscribed race topic)
    node.pubs["/fe/car_state"] = {1: UNKNOWN}  # no peer yet (a run stopped at the start)
    guard.scan()
    guard.flush_unnamed()
    assert guard.report() == []
    node.pubs["/fe/car_state"] = {1: plant}
    node.pubs["/fe/diagnostics"] = {4: UNKNOWN}
    guard.scan()
    guard.flush_unnamed()
    assert guard.report() == [] and node.log.lines == []
    node.pubs["/fe/car_state"] = {1: plant, 5: UNKNOWN}
    guard.scan()
    assert guard.report() == []  # within the grace: not yet
    guard.flush_unnamed()
    assert guard.report() == ["/_NODE_NAME_UNKNOWN_ on /fe/car_state"], guard.report()
    log = tmp_path / "plant.log"  # what the launcher reads: a compromised race
    log.write_text("\n".join(node.log.lines))
    assert [(n, t) for n, t in scan_log(log) if compromises(t)] == [
        ("/_NODE_NAME_UNKNOWN_", "/fe/car_state")]
