"""The launcher: two namespaced cars, two races at once on one domain, honest outputs."""

import json

import numpy as np
import pytest
from ros_launch_helpers import TRACK, assert_equals_offline, offline, race_cmd, start_race

from fe_strategy_ros.core import race_rules
from fe_strategy_ros.core.car import draw, load_profile, profile_json
from fe_strategy_ros.io.bag import read_mcap_messages, read_race_metadata
from fe_strategy_ros.io.bag_reader import read_recording
from fe_strategy_ros.nodes.launcher import CarConfig, RaceConfig, run_race
from fe_strategy_ros.nodes.race_layout import layout_for
from fe_strategy_ros.nodes.recording import car_messages
from fe_strategy_ros.studies import replay

pytestmark = pytest.mark.ros


def test_two_namespaced_cars_on_one_domain_each_equal_their_offline_race(tmp_path):
    """car23 drives a real (typical) car that its strategist learns live: the graph race equals
    the offline race of the same car and seed, and the bag keeps the truth beside the reports."""
    rec = tmp_path / "team.mcap"
    cars = [CarConfig(name="car23", strategist="sdp", t0_c=26.0, sc_periods=[(15, 3)],
                      car_profile="typical", seed=11),
            CarConfig(name="car24", strategist="baseline", t0_c=31.0, sc_periods=[(5, 2)])]
    out = run_race(RaceConfig(cars=cars, record=rec, logs_dir=tmp_path / "logs"))
    assert out.ok, (out.errors, out.exit_codes, out.notes)
    assert set(out.races) == {"car23", "car24"}
    real = out.races["car23"]
    assert_equals_offline(real, offline("sdp", 26.0, ((15, 3),), car="typical", seed=11))
    np.testing.assert_allclose(real["soc_reported"], offline(
        "sdp", 26.0, ((15, 3),), car="typical", seed=11)["soc_reported"], rtol=0, atol=1e-12)
    assert real["soc"] != real["soc_reported"]
    assert real["reasons"][-1]["energy_bias_est"] is not None
    assert_equals_offline(out.races["car24"], offline("baseline", 31.0, ((5, 2),)))
    assert out.races["car23"]["strategy"] != out.races["car24"]["strategy"]
    # each race's JSON says which car it raced: car23's true biases as the plant drew them
    truth = draw(load_profile("typical"), [0], race_rules.horizon_laps(TRACK, TRACK.regulations),
                 11)
    assert (real["car"]["profile"], real["car"]["seed"]) == ("typical", 11)
    assert real["car"]["energy_bias"] == float(truth.energy_bias[0])
    assert real["car"]["heat_bias"] == float(truth.heat_bias[0])
    assert out.races["car24"]["car"]["profile"] == "exact"
    assert "energy_bias" not in out.races["car24"]["car"]

    # The bag records each car's real car as a single race does (per namespace), so a replay
    # of car23 races its car again and reproduces the graph's race; car24 drove the model's
    meta = read_race_metadata(rec)
    assert (meta["car23/car_profile"], meta["car23/car_seed"]) == ("typical", "11")
    assert meta["car23/car_profile_json"] == profile_json(load_profile("typical"))
    assert "car_profile" not in meta and not any(k.startswith("car24/") for k in meta)
    race23, meta23 = read_recording(rec, "car23")
    again = replay.replay_offline(TRACK, replay.conditions(TRACK, race23), "sdp",
                                  car=replay.recorded_car(TRACK, meta23))
    assert_equals_offline(out.races["car23"], again)
    assert replay.recorded_car(TRACK, read_recording(rec, "car24")[1]) is None

    # One bag, both cars under their namespaces (relative to the run's root), and /diagnostics
    msgs = read_mcap_messages(rec)
    topics = {t for t, _, _ in msgs}
    assert {"/car23/car_state", "/car24/car_state", "/car23/strategy_command",
            "/car24/race_result", "/diagnostics", "/car23/car_truth"} <= topics
    assert "/car24/car_truth" not in topics  # the model's car: nothing to tell apart
    for car, t0, truth in (("car23", 26.0, "/car_truth"), ("car24", 31.0, "/car_state")):
        states = [m for t, m, _ in car_messages(msgs, "/" + car) if t == "/car_state"]
        assert [s.lap_completed for s in states] == list(range(TRACK.laps + 1))
        assert abs(states[0].battery_temp_c - t0) < 1.0  # car23 reports with a sensor error
        real = [m for t, m, _ in car_messages(msgs, "/" + car) if t == truth]
        assert real[0].battery_temp_c == t0 and len(real) == TRACK.laps + 1
    diag = [m.status[0] for t, m, _ in msgs if t == "/diagnostics"]
    plants = {s.hardware_id for s in diag if s.name.endswith("plant_simulator: race")}
    assert {h.rsplit("/", 1)[-1] for h in plants} == {"car23", "car24"}
    final = [s for s in diag if "car23/plant_simulator" in s.name][-1]
    values = {kv.key: kv.value for kv in final.values}
    assert values["lap"] == "35" and values["fallback_laps"] == "0"
    assert {"wrong_lap_commands", "late_commands", "ack_timeouts"} <= set(values)
    strat = [s for s in diag if s.name.endswith(": strategy")]
    assert strat and all("decision_time_s" in {kv.key for kv in s.values} for s in strat)

    # The Foxglove layout for these cars: every path resolves on the bag, x/y series paired
    from layout_check import bag_messages, check_layout
    from mcap_doctor import doctor

    assert check_layout(layout_for(["car23", "car24"]), *bag_messages(rec)) >= 40
    assert doctor(rec)["messages"] == len(msgs)  # log-time order, CRCs, references


def test_two_races_at_once_on_one_domain_each_report_their_own(tmp_path):
    """Both launchers on the test's ROS_DOMAIN_ID (conftest), started together."""
    runs = [("22", "10:3", "a"), ("30", "20:2", "b")]
    procs = [start_race("--strategist", "baseline", "--t0", t0, "--sc", sc, "--quiet",
                        "--record", str(tmp_path / f"{n}.mcap"),
                        "--json", str(tmp_path / f"{n}.json")) for t0, sc, n in runs]
    outs = [p.communicate(timeout=180) for p in procs]
    for p, (so, se) in zip(procs, outs, strict=True):
        assert p.returncode == 0, so + se
    for t0, sc, n in runs:
        data = json.loads((tmp_path / f"{n}.json").read_text())
        start, laps = (int(x) for x in sc.split(":"))
        assert_equals_offline(data, offline("baseline", float(t0), ((start, laps),)))
        rec = read_mcap_messages(tmp_path / f"{n}.mcap")
        states = [m for t, m, _ in rec if t == "/car_state"]
        assert [s.lap_completed for s in states] == list(range(TRACK.laps + 1))
        assert {s.battery_temp_start_c for s in states} == {float(t0)}
    ids = {json.loads((tmp_path / f"{n}.json").read_text())["race_id"] for *_, n in runs}
    assert len(ids) == 2


def test_failed_run_never_reports_or_overwrites_the_previous_race(tmp_path):
    """A run that times out or is refused neither shows the previous race time nor overwrites
    its recording and JSON."""
    import subprocess

    rec, js = tmp_path / "s.mcap", tmp_path / "s.json"
    first = subprocess.run(race_cmd("--t0", "22", "--sc", "10:3", "--strategist", "baseline",
                                    "--record", str(rec), "--json", str(js), "--quiet"),
                           capture_output=True, text=True, timeout=120)
    assert first.returncode == 0, first.stdout + first.stderr
    before = (rec.read_bytes(), js.read_bytes())
    old_time = f"{json.loads(js.read_text())['race_time_s']:.2f}"

    timeout = subprocess.run(race_cmd("--t0", "30", "--timeout", "0.3", "--strategist", "aecms",
                                      "--record", str(rec), "--json", str(js)),
                             capture_output=True, text=True, timeout=60)
    assert timeout.returncode == 1
    assert old_time not in timeout.stdout + timeout.stderr
    assert "did not finish" in timeout.stderr and "Traceback" not in timeout.stderr
    assert (rec.read_bytes(), js.read_bytes()) == before

    logs = tmp_path / "never"
    for bad, field in ((["--sc", "40:3"], "sc_periods"), (["--time-scale", "0"], "time_scale"),
                       (["--timeout", "-1"], "timeout"), (["--strategist", "x"], "strategist"),
                       (["--car", "name=c1,t0=95"], "t0_c"),
                       (["--car", "name=c1", "--car", "name=c1"], "unique"),
                       (["--json", str(tmp_path)], "json")):
        args = ["--record", str(rec), "--logs", str(logs)] + (["--json", str(js)]
                                                             if "--json" not in bad else [])
        proc = subprocess.run(race_cmd(*bad, *args), capture_output=True, text=True,
                              timeout=60)
        assert proc.returncode == 2, (bad, proc.stderr)
        assert field in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
        assert not logs.exists()  # refused before anything started
        assert (rec.read_bytes(), js.read_bytes()) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.json", "s.mcap"]


def test_nodes_started_by_hand_bind_the_shipped_params_under_a_namespace_with_remaps(tmp_path):
    """``-r __ns:=/car23`` and a topic remap, the shipped config/race_params.yaml (``/**/``
    keys): the strategist's commands reach the plant (no fallback lap)."""
    from ros_helpers import GENERIC, PLANT

    from fe_strategy_ros.core.resources import race_params
    from fe_strategy_ros.nodes.launcher import kill_process, node_command, spawn
    from fe_strategy_ros.nodes.rosenv import ros_env

    env, result = ros_env(), tmp_path / "result.json"
    common = ["--params-file", str(race_params()), "-r", "__ns:=/car23",
              "-r", "strategy_command:=pit/cmd"]
    strat = spawn([*node_command(*GENERIC), "--ros-args", *common], env, tmp_path / "s.log")
    plant = spawn([*node_command(*PLANT), "--ros-args", *common, "-p", "t0_c:=27.0",
                   "-p", f"result_file:={result}", "-p", "min_subscribers:=1"], env,
                  tmp_path / "p.log")
    try:
        assert plant.wait(120) == 0, (tmp_path / "p.log").read_text()
    finally:
        for proc in (plant, strat):
            if proc.poll() is None:
                proc.send_signal(2)
                try:
                    proc.wait(10)
                except Exception:
                    kill_process(proc)
    race = json.loads(result.read_text())
    assert_equals_offline(race, offline("baseline", 27.0))
    assert strat.returncode == 0 and "Traceback" not in (tmp_path / "s.log").read_text()


def test_unset_ros_environment_gets_a_free_domain_and_loopback_and_says_so(tmp_path):
    """Only here is the environment left unset: the launcher must pick both defaults."""
    import os
    import subprocess
    import time

    from ros_helpers import GENERIC

    from fe_strategy_ros.nodes.launcher import node_command, spawn, stop_process
    from fe_strategy_ros.nodes.rosenv import _ports_free, ros_env

    env = {k: v for k, v in os.environ.items()
           if k not in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")}
    proc = subprocess.run(race_cmd("--strategist", "baseline", "--quiet", "--record",
                                   str(tmp_path / "r.mcap"), "--json", str(tmp_path / "r.json")),
                          env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "ROS_DOMAIN_ID unset: using free domain" in proc.stderr
    assert "ROS_AUTOMATIC_DISCOVERY_RANGE unset: using LOCALHOST" in proc.stderr
    domain = int(proc.stderr.split("using free domain ")[1].split()[0])
    assert f"on ROS domain {domain}," in proc.stdout

    # a domain with a live participant on this machine is not "free"
    node = spawn([*node_command(*GENERIC), "--ros-args"], ros_env(domain), tmp_path / "n.log")
    try:
        wait = time.monotonic() + 30
        while _ports_free(domain) and time.monotonic() < wait:
            time.sleep(0.1)
        assert not _ports_free(domain)
    finally:
        assert stop_process(node) in (0, 130)
