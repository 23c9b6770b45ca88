"""The race graph end to end: three processes, lockstep, against the offline simulator."""

import json
import subprocess
import sys

import pytest
from ros_helpers import aecms_params_file
from ros_launch_helpers import assert_equals_offline

from fe_strategy_ros.core.race import simulate
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.io.bag import read_mcap_messages
from fe_strategy_ros.nodes.launcher import RaceConfig, run_race
from fe_strategy_ros.nodes.rosenv import fresh_domain_id, ros_env
from fe_strategy_ros.strategies import registry

pytestmark = pytest.mark.ros


def _healthy(lap):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    return DiagnosticArray(status=[DiagnosticStatus(name="plant_simulator: race",
                                                    message="all good (rogue)")])


def test_lockstep_race_equals_offline_simulator(tmp_path):
    """The lockstep graph races as the offline simulator does, also while a rogue peer
    publishes a healthy /diagnostics into the run (from the grid state, for 3 s): the race
    stands, the rogue is reported apart ("untrusted publisher", in the race's
    foreign_publishers) and none of its statuses is in the bag's /diagnostics."""
    from ros_launch_helpers import Rogue

    from fe_strategy_ros.nodes.common import DIAGNOSTICS_QOS

    params = aecms_params_file(tmp_path / "aecms.yaml", 0.45, 0.1)
    rec, root, domain = tmp_path / "race.mcap", "/diag_rogue", fresh_domain_id()
    rogue = Rogue(domain, root, [("rogue_diag", "diagnostics", DIAGNOSTICS_QOS, _healthy)], 0,
                  3.0, early=True)
    # the plant waits out its 3 s startup timeout (4 car_state readers never come: strategist,
    # recorder, rogue) before lap 1: its laps are quicker than the rogue's discovery, and with
    # 3 the race could end before the recorder's graph had named the rogue's writer
    try:
        out = run_race(RaceConfig(
            strategist="aecms", strategist_params=params, t0_c=26.0, sc_periods=[(15, 3)],
            record=rec, logs_dir=tmp_path / "logs", domain_id=domain, root=root,
            extra={"plant_simulator": {"min_subscribers": 4, "startup_timeout_s": 3.0}}))
    finally:
        rogue.close(gone=("plant_simulator", "aecms_strategist", "mcap_recorder"))
    assert rogue.sent["rogue_diag"]
    assert out.ok, (out.errors, out.exit_codes)
    assert any(n.startswith(f"untrusted publisher: {root}/rogue_diag published on "
                            f"{root}/diagnostics (seen by ") for n in out.notes), out.notes
    assert f"{root}/rogue_diag on {root}/diagnostics" in out.race["foreign_publishers"]
    assert not [s for t, m, _ in read_mcap_messages(rec) if t == "/diagnostics"
                for s in m.status if "rogue" in s.message]
    assert all(code == 0 for code in out.exit_codes.values()), out.exit_codes
    track = load_track("marrakesh")
    scen = Scenario(26.0, ((15, 3),))
    strategy = registry.make_strategy("aecms", track, params=str(params))
    offline = simulate(track, ScenarioBatch.from_scenarios([scen], track.laps), strategy).race(0)
    race = out.race
    assert_equals_offline(race, offline)
    assert all(d is not None and d > 0 for d in race["decision_time_s"])  # measured, not timed

    # The recording: one CarState per lap plus the grid state (lap 0), one command per lap.
    msgs = read_mcap_messages(rec)
    states = [m for t, m, _ in msgs if t == "/car_state"]
    commands = [m for t, m, _ in msgs if t == "/strategy_command"]
    assert [s.lap_completed for s in states] == list(range(track.laps + 1))
    assert [c.lap for c in commands] == list(range(1, track.laps + 1))
    assert len([1 for t, _, _ in msgs if t == "/safety_car"]) == track.laps + 1
    assert len([1 for t, _, _ in msgs if t == "/race_result"]) == 1
    assert [s.soc for s in states] == offline["soc"]
    assert [s.battery_temp_c for s in states] == offline["battery_temp_c"]
    racing = [k for k in range(track.laps) if not offline["safety_car"][k]]  # SC: not used
    assert [commands[k].be_lap_kwh for k in racing] == [offline["be_lap_kwh"][k] for k in racing]
    assert {s.battery_temp_start_c for s in states} == {26.0}
    assert [s.safety_car_next_lap for s in states[:-1]] == offline["safety_car"]


def test_cli_race_baseline_writes_json(tmp_path):
    rec, js = tmp_path / "b.mcap", tmp_path / "b.json"
    env = dict(ros_env(fresh_domain_id()), TMPDIR=str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    proc = subprocess.run(
        [sys.executable, "-m", "fe_strategy_ros.cli.main", "race", "--strategist", "baseline",
         "--t0", "22", "--sc", "7:3", "--record", str(rec), "--json", str(js), "--quiet"],
        env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    data = json.loads(js.read_text())
    offline = subprocess.run(
        [sys.executable, "-m", "fe_strategy_ros.cli.main", "simulate", "--strategist", "baseline",
         "--t0", "22", "--sc", "7:3", "--json", str(tmp_path / "s.json"), "--quiet"],
        capture_output=True, text=True, timeout=60)
    assert offline.returncode == 0, offline.stderr
    sim = json.loads((tmp_path / "s.json").read_text())
    for key in sim:
        if key != "track":
            assert key in data, key
    assert abs(data["race_time_s"] - sim["race_time_s"]) <= 1e-9
    assert data["sc_periods"] == [[7, 3]]
    assert data["fallback_laps"] == [] and len(data["decision_time_s"]) == 35
    # "energy deducted" means one thing: the SC laps' deduction (paper rule) as offline
    assert data["energy_deducted_kwh"] == pytest.approx(sim["energy_deducted_kwh"], abs=1e-9)
    assert sim["energy_deducted_kwh"] == pytest.approx(3 * 112.91 / 60)
    for key in ("deductions", "rule_events", "rule_log"):
        assert data[key] == sim[key], key  # the same formula, the same floats
    summary = proc.stdout.strip().splitlines()[-2]  # the summary line, then the wall time line
    assert summary == offline.stdout.strip().splitlines()[-1]
    assert proc.stdout.count("race time") == 1
    assert not list((tmp_path / "tmp").iterdir())  # the race went well: no log folder left


def test_launcher_fails_fast_naming_the_bad_strategist_field(tmp_path):
    bad = tmp_path / "bad.yaml"
    aecms_params_file(bad)
    bad.write_text(bad.read_text().replace("lap_breakpoints: [", "lap_breakpoints: [99.0, "))
    proc = subprocess.run(
        [sys.executable, "-m", "fe_strategy_ros.cli.main", "race", "--strategist", "aecms",
         "--params", str(bad), "--record", str(tmp_path / "r.mcap"), "--json",
         str(tmp_path / "r.json"), "--quiet"],
        env=ros_env(fresh_domain_id()), capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0
    assert "aecms_strategist" in proc.stderr and "lap_breakpoints" in proc.stderr, proc.stderr
    assert not (tmp_path / "r.json").exists()


@pytest.mark.parametrize("name", ["dp_policy", "sdp"])
def test_dp_strategists_through_the_graph_equal_offline(tmp_path, name):
    """The issue-6 strategists as ROS nodes: same topics, same race as the offline simulator."""
    out = run_race(RaceConfig(strategist=name, t0_c=28.0, sc_periods=[(20, 4)],
                              record=tmp_path / "r.mcap", logs_dir=tmp_path / "logs",
                              domain_id=fresh_domain_id()))
    assert out.ok, (out.errors, out.exit_codes)
    track = load_track("marrakesh")
    scen = Scenario(28.0, ((20, 4),))
    offline = simulate(track, ScenarioBatch.from_scenarios([scen], track.laps),
                       registry.make_strategy(name, track)).race(0)
    assert abs(out.race["race_time_s"] - offline["race_time_s"]) <= 1e-9
    assert out.race["feasible"] and out.race["fallback_laps"] == []
