"""The live graph under the regulations: the plant ends the race where the rules say
and applies the restart deductions, so a timed season-6 race through the ROS graph equals the
offline regulated simulation, and the CarStates carry the distance known so far and the energy
deducted."""

import numpy as np
import pytest

from fe_strategy_ros.core.race import simulate
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.io.bag import read_mcap_messages
from fe_strategy_ros.nodes import common as c
from fe_strategy_ros.nodes.launcher import RaceConfig, run_race
from fe_strategy_ros.nodes.rosenv import fresh_domain_id
from fe_strategy_ros.strategies import registry

pytestmark = pytest.mark.ros


@pytest.mark.parametrize("strategist", ["baseline", "aecms"])
def test_timed_s6_race_through_the_graph_equals_the_offline_regulated_race(tmp_path, strategist):
    """The strategist node decides in the planning frame exactly as offline (A-ECMS with the
    track's shipped s6 tables), and no timed-race state is taken for a wrong track."""
    track = load_track("valencia_synthetic")
    assert track.regulations.name.startswith("s6")
    periods = [(8, 3), (20, 2)]
    out = run_race(RaceConfig(track="valencia_synthetic", strategist=strategist, t0_c=26.0,
                              sc_periods=periods, record=tmp_path / "r.mcap",
                              logs_dir=tmp_path / "logs", domain_id=fresh_domain_id()))
    assert out.ok, (out.errors, out.exit_codes)
    scen = Scenario(26.0, tuple(periods))
    offline = simulate(track, ScenarioBatch.from_scenarios([scen], track.laps),
                       registry.make_strategy(strategist, track)).race(0)
    race = out.race
    assert len(race["lap_time_s"]) == offline["laps_run"] != track.laps
    assert abs(race["race_time_s"] - offline["race_time_s"]) <= 1e-9
    np.testing.assert_allclose(race["soc"], offline["soc"][:offline["laps_run"] + 1],
                               rtol=0, atol=1e-12)
    states = [m for t, m, _ in read_mcap_messages(tmp_path / "r.mcap") if t == "/car_state"]
    last = states[-1]
    assert last.race_finished and last.laps_remaining == 0
    assert last.energy_deducted_kwh == pytest.approx(offline["energy_deducted_kwh"], abs=1e-9)
    assert offline["energy_deducted_kwh"] > 0
    assert {s.regulations for s in states} == {track.regulations.name}
    assert all(c.state_mismatch(track, s) == "" for s in states)
    commands = [m for t, m, _ in read_mcap_messages(tmp_path / "r.mcap")
                if t == "/strategy_command"]
    assert commands and all(m.reason.note for m in commands)  # reasons in the planning frame
    logs = [f for f in (tmp_path / "logs").rglob("*") if f.is_file()]
    assert logs and not any("wrong track" in f.read_text(errors="replace") for f in logs)


def test_a_state_from_other_rules_or_another_distance_is_named():
    from fe_strategy_ros.core.regulations import PRESETS
    from fe_strategy_ros.io.messages import CarState

    paper = load_track("marrakesh")
    msg = CarState(total_laps=35, regulations="paper")
    assert c.state_mismatch(paper, msg) == ""
    msg.total_laps = 30
    assert "30 laps" in c.state_mismatch(paper, msg)
    timed = paper.with_changes(regulations=PRESETS["s6"])
    msg.regulations = "s6"
    assert c.state_mismatch(timed, msg) == ""  # a timed race's distance is only an estimate
    msg.regulations = "s8"
    assert "'s8'" in c.state_mismatch(timed, msg)
