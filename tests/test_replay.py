"""What-if replay: a recorded race's conditions re-run with another strategist."""

import json

import pytest
from rclpy.serialization import serialize_message

from fe_strategy_ros.cli.main import main
from fe_strategy_ros.core import record
from fe_strategy_ros.core.race import simulate
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch
from fe_strategy_ros.core.track import load_track, track_fingerprint
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.io import messages, race_messages
from fe_strategy_ros.io.bag import (
    BagWriter,
    qos_yaml,
    read_race_metadata,
    track_from_bag,
    type_name_of,
    write_race_mcap,
)
from fe_strategy_ros.strategies import registry
from fe_strategy_ros.studies import replay as study

TRACK = load_track("marrakesh")
SCEN = Scenario(27.0, ((9, 2), (24, 2)))


@pytest.fixture(scope="module")
def aecms_bag(tmp_path_factory):
    race = simulate(TRACK, ScenarioBatch.from_scenarios([SCEN], TRACK.laps),
                    registry.make_strategy("aecms", TRACK)).race(0)
    path = tmp_path_factory.mktemp("bag") / "aecms.mcap"
    write_race_mcap(path, TRACK, race, strategist="aecms", track_file="marrakesh")
    return path, race


@pytest.fixture(scope="module")
def real_car_bag(tmp_path_factory):
    """An A-ECMS race on a typical car (seed 3), recorded with its car named."""
    from fe_strategy_ros.core import car as car_model

    real = car_model.draw(car_model.load_profile("typical"), [0], TRACK.laps, 3)
    race = simulate(TRACK, ScenarioBatch.from_scenarios([SCEN], TRACK.laps),
                    registry.make_strategy("aecms", TRACK), car=real).race(0)
    path = tmp_path_factory.mktemp("real") / "real.mcap"
    write_race_mcap(path, TRACK, race, strategist="aecms", track_file="marrakesh",
                    car={"car_profile": "typical", "car_seed": 3})
    return path, race


def _report(tmp_path, *argv):
    assert main(["replay", *map(str, argv), "--out", str(tmp_path), "--quiet"]) == 0
    return json.loads((tmp_path / "replay.json").read_text())


def test_the_bag_records_the_track_and_the_conditions(aecms_bag):
    path, race = aecms_bag
    assert read_race_metadata(path)["track_name"] == "marrakesh"
    assert track_fingerprint(track_from_bag(path)) == track_fingerprint(TRACK)
    assert study.conditions(TRACK, race) == SCEN


def test_same_strategist_reproduces_the_recorded_race_exactly(aecms_bag, tmp_path):
    path, recorded = aecms_bag
    rep = _report(tmp_path, path, "--strategist", "aecms")
    assert rep["time_won_s"] == 0.0
    assert rep["recorded"]["race_time_s"] == rep["replay"]["race_time_s"]
    for row in rep["laps"]:
        for k in (s.name for s in record.PLOTTED):  # every series of the per-lap table
            assert row[f"recorded_{k}"] == row[f"replay_{k}"], (row["lap"], k)
    assert rep["sc_periods"] == [[9, 2], [24, 2]] and rep["t0_c"] == 27.0
    assert (tmp_path / "replay.png").stat().st_size > 10_000
    assert "same race time" in (tmp_path / "replay.md").read_text()


def test_another_strategist_shows_the_difference_and_the_bound(aecms_bag, tmp_path):
    path, recorded = aecms_bag
    rep = _report(tmp_path, path, "--strategist", "dp_policy")
    offline = simulate(TRACK, ScenarioBatch.from_scenarios([SCEN], TRACK.laps),
                       registry.make_strategy("dp_policy", TRACK)).race(0)
    assert rep["replay"]["race_time_s"] == offline["race_time_s"]
    assert rep["time_won_s"] == pytest.approx(recorded["race_time_s"] - offline["race_time_s"])
    assert abs(rep["time_won_s"]) > 0.1
    assert rep["laps"][-1]["replay_gain_s"] == pytest.approx(rep["time_won_s"], abs=1e-6)
    assert sum(r["recorded_be_lap_kwh"] != r["replay_be_lap_kwh"] for r in rep["laps"]) > 5
    # the bound: nobody beats the clairvoyant DP (mu_SC = 1) of the same conditions
    dp = rep["dp"]["race_time_s"]
    assert dp <= rep["recorded"]["race_time_s"] and dp <= rep["replay"]["race_time_s"]
    assert rep["replay"]["gap_to_bound_s"] == pytest.approx(offline["race_time_s"] - dp)


def test_replay_of_a_dp_bag(tmp_path):
    assert main(["dp", "--t0", "27", "--sc", "9:2", "--sc", "24:3", "--out",
                 str(tmp_path / "dp"), "--quiet"]) == 0
    rep = _report(tmp_path / "r", tmp_path / "dp" / "race", "--strategist", "baseline")
    assert rep["recorded"]["strategy"] == "dp"
    assert rep["sc_periods"] == [[9, 2], [24, 3]]
    assert rep["time_won_s"] < 0  # the heuristic loses against the clairvoyant DP


def _car_state_only_bag(path, race):
    bag = BagWriter(path)
    msg_type, qos = messages.GRAPH_TOPICS[messages.CAR_STATE]
    bag.add_topic("/car_state", type_name_of(msg_type), qos_yaml([qos]))
    for topic, msg, stamp in race_messages.race_to_messages(TRACK, race, "elsewhere", 10**18):
        if topic == messages.CAR_STATE:
            bag.write("/car_state", serialize_message(msg), stamp, stamp)
    bag.close()


def test_replay_of_telemetry_with_car_state_only(aecms_bag, tmp_path, capsys):
    _path, race = aecms_bag
    bag = tmp_path / "telemetry.mcap"
    _car_state_only_bag(bag, race)
    assert main(["replay", str(bag), "--out", str(tmp_path / "a")]) == 2
    assert "--track" in capsys.readouterr().err
    rep = _report(tmp_path / "b", bag, "--strategist", "aecms", "--track", "marrakesh")
    assert rep["recorded"]["feasible"] is True  # recomputed from the final state
    assert rep["recorded"]["race_time_s"] == pytest.approx(race["race_time_s"], abs=1e-9)
    assert rep["time_won_s"] == pytest.approx(0.0, abs=1e-9)


def test_bad_input_is_refused_before_work(aecms_bag, tmp_path, capsys):
    path, _ = aecms_bag
    assert main(["replay", str(path), "--strategist", "sdp", "--set", "penalty_s=-1",
                 "--out", str(tmp_path)]) == 2
    assert "penalty_s" in capsys.readouterr().err
    assert main(["replay", str(tmp_path / "nope.mcap"), "--out", str(tmp_path)]) == 2
    other = load_track("marrakesh").with_changes(laps=30)
    with pytest.raises(Exception, match="30 laps"):
        study.conditions(other, {"lap_time_s": [80.0] * 35, "battery_temp_c": [30.0],
                                 "safety_car": [False] * 35})


def test_an_unfinished_race_is_reported_not_compared_on_time(tmp_path):
    """The shipped A-ECMS tables without an SC reserve run out of energy with a 3-lap SC late
    in this race."""
    scen = Scenario(27.0, ((9, 2), (24, 3)))
    race = simulate(TRACK, ScenarioBatch.from_scenarios([scen], TRACK.laps),
                    registry.make_strategy("aecms", TRACK, sc_reserve_quantile=0.0)).race(0)
    assert not race["feasible"]
    write_race_mcap(tmp_path / "dnf.mcap", TRACK, race, strategist="aecms")
    rep = _report(tmp_path / "r", tmp_path / "dnf.mcap", "--strategist", "baseline")
    assert rep["time_won_s"] is None and rep["replay"]["feasible"]
    assert "aecms did not finish" in rep["verdict"]
    assert "gap_to_bound_s" not in rep["recorded"] and "gap_to_bound_s" in rep["replay"]


@pytest.mark.ros
def test_replay_through_the_graph_equals_offline_on_the_recorded_car(real_car_bag, tmp_path):
    """A bag of a real car (typical, seed 3) replayed through the graph: the plant races that
    car again, so the graph equals the offline replay, and not the model's race."""
    path, _ = real_car_bag
    rep = _report(tmp_path / "out", path, "--strategist", "dp_policy", "--graph")
    g = rep["graph"]
    assert g["ok"], g
    assert g["max_lap_time_diff_vs_offline_s"] <= 1e-9
    assert g["race_time_s"] == pytest.approx(rep["replay"]["race_time_s"], abs=1e-9)
    model = simulate(TRACK, ScenarioBatch.from_scenarios([SCEN], TRACK.laps),
                     registry.make_strategy("dp_policy", TRACK)).race(0)
    assert abs(g["race_time_s"] - model["race_time_s"]) > 1e-3  # the car, not the model
    from fe_strategy_ros.core.car import load_profile, profile_from_json

    meta = read_race_metadata(g["mcap"])  # the graph's bag records that car as data in turn
    assert profile_from_json(meta["car_profile_json"], "x") == load_profile("typical")
    assert (meta["car_profile"], meta["car_seed"]) == ("typical", "3")


def test_replay_of_a_timed_race_runs_under_its_rules(tmp_path):
    """A valencia_synthetic (s6, 45 min + 1 lap) recording that the SC shortened replays
    under its recorded rules: the same laps, its DP bound under s6, an unknown preset refused."""
    track = load_track("valencia_synthetic")
    scen = Scenario(30.0, ((10, 3),))
    batch = ScenarioBatch.from_scenarios([scen], 40)
    race = simulate(track, batch, registry.make_strategy("baseline", track)).race(0)
    assert race["laps_run"] < track.laps  # the SC shortened the timed race
    path = tmp_path / "timed.mcap"
    write_race_mcap(path, track, race, strategist="baseline", track_file="valencia_synthetic")
    rep = _report(tmp_path / "out", path, "--strategist", "baseline")
    assert rep["regulations"] == track.regulations.name and rep["time_won_s"] == 0.0
    assert rep["recorded"]["laps_run"] == rep["replay"]["laps_run"] == race["laps_run"]
    assert rep["dp"]["feasible"] and rep["dp"]["laps_run"] >= race["laps_run"]
    assert study.rules_of(track, {"regulations": "s8"}).extra_time_s_per_min == 45.0
    with pytest.raises(ConfigError, match="regulations = 's9'"):
        study.rules_of(track, {"regulations": "s9"})


def test_races_of_different_lengths_are_compared_on_distance(tmp_path):
    """A timed race can end on another lap: per-lap rows say so, no time is 'won', and the plot
    draws each race on its own laps (29 and 30 points)."""
    from fe_strategy_ros.io.plots import plot_races

    def race(laps, lap_s, feasible=True):
        plotted = {s.name: [0.0] * s.length(laps) for s in record.PLOTTED}
        return {**plotted, "lap_time_s": [lap_s] * laps, "be_lap_kwh": [1.5] * laps,
                "thermal_mode": [0.0] * laps, "attack_mode": [0] * laps,
                "safety_car": [False] * laps, "soc": [1.0] * (laps + 1),
                "battery_temp_c": [30.0] * (laps + 1), "race_time_s": laps * lap_s,
                "feasible": feasible, "infeasible_reason": "", "strategy": f"s{laps}"}
    short, long_ = race(29, 95.0), race(30, 93.0)
    rows = study.per_lap(short, long_)
    assert len(rows) == 30 and rows[-1]["recorded_lap_time_s"] is None
    assert rows[-1]["replay_gain_s"] is None and rows[0]["replay_gain_s"] == 2.0
    rep = study.compare(TRACK, SCEN, short, long_, race(30, 92.0))
    assert rep["time_won_s"] is None and "wins on distance" in rep["verdict"]
    assert rep["recorded"]["laps_vs_bound"] == -1 and "gap_to_bound_s" in rep["replay"]
    assert plot_races({"29": short, "30": long_}, tmp_path / "r.png").stat().st_size > 0


def test_recorded_rules_refused_naming_the_field(tmp_path, capsys):
    """A bag whose CarState names unknown rules, or `--graph` on rules the track file does not
    run: exit 2 before any work, the field named, no traceback, the earlier output untouched."""
    from dataclasses import replace

    from fe_strategy_ros.core.regulations import for_track

    out = tmp_path / "out"
    out.mkdir()
    (out / "replay.json").write_text("earlier good replay\n")
    s8 = TRACK.with_changes(regulations=for_track("s8", TRACK.regulations))
    race = simulate(s8, ScenarioBatch.from_scenarios([SCEN], 45),
                    registry.make_strategy("baseline", s8)).race(0)
    cases = []
    for name, track in (("s9", s8.with_changes(regulations=replace(s8.regulations, name="s9"))),
                        ("s8", s8)):
        path = tmp_path / f"{name}.mcap"
        write_race_mcap(path, track, race, strategist="baseline", track_file="marrakesh")
        cases.append((path, "regulations = 's9'" if name == "s9" else "--graph"))
    for path, field in cases:
        argv = ["replay", str(path), "--track", "marrakesh", "--out", str(out), "--quiet"]
        assert main([*argv, "--graph"]) == 2, field
        err = capsys.readouterr().err
        assert field in err and "Traceback" not in err, err
        assert (out / "replay.json").read_text() == "earlier good replay\n"
        assert sorted(p.name for p in out.iterdir()) == ["replay.json"]


def test_a_real_cars_recording_replays_on_the_same_car(real_car_bag, tmp_path):
    """The bag names the car (profile and seed): the replay races that car again, so the same
    strategist reproduces the race, and the bound is that car's ex-post bound."""
    path, race = real_car_bag
    rep = _report(tmp_path / "same", path, "--strategist", "aecms", "--grid", "5,50,5,3")
    assert rep["time_won_s"] == 0.0
    plain = tmp_path / "plain.mcap"  # the same race, its car not named: replayed on the model
    write_race_mcap(plain, TRACK, race, strategist="aecms", track_file="marrakesh")
    model = _report(tmp_path / "model", plain, "--strategist", "aecms", "--grid", "5,50,5,3")
    assert model["time_won_s"] != 0.0


@pytest.fixture(scope="module")
def custom_car_bag(tmp_path_factory):
    """An A-ECMS race on typical + sigma_e=0.02, energy_bias 0.02..0.03 (seed 5), recorded
    as the launcher records it: a label, the resolved profile and the seed."""
    from fe_strategy_ros.core import car as car_model

    prof = car_model.load_profile("typical", ["sigma_e=0.02", "energy_bias=0.02:0.03"])
    real = car_model.draw(prof, [0], TRACK.laps, 5)
    race = simulate(TRACK, ScenarioBatch.from_scenarios([SCEN], TRACK.laps),
                    registry.make_strategy("aecms", TRACK), car=real).race(0)
    return prof, race


def _custom_bag(path, custom_car_bag, name):
    prof, race = custom_car_bag
    from fe_strategy_ros.core.car import profile_json

    write_race_mcap(path, TRACK, race, strategist="aecms", track_file="marrakesh",
                    car={"car_profile": name, "car_profile_json": profile_json(prof),
                         "car_seed": 5})
    return path


def test_an_overridden_cars_recording_replays_on_that_car(custom_car_bag, tmp_path, capsys):
    """The bag records the car as data (the resolved profile, overrides applied, and its
    seed): the replay races that car again, so the same strategist reproduces the race to the
    last bit, and the bound is that car's; not the shipped typical car, not the model."""
    prof, race = custom_car_bag
    path = _custom_bag(tmp_path / "custom.mcap", custom_car_bag, "typical+custom")
    rep = _report(tmp_path / "same", path, "--strategist", "aecms", "--grid", "5,50,5,3")
    assert rep["time_won_s"] == 0.0
    assert rep["replay"]["race_time_s"] == race["race_time_s"]
    assert "note" not in capsys.readouterr().err
    dp = study.bound(TRACK, SCEN, "5,50,5,3", car=study.recorded_car(
        TRACK, read_race_metadata(path)))
    assert rep["dp"]["race_time_s"] == dp["race_time_s"]
    assert study.recorded_car(TRACK, read_race_metadata(path)).energy_bias[0] >= 0.02
    from fe_strategy_ros.core import car as car_model

    shipped = simulate(TRACK, ScenarioBatch.from_scenarios([SCEN], TRACK.laps),
                       registry.make_strategy("aecms", TRACK), car=car_model.draw(
                           car_model.load_profile("typical"), [0], TRACK.laps, 5)).race(0)
    assert shipped["race_time_s"] != race["race_time_s"]  # another car, another race


def test_a_resolved_profile_that_disagrees_with_its_name_wins_and_says_so(custom_car_bag,
                                                                          tmp_path, capsys):
    """A bag naming the shipped typical car whose resolved profile is another car: the
    replay races the resolved car (the race is reproduced) and says so in one line."""
    path = _custom_bag(tmp_path / "named.mcap", custom_car_bag, "typical")
    rep = _report(tmp_path / "named", path, "--strategist", "aecms", "--grid", "5,50,5,3")
    assert rep["time_won_s"] == 0.0
    notes = [ln for ln in capsys.readouterr().err.splitlines() if "note:" in ln]
    assert len(notes) == 1 and "car_profile = 'typical'" in notes[0]
    assert "sigma_e 0.01 -> 0.02" in notes[0] and "replaying" in notes[0]


@pytest.mark.parametrize("car, field", [
    ({"car_profile": "/etc/passwd", "car_seed": 3}, "car_profile = '/etc/passwd'"),
    ({"car_profile": "typical", "car_seed": "x1"}, "car_seed = 'x1'"),
])
def test_a_bags_car_is_a_shipped_profile_and_a_seed_or_refused(tmp_path, capsys, car, field):
    path = tmp_path / "bad.mcap"
    race = simulate(TRACK, ScenarioBatch.from_scenarios([SCEN], TRACK.laps),
                    registry.make_strategy("baseline", TRACK)).race(0)
    write_race_mcap(path, TRACK, race, strategist="baseline", track_file="marrakesh", car=car)
    assert main(["replay", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert field in err and "Traceback" not in err and not (tmp_path / "out").exists()
