"""Race formats as the rules were: presets, loader, rule bookkeeping, simulator, DP."""

import json

import numpy as np
import pytest
import yaml

from fe_strategy_ros.cli.main import main
from fe_strategy_ros.core import race_rules
from fe_strategy_ros.core.race import simulate
from fe_strategy_ros.core.regulations import PRESETS, RuleEvent, preset, regulations_from_dict
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch, paper_scenarios
from fe_strategy_ros.core.track import load_track, track_from_dict, track_to_dict
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.strategies import registry
from fe_strategy_ros.strategies.baseline import EvenSpreadStrategy

SC_LAP_S = 112.91


@pytest.fixture(scope="module")
def track():
    return load_track("marrakesh")


def run(track, regs, scenarios, strategy=None):
    regs = preset(regs) if isinstance(regs, str) else regs
    h = race_rules.horizon_laps(track, regs)
    batch = ScenarioBatch.from_scenarios(scenarios, h)
    return simulate(track, batch, strategy or EvenSpreadStrategy(), regulations=regs)


def test_presets_and_overrides_validated_field_by_field():
    assert {"paper", "s6", "s7", "s8", "gen3"} <= set(PRESETS)  # the shipped presets
    assert PRESETS["paper"].is_paper and not PRESETS["s6"].is_paper
    r = regulations_from_dict({"preset": "s6", "race_duration_s": 1800, "leader_lap_time_s": 81})
    assert r.length_rule == "timed" and r.race_duration_s == 1800.0 and r.name == "s6+custom"
    with pytest.raises(ConfigError, match="regulations.laps_total: unknown key"):
        regulations_from_dict({"preset": "s6", "laps_total": 3})
    with pytest.raises(ConfigError, match=r"regulations.extra_laps = -1: out of range"):
        regulations_from_dict({"preset": "s6", "extra_laps": -1})
    with pytest.raises(ConfigError, match="regulations.preset = 's9': unknown"):
        regulations_from_dict({"preset": "s9"})
    with pytest.raises(ConfigError, match="regulations.energy_rule = 'x'"):
        regulations_from_dict({"energy_rule": "x"})


def test_track_file_regulations_section_round_trips(track):
    d = track_to_dict(track)
    assert "regulations" not in d  # the paper preset is the default, not written
    d["regulations"] = {"preset": "s7", "fcy_lap_time_s": 214.0}
    t2 = track_from_dict(yaml.safe_load(yaml.safe_dump(d)))
    assert t2.regulations.deduction_cutoff_s == 2400.0 and t2.regulations.fcy_lap_time_s == 214.0
    assert track_from_dict(track_to_dict(t2)).regulations == t2.regulations
    d["regulations"] = {"preset": "s7", "bogus": 1}
    with pytest.raises(ConfigError, match="regulations.bogus"):
        track_from_dict(d)


def test_paper_preset_given_is_the_tracks_fixed_race_with_its_mu_sc_weights(track):
    scens = paper_scenarios()
    batch = ScenarioBatch.from_scenarios(scens, track.laps)
    a = simulate(track, batch, EvenSpreadStrategy())
    b = simulate(track, batch, EvenSpreadStrategy(), regulations=PRESETS["paper"])
    np.testing.assert_array_equal(a.race_time_s, b.race_time_s)
    np.testing.assert_array_equal(a.soc, b.soc)
    assert (b.laps_run == 35).all() and a.feasible.tolist() == b.feasible.tolist()
    # eq. 3: laps before the SC weigh mu_SC < 1, so an SC race costs less than its race time
    sc = np.array([bool(s.sc_periods) for s in scens])
    assert track.safety_car.weight_before < 1.0
    assert (b.weighted_cost_s[sc] < b.race_time_s[sc]).all()
    np.testing.assert_array_equal(b.weighted_cost_s[~sc], b.race_time_s[~sc])


def test_s6_timed_race_length_and_full_minute_deduction(track):
    log = run(track, "s6", [Scenario(30.0), Scenario(30.0, ((10, 3),))])
    assert log.laps_run.tolist() == [35, 34]  # 45 min + 1 lap; the SC shortens the race
    assert log.deduction_kwh[0].sum() == 0.0
    # 3 SC laps = 338.7 s = 5 full minutes -> 5 kWh, applied after lap 12 (the restart)
    assert log.deduction_kwh[1, 11] == pytest.approx(5.0)
    assert log.rule_events[1, 11] & RuleEvent.DEDUCTED
    clock = np.cumsum(log.lap_time_s[1, :34])
    assert clock[32] >= 2700.0 > clock[31]  # lap 33 passes 45:00, lap 34 is the +1
    race = log.race(1)
    assert race["laps_run"] == 34 and race["energy_deducted_kwh"] == pytest.approx(5.0)
    assert len(race["lap_time_s"]) == 34 and len(race["soc"]) == 35


def test_no_deduction_when_the_race_ends_neutralised(track):
    log = run(track, "s6", [Scenario(26.0, ((32, 5),))])
    n = int(log.laps_run[0])
    assert log.safety_car[0, n - 1] and log.deduction_kwh[0].sum() == 0.0
    assert log.rule_events[0, n - 1] & RuleEvent.WAIVED_RACE_ENDED


def test_s7_waives_a_period_ending_after_40_minutes(track):
    scen = [Scenario(26.0, ((5, 2), (29, 3)))]
    s6, s7 = run(track, "s6", scen), run(track, "s7", scen)
    assert s6.deduction_kwh[0].sum() == pytest.approx(3.0 + 5.0)
    assert s7.deduction_kwh[0].sum() == pytest.approx(3.0)
    assert (s7.rule_events[0] & RuleEvent.WAIVED_LATE).any()


def test_s8_extra_time_and_its_cutoff(track):
    log = run(track, "s8", [Scenario(26.0, ((10, 3),)), Scenario(26.0, ((31, 3),))])
    assert log.deduction_kwh.sum() == 0.0
    assert log.extra["extra_time_s"][0] == pytest.approx(5 * 45.0)  # 5 full minutes
    assert log.extra["extra_time_s"][1] == 0.0  # after the 40th minute: nothing
    s6 = run(track, "s6", [Scenario(26.0, ((10, 3),))])
    assert log.laps_run[0] > s6.laps_run[0]


def test_gen3_adds_a_lap_per_neutralised_lap_and_fcy_has_its_own_lap_time(track):
    t = track.with_changes(regulations=regulations_from_dict({"preset": "gen3",
                                                              "fcy_lap_time_s": 200.0}))
    log = run(t, t.regulations, [Scenario(26.0, ((10, 3),), fcy_periods=((20, 2),))])
    assert log.laps_run[0] == 35 + 5 and log.deduction_kwh.sum() == 0.0
    assert log.lap_time_s[0, 19] == 200.0 and log.lap_time_s[0, 9] == SC_LAP_S
    assert log.fcy[0, 19:21].all() and not log.fcy[0, 9]


def test_races_of_one_batch_end_on_different_laps_as_if_run_alone(track):
    scens = [Scenario(22.0), Scenario(30.0, ((3, 4),)), Scenario(26.0, ((20, 2), (28, 3)))]
    together = run(track, "s6", scens)
    for i, s in enumerate(scens):
        alone = run(track, "s6", [s])
        assert together.laps_run[i] == alone.laps_run[0]
        assert together.race_time_s[i] == pytest.approx(alone.race_time_s[0], abs=1e-9)


def test_dp_under_s6_is_consistent_and_no_worse_than_the_baseline(track):
    from fe_strategy_ros.solvers.dp import solve

    scen = Scenario(30.0, ((10, 3),))
    res = solve(track, scen, "coarse", regulations=preset("s6"))
    base = run(track, "s6", [scen])
    assert res.feasible and res.extra["laps"] == int(res.log.laps_run[0]) == 34
    assert res.log.deduction_kwh[0].sum() == pytest.approx(5.0)
    assert base.laps_run[0] == 34 and res.race_time_s <= base.race_time_s[0] + 1e-6


@pytest.mark.parametrize("regs", ["s6", "gen3"])
def test_every_strategist_runs_and_finishes_under_the_presets(track, regs):
    scen = [Scenario(28.0, ((8, 2),)), Scenario(24.0, ((25, 3),))]
    for name in registry.names():  # DP tables on the coarse grid, to keep the test fast
        opts = {"grid": "coarse"} if any(o.name == "grid" for o in registry.builder(name).options) \
            else {}
        strat = registry.make_strategy(name, track, regulations=preset(regs), **opts)
        log = run(track, regs, scen, strat)
        assert log.feasible.all(), (name, log.reasons)


def test_cli_simulate_s6_reports_laps_and_deductions(tmp_path):
    out = tmp_path / "race.json"
    rc = main(["simulate", "--regulations", "s6", "--sc", "10:3", "--json", str(out), "--quiet"])
    race = json.loads(out.read_text())
    assert rc == 0 and race["laps_run"] == 34 and race["regulations"] == "s6"
    assert race["deductions"] == [{"after_lap": 12, "kwh": 5.0, "at_restart": True,
                                   "why": RuleEvent.describe(RuleEvent.DEDUCTED)}]
    assert main(["simulate", "--regulations", "s9", "--quiet"]) == 2


def test_cli_dp_under_s6_and_with_fcy_writes_its_set_and_bag(tmp_path):
    """`dp --regulations s6` and `--fcy` write the result, the plot and the bag under the rules;
    the per-lap reasons are the paper loop's only."""
    from fe_strategy_ros.io.bag import race_from_mcap

    out = tmp_path / "D"
    assert main(["dp", "--regulations", "s6", "--sc", "10:3", "--quiet", "--out", str(out)]) == 0
    result = json.loads((out / "result.json").read_text())
    assert result["laps_run"] == 34 and result["energy_deducted_kwh"] == 5.0
    bag = race_from_mcap(out / "race")
    assert len(bag["lap_time_s"]) == 34
    assert bag["race_time_s"] == pytest.approx(result["race_time_s"], abs=1e-9)
    assert main(["dp", "--fcy", "10:2", "--grid", "coarse", "--quiet",
                 "--out", str(tmp_path / "F")]) == 0


def test_car_state_carries_laps_remaining_and_energy_deducted(track):
    from fe_strategy_ros.io.messages import CAR_STATE
    from fe_strategy_ros.io.race_messages import race_to_messages

    t6 = track.with_changes(regulations=preset("s6"))
    race = run(t6, "s6", [Scenario(30.0, ((10, 3),))]).race(0)
    states = [m for topic, m, _ in race_to_messages(t6, race, "baseline", 0) if topic == CAR_STATE]
    assert len(states) == 35 and states[-1].race_finished and not states[-2].race_finished
    assert [s.laps_remaining for s in states[:2]] == [34, 33] and states[0].regulations == "s6"
    assert states[12].energy_deducted_kwh == pytest.approx(5.0)
    assert states[11].energy_deducted_kwh == 0.0


def test_random_generator_fcy_share_and_valencia_set():
    from fe_strategy_ros.core.scenarios import ScenarioDistribution, valencia_like_scenarios

    plain = ScenarioDistribution().sample(np.random.default_rng(3), 30, 35)
    again = ScenarioDistribution(fcy_share=0.0).sample(np.random.default_rng(3), 30, 35)
    assert plain == again  # the knob off draws nothing extra
    mixed = ScenarioDistribution(fcy_share=1.0).sample(np.random.default_rng(3), 30, 35)
    assert all(not s.sc_periods for s in mixed) and sum(len(s.fcy_periods) for s in mixed) > 5
    val = valencia_like_scenarios()
    vt = load_track("valencia_synthetic")
    assert len(val) == 8 and vt.regulations.length_rule == "timed"
    for s in val:
        s.validate(race_rules.horizon_laps(vt, vt.regulations))
    log = run(vt, vt.regulations, val[:1])
    late = [d for d in log.race(0)["deductions"] if d["at_restart"]][-1]
    assert np.cumsum(log.lap_time_s[0])[late["after_lap"] - 1] > 2400.0  # ends after 40 min


def test_study_counts_lap_down_and_violations(track):
    from fe_strategy_ros.studies.regulations import run_preset

    rep = run_preset(track, preset("s6"), [Scenario(30.0, ((10, 3),))], ("baseline",), "coarse")
    row, summ = rep["races"][0], rep["summary"]["baseline"]
    assert row["dp"]["laps"] == row["baseline"]["laps"] == 34
    assert row["baseline"]["gap_pct"] >= -1e-9 and summ["violations"] == 0
    assert summ["same_laps"] == 1 and row["dp"]["energy_deducted_kwh"] == pytest.approx(5.0)


def test_race_json_rebuilt_from_messages_reports_laps_and_deductions(track):
    from fe_strategy_ros.io.race_messages import race_from_messages, race_to_messages

    t6 = track.with_changes(regulations=preset("s6"))
    race = run(t6, "s6", [Scenario(30.0, ((10, 3),))]).race(0)
    msgs = list(race_to_messages(t6, race, "baseline", 0))
    from fe_strategy_msgs.msg import RaceResult

    msgs.append(("race_result", RaceResult(total_laps=34, race_time_s=race["race_time_s"],
                                           feasible=True), 0))
    back = race_from_messages(msgs)
    assert back["laps_run"] == 34 and back["regulations"] == "s6"
    assert back["energy_deducted_kwh"] == pytest.approx(5.0)
    assert [d["after_lap"] for d in back["deductions"]] == [12]


def test_cli_regulations_study_writes_json_and_md(tmp_path):
    rc = main(["regulations", "--scenarios", "random", "--n", "2", "--presets", "s6,gen3",
               "--strategists", "baseline", "--grid", "coarse", "--out", str(tmp_path)])
    rep = json.loads((tmp_path / "random.json").read_text())
    assert rc == 0 and set(rep["presets"]) == {"s6", "gen3"}
    assert rep["presets"]["s6"]["summary"]["baseline"]["races"] == 2
    assert "| gen3 | baseline |" in (tmp_path / "random.md").read_text()
    assert main(["regulations", "--presets", "s9", "--out", str(tmp_path)]) == 2


def test_dp_under_paper_rules_on_a_track_whose_file_says_s6():
    from fe_strategy_ros.solvers.dp import solve

    vt = load_track("valencia_synthetic")
    res = solve(vt, Scenario(26.0, ((24, 2),)), "coarse", regulations=PRESETS["paper"])
    assert res.feasible and int(res.log.laps_run[0]) == vt.laps == 30


@pytest.mark.parametrize(("regs", "scen"), [
    ("s6", Scenario(22.88, ((13, 4),))),  # min-time 33-lap plan is too fast: it would run 34
    ("s7", Scenario(24.97, ((24, 5),))),  # only a slower start ends the SC after 40 min
])
def test_dp_slows_down_where_the_clock_binds_and_beats_every_strategist(track, regs, scen):
    from fe_strategy_ros.solvers.dp import solve

    res = solve(track, scen, "paper", regulations=preset(regs))
    assert res.feasible and res.extra["laps"] == 33
    assert any("slowed" in c for c in res.extra["candidates"])
    for name in ("baseline", "dp_policy"):
        log = run(track, regs, [scen], registry.make_strategy(name, track,
                                                               regulations=preset(regs)))
        if log.feasible[0]:  # (dp_policy runs dry in the s6 case: 34 laps on 33 laps' energy)
            assert log.laps_run[0] <= 33 and res.race_time_s <= log.race_time_s[0] + 1e-6
    if regs == "s7":
        assert res.log.deduction_kwh[0].sum() == 0.0  # the period ended after the cut-off


def test_timed_distance_estimate_counts_on_the_fastest_green_lap(track):
    """Laps left = remaining clock / fastest green lap so far, capped at the nominal lap (+1).

    A car that has lapped 5 s faster than nominal may do so again and run more laps than the
    nominal pace says: the estimate must keep that lap in view (the SDP ran out of energy on the
    lap it had not counted); a car slower than nominal is counted at the nominal lap."""
    regs = preset("s6")
    rules = race_rules.RuleState(track, regs, 3)
    nominal_s = race_rules.nominal_lap_time_s(track)
    first = rules.laps_left_estimate()
    assert (first == race_rules.timed_laps(regs.race_duration_s, nominal_s, regs.extra_laps)).all()
    fast_s, slow_s, sc_s = nominal_s - 5.0, nominal_s + 3.0, track.safety_car.lap_time_s
    clock = np.zeros(3)
    for lap in range(1, 6):  # race 0 alternates fast and slow laps, race 1 has an SC lap 3,
        neutral = np.array([False, lap == 3, False])  # race 2 is always slow
        times = np.array([fast_s if lap % 2 else slow_s, sc_s if lap == 3 else fast_s, slow_s])
        clock += times
        rules.after_lap(lap, times, neutral, np.zeros(3, bool), np.zeros(3, bool))
    np.testing.assert_allclose(rules.green_pace_s(), [fast_s, fast_s, nominal_s])
    pace = np.array([fast_s, fast_s, nominal_s])
    want = np.ceil((regs.race_duration_s - clock) / pace - 1e-9) + regs.extra_laps
    np.testing.assert_array_equal(rules.laps_left_estimate(), want)
    mean_s = (3 * fast_s + 2 * slow_s) / 5
    mean_view = np.ceil((regs.race_duration_s - clock[0]) / mean_s - 1e-9) + regs.extra_laps
    assert want[0] > mean_view  # the test tells the fastest lap from the mean


def _study(folder, stem="random"):
    """The study's JSON without its DP compute times (they differ run to run), its table."""
    rep = json.loads((folder / f"{stem}.json").read_text())
    for preset_rep in rep["presets"].values():
        preset_rep.pop("dp_compute_s")
        for row in preset_rep["races"]:
            row["dp"].pop("compute_time_s")
    return rep, (folder / f"{stem}.md").read_text()


def test_regulations_on_the_default_car_are_as_before_and_on_a_drawn_car_race_by_race(
        tmp_path, track):
    """--car exact (the default) leaves the files as without car flags; on typical, race i
    under every preset runs on the car of (car seed, i), against the clairvoyant DP of that car
    (its ex-post bound), each figure equal to that race run alone on its car."""
    from fe_strategy_ros.core.car import draw, load_profile
    from fe_strategy_ros.solvers.dp import solve
    from fe_strategy_ros.studies.regulations import race_time_track, random_scenarios

    common = ["regulations", "--scenarios", "random", "--n", "3", "--seed", "2", "--presets",
              "paper,s6", "--strategists", "baseline", "--grid", "coarse"]
    assert main([*common, "--out", str(tmp_path / "plain")]) == 0
    assert main([*common, "--car", "exact", "--car-seed", "5", "--out",
                 str(tmp_path / "exact")]) == 0
    assert _study(tmp_path / "exact") == _study(tmp_path / "plain")
    plain = _study(tmp_path / "plain")[0]
    assert "car" not in plain["meta"] and "violations_energy" not in \
        plain["presets"]["s6"]["summary"]["baseline"]

    assert main([*common, "--car", "typical", "--car-seed", "5", "--out",
                 str(tmp_path / "typ")]) == 0
    rep, md = _study(tmp_path / "typ")
    assert rep["meta"]["car"]["profile"] == "typical" and rep["meta"]["car"]["seed"] == 5
    assert "--car typical" in rep["meta"]["command"] and "Car: **typical**" in md
    assert "violations (energy / temp.)" in md
    scens = random_scenarios(track, 3, np.random.default_rng(2))
    typical = load_profile("typical")
    laps = max(race_rules.horizon_laps(track, preset(p)) for p in ("paper", "s6"))
    for name in ("paper", "s6"):
        regs = preset(name)
        s = rep["presets"][name]["summary"]["baseline"]
        assert s["violations"] == s["violations_energy"] + s["violations_temperature"]
        i = 1
        car = draw(typical, [i], laps, 5)
        dp = solve(race_time_track(track), scens[i], "coarse", regulations=regs, car=car)
        row = rep["presets"][name]["races"][i]
        assert row["dp"]["race_time_s"] == pytest.approx(dp.race_time_s, rel=1e-12)
        alone = simulate(race_time_track(track), ScenarioBatch.from_scenarios(
            [scens[i]], race_rules.horizon_laps(track, regs)),
            registry.make_strategy("baseline", track, regulations=regs), regulations=regs,
            car=car)
        assert row["baseline"]["race_time_s"] == pytest.approx(alone.race_time_s[0], rel=1e-12)
        assert row["dp"]["race_time_s"] != plain["presets"][name]["races"][i]["dp"][
            "race_time_s"]


def test_regulations_refuse_a_bad_car_before_any_work(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["regulations", "--car", "typical", "--car-set", "heat_bias=0.5",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "heat_bias = 0.5" in err and "Traceback" not in err and not out.exists()
