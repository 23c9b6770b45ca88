"""Bags in the form rosbag2 (Jazzy, format 9) writes, read back by independent readers.

The forms come from ros2/rosbag2 at the jazzy branch (rosbag2_storage yaml.hpp, qos.cpp,
metadata_io.cpp; rosbag2_storage_mcap mcap_storage.cpp). The readers: the ``rosbags``
library's rosbag2 Reader with a typestore built from the bag's own message definitions, and
mcap-ros2-support.
"""

import json
import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from fe_strategy_ros.core.race import OpenLoopStrategy, simulate
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.io.bag import (
    BagWriter,
    part_path,
    race_from_mcap,
    read_mcap_messages,
    recover,
    write_race_mcap,
)
from fe_strategy_ros.io.bag_format import dump_yaml, interface_file, schema_text, type_hash
from fe_strategy_ros.io.race_messages import race_to_messages
from fe_strategy_ros.nodes.common import RECORDABLE

pytestmark = pytest.mark.ros
TRACK = load_track("marrakesh")
#: BagMetadata keys in the order rosbag2's encoder writes them (yaml.hpp, convert<BagMetadata>)
BAG_KEYS = ["version", "storage_identifier", "duration", "starting_time", "message_count",
            "topics_with_message_count", "compression_format", "compression_mode",
            "relative_file_paths", "files", "custom_data", "ros_distro"]
QOS_KEYS = ["history", "depth", "reliability", "durability", "deadline", "lifespan",
            "liveliness", "liveliness_lease_duration", "avoid_ros_namespace_conventions"]
#: The head of a metadata.yaml that rosbag2 (yaml-cpp) wrote: rosbag2_tests/resources/mcap/
#: bag_with_topics_and_service_events/metadata.yaml (jazzy), one topic kept.
ROSBAG2_WRITTEN = """rosbag2_bagfile_information:
  version: 8
  storage_identifier: mcap
  duration:
    nanoseconds: 70653944
  starting_time:
    nanoseconds_since_epoch: 1699345836270074454
  message_count: 10
  topics_with_message_count:
    - topic_metadata:
        name: /test_topic1
        type: test_msgs/msg/Strings
        serialization_format: cdr
        offered_qos_profiles: "- history: 3\\n  depth: 0\\n  reliability: 1\\n  durability: 2"
        type_description_hash: RIHS01_eee55533636293ac7c94c62432eedb5777eb8498""" \
    """47d2a17b4dcead8c4a20ab32
      message_count: 1
  compression_format: ""
  compression_mode: ""
  relative_file_paths:
    - bag_with_topics_and_service_events.mcap
  files:
    - path: bag_with_topics_and_service_events.mcap
      starting_time:
        nanoseconds_since_epoch: 1699345836270074454
      duration:
        nanoseconds: 70653944
      message_count: 10
  custom_data: ~
  ros_distro: \"\""""


def _race():
    am = np.zeros((1, TRACK.laps), dtype=np.int64)
    am[0, [5, 25]] = 1
    am[0, [6, 7, 26]] = 2
    log = simulate(TRACK, ScenarioBatch.from_scenarios([Scenario(27.5, ((15, 3),))], TRACK.laps),
                   OpenLoopStrategy(np.full((1, 35), 1.44), np.full((1, 35), 2.8), am, "dp"))
    return log.race(0)


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("bags") / "race"
    write_race_mcap(path, TRACK, _race(), strategist="dp", start_time_ns=10**18)
    return path


def test_yaml_is_emitted_as_yaml_cpp_does():
    assert dump_yaml(yaml.safe_load(ROSBAG2_WRITTEN)) == ROSBAG2_WRITTEN


def test_bag_directory_holds_the_mcap_and_metadata_yaml(bag):
    assert sorted(p.name for p in bag.iterdir()) == ["metadata.yaml", "race_0.mcap"]
    text = (bag / "metadata.yaml").read_text()
    assert dump_yaml(yaml.safe_load(text)) == text
    info = yaml.safe_load(text)["rosbag2_bagfile_information"]
    assert list(info) == BAG_KEYS
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["race_0.mcap"]
    assert info["files"][0]["path"] == "race_0.mcap" and info["files"][0]["message_count"] == 108
    assert info["starting_time"] == {"nanoseconds_since_epoch": 10**18}
    assert info["custom_data"] is None and "custom_data: ~" in text
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in info["topics_with_message_count"]}
    assert counts == {"/car_state": 36, "/safety_car": 36, "/strategy_command": 35,
                      "/race_result": 1}
    for t in info["topics_with_message_count"]:
        meta = t["topic_metadata"]
        assert list(meta) == ["name", "type", "serialization_format", "offered_qos_profiles",
                              "type_description_hash"]
        (qos,) = meta["offered_qos_profiles"]  # format 9: a YAML list, policies by name
        assert list(qos) == QOS_KEYS
        assert (qos["history"], qos["reliability"], qos["durability"]) == \
            ("keep_last", "reliable", "transient_local")
        assert meta["type_description_hash"] == type_hash(meta["type"])


def test_mcap_carries_rosbag2_storage_mcap_forms(bag):
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    with open(bag / "race_0.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        records = {r.name: r for r in reader.iter_metadata()}
    assert sorted(records) == ["fe_strategy_race", "rosbag2"]  # + the track, for replays
    record = records["rosbag2"]
    embedded = yaml.safe_load(record.metadata["serialized_metadata"])
    assert embedded == info  # the same BagMetadata, unwrapped: version at the top level
    for ch in summary.channels.values():
        schema = summary.schemas[ch.schema_id]
        assert set(ch.metadata) == {"offered_qos_profiles", "topic_type_hash"}
        assert ch.metadata["topic_type_hash"] == type_hash(schema.name)
        assert ch.metadata["topic_type_hash"].startswith("RIHS01_")
        qos_text = ch.metadata["offered_qos_profiles"]
        assert qos_text.startswith("- history: keep_last\n") and not qos_text.endswith("\n")


def test_type_hashes_are_rosidls(bag):
    doc = json.loads(interface_file("std_msgs", "Header", "json").read_text())
    assert type_hash("std_msgs/msg/Header") == doc["type_hashes"][0]["hash_string"]
    assert type_hash("rosgraph_msgs/msg/Clock").startswith("RIHS01_")
    assert type_hash("diagnostic_msgs/msg/DiagnosticArray").startswith("RIHS01_")


def test_rosbags_reads_every_message_with_the_bags_own_definitions(bag):
    decoded = read_mcap_messages(bag)  # mcap-ros2-support
    store = get_typestore(Stores.EMPTY)
    with Reader(bag) as reader:
        assert reader.message_count == 108
        for conn in reader.connections:
            store.register(get_types_from_msg(conn.msgdef.data, conn.msgtype))
        for conn in reader.connections:  # rosbags hashes the definitions in the bag itself
            assert store.hash_rihs01(conn.msgtype) == conn.digest
            assert conn.ext.offered_qos_profiles[0].depth in (1, 10)
        msgs = [(conn.topic, store.deserialize_cdr(raw, conn.msgtype), t)
                for conn, t, raw in reader.messages()]
    assert [(t, stamp) for t, _m, stamp in msgs] == [(t, stamp) for t, _m, stamp in decoded]
    for (_t, ours, _s), (_t2, theirs, _s2) in zip(msgs, decoded, strict=True):
        for field in ("lap_completed", "soc", "battery_temp_c", "be_lap_kwh", "data",
                      "race_time_s", "infeasible_reason"):
            if hasattr(theirs, field):
                assert getattr(ours, field) == getattr(theirs, field), field


def test_single_file_recording_has_the_same_forms(tmp_path, bag):
    path = tmp_path / "one.mcap"
    write_race_mcap(path, TRACK, _race(), strategist="dp", start_time_ns=10**18)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["one.mcap"]
    assert race_from_mcap(path) == race_from_mcap(bag)
    with open(path, "rb") as f:
        record = {r.name: r for r in make_reader(f).iter_metadata()}["rosbag2"]
    embedded = yaml.safe_load(record.metadata["serialized_metadata"])
    assert embedded["relative_file_paths"] == ["one.mcap"] and embedded["version"] == 9


def test_writer_writes_a_part_file_and_renames_it_at_close(tmp_path):
    path = tmp_path / "live"
    path.mkdir()
    (path / "live_0.mcap").write_bytes(b"an older recording")
    (path / "metadata.yaml").write_text("old")
    w = BagWriter(path)
    assert sorted(p.name for p in path.iterdir()) == ["live_0.mcap.part"]  # no stale race
    w.add_topic("/safety_car", "std_msgs/msg/Bool", "[]")
    w.write("/safety_car", b"\x00\x01\x00\x00\x01", 5, 4)
    w.close()
    assert sorted(p.name for p in path.iterdir()) == ["live_0.mcap", "metadata.yaml"]
    assert [m.data for _t, m, _s in read_mcap_messages(path)] == [True]


def test_bag_directory_with_other_files_is_refused(tmp_path):
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(ConfigError, match="holds other files"):
        BagWriter(tmp_path)
    with pytest.raises(ConfigError, match="not a folder"):
        BagWriter(tmp_path / "notes.txt")


def test_a_cut_bag_directory_is_recovered_in_place(tmp_path, bag):
    cut = tmp_path / "cut"
    cut.mkdir()
    data = (bag / "race_0.mcap").read_bytes()
    part_path(cut).write_bytes(data[: len(data) // 2])  # what a SIGKILLed recorder leaves
    info = recover(cut)
    assert info["truncated"] and 0 < info["messages"] < 108
    assert sorted(p.name for p in cut.iterdir()) == ["cut_0.mcap", "metadata.yaml"]
    meta = yaml.safe_load((cut / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["message_count"] == info["messages"]
    with Reader(cut) as reader:
        assert reader.message_count == info["messages"]
        assert {c.digest for c in reader.connections} == \
            {type_hash(c.msgtype) for c in reader.connections}


def test_race_refuses_a_bad_bag_folder_before_starting_nodes(tmp_path, capsys):
    from fe_strategy_ros.cli.main import main

    (tmp_path / "notes.txt").write_text("x")
    assert main(["race", "--record", str(tmp_path), "--json", "", "--quiet"]) == 2
    assert "holds other files" in capsys.readouterr().err


# -- schema text: rosbag2_cpp LocalMessageDefinitionSource::get_full_text, re-implemented ---
#: (rosbag2_cpp/src/rosbag2_cpp/message_definitions/local_message_definition_source.cpp, jazzy)
ROSBAG2_TYPENAME = re.compile(r"^([a-zA-Z0-9_]+)/(?:msg/|srv/)?([a-zA-Z0-9_]+)$")
ROSBAG2_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
ROSBAG2_PRIMITIVE_TYPES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8",
                           "int16", "uint16", "int32", "uint32", "int64", "uint64", "string"}


def rosbag2_full_text(root_type: str) -> str:
    """The ``encoded_message_definition`` rosbag2 writes for ``root_type`` (MSG format): the
    .msg file's contents, then per dependency of a ``std::set`` (sorted), when not seen yet,
    ``"\\n" + delimiter + its own full text``, recursively (depth first)."""
    from ament_index_python.packages import get_package_share_directory

    seen_deps: set[str] = set()

    def load(identifier: str) -> tuple[str, list[str]]:
        package, name = ROSBAG2_TYPENAME.match(identifier).groups()
        text = (Path(get_package_share_directory(package)) / "msg" / f"{name}.msg").read_text()
        deps = set()
        for field_type in ROSBAG2_MSG_FIELD_TYPE.findall(text):
            if field_type in ROSBAG2_PRIMITIVE_TYPES:
                continue
            deps.add(field_type if "/" in field_type else package + "/" + field_type)
        return text, sorted(deps)

    def append_recursive(identifier: str, depth: int) -> str:
        assert depth > 0
        text, deps = load(identifier)
        result = text
        for dep in deps:
            if dep not in seen_deps:
                seen_deps.add(dep)
                result += "\n" + "=" * 80 + "\n" + "MSG: " + dep + "\n"
                result += append_recursive(dep, depth - 1)
        return result

    return append_recursive(root_type, 50)


def separators(text: str) -> list[str]:
    return re.findall(r"\n\n={80}\nMSG: (\S+)\n", text)


@pytest.mark.parametrize("topic", sorted(RECORDABLE))
def test_schema_text_is_what_rosbag2_writes_for_every_recorded_type(topic):
    type_name = "{}/msg/{}".format(RECORDABLE[topic][0].__module__.split(".")[0],
                                   RECORDABLE[topic][0].__name__)
    want = rosbag2_full_text(type_name)
    assert schema_text(type_name) == want
    # a blank line before every separator (the .msg files end in a newline), none missed
    assert len(separators(want)) == want.count("=" * 80)


def test_schema_dependencies_come_in_rosbag2s_order():
    """As rosbag2 resolves them (sorted per level, depth first), not in field order."""
    assert separators(schema_text("fe_strategy_msgs/msg/StrategyCommand")) == [
        "fe_strategy_msgs/StrategyReason", "std_msgs/Header", "builtin_interfaces/Time"]
    assert separators(schema_text("diagnostic_msgs/msg/DiagnosticArray")) == [
        "diagnostic_msgs/DiagnosticStatus", "diagnostic_msgs/KeyValue", "std_msgs/Header",
        "builtin_interfaces/Time"]
    assert separators(schema_text("std_msgs/msg/Bool")) == []


def test_offline_bag_carries_rosbag2s_schema_text(bag):
    with open(bag / "race_0.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    assert len(summary.schemas) == 4
    for schema in summary.schemas.values():
        assert schema.encoding == "ros2msg"
        assert schema.data.decode() == rosbag2_full_text(schema.name), schema.name


# -- mcap doctor: CRCs, references, log-time order ------------------------------------------
def test_offline_bag_passes_mcap_doctor_in_strict_message_order(bag, tmp_path):
    from mcap_doctor import doctor

    found = doctor(bag / "race_0.mcap")
    assert found["messages"] == 108 and found["profile"] == "ros2"
    assert found["sequences"] == {0}  # as rosbag2 (jazzy) writes it
    assert found["chunks"] > 1  # every chunk checked, not one big one
    info = recover(bag / "race_0.mcap", tmp_path / "again.mcap")
    assert info["messages"] == 108 and doctor(tmp_path / "again.mcap")["messages"] == 108


def test_writer_refuses_a_message_before_the_last_one(tmp_path):
    w = BagWriter(tmp_path / "o.mcap")
    w.add_topic("/safety_car", "std_msgs/msg/Bool", "[]")
    w.write("/safety_car", b"\x00\x01\x00\x00\x01", 5, 4)
    w.write("/safety_car", b"\x00\x01\x00\x00\x01", 5, 4)  # the same time is in order
    with pytest.raises(ValueError, match="log-time order"):
        w.write("/safety_car", b"\x00\x01\x00\x00\x01", 4, 4)
    w.close()


def test_doctor_catches_what_it_checks(tmp_path, bag):
    """Each fault the check looks for, put into a good file, is reported."""
    from mcap_doctor import doctor

    good = (bag / "race_0.mcap").read_bytes()
    first = good.index(b"fe_strategy_msgs/msg/CarState") + 40  # inside the first schema
    for name, bad, why in [
            ("crc", good[:first] + bytes([good[first] ^ 1]) + good[first + 1:], "CRC"),
            ("cut", good[:len(good) // 2], "magic")]:
        (tmp_path / name).write_bytes(bad)
        with pytest.raises(AssertionError, match=why):
            doctor(tmp_path / name)
    # out of order: what the mcap library writes when told to
    from mcap.writer import CompressionType, Writer

    with open(tmp_path / "order.mcap", "wb") as f:
        w = Writer(f, compression=CompressionType.NONE)
        w.start("ros2", "t")
        sid = w.register_schema("std_msgs/msg/Bool", "ros2msg", b"bool data\n")
        cid = w.register_channel("/safety_car", "cdr", sid)
        for t in (5, 3):
            w.add_message(cid, log_time=t, data=b"\x00\x01\x00\x00\x01", publish_time=t)
        w.finish()
    with pytest.raises(AssertionError, match="strict-message-order"):
        doctor(tmp_path / "order.mcap")


# -- layouts: every path resolves, x/y series pair the same messages -------------------------
def _team_bag(path: Path, cars: list[str]) -> Path:
    """The topics a ``race --cars`` recording holds: each car's race under its namespace and
    one /diagnostics (written as the graph writes them, offline)."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.serialization import serialize_message

    from fe_strategy_ros.io.bag import qos_yaml, type_name_of

    w = BagWriter(path)
    msgs = []
    for car in cars:
        prefix = f"/{car}" if car else ""
        for topic, (msg_type, qos) in RECORDABLE.items():
            if not topic.startswith("/"):
                w.add_topic(f"{prefix}/{topic}", type_name_of(msg_type), qos_yaml([qos]))
        msgs += [(f"{prefix}/{t}", m, s)
                 for t, m, s in race_to_messages(TRACK, _race(), "dp", 10**18)]
    diag = DiagnosticArray(status=[DiagnosticStatus(name="plant_simulator: race")])
    w.add_topic("/diagnostics", type_name_of(DiagnosticArray), qos_yaml([RECORDABLE[
        "/diagnostics"][1]]))
    msgs.append(("/diagnostics", diag, 10**18))
    for topic, msg, stamp in sorted(msgs, key=lambda m: m[2]):
        w.write(topic, serialize_message(msg), stamp, stamp)
    w.close()
    return path


@pytest.mark.parametrize("cars", [[""], ["car23", "car24"]])
def test_shipped_and_team_layouts_resolve_with_paired_series(tmp_path, cars):
    from layout_check import bag_messages, check_layout

    from fe_strategy_ros.nodes.race_layout import layout_for

    messages, types = bag_messages(_team_bag(tmp_path / "team.mcap", cars))
    assert check_layout(layout_for(cars), messages, types) >= 20 * len(cars)


def test_layout_check_catches_a_y_series_without_its_x_filter(tmp_path):
    """A lap-time plot whose y is filtered to laps > 0 and x is not (35 vs 36 values) is
    caught by the layout check."""
    from layout_check import bag_messages, check_layout

    from fe_strategy_ros.nodes.race_layout import layout_for

    messages, types = bag_messages(_team_bag(tmp_path / "one.mcap", [""]))
    layout = layout_for([""])
    layout["configById"]["Plot!laptime"]["xAxisPath"]["value"] = "/car_state.lap_completed"
    with pytest.raises(AssertionError, match="35 values, its x axis .* 36"):
        check_layout(layout, messages, types)
    layout = layout_for([""])
    layout["configById"]["Plot!soc"]["paths"][0]["value"] = "/car_state.so_c"
    with pytest.raises(AssertionError, match="no field 'so_c'"):
        check_layout(layout, messages, types)
