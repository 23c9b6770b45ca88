"""Node lifecycle: a stop signal at any moment ends a node cleanly; use_sim_time cannot stall.

20 start/stop cycles per node, started as the launcher starts them (:func:`launcher.spawn`),
SIGINT or SIGTERM at delays from 0 to ~2.5 s: while Python starts, while rclpy and the node
come up, mid-race (the plant races on its own on fallback), and while it shuts down.
"""

import signal
import time

import pytest
import yaml
from ros_helpers import AECMS, GENERIC, PLANT, RECORDER, aecms_params_file

from fe_strategy_ros.nodes.launcher import kill_process, node_command, spawn
from fe_strategy_ros.nodes.rosenv import ros_env

pytestmark = pytest.mark.ros
DP = ("dp_policy_strategist", "fe_strategy_ros.nodes.dp_strategist")
CYCLES, AT_ONCE = 20, 5
DELAYS = [0.0, 0.03, 0.08, 0.15, 0.25, 0.35, 0.5, 0.65, 0.8, 0.95, 1.1, 1.25, 1.4, 1.55,
          1.7, 1.85, 2.0, 2.15, 2.3, 2.5]
FAST_PLANT = {"startup_timeout_s": 0.3, "command_timeout_s": 0.02, "ack_timeout_s": 0.05}


def params_for(node, tmp_path):
    name = node[0]
    p = {"plant_simulator": FAST_PLANT, "mcap_recorder": {"output": str(tmp_path / "r.mcap")},
         "strategist": {"strategy": "baseline"}, "dp_policy_strategist": {"strategy": "sdp"},
         "aecms_strategist": {}}[name]
    files = [tmp_path / "p.yaml"]
    files[0].write_text(yaml.safe_dump({f"/**/{name}": {"ros__parameters": p}}))
    if node is AECMS:  # keyed /**/aecms_strategist: binds under the cycle's namespace
        files.append(aecms_params_file(tmp_path / "aecms.yaml"))
    return files


@pytest.mark.parametrize("node", [PLANT, GENERIC, AECMS, DP, RECORDER],
                         ids=lambda n: n[0])
def test_twenty_start_stop_cycles_exit_cleanly(tmp_path, node):
    files = params_for(node, tmp_path)
    env = ros_env()
    results = []
    for batch in range(0, CYCLES, AT_ONCE):
        procs = []
        for i in range(batch, batch + AT_ONCE):
            args = [*node_command(*node), "--ros-args", "-r", f"__ns:=/cycle{i}"]
            for f in files:
                args += ["--params-file", str(f)]
            if node is RECORDER:
                args += ["-p", f"output:={tmp_path / f'r{i}.mcap'}"]
            procs.append((i, spawn(args, env, tmp_path / f"{i}.log"), time.monotonic()))
        for i, proc, t0 in sorted(procs, key=lambda x: DELAYS[x[0]]):
            time.sleep(max(0.0, t0 + DELAYS[i] - time.monotonic()))
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT if i % 2 else signal.SIGTERM)
        for i, proc, _ in procs:
            try:
                code = proc.wait(30)
            except Exception:
                code = kill_process(proc)
            results.append((i, code, (tmp_path / f"{i}.log").read_text(errors="replace")))
    for i, code, log in results:
        assert code in (0, 130), (i, DELAYS[i], code, log)
        for bad in ("Traceback", "RCLError", "context is not valid", "Exception ignored"):
            assert bad not in log, (i, DELAYS[i], log)


def test_timed_plant_with_use_sim_time_does_not_stall(tmp_path):
    """The node that publishes /clock paces itself on the steady clock."""
    env = ros_env()
    args = [*node_command(*PLANT), "--ros-args", "-r", "__ns:=/simtime", "-p",
            "use_sim_time:=true", "-p", "pacing:=timed", "-p", "time_scale:=20000.0",
            "-p", "startup_timeout_s:=0.2", "-p", "command_timeout_s:=0.01"]
    proc = spawn(args, env, tmp_path / "plant.log")
    try:
        code = proc.wait(60)
    finally:
        kill_process(proc)
    log = (tmp_path / "plant.log").read_text()
    assert code == 0 and "race finished" in log, log
