"""mcap_recorder as a process: SIGINT closes a complete file, SIGKILL leaves a recoverable one."""

import signal
from pathlib import Path

import pytest
import yaml
from fe_strategy_msgs.msg import CarState, StrategyCommand
from mcap.reader import make_reader
from rclpy.duration import Duration
from rclpy.qos import QoSProfile
from ros_helpers import RECORDER, Graph, private_rclpy, wait_for
from std_msgs.msg import Bool

from fe_strategy_ros.io.bag import SEPARATOR, part_path, read_mcap_messages, recover
from fe_strategy_ros.nodes import common as c

pytestmark = pytest.mark.ros
N = 25
#: The graph's command QoS with room for all N: commands are not ack-gated here, and a reader
#: that matches late gets the history (transient_local), however fast they were published.
DEEP_COMMAND_QOS = QoSProfile(history=c.COMMAND_QOS.history, depth=100,
                              reliability=c.COMMAND_QOS.reliability,
                              durability=c.COMMAND_QOS.durability)


def publish_all(domain_id: int, n: int = N) -> int:
    """Publish n CarStates (+ one byte-identical repeat), n commands, n Bools; wait for acks."""
    with private_rclpy(domain_id) as ctx:
        from rclpy.node import Node

        node = Node("test_publisher", context=ctx)
        pubs = [node.create_publisher(CarState, c.CAR_STATE, c.LATCHED_QOS),
                node.create_publisher(StrategyCommand, c.STRATEGY_COMMAND, DEEP_COMMAND_QOS),
                node.create_publisher(Bool, c.SAFETY_CAR, c.LATCHED_QOS)]
        wait_for(lambda: all(p.get_subscription_count() >= 1 for p in pubs), 20,
                 "the recorder's subscriptions")
        for i in range(n):
            state = CarState(lap_completed=i, total_laps=n, soc=1.0 - i / 100)
            state.header.stamp.sec = 1000 + i
            msgs = [state, StrategyCommand(lap=i + 1, be_lap_kwh=1.2 + i / 100), Bool(data=False)]
            for pub, msg in zip(pubs, msgs, strict=True):
                pub.publish(msg)
                if i == 0 and pub is pubs[0]:
                    pub.publish(msg)  # a repeat: must be recorded once
                # A keep_last-1 writer is acked at once; a deeper one (commands, depth 10) only
                # at its next heartbeat (~3 s in Fast DDS): commands are checked on disk.
                if pub is not pubs[1]:
                    assert pub.wait_for_all_acked(Duration(seconds=5.0))
        node.destroy_node()
    return 3 * n


def start_recorder(g: Graph, out: Path, **extra):
    pf = g.params("rec.yaml", {"mcap_recorder": {"output": str(out), **extra}})
    return g.start(RECORDER, pf)


def test_sigint_closes_a_complete_rosbag2_style_file(tmp_path):
    g = Graph(tmp_path)
    out = tmp_path / "rec.mcap"
    try:
        rec = start_recorder(g, out)
        sent = publish_all(g.domain_id)
        wait_for(lambda: recover(part_path(out), tmp_path / "peek.mcap")["messages"] == sent, 10,
                 "every message received")
        rec.send_signal(signal.SIGINT)
        assert rec.wait(10) == 0, g.log(rec)
    finally:
        g.close()
    msgs = read_mcap_messages(out)
    assert len(msgs) == sent
    by_topic = {t: [m for tt, m, _ in msgs if tt == t] for t in
                ("/car_state", "/strategy_command", "/safety_car")}
    assert [m.lap_completed for m in by_topic["/car_state"]] == list(range(N))
    assert [m.lap for m in by_topic["/strategy_command"]] == list(range(1, N + 1))
    assert [m.be_lap_kwh for m in by_topic["/strategy_command"]] == \
        [1.2 + i / 100 for i in range(N)]
    assert len(by_topic["/safety_car"]) == N  # identical unstamped Bools are all kept
    with open(out, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        metadata = list(reader.iter_metadata())
    assert header.profile == "ros2"
    schemas = {s.name: s for s in summary.schemas.values()}
    assert set(schemas) == {"fe_strategy_msgs/msg/CarState", "fe_strategy_msgs/msg/StrategyCommand",
                            "std_msgs/msg/Bool"}
    text = schemas["fe_strategy_msgs/msg/CarState"].data.decode()
    assert all(s.encoding == "ros2msg" for s in schemas.values())
    assert f"{SEPARATOR}\nMSG: std_msgs/Header\n" in text
    assert text.count("MSG: builtin_interfaces/Time") == 1
    for ch in summary.channels.values():
        assert ch.message_encoding == "cdr"
        qos = yaml.safe_load(ch.metadata["offered_qos_profiles"])
        assert qos[0]["reliability"] == "reliable"
    dur = {ch.topic: yaml.safe_load(ch.metadata["offered_qos_profiles"])[0]["durability"]
           for ch in summary.channels.values()}
    assert set(dur.values()) == {"transient_local"}
    (md,) = [m for m in metadata if m.name == "rosbag2"]
    info = yaml.safe_load(md.metadata["serialized_metadata"])  # version at the top level
    assert info["version"] == 9 and info["message_count"] == sent
    assert info["storage_identifier"] == "mcap"


def test_sigkill_then_recover_gives_every_message_received(tmp_path):
    g = Graph(tmp_path)
    out, fixed = tmp_path / "cut.mcap", tmp_path / "fixed.mcap"
    try:
        rec = start_recorder(g, out)
        sent = publish_all(g.domain_id)
        wait_for(lambda: recover(part_path(out), fixed)["messages"] == sent, 10,
                 "messages on disk")
        g.kill(rec)
    finally:
        g.close()
    assert not out.exists()  # killed: only the .part, never a final name for a cut file
    with pytest.raises(Exception):  # noqa: B017  (no summary/footer: not a complete file)
        read_mcap_messages(part_path(out))
    info = recover(part_path(out), fixed)
    assert info["messages"] == sent and info["truncated"]
    msgs = read_mcap_messages(fixed)
    assert [m.lap_completed for t, m, _ in msgs if t == "/car_state"] == list(range(N))
    assert len(msgs) == sent
