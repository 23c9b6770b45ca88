"""Bags in the form rosbag2 (Jazzy, format 9) writes, read back by independent readers.

The forms come from ros2/rosbag2 at the jazzy branch (rosbag2_storage yaml.hpp, qos.cpp,
metadata_io.cpp; rosbag2_storage_mcap mcap_storage.cpp). The readers: the ``rosbags``
library's rosbag2 Reader with a typestore built from the bag's own message definitions, and
mcap-ros2-support.
"""

import json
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
from fe_strategy_ros.io.bag_format import dump_yaml, interface_file, type_hash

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
