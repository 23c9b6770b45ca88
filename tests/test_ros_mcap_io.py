"""mcap_io without a graph: schemas, offline race files, reading, recovery of cut files."""

import numpy as np
import pytest
from fe_strategy_msgs.msg import CarState
from mcap.reader import make_reader
from rclpy.serialization import serialize_message

from fe_strategy_ros.core import record
from fe_strategy_ros.core.race import OpenLoopStrategy, simulate
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.io.bag import (
    SEPARATOR,
    BagWriter,
    part_path,
    qos_yaml,
    race_from_mcap,
    read_mcap_messages,
    recover,
    schema_text,
    write_race_mcap,
)
from fe_strategy_ros.nodes import common as c

pytestmark = pytest.mark.ros
TRACK = load_track("marrakesh")


def test_schema_text_is_rosbag2_style():
    text = schema_text("fe_strategy_msgs/msg/CarState")
    parts = text.split(SEPARATOR + "\n")
    assert parts[0].startswith("# State of the car")
    assert parts[1].startswith("MSG: std_msgs/Header\n")
    assert parts[2].startswith("MSG: builtin_interfaces/Time\n")
    assert len(parts) == 3
    assert SEPARATOR not in schema_text("std_msgs/msg/Bool")


def _race():
    am = np.zeros((1, TRACK.laps), dtype=np.int64)
    am[0, [5, 25]] = 1
    am[0, [6, 7, 26]] = 2
    scen = Scenario(27.5, ((15, 3),))
    log = simulate(TRACK, ScenarioBatch.from_scenarios([scen], TRACK.laps),
                   OpenLoopStrategy(np.full((1, 35), 1.44), np.full((1, 35), 2.8), am, "dp"))
    return log.race(0)


def test_write_race_mcap_round_trips_the_race(tmp_path):
    race = _race()
    race["decision_time_s"] = [0.001 * k for k in range(1, 36)]
    path = tmp_path / "dp.mcap"
    n = write_race_mcap(path, TRACK, race, strategist="dp", start_time_ns=10**18)
    assert n == 36 + 36 + 35 + 1
    back = race_from_mcap(path)
    for key in (*(s.name for s in record.RECORDED), "feasible", "race_time_s",
                "decision_time_s"):
        assert back[key] == race[key], key
    assert back["strategy"] == "dp"
    states = [m for t, m, _ in read_mcap_messages(path) if t == "/car_state"]
    assert [s.am_activations_used for s in states][-1] == 2
    assert states[7].am_attack_laps_left == 1 and states[8].am_attack_laps_left == 0
    assert states[14].safety_car_next_lap and states[15].safety_car_last_lap
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        assert {m.name for m in reader.iter_metadata()} == {"rosbag2", "fe_strategy_race"}


@pytest.mark.parametrize("chunk_size", [1, 600])
def test_recover_a_cut_file_gives_the_complete_chunks(tmp_path, chunk_size):
    path = tmp_path / "a.mcap"
    bag = BagWriter(path, chunk_size=chunk_size)
    bag.add_topic("/car_state", "fe_strategy_msgs/msg/CarState", qos_yaml([c.LATCHED_QOS]))
    sizes = []
    for i in range(20):
        bag.write("/car_state", serialize_message(CarState(lap_completed=i)), 1000 + i, 999 + i)
        sizes.append(part_path(path).stat().st_size)  # flushed: what a SIGKILL would leave
    assert not path.exists()  # the final name appears only when the file is complete
    data = part_path(path).read_bytes()
    for cut in (sizes[4], sizes[12] + 7, sizes[-1]):
        cut_file = tmp_path / f"cut{cut}.mcap"
        cut_file.write_bytes(data[:cut])
        info = recover(cut_file, tmp_path / "fixed.mcap")
        laps = [m.lap_completed for _t, m, _ in read_mcap_messages(tmp_path / "fixed.mcap")]
        assert laps == list(range(len(laps)))
        if chunk_size == 1:  # every message is in its own flushed chunk
            assert len(laps) == sum(s <= cut for s in sizes)
        assert info["truncated"]
    bag.close()
    assert path.exists() and not part_path(path).exists()
    assert recover(path, tmp_path / "whole.mcap")["messages"] == 20
