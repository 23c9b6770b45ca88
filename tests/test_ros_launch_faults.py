"""Faults around the launcher: SIGKILL / SIGSTOP of each node and of the launcher mid-race.

Each test runs ``fe-strategy race`` as a process (timed pacing, ~3 s races), injects the fault
once the recording holds a few laps, and checks what the user gets: a correct result or a
clear failure, the previous outputs untouched, and no process left behind.
"""

import json
import os
import secrets
import signal
import subprocess
from pathlib import Path

import pytest
from ros_launch_helpers import (
    Rogue,
    alive,
    children,
    node_pid,
    offline,
    race_cmd,
    reap,
    recorded_laps,
    start_race,
    udp_binds,
    wait_until,
)

from fe_strategy_ros.io import messages as m
from fe_strategy_ros.io.bag import read_mcap_messages

pytestmark = pytest.mark.ros
T0 = "25"
#: Recorded laps before a fault after which the race drives on to the flag. Late: every lap after
#: a dead or frozen node costs the plant ~0.5 s waiting for that reader's acks (plus the command
#: timeout when it is the strategist), a lap before it ~0.1 s; 8 laps (~0.8 s) are still to drive
#: when the recording shows lap 27, against ~0.06 s (0.09 s at most) for a look at the recording,
#: so the fault lands mid-race.
LATE = 28


def timed_race(tmp_path, *extra, record="r.mcap", env=None):
    rec, js = tmp_path / record, tmp_path / "r.json"
    if rec.suffix == ".mcap":
        rec.write_bytes(b"previous recording")
    js.write_text("{}")
    proc = start_race("--strategist", "baseline", "--t0", T0, "--pacing", "timed",
                      "--time-scale", "1000", "--command-timeout", "0.15", "--quiet",
                      "--record", str(rec), "--json", str(js), *extra, env=env)
    return proc, rec, js


def mid_race(tmp_path, proc, laps: int = 3, record: str = "r.mcap") -> dict[int, str]:
    """Wait until the recording holds a few laps; return the launcher's children."""
    wait_until(lambda: recorded_laps(tmp_path, record) >= laps or
               proc.poll() is not None, 90, "a few recorded laps")
    assert proc.poll() is None, proc.communicate()
    return children(proc.pid)


def finish(proc, kids, timeout: float = 120.0):
    try:
        so, se = proc.communicate(timeout=timeout)
    finally:
        wait_until(lambda: not any(alive(p) for p in kids), 20, "every node to exit")
        reap(kids)
    return so, se


@pytest.mark.parametrize(("sig", "record"), [(signal.SIGKILL, "r.mcap"),
                                             (signal.SIGSTOP, "r.mcap"),
                                             (signal.SIGKILL, "bag")],
                         ids=["kill", "stop", "kill_bag_dir"])
def test_dead_or_frozen_recorder_is_recovered_and_the_race_still_reported(tmp_path, sig,
                                                                         record):
    proc, rec, js = timed_race(tmp_path, record=record)
    kids = {}
    try:
        pid = node_pid(proc, "mcap_recorder")
        kids = mid_race(tmp_path, proc, laps=LATE, record=record)
        os.kill(pid, sig)
        so, se = finish(proc, kids)
    finally:
        reap(kids)
    assert proc.returncode == 0, so + se
    assert "recording recovered:" in se and "Traceback" not in se, se
    race = json.loads(js.read_text())
    off = offline("baseline", float(T0))
    assert abs(race["race_time_s"] - off["race_time_s"]) <= 1e-9
    laps = [m.lap_completed for t, m, _ in read_mcap_messages(rec) if t == "/car_state"]
    assert laps == list(range(len(laps))) and LATE <= len(laps) < 36
    assert f"laps 0-{laps[-1]}" in se


@pytest.mark.parametrize("when", ["starting", "mid_race"])
def test_launcher_sigkill_leaves_no_node_running(tmp_path, when):
    """``fe-strategy race --pacing timed & kill -KILL $!``, starting or mid-race: no node is
    left running."""
    proc, rec, js = timed_race(tmp_path)
    kids = {}
    try:
        node_pid(proc, "plant_simulator")
        kids = children(proc.pid) if when == "starting" else mid_race(tmp_path, proc)
        assert len(kids) == 3, kids
        proc.kill()
        proc.communicate(timeout=10)
        wait_until(lambda: not any(alive(p) for p in kids), 20, "the nodes to die with it")
    finally:
        reap(kids)
    assert rec.read_bytes() == b"previous recording" and js.read_text() == "{}"


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP], ids=["term", "hup"])
def test_launcher_sigterm_mid_race_stops_every_node_and_keeps_outputs(tmp_path, sig):
    proc, rec, js = timed_race(tmp_path)
    kids = {}
    try:
        kids = mid_race(tmp_path, proc)
        proc.send_signal(sig)
        so, se = finish(proc, kids, 30)
    finally:
        reap(kids)
    assert proc.returncode == 130 and "Traceback" not in se, se
    assert rec.read_bytes() == b"previous recording" and js.read_text() == "{}"
    assert not list(tmp_path.glob(".r.mcap.*"))  # no temporary recording left behind


def test_plant_killed_mid_race_fails_clearly_and_keeps_outputs(tmp_path):
    (tmp_path / "tmp").mkdir()
    proc, rec, js = timed_race(tmp_path, env=dict(os.environ, TMPDIR=str(tmp_path / "tmp")))
    kids = {}
    try:
        pid = node_pid(proc, "plant_simulator")
        kids = mid_race(tmp_path, proc)
        os.kill(pid, signal.SIGKILL)
        so, se = finish(proc, kids, 60)
    finally:
        reap(kids)
    assert proc.returncode == 1 and "plant_simulator failed" in se, se
    assert "Traceback" not in se
    assert rec.read_bytes() == b"previous recording" and js.read_text() == "{}"
    kept = list((tmp_path / "tmp").glob("fe_race_*"))  # a node failed: its logs stay, named
    assert len(kept) == 1 and (kept[0] / "plant_simulator.log").is_file()
    assert f"the nodes' logs of this failed run are kept in {kept[0]}" in se


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGSTOP], ids=["kill", "stop"])
def test_strategist_dead_or_frozen_mid_race_fallback_drives_on(tmp_path, sig):
    proc, rec, js = timed_race(tmp_path)
    kids = {}
    try:
        pid = node_pid(proc, "strategist")
        kids = mid_race(tmp_path, proc, laps=LATE)
        os.kill(pid, sig)
        so, se = finish(proc, kids)
    finally:
        reap(kids)
    assert "Traceback" not in se
    if sig == signal.SIGKILL:  # a node crashed: the race is shown, the exit says so, and the
        # outputs are one set not written (the earlier pair stays); the recording is kept
        assert proc.returncode == 1 and "exited with -9" in se, se
        assert rec.read_bytes() == b"previous recording" and js.read_text() == "{}"
        kept = Path(se.split("partial recording of this failed run kept in ", 1)[1].split(";")[0])
        laps = [m.lap_completed for t, m, _ in read_mcap_messages(kept) if t == "/car_state"]
        assert laps == list(range(36))  # the fallback drove on to the flag
    else:  # a frozen strategist is resumed and stopped cleanly at the end
        assert proc.returncode == 0, se
        race = json.loads(js.read_text())
        assert race["fallback_laps"] and race["fallback_laps"][-1] == 35, race["fallback_laps"]
        msgs = read_mcap_messages(rec)  # this run's complete recording: every lap, the result
        laps = sorted({m.lap_completed for t, m, _ in msgs if t.endswith("car_state")})
        assert laps == list(range(36))
        result = [m for t, m, _ in msgs if t.endswith("race_result")]
        assert len(result) == 1 and list(result[0].fallback_laps) == race["fallback_laps"]
        assert result[0].race_time_s == race["race_time_s"]
        assert list(result[0].lap_time_s) == race["lap_time_s"]


def test_plant_frozen_mid_race_times_out_and_every_node_is_stopped(tmp_path):
    # --timeout runs from the nodes' start; the freeze lands ~0.3 s after their start-up
    # (3 laps of 0.08 s), so 7 s times out soon after it with room for a slow start-up
    proc, rec, js = timed_race(tmp_path, "--timeout", "7")
    kids = {}
    try:
        pid = node_pid(proc, "plant_simulator")
        kids = mid_race(tmp_path, proc)
        os.kill(pid, signal.SIGSTOP)
        so, se = finish(proc, kids, 60)
    finally:
        reap(kids)
    assert proc.returncode == 1 and "did not finish within 7 s" in se, se
    assert "Traceback" not in se
    assert rec.read_bytes() == b"previous recording" and js.read_text() == "{}"


def test_sigint_to_a_two_car_launcher_mid_race_every_node_ends_cleanly(tmp_path):
    """SIGINT to a two-car launcher mid-race: every node ends cleanly, no RCLError traceback."""
    logs = tmp_path / "logs"
    proc, rec, js = timed_race(tmp_path, "--cars", "2", "--logs", str(logs))
    kids = {}
    try:
        kids = mid_race(tmp_path, proc, laps=8)
        assert len(kids) == 5, kids
        proc.send_signal(signal.SIGINT)
        so, se = finish(proc, kids, 30)
    finally:
        reap(kids)
    assert proc.returncode == 130, se
    for log in logs.glob("*.log"):
        text = log.read_text()
        for bad in ("Traceback", "RCLError", "context is not valid"):
            assert bad not in text, (log.name, text)
    assert rec.read_bytes() == b"previous recording" and js.read_text() == "{}"


def test_live_bridge_killed_mid_race_leaves_the_earlier_outputs(tmp_path):
    """The race's JSON and recording are one set: a dead node (the live bridge) writes neither."""
    proc, rec, js = timed_race(tmp_path, "--live", "--live-port", "0")
    kids = {}
    try:
        pid = node_pid(proc, "foxglove_bridge")
        kids = mid_race(tmp_path, proc, laps=LATE)
        os.kill(pid, signal.SIGKILL)
        so, se = finish(proc, kids)
    finally:
        reap(kids)
    assert proc.returncode == 1 and "foxglove_bridge exited with -9" in se, se
    assert "Traceback" not in se
    assert rec.read_bytes() == b"previous recording" and js.read_text() == "{}"
    assert "partial recording of this failed run kept in" in se


def _forged_command(lap):
    from fe_strategy_msgs.msg import StrategyCommand

    return StrategyCommand(lap=lap, be_lap_kwh=4.0, thermal_mode=0.0, strategist="aecms")


def _forged_state(lap):
    from fe_strategy_msgs.msg import CarState

    return CarState(lap_completed=5, total_laps=35, race_finished=True, soc=0.9,
                    command_note="rogue")


def _forged_result(lap):
    from fe_strategy_msgs.msg import RaceResult

    return RaceResult(total_laps=35, race_time_s=1.0, feasible=True)


VOLATILE = m.COMMAND_SUB_QOS
#: (rogue node, topic, its QoS, the forged message, is this message the rogue's?)
ROGUES = [
    ("rogue_command", m.STRATEGY_COMMAND, VOLATILE, _forged_command,
     lambda msg: msg.strategist == "aecms"),
    ("rogue_state", m.CAR_STATE, m.LATCHED_QOS, _forged_state,  # reaches the strategist
     lambda msg: msg.race_finished and msg.lap_completed == 5),
    ("rogue_result", m.RACE_RESULT, VOLATILE, _forged_result, lambda msg: msg.race_time_s == 1.0),
]


def _assert_compromised(root, errors: str, logs) -> None:
    """Each rogue named; the partial bag holds the forged messages under /untrusted only,
    and /diagnostics ERROR names each rogue."""
    assert "race compromised: " in errors
    for name, topic, *_ in ROGUES:
        assert f"{root}/{name} published on {root}/{topic}" in errors
    bag = read_mcap_messages(next(logs.glob("partial_*")))
    for name, topic, _qos, _make, forged in ROGUES:
        assert not any(forged(msg) for t, msg, _ in bag if t == f"/{topic}"), name
        assert any(forged(msg) for t, msg, _ in bag if t == f"/untrusted/{topic}"), name
    diag = " ".join(s.message for t, msg, _ in bag if t == "/diagnostics" for s in msg.status
                    if s.level == 2)
    assert all(f"{root}/{name} on {root}/{topic}" in diag for name, topic, *_ in ROGUES)


def test_foreign_publishers_are_dropped_reported_and_compromise_a_timed_race(tmp_path):
    """A rogue command, state and result published into a running race (from lap 2, for
    3 s): every node drops them, each is named on the console, in /diagnostics (ERROR) and
    in the bag (under /untrusted, never among the race's topics); the run exits 1 "race
    compromised" with no race time and the earlier outputs untouched. Meanwhile every node
    binds loopback addresses only, and a second run on its root and domain is refused."""
    root, logs = f"/trust_{secrets.token_hex(3)}", tmp_path / "logs"
    rec, js = tmp_path / "r.mcap", tmp_path / "r.json"
    rec.write_bytes(b"previous recording")
    js.write_text("{}")
    rogue = Rogue(int(os.environ["ROS_DOMAIN_ID"]), root, [r[:4] for r in ROGUES], 2, 3.0)
    args = ("--strategist", "baseline", "--t0", T0, "--pacing", "timed", "--time-scale", "300",
            "--command-timeout", "0.3", "--quiet", "--root", root, "--record", str(rec))
    proc = start_race(*args, "--json", str(js), "--logs", str(logs))
    kids = {}
    try:
        wait_until(lambda: rogue.lap >= 1 or proc.poll() is not None, 90, "the race to start")
        assert proc.poll() is None, proc.communicate()
        kids = children(proc.pid)
        binds = {pid: udp_binds(pid) for pid in kids}
        assert sum(map(bool, binds.values())) >= 2, binds  # the racing nodes' sockets
        assert all(a.startswith("127.0.0.1:") for b in binds.values() for a in b), binds
        second = subprocess.run(race_cmd(*args), capture_output=True, text=True, timeout=60,
                                stdin=subprocess.DEVNULL)
        assert second.returncode == 2, second.stderr
        assert f"'{root}': a race with this root namespace already runs" in second.stderr
        so, se = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
        wait_until(lambda: not any(alive(p) for p in kids), 20, "every node to exit")
        reap(kids)
        rogue.close(gone=("plant_simulator", "strategist", "mcap_recorder"))
    assert all(rogue.sent.values()), rogue.sent
    assert proc.returncode == 1, se
    assert "race time" not in so
    assert js.read_text() == "{}" and rec.read_bytes() == b"previous recording"
    _assert_compromised(root, se, logs)


def test_foreign_publishers_are_dropped_reported_and_compromise_a_lockstep_race(tmp_path):
    """The same rogues in a lockstep race (the launcher in-process). Its laps are quicker than
    a rogue's discovery, so the plant waits for the rogues' car_state reader (3 subscribers,
    at most 3 s) and they publish from the grid state on, for 6 s (3 s left the recorder
    without the forged command once on a loaded machine: its reader had not matched yet)."""
    from fe_strategy_ros.nodes.launcher import RaceConfig, run_race

    root, logs, rec = f"/trust_{secrets.token_hex(3)}", tmp_path / "logs", tmp_path / "r.mcap"
    rogue = Rogue(int(os.environ["ROS_DOMAIN_ID"]), root, [r[:4] for r in ROGUES], 0, 6.0)
    try:
        out = run_race(RaceConfig(
            strategist="baseline", t0_c=25.0, pacing="lockstep", command_timeout_s=0.3,
            root=root, record=rec, logs_dir=logs,
            extra={"plant_simulator": {"min_subscribers": 3, "startup_timeout_s": 3.0}}))
    finally:
        rogue.close(gone=("plant_simulator", "strategist", "mcap_recorder"))
    assert all(rogue.sent.values()), rogue.sent
    assert out.race is None and not out.ok and not rec.exists()
    _assert_compromised(root, " ".join(out.errors), logs)
