"""What each strategist was trading per lap: the explain() dicts, no ROS graph."""

import pytest

from fe_strategy_ros.core.race import simulate
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.solvers.dp import solve
from fe_strategy_ros.strategies import reasons, registry
from fe_strategy_ros.strategies.dp_policy import clairvoyant_race

TRACK = load_track("marrakesh")
SCEN = [Scenario(30.0, ((15, 3),)), Scenario(24.0, ((4, 2), (28, 5)))]


#: the head of each shipped strategist's note (another one: its margins are checked)
HEADS = {
    "baseline": lambda why: "even spread of the energy left",
    "aecms": lambda why: f"s_SOC {why['s_soc']:.3f}, s_T {why['s_t']:.3f}",
    "dp_policy": lambda why: f"dp_policy: {_num(why['cost']):.2f} weighted s to the flag",
    "sdp": lambda why: f"sdp: {_num(why['cost']):.2f} weighted s to the flag",
}


def _num(x):
    return float("nan") if x is None else x  # an unsafe lap's cost is NaN (None in the race)


@pytest.fixture(scope="module")
def logs():
    batch = ScenarioBatch.from_scenarios(SCEN, TRACK.laps)
    # each strategist's own reasons, on the model's car (the car learner's are its tests')
    return {name: simulate(TRACK, batch, registry.make_strategy(name, TRACK, learn_car=False),
                           explain=True) for name in registry.names()}


@pytest.mark.parametrize("name", registry.names())
def test_every_lap_has_its_reason_and_margins_match_the_race(logs, name):
    log = logs[name]
    assert len(log.explanations) == TRACK.laps
    h_min = TRACK.temp_rise_c_per_lap * TRACK.thermal_base ** TRACK.thermal_mode_max
    for i in range(log.batch):
        race = log.race(i)
        for k, why in enumerate(race["reasons"]):
            assert set(why) == set(reasons.KEYS)
            margins = (f"margin {why['energy_margin_kwh']:.2f} kWh / "
                       f"{why['thermal_margin_c']:.1f} C")
            head = HEADS[name](why) + "; " if name in HEADS else ""
            assert why["note"].startswith(head + margins) or \
                (not head and margins in why["note"]), why["note"]
            laps_after = TRACK.laps - (k + 1)
            # no compulsory attack laps after a normal lap: margin = energy left - BE_min laps
            if race["attack_mode"][k] == 0 and (k + 1 == TRACK.laps or
                                                 race["attack_mode"][k + 1] == 0):
                left = race["soc"][k + 1] * TRACK.battery_kwh
                assert why["energy_margin_kwh"] == pytest.approx(
                    left - laps_after * TRACK.be_lap_min_kwh, abs=1e-9)
                assert why["thermal_margin_c"] == pytest.approx(
                    TRACK.battery_temp_max_c - race["battery_temp_c"][k + 1] - laps_after * h_min,
                    abs=1e-9)
            if race["safety_car"][k]:
                assert why["runner_up_attack_mode"] == reasons.NO_RUNNER_UP
                assert "SC lap" in why["note"]
        # the last lap's margins are the race's end constraints: negative iff it failed
        last = race["reasons"][-1]
        ends_ok = last["energy_margin_kwh"] >= -1e-9 and last["thermal_margin_c"] >= -1e-9
        assert ends_ok == race["feasible"], (race["infeasible_reason"], last)


def test_baseline_scores_no_alternatives(logs):
    why = logs["baseline"].race(0)["reasons"][3]
    assert why["cost"] is None and why["runner_up_attack_mode"] == reasons.NO_RUNNER_UP


@pytest.mark.parametrize("name,unit", [("aecms", "s_eq"), ("dp_policy", "s"), ("sdp", "s")])
def test_runner_up_never_beats_the_choice(logs, name, unit):
    """The choice is each strategist's own optimum: its runner-up costs at least as much."""
    n_runner = 0
    for i in range(logs[name].batch):
        for why in logs[name].race(i)["reasons"]:
            assert why["cost_unit"] == unit
            if why["runner_up_attack_mode"] != reasons.NO_RUNNER_UP:
                n_runner += 1
                assert why["runner_up_cost"] >= why["cost"] - 1e-9, why
    assert n_runner >= TRACK.laps  # racing laps have one


def test_aecms_reports_its_equivalence_factors_and_dp_its_cost_to_go(logs):
    a = logs["aecms"].race(0)["reasons"][5]
    assert a["s_soc"] == pytest.approx(0.9913363621722009, rel=1e-12)
    assert a["s_t"] == pytest.approx(0.2911578787311114, rel=1e-12) and a["cost_to_go_s"] is None
    d = [w["cost_to_go_s"] for w in logs["dp_policy"].race(0)["reasons"]]
    assert logs["dp_policy"].race(0)["reasons"][0]["s_soc"] is None
    assert all(x > y for x, y in zip(d, d[1:], strict=False))  # time to the flag shrinks
    # the laps where the runner-up is the other attack-mode choice (activate / attack / normal)
    alt = [k for k, w in enumerate(logs["aecms"].race(0)["reasons"]) if "instead" in w["note"]]
    assert alt == [2, 4, 5, 7]


def test_dp_policy_reports_the_sc_reserve_it_keeps():
    strat = registry.make_strategy("dp_policy", TRACK, reserve_sc_laps=2.0,
                                   sc_reserve_quantile=0.0)  # its own reserve alone
    log = simulate(TRACK, ScenarioBatch.from_scenarios(SCEN[:1], TRACK.laps), strat,
                   explain=True)
    extra = TRACK.safety_car.energy_kwh_per_lap - TRACK.be_lap_min_kwh
    first = log.race(0)["reasons"][0]
    assert first["sc_reserve_kwh"] == pytest.approx(2 * extra)
    assert log.race(0)["reasons"][-1]["sc_reserve_kwh"] == 0.0


def test_clairvoyant_race_reproduces_the_dp_and_explains_it():
    scen = SCEN[1]
    res = solve(TRACK, scen, "paper", keep_tables=True)
    again = clairvoyant_race(TRACK, scen, res.tables).race(0)
    dp = res.log.race(0)
    for key in ("be_lap_kwh", "thermal_mode", "attack_mode", "soc", "battery_temp_c"):
        assert again[key] == dp[key], key
    assert again["reasons"][0]["cost_to_go_s"] == pytest.approx(res.value_s, rel=1e-3)


def test_reasons_survive_the_bag(logs, tmp_path):
    """write_race_mcap -> race_from_mcap: every command carries its reason (NaN stays NaN)."""
    from fe_strategy_ros.io.bag import race_from_mcap, write_race_mcap

    for name in ("baseline", "aecms"):
        race = logs[name].race(0)
        write_race_mcap(tmp_path / f"{name}.mcap", TRACK, race, strategist=name)
        back = race_from_mcap(tmp_path / f"{name}.mcap")["reasons"]
        assert len(back) == TRACK.laps
        for a, b in zip(race["reasons"], back, strict=True):
            assert b == a  # "does not apply" (NaN in the message) is None on both sides


def test_cli_dp_bag_carries_the_clairvoyant_reasons(tmp_path):
    from fe_strategy_ros.cli.main import main
    from fe_strategy_ros.io.bag import race_from_mcap

    assert main(["dp", "--t0", "26", "--sc", "10:2", "--out", str(tmp_path), "--quiet"]) == 0
    race = race_from_mcap(tmp_path / "race")  # the dp bag directory
    assert all(w and w["cost_unit"] == "s" and w["cost_to_go_s"] is not None
               for w in race["reasons"])
    assert race["reasons"][0]["note"].startswith("dp:")


def test_layout_paths_resolve_on_a_recorded_race(logs, tmp_path):
    """Every message path of the shipped Foxglove layout names a field of the bag's messages
    (the reason panels included)."""
    import json
    import re

    from fe_strategy_ros.core import resources
    from fe_strategy_ros.io.bag import read_mcap_messages, write_race_mcap

    layout = json.loads((resources.config_dir() / "foxglove_race_layout.json").read_text())
    paths = re.findall(r'"(/[a-z_/]+(?:\{[^}]*\})?(?:\.[a-z_0-9]+)*)"', json.dumps(layout))
    assert any(".reason." in p for p in paths)
    write_race_mcap(tmp_path / "r.mcap", TRACK, logs["aecms"].race(0), strategist="aecms")
    first = {}
    for topic, msg, _t in read_mcap_messages(tmp_path / "r.mcap"):
        first.setdefault(topic, msg)
    for path in paths:
        topic, _, fields = re.sub(r"\{[^}]*\}", "", path).partition(".")
        if topic == "/diagnostics":  # published by the live nodes only, not in an offline bag
            continue
        assert topic in first, path
        obj = first[topic]
        for f in filter(None, fields.split(".")):
            assert hasattr(obj, f), path
            obj = getattr(obj, f)
