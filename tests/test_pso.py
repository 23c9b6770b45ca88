"""PSO calibration (section 4.2) and the A-ECMS parameter files (no ROS)."""

import math

import numpy as np
import pytest
import yaml

from fe_strategy_ros.core.scenarios import paper_scenarios
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.io.files import save_params
from fe_strategy_ros.solvers.pso import PsoConfig, PsoState, init_state, run_pso, step
from fe_strategy_ros.strategies.aecms.params import load_params, tables_from_parameters
from fe_strategy_ros.strategies.aecms.tables import EquivalenceTables
from fe_strategy_ros.studies.aecms_cost import INFEASIBLE_COST_S, SwarmCost, default_bounds


@pytest.fixture(scope="module")
def track():
    return load_track("marrakesh")


@pytest.fixture(scope="module")
def cost(track):
    return SwarmCost(track, scenarios=paper_scenarios()[::3], chunk=4)


def test_same_seed_same_calibration(track, cost):
    lo, hi = default_bounds(track)
    cfg = PsoConfig(swarm=6, iters=3)
    a = run_pso(np.random.default_rng(7), cfg, lo, hi, cost)
    b = run_pso(np.random.default_rng(7), cfg, lo, hi, cost)
    c = run_pso(np.random.default_rng(8), cfg, lo, hi, cost)
    np.testing.assert_array_equal(a.gbest_x, b.gbest_x)
    assert a.gbest_cost == b.gbest_cost
    assert [h["best_cost_s"] for h in a.history] == [h["best_cost_s"] for h in b.history]
    assert not np.array_equal(a.gbest_x, c.gbest_x)
    assert len(a.history) == 3
    # positions stay in the bounds
    assert np.all(a.x >= lo) and np.all(a.x <= hi)


def test_global_best_is_the_best_position_ever_evaluated(track, cost):
    """After every iteration g_best is the cheapest of all positions evaluated so far, and its
    cost is what the cost function says for it (not merely a non-increasing number)."""
    lo, hi = np.zeros(8), np.ones(8)
    seen: list[tuple[float, np.ndarray]] = []

    def rugged(x):  # many local minima: later iterations are often worse than earlier ones
        return np.sin(40.0 * x).sum(axis=1) + 0.1 * x.sum(axis=1)

    def recording(x):
        c = rugged(x)
        seen.extend(zip(c.tolist(), x.copy(), strict=True))
        return c

    rng = np.random.default_rng(5)
    cfg = PsoConfig(swarm=10, iters=8)
    st = init_state(rng, cfg, lo, hi, recording)
    for _ in range(7):
        st = step(rng, st, cfg, lo, hi, recording)
        best_cost, best_x = min(seen, key=lambda cx: cx[0])
        assert st.gbest_cost == best_cost
        np.testing.assert_array_equal(st.gbest_x, best_x)
        assert rugged(st.gbest_x[None])[0] == st.gbest_cost


def test_checkpoint_resume_matches_uninterrupted(track, cost, tmp_path):
    lo, hi = default_bounds(track)
    cfg = PsoConfig(swarm=5, iters=3)
    full = run_pso(np.random.default_rng(3), cfg, lo, hi, cost)
    rng = np.random.default_rng(3)
    st = init_state(rng, cfg, lo, hi, cost)
    st = step(rng, st, cfg, lo, hi, cost)
    st.save(tmp_path / "ck.npz", cfg, lo, hi, {"seed": 3})
    st2, cfg2, lo2, hi2, meta = PsoState.load(tmp_path / "ck.npz")
    assert st2.iteration == 2 and cfg2 == cfg and meta["seed"] == 3
    resumed = run_pso(np.random.default_rng(999), cfg2, lo2, hi2, cost, state=st2)
    np.testing.assert_array_equal(resumed.gbest_x, full.gbest_x)
    np.testing.assert_array_equal(resumed.x, full.x)


def test_velocity_clamp_and_bounds(track, cost):
    lo, hi = default_bounds(track)
    cfg = PsoConfig(swarm=4, iters=2, vmax_frac=0.1)
    rng = np.random.default_rng(0)
    st = init_state(rng, cfg, lo, hi, lambda x: np.arange(x.shape[0], dtype=float))
    st2 = step(rng, st, cfg, lo, hi, lambda x: np.arange(x.shape[0], dtype=float))
    assert np.all(np.abs(st2.v) <= 0.1 * (hi - lo) + 1e-15)
    assert np.all((st2.x >= lo) & (st2.x <= hi))
    assert np.all(lo[:125] > 0.9) and np.all(hi < 1.0)  # s_SOC bounds from the track


def test_infeasible_scenarios_get_large_cost(track):
    c = SwarmCost(track, scenarios=paper_scenarios()[:2], safety_layer=False, graded=False)
    flat_out = EquivalenceTables.constant(0.0, 0.0).to_vectors()
    assert c.race_costs(flat_out[None])[0].tolist() == [INFEASIBLE_COST_S] * 2
    # graded (default): still above 1e5, and larger for a larger violation
    g = SwarmCost(track, scenarios=paper_scenarios()[:2], safety_layer=False)
    mild = EquivalenceTables.constant(0.99, 0.3).to_vectors()
    costs = g.race_costs(np.stack([flat_out, mild]))
    assert np.all(costs > INFEASIBLE_COST_S)
    assert np.all(costs[0] > costs[1])
    np.testing.assert_allclose(costs, [[135830.7692307692, 135868.2692307692],
                                       [121417.69230769225, 123084.80769230763]], rtol=1e-12)
    ok = EquivalenceTables.constant(0.996, 0.3).to_vectors()
    r = c.race_costs(ok[None])[0]
    np.testing.assert_allclose(r, [2868.7905, 2963.93775], rtol=1e-12)  # both races finished


def test_parameter_file_roundtrip(tmp_path):
    rng = np.random.default_rng(1)
    tabs = EquivalenceTables(rng.random((5, 5, 5)) * 0.999, rng.random((5, 5, 5)) * 0.5)
    tabs = EquivalenceTables(tabs.s_soc.copy(), tabs.s_t.copy())
    tabs.s_soc[0, 0, 0] = 0.0  # written as 0.0, not 0
    p = tmp_path / "a.yaml"
    save_params(p, tabs, safety_layer=True, track=load_track("marrakesh"),
                header="seed: 1\ncost: 2900 s")
    back, opts = load_params(p)
    np.testing.assert_array_equal(back.s_soc, tabs.s_soc)
    np.testing.assert_array_equal(back.s_t, tabs.s_t)
    np.testing.assert_array_equal(back.lap_bp, tabs.lap_bp)
    assert opts["safety_layer"] is True and opts["calibrated_track"] == "marrakesh"
    text = p.read_text()
    assert text.startswith("# seed: 1")
    data = yaml.safe_load(text)["/**/aecms_strategist"]["ros__parameters"]
    for key in ("s_soc", "s_t", "soc_breakpoints", "temp_breakpoints_c", "lap_breakpoints"):
        assert all(isinstance(v, float) for v in data[key]), key
    assert len(data["s_soc"]) == 125 and data["safety_layer"] is True
    assert "[0.0, " in text and "[1.0, 9.0, 18.0, 27.0, 35.0]" in text


def _good():
    t = EquivalenceTables.constant(0.99, 0.2)
    return {"s_soc": t.s_soc.ravel().tolist(), "s_t": t.s_t.ravel().tolist(),
            "soc_breakpoints": [0.0, 0.25, 0.5, 0.75, 1.0],
            "temp_breakpoints_c": [20.0, 29.5, 39.0, 48.5, 58.0],
            "lap_breakpoints": [1.0, 9.0, 18.0, 27.0, 35.0]}


@pytest.mark.parametrize("field,value,words", [
    ("s_soc", [0.5] * 124, ["s_soc", "124", "125"]),
    ("s_t", [0.5] * 124 + [math.nan], ["s_t", "not finite"]),
    ("s_soc", [0.5] * 124 + [1.5], ["s_soc", "out of range", "[0, 1"]),
    ("s_t", [0.5] * 124 + [1.0], ["s_t[124]", "out of range", "[0, 1)"]),
    ("lap_breakpoints", [1.0, 9.0, 27.0, 18.0, 35.0], ["lap_breakpoints", "increasing"]),
    ("temp_breakpoints_c", [20.0, 29.5, 29.5, 48.5, 58.0], ["temp_breakpoints_c",
                                                            "increasing"]),
    ("soc_breakpoints", "abc", ["soc_breakpoints"]),
    ("s_soc", None, ["s_soc", "missing"]),
])
def test_bad_parameters_name_the_field(field, value, words):
    m = _good()
    if value is None:
        del m[field]
    else:
        m[field] = value
    with pytest.raises(ConfigError) as exc:
        tables_from_parameters(m)
    for w in words:
        assert w in str(exc.value), (w, str(exc.value))


def test_good_parameters_accepted_and_file_errors(tmp_path):
    t = tables_from_parameters(_good())
    assert t.s_soc.shape == (5, 5, 5) and t.s_soc[2, 2, 2] == 0.99
    p = tmp_path / "bad.yaml"
    p.write_text("aecms_strategist:\n  ros__parameters:\n    s_soc: [0.1]\n")
    with pytest.raises(ConfigError, match="soc_breakpoints"):
        load_params(p)
    p.write_text("other_node: {}\n")
    with pytest.raises(ConfigError, match="aecms_strategist.ros__parameters"):
        load_params(p)


def test_calibrate_cli_writes_outputs_and_resumes(tmp_path):
    from fe_strategy_ros.cli.main import main

    out = tmp_path / "cal.yaml"
    args = ["calibrate", "--swarm", "3", "--iters", "2", "--seed", "5", "--chunk", "2",
            "--out", str(out), "--no-progress"]
    assert main(args) == 0
    tables, opts = load_params(out)
    assert opts["safety_layer"] is True and tables.s_soc.shape == (5, 5, 5)
    text = out.read_text()
    assert "# seed: 5" in text and "cost J_PSO" in text and "swarm: 3, iters: 2" in text
    assert (tmp_path / "cal.history.json").exists() and (tmp_path / "cal.png").exists()
    assert (tmp_path / "cal.ckpt.npz").exists()
    # extend the finished run by one iteration from its checkpoint
    assert main(args[:4] + ["3"] + args[5:] + ["--resume"]) == 0
    st, *_ = PsoState.load(tmp_path / "cal.ckpt.npz")
    assert st.iteration == 3


def test_table3_rows(tmp_path):
    from fe_strategy_ros.studies.paper import PAPER_TABLE3, table3, table3_markdown

    track = load_track("marrakesh")
    res = table3(track, EquivalenceTables.constant(0.995, 0.2), grid="coarse", progress=False)
    assert len(res["rows"]) == 12 and len(PAPER_TABLE3) == 12
    r = res["rows"][1]
    assert r["t0_c"] == 22.0 and r["sc_start_lap"] == 7 and r["sc_laps"] == 3
    assert res["rows"][0]["sc_start_lap"] is None
    for r in res["rows"]:
        if r["gap_pct"] is not None:
            assert r["gap_pct"] == pytest.approx(
                (r["aecms_race_time_s"] - r["dp_race_time_s"]) / r["dp_race_time_s"] * 100)
    assert "2856.7" in table3_markdown(res)


def test_generalise_summary():
    from fe_strategy_ros.studies.paper import generalise, generalise_markdown

    track = load_track("marrakesh")
    res = generalise(track, EquivalenceTables.constant(0.995, 0.2), n=3, seed=2, grid="coarse",
                     progress=False, sc_reserve_laps=(3,))
    s = res["summary"]
    assert s["settings"] == ["on", "off", "on_reserve3"] and len(res["rows"]) == 3
    assert s["dp_feasible"] == 3
    for key in s["settings"]:  # these tables never need the layer: the same races each way
        v = s[f"safety_{key}"]
        assert (v["n_compared"], v["constraint_violations"]) == (3, 0)
        assert (v["mean_gap_pct"], v["median_gap_pct"], v["worst_gap_pct"]) == pytest.approx(
            (0.7764035273386942, 0.8069622025937097, 0.8879491972843104), rel=1e-9)
    assert "on_reserve3" in generalise_markdown(res)
