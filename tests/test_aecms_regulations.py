"""A-ECMS calibrated per race format: the PSO cost runs the races under the preset with
the strategist in its planning frame, every particle keeping its own tables when the races of a
batch are decided in groups; the params file records the rules it was calibrated under, and the
strategist is warned when it runs under other rules."""

import json

import numpy as np
import pytest
import yaml

from fe_strategy_ros.cli.main import main
from fe_strategy_ros.core import race_rules, resources
from fe_strategy_ros.core.race import simulate
from fe_strategy_ros.core.regulations import PRESETS, for_track
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch, paper_scenarios
from fe_strategy_ros.core.track import load_track, track_fingerprint
from fe_strategy_ros.strategies import registry
from fe_strategy_ros.strategies.aecms.strategy import AecmsStrategy
from fe_strategy_ros.strategies.aecms.tables import EquivalenceTables
from fe_strategy_ros.strategies.regulated import PlanningFrameStrategy
from fe_strategy_ros.studies.aecms_cost import LAP_DOWN_S, SwarmCost, default_bounds


@pytest.fixture(scope="module")
def track():
    return load_track("marrakesh")


@pytest.fixture(scope="module", autouse=True)
def reference_laps_once():
    """The DP reference laps of a swarm cost solved once per (track model, races, rules) for the
    module: under s6 that is 12 clairvoyant DP races (~8 s on CI), which the s6 swarm-cost test,
    the reference-laps test and the s6 calibration all need. The cached value is what the DP
    returned; the DP runs under the rules it is given, whatever rules the track carries."""
    from fe_strategy_ros.studies import aecms_cost

    solve_laps, solved = aecms_cost.reference_laps, {}

    def once(track, scenarios, regs):
        key = (track_fingerprint(track), tuple(scenarios), regs.fingerprint())
        if key not in solved:
            solved[key] = solve_laps(track, scenarios, regs)
        return solved[key].copy()

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(aecms_cost, "reference_laps", once)
        yield solved


def _particles(track, n, seed, plan=None):
    lo, hi = default_bounds(plan or track)
    return np.random.default_rng(seed).uniform(lo, hi, size=(n, lo.size))


def _table_options(tables: EquivalenceTables) -> dict:
    return {"s_soc": tables.s_soc.ravel().tolist(), "s_t": tables.s_t.ravel().tolist(),
            "soc_breakpoints": tables.soc_bp.tolist(),
            "temp_breakpoints_c": tables.temp_bp_c.tolist(),
            "lap_breakpoints": tables.lap_bp.tolist(), "safety_layer": True,
            "calibrated_track": "marrakesh",
            "calibrated_track_fingerprint": track_fingerprint(load_track("marrakesh"))}


def test_grouped_decisions_keep_each_particles_tables(track):
    """Under s6 the races of a batch reach different planning laps and are decided in groups;
    each race must still be driven with its own particle's tables, as if run alone."""
    regs = PRESETS["s6"]
    plan = race_rules.planning_track(track, regs)
    x = _particles(track, 3, seed=4, plan=plan)
    scen = [Scenario(26.0, ((7, 3),)), Scenario(22.0, ()), Scenario(30.0, ((20, 4),))]
    h = race_rules.horizon_laps(track, regs)
    batch = ScenarioBatch.from_scenarios(scen, h).repeat(3)
    together = simulate(track, batch, PlanningFrameStrategy(
        AecmsStrategy(plan, EquivalenceTables.from_vectors(x)), plan), regulations=regs)
    assert len(np.unique(together.laps_run)) > 1  # the races do end on different laps
    for p in range(3):
        alone = simulate(track, ScenarioBatch.from_scenarios(scen, h), PlanningFrameStrategy(
            AecmsStrategy(plan, EquivalenceTables.from_vectors(x[p])), plan), regulations=regs)
        rows = slice(3 * p, 3 * p + 3)
        np.testing.assert_array_equal(together.race_time_s[rows], alone.race_time_s)
        np.testing.assert_array_equal(together.be_lap_kwh[rows], alone.be_lap_kwh)


def test_for_races_selects_the_table_of_each_race(track):
    strat = AecmsStrategy(track, EquivalenceTables.from_vectors(_particles(track, 4, seed=1)))
    sub = strat.for_races(np.array([1, 6, 7]), 8)  # 8 races over 4 tables: 2 races a table
    np.testing.assert_array_equal(sub.table_index, [0, 3, 3])
    assert strat.table_index is None  # the original is untouched


@pytest.mark.parametrize("name", ["s6", "gen3"])
def test_swarm_cost_is_the_deployed_strategists_race_time_plus_laps_down(track, name):
    """J_PSO under a preset = what make_strategy (node, CLI, studies) drives with these tables
    on the model's car (the PSO calibrates on the exact car, without the car learner's margin),
    race by race, plus LAP_DOWN_S per lap fewer than the clairvoyant DP."""
    regs = PRESETS[name]
    cost = SwarmCost(track, regulations=regs)
    x = _particles(track, 2, seed=7, plan=cost.plan)
    per_race = cost.race_costs(x)
    batch = ScenarioBatch.from_scenarios(paper_scenarios(), race_rules.horizon_laps(track, regs))
    for p in range(2):
        tables = EquivalenceTables.from_vectors(x[p], **cost.breakpoints)
        strat = registry.make_strategy("aecms", track, regulations=regs, learn_car=False,
                                       **_table_options(tables))
        log = simulate(track, batch, strat, regulations=regs)
        expect = np.where(log.feasible, log.race_time_s
                          + LAP_DOWN_S * (cost.ref_laps - log.laps_run), np.inf)
        ok = log.feasible
        np.testing.assert_allclose(per_race[p][ok], expect[ok], rtol=0, atol=1e-9)
        assert (per_race[p][~ok] >= 1e5).all()


def test_reference_laps_are_the_dps_and_tables_span_the_planning_laps(track):
    s6 = SwarmCost(track, regulations=PRESETS["s6"])
    # docs/regulations.md: three SC laps (338.7 s) shorten the 45-min race by one lap
    assert s6.ref_laps.tolist() == [35, 34, 34, 34] * 3
    # the plan and the tables' laps come from the rules alone: one race for the reference laps
    s8 = SwarmCost(track, paper_scenarios()[:1], regulations=PRESETS["s8"])
    assert s8.plan.laps == race_rules.planning_laps(track, PRESETS["s8"]) != track.laps
    assert s8.breakpoints["lap_bp"][0] == 1 and s8.breakpoints["lap_bp"][-1] == s8.plan.laps
    assert SwarmCost(track).ref_laps is None
    np.testing.assert_array_equal(SwarmCost(track).breakpoints["lap_bp"], [1, 9, 18, 27, 35])


def test_calibrate_under_a_preset_records_it_and_the_strategist_checks_it(tmp_path):
    out = tmp_path / "a.yaml"
    rc = main(["calibrate", "--regulations", "s6", "--swarm", "20", "--iters", "2",
               "--out", str(out), "--no-progress"])
    assert rc == 0
    node = yaml.safe_load(out.read_text())["/**/aecms_strategist"]["ros__parameters"]
    assert node["calibrated_regulations"] == "s6"
    assert node["calibrated_regulations_fingerprint"] == PRESETS["s6"].fingerprint()
    assert "--regulations s6" in out.read_text().splitlines()[1]
    track = load_track("marrakesh")
    same = registry.make_strategy("aecms", track, regulations=PRESETS["s6"], params=str(out))
    assert same.warnings == []
    other = registry.make_strategy("aecms", track, regulations=PRESETS["s8"], params=str(out))
    assert any("calibrated under s6" in w and "--regulations s8" in w for w in other.warnings)
    # resuming the checkpoint under other rules is refused, naming the difference
    rc = main(["calibrate", "--regulations", "s7", "--swarm", "20", "--iters", "3",
               "--out", str(out), "--resume", "--no-progress"])
    assert rc == 2


def test_same_rules_under_another_name_are_the_same_rules():
    val = load_track("valencia_synthetic")
    assert val.regulations.name == "s6+custom"
    assert for_track("s6", val.regulations).fingerprint() == val.regulations.fingerprint()
    assert PRESETS["s6"].fingerprint() != PRESETS["s7"].fingerprint()


def test_weighted_cost_is_refused_under_other_rules(capsys):
    rc = main(["calibrate", "--regulations", "s6", "--weighted", "--swarm", "5", "--iters", "1",
               "--out", "/nonexistent-dir-not-written/a.yaml"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "--weighted" in err and "s6" in err


def test_shipped_tables_are_found_per_track_and_format(monkeypatch, tmp_path):
    val = load_track("valencia_synthetic").regulations
    assert (val.name, val.preset) == ("s6+custom", "s6")
    for name in ("aecms_marrakesh.yaml", "aecms_marrakesh_s6.yaml",
                 "aecms_valencia_synthetic.yaml"):
        (tmp_path / name).write_text("x")
    monkeypatch.setattr(resources, "config_path", lambda *p: tmp_path.joinpath(*p))
    assert resources.default_aecms_params("marrakesh", "s6").name == "aecms_marrakesh_s6.yaml"
    assert resources.default_aecms_params("marrakesh", "s7").name == "aecms_marrakesh.yaml"
    assert resources.default_aecms_params("marrakesh", "paper").name == "aecms_marrakesh.yaml"
    assert resources.default_aecms_params("valencia_synthetic", val.preset).name == \
        "aecms_valencia_synthetic.yaml"
    assert resources.default_aecms_params("synthetic_street", "paper").name == \
        "aecms_marrakesh.yaml"


def test_every_shipped_table_is_bound_to_its_track_and_format():
    """config/aecms_<track>[_<preset>].yaml: each file's recorded track and rules are the ones
    its name says, so the default lookup never hands a strategist tables of other rules."""
    files = sorted(resources.config_dir().glob("aecms_*.yaml"))
    assert files
    for f in files:
        node = yaml.safe_load(f.read_text())["/**/aecms_strategist"]["ros__parameters"]
        stem = f.stem.removeprefix("aecms_")
        preset = next((p for p in PRESETS if p != "paper" and stem.endswith("_" + p)), "paper")
        name = stem.removesuffix("_" + preset) if preset != "paper" else stem
        track = load_track(name)
        assert node["calibrated_track"] == name
        regs = for_track(preset, track.regulations)
        strat = registry.make_strategy("aecms", track, regulations=regs, params=str(f))
        assert strat.warnings == [], (f.name, strat.warnings)
        assert json.dumps(node["lap_breakpoints"])  # readable


def test_reasons_under_a_timed_race_are_the_inner_strategists_in_its_planning_frame():
    """A strategist node under s6 still says why: the planning-frame wrapper hands
    ``explain`` the observation its inner strategist decided on."""
    from fe_strategy_ros.core.plant import initial_state
    from fe_strategy_ros.core.race import Observation

    track = load_track("valencia_synthetic")
    strat = registry.make_strategy("aecms", track, learn_car=False)
    assert isinstance(strat, PlanningFrameStrategy)
    st = initial_state(track, np.array([26.0]))
    obs = Observation(lap=1, total_laps=np.array([29]), state=st, sc_now=np.array([False]))
    cmd = strat.decide(track, obs)
    why = strat.explain(track, obs, cmd)
    (_idx, inner, sub), = strat._groups(obs)
    assert sub.lap == strat.plan_track.laps - 29 + 1 != obs.lap
    np.testing.assert_equal(why, inner.explain(strat.plan_track, sub, cmd))
    assert np.isfinite(why["s_soc"]) and why["note"]
    two = Observation(lap=1, total_laps=np.array([29, 30]),
                      state=initial_state(track, np.array([26.0, 26.0])),
                      sc_now=np.array([False, False]))
    with pytest.raises(ValueError, match="different planning laps"):
        strat.explain(track, two)
