"""Faults around the launcher: SIGKILL / SIGSTOP of each node and of the launcher mid-race.

Each test runs ``fe-strategy race`` as a process (timed pacing, ~5 s races), injects the fault
once the recording holds a few laps, and checks what the user gets: a correct result or a
clear failure, the previous outputs untouched, and no process left behind.
"""

import json
import os
import signal
from pathlib import Path

import pytest
from ros_launch_helpers import (
    alive,
    children,
    node_pid,
    offline,
    reap,
    recorded_laps,
    start_race,
    wait_until,
)

from fe_strategy_ros.io.bag import read_mcap_messages

pytestmark = pytest.mark.ros
T0 = "25"


def timed_race(tmp_path, *extra, record="r.mcap", env=None):
    rec, js = tmp_path / record, tmp_path / "r.json"
    if rec.suffix == ".mcap":
        rec.write_bytes(b"previous recording")
    js.write_text("{}")
    proc = start_race("--strategist", "baseline", "--t0", T0, "--pacing", "timed",
                      "--time-scale", "300", "--command-timeout", "0.15", "--quiet",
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
        kids = mid_race(tmp_path, proc, record=record)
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
    assert laps == list(range(len(laps))) and 3 <= len(laps) < 36
    assert f"laps 0-{laps[-1]}" in se


@pytest.mark.parametrize("when", ["starting", "mid_race"])
def test_launcher_sigkill_leaves_no_node_running(tmp_path, when):
    """Reproducer 3 of issue 10: ``fe-strategy race --pacing timed & kill -KILL $!``."""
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
        kids = mid_race(tmp_path, proc)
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
    proc, rec, js = timed_race(tmp_path, "--timeout", "10")
    kids = {}
    try:
        pid = node_pid(proc, "plant_simulator")
        kids = mid_race(tmp_path, proc)
        os.kill(pid, signal.SIGSTOP)
        so, se = finish(proc, kids, 60)
    finally:
        reap(kids)
    assert proc.returncode == 1 and "did not finish within 10 s" in se, se
    assert "Traceback" not in se
    assert rec.read_bytes() == b"previous recording" and js.read_text() == "{}"


def test_sigint_to_a_two_car_launcher_mid_race_every_node_ends_cleanly(tmp_path):
    """Issue 9: SIGINT during a two-car run killed strategists with an RCLError traceback."""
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
        kids = mid_race(tmp_path, proc)
        os.kill(pid, signal.SIGKILL)
        so, se = finish(proc, kids)
    finally:
        reap(kids)
    assert proc.returncode == 1 and "foxglove_bridge exited with -9" in se, se
    assert "Traceback" not in se
    assert rec.read_bytes() == b"previous recording" and js.read_text() == "{}"
    assert "partial recording of this failed run kept in" in se
