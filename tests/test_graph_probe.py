"""A second run on a root namespace the ROS graph already holds, with discovery that reaches
other machines: the lock file cannot see a run there, the graph probe can."""

import os
import select
import subprocess
import sys
import time

import pytest
from ros_launch_helpers import race_cmd

from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.nodes import graph_probe, launcher
from fe_strategy_ros.nodes.graph_probe import check_graph, conflicts, open_discovery
from fe_strategy_ros.nodes.launch_config import RaceConfig
from fe_strategy_ros.nodes.rosenv import claim_free_domain, race_env

OURS = {"plant_simulator", "aecms_strategist", "strategist", "mcap_recorder", "foxglove_bridge"}
#: a plant a team started by hand on the pit wall under /R (what a run there holds)
HAND_STARTED = ("import rclpy, sys, time\n"
                "rclpy.init()\n"
                "node = rclpy.create_node('plant_simulator', namespace='/R')\n"
                "print('up', flush=True)\n"
                "time.sleep(60)\n")


@pytest.mark.parametrize("user, reach", [
    ({}, ""),  # our defaults: the shipped loopback profile (its range is SYSTEM_DEFAULT)
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}, ""),
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF"}, ""),
    ({"ROS_LOCALHOST_ONLY": "1"}, ""),
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}, "ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET"),
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SYSTEM_DEFAULT"},
     "ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT"),
    ({"ROS_STATIC_PEERS": "192.168.1.20;pitwall"}, "ROS_STATIC_PEERS=192.168.1.20;pitwall"),
    ({"FASTRTPS_DEFAULT_PROFILES_FILE": "/pit/fastdds.xml"},
     "FASTRTPS_DEFAULT_PROFILES_FILE=/pit/fastdds.xml (a DDS profile of yours)"),
])
def test_the_graph_is_probed_only_when_the_users_settings_open_discovery(user, reach):
    env, _claim, _notes = race_env(base={"ROS_DOMAIN_ID": "17", **user})
    assert open_discovery(env) == reach


def test_conflicting_nodes_are_ours_under_the_root_or_in_the_global_runs_namespaces():
    graph = [("plant_simulator", "/R"), ("aecms_strategist", "/R/car_a"), ("rviz", "/R"),
             ("_ros2cli_12", "/R"), ("mcap_recorder", "/Rx"), ("plant_simulator", "/fe_1"),
             ("plant_simulator", "/"), ("strategist", "/car_b")]
    assert conflicts(graph, "/R", ["/R"], OURS) == ["/R/car_a/aecms_strategist",
                                                     "/R/plant_simulator"]
    assert conflicts(graph, "R/", ["/R/car_c"], OURS) == conflicts(graph, "/R", [], OURS)
    assert conflicts(graph, "/S", ["/S"], OURS) == []
    assert conflicts(graph, "", ["", "/car_b"], OURS) == ["/car_b/strategist",
                                                          "/plant_simulator"]


def test_the_launcher_probes_before_any_node_only_when_discovery_is_open(tmp_path, monkeypatch):
    asked, ran = [], []
    monkeypatch.setattr(graph_probe, "probe", lambda env, root, namespaces, names, wait_s:
                        asked.append((root, namespaces, set(names), wait_s))
                        or ["/R/plant_simulator"])
    monkeypatch.setattr(launcher, "_run", lambda *a: ran.append(a) or "ran")
    cfg = dict(root="R", strategist="baseline", record=str(tmp_path / "r.mcap"),
               logs_dir=str(tmp_path / "logs"))
    assert launcher.run_race(RaceConfig(**cfg)) == "ran" and asked == []  # loopback: no look
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    with pytest.raises(ConfigError, match=r"'/R': a race with this root namespace already runs "
                                          r"on ROS domain \d+: seen /R/plant_simulator "
                                          r"\(discovery: ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET"):
        launcher.run_race(RaceConfig(**cfg))
    assert len(ran) == 1 and asked[0][:2] == ("/R", ["/R", "/R"])
    assert OURS <= asked[0][2] and asked[0][3] == graph_probe.PROBE_S
    monkeypatch.setenv("FE_STRATEGY_GRAPH_PROBE_S", "soon")
    with pytest.raises(ConfigError, match=r"FE_STRATEGY_GRAPH_PROBE_S = 'soon': expected "
                                          r"seconds in \(0, 60\]"):
        launcher.run_race(RaceConfig(**cfg))
    assert len(ran) == 1 and len(asked) == 1


@pytest.mark.ros
def test_a_run_seen_in_the_graph_of_an_open_domain_refuses_the_second_at_once(tmp_path):
    """A plant under /R on a domain whose discovery is open (static peers, on loopback here):
    a race asking for /R exits 2 naming it as soon as it is seen, no node started; another
    root is free."""
    claim = claim_free_domain()
    env = {**os.environ, "ROS_DOMAIN_ID": str(claim.domain_id),
           "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_STATIC_PEERS": "127.0.0.1",
           "FE_STRATEGY_GRAPH_PROBE_S": "20"}  # a bound only: the probe ends once it sees
    hand = subprocess.Popen([sys.executable, "-c", HAND_STARTED], env=env, text=True,
                            stdout=subprocess.PIPE, stdin=subprocess.DEVNULL)
    try:
        assert select.select([hand.stdout], [], [], 30)[0] and hand.stdout.readline() == "up\n"
        logs = tmp_path / "logs"
        t0 = time.monotonic()
        second = subprocess.run(race_cmd("--root", "R", "--strategist", "baseline", "--quiet",
                                         "--logs", str(logs),
                                         "--record", str(tmp_path / "r.mcap")),
                                env=env, capture_output=True, text=True, timeout=60,
                                stdin=subprocess.DEVNULL)
        wall_s = time.monotonic() - t0
        assert second.returncode == 2, second.stderr[-2000:]
        assert (f"'/R': a race with this root namespace already runs on ROS domain "
                f"{claim.domain_id}: seen /R/plant_simulator (discovery: ROS_STATIC_PEERS="
                f"127.0.0.1)") in second.stderr
        assert "Traceback" not in second.stderr and not logs.exists()
        assert wall_s < 15.0  # ended when it saw the plant, not at the 20 s bound
        run_env, _, _ = race_env(base=env)
        note = check_graph(run_env, "/S", ["/S"], wait_s=0.5)
        assert note == [f"discovery reaches beyond this machine (ROS_STATIC_PEERS=127.0.0.1): "
                        f"no other race under /S in the graph on ROS domain "
                        f"{claim.domain_id} (0.5 s look)"]
    finally:
        hand.kill()
        hand.wait()
        claim.release()
