"""Exact contracts of the DP solver, part 2 (part 1: ``test_dp_contracts.py``; both written to
kill the mutants that survived the DP mutation run, docs/architecture.md): the one-lap
lookahead and its runner-up against enumeration through the plant, the forward pass, what
``solve`` reports, and the helpers the SDP, the policies and the reports use."""

import time
from dataclasses import replace

import numpy as np
import pytest
from test_dp import TINY_GRID, tiny_track
from test_dp_contracts import curved_track, exact_attack_track

from fe_strategy_ros.core import attack
from fe_strategy_ros.core.plant import Command, PlantState, initial_state, lap_step
from fe_strategy_ros.core.scenarios import Scenario
from fe_strategy_ros.solvers.dp.forward import (
    best_command,
    forward,
    infeasibility,
    rank_commands,
    refined_controls,
    solve,
)
from fe_strategy_ros.solvers.dp.grid import GRID_PRESETS, DPGrid, state_boxes
from fe_strategy_ros.solvers.dp.solver import backward


# -- one-lap lookahead --------------------------------------------------------------------------
def states(k, soc, temp, phase, used):
    soc = np.asarray(soc, float)
    n = soc.size

    def full(x, dtype):
        return np.broadcast_to(np.asarray(x, dtype), (n,)).copy()

    return PlantState(k, soc, full(temp, float), np.full(n, 55.0), full(phase, np.int64),
                      full(used, np.int64), np.zeros(n, np.int64), np.zeros(n), np.zeros(n),
                      np.zeros(n))


def cost_to_flag(tables, k, st, i, be, tm, am):
    """Weighted time of lap k+1 driven by the plant from state i, plus V_{k+1} of the state it
    reaches; inf where that state leaves the safe set (floor + reserve, temperature limit)."""
    be, tm, am = np.broadcast_arrays(np.asarray(be, float), np.asarray(tm, float),
                                     np.asarray(am, np.int64))
    one = states(k, np.full(be.size, st.soc[i]), st.battery_temp_c[i], st.am_phase[i],
                 st.am_used[i])
    res = lap_step(tables.track, one, Command(be.ravel(), tm.ravel(), am.ravel()), False,
                   tables.weights[k])
    assert np.array_equal(res.applied.attack_mode, am.ravel())  # only allowed AMs asked
    s, b = res.state, tables.boxes
    v = tables.lookup(k + 1, tables.d_index(s.am_phase, s.am_used), s.soc, s.battery_temp_c)
    safe = (s.soc >= b.soc_floor[k + 1] + tables.soc_reserve[k + 1] - 1e-12) & \
        (s.battery_temp_c <= b.temp_allow[k + 1] + 1e-9)
    return np.where(safe, s.weighted_cost_s + v, np.inf).reshape(be.shape)


def check_ranking(tables, k, st, sc, refine):
    """rank_commands against enumeration: the least cost over the allowed commands (ties to
    the lower AM); the runner-up is the best other allowed AM, else the best command of the
    same AM at another BE_lap; with nothing safe, the safe end of the ranges."""
    rank = rank_commands(tables, k, st, sc, refine)
    be, tm = refined_controls(tables, refine)
    ok = attack.allowed_am(tables.track.attack, k + 1, st.am_phase, st.am_used, sc)
    cmd, run = rank.command, rank.runner_up
    for i in range(st.batch):
        costs = {am: cost_to_flag(tables, k, st, i, be[:, None], tm[None, :], am)
                 for am in np.flatnonzero(ok[i])}
        best = {am: c.min() for am, c in costs.items()}
        low = min(best.values())
        if not np.isfinite(low):
            assert (cmd.be_lap_kwh[i], cmd.thermal_mode[i], cmd.attack_mode[i]) == \
                (be[0], tm[-1], 0)
            assert np.isinf(rank.value_s[i]) and not rank.runner_up_ok[i]
            continue
        am_c = int(cmd.attack_mode[i])
        assert am_c == min(am for am, v in best.items() if v <= low + 1e-12)
        assert rank.value_s[i] == pytest.approx(low, abs=1e-9)
        own = cost_to_flag(tables, k, st, i, cmd.be_lap_kwh[i], cmd.thermal_mode[i], am_c)
        assert own == pytest.approx(low, abs=1e-9)
        others = [v for am, v in best.items() if am != am_c and np.isfinite(v)]
        if others:
            assert run.attack_mode[i] != am_c and ok[i, run.attack_mode[i]]
            want = min(others)
        else:
            assert run.attack_mode[i] == am_c
            want = costs[am_c][be != cmd.be_lap_kwh[i]].min()
            assert run.be_lap_kwh[i] != cmd.be_lap_kwh[i] or not np.isfinite(want)
        assert rank.runner_up_ok[i] == np.isfinite(want)
        assert rank.runner_up_value_s[i] == pytest.approx(want, abs=1e-9)
        if np.isfinite(want):
            got = cost_to_flag(tables, k, st, i, run.be_lap_kwh[i], run.thermal_mode[i],
                               run.attack_mode[i])
            assert got == pytest.approx(want, abs=1e-9)
    return rank


def lap2_states(tables):
    """Lap 2 (activation allowed): with no activation left on the floor, and mid box; with one
    left, mid box and under the floor; activated (must attack), high in the box. The first
    row has nothing finite but its chosen command (a batch-wide argmin would leave it)."""
    b, k = tables.boxes, 1
    mid_s, mid_t = b.soc_lo[k] + 2.5 * b.h_soc, b.temp_top[k] - 1.5 * b.h_temp
    return states(k, [b.soc_lo[k], mid_s, mid_s, b.soc_lo[k] - 0.5 * b.h_soc,
                      b.soc_lo[k] + 4.5 * b.h_soc],
                  [b.temp_top[k] - 4 * b.h_temp, mid_t, mid_t, mid_t, mid_t],
                  [0, 0, 0, 0, 1], [1, 1, 0, 0, 1])


@pytest.mark.parametrize("refine", [1, 2])
def test_rank_commands_against_enumeration(refine):
    tables = backward(exact_attack_track(), Scenario(55.0, ((3, 1),)), TINY_GRID)
    check_ranking(tables, 1, lap2_states(tables), np.zeros(5, bool), refine)


def test_rank_commands_keeps_the_safe_set_and_the_reserve():
    """A floor, a reserve and a temperature limit inside the box (as a policy's tables have):
    commands the value table would accept but the safe set does not are never chosen."""
    tables = backward(exact_attack_track(), Scenario(55.0, ((3, 1),)), TINY_GRID)
    b = tables.boxes
    tables = replace(tables, boxes=replace(b, soc_floor=b.soc_lo + 0.4 * b.h_soc,
                                           temp_allow=b.temp_top - 0.75 * b.h_temp),
                     soc_reserve=np.array([0.0, 0.0, 1.5, 0.5, 0.0]) * b.h_soc)
    rank = check_ranking(tables, 1, lap2_states(tables), np.zeros(5, bool), 2)
    assert np.isfinite(rank.value_s[1:3]).all()


def test_rank_commands_on_the_first_lap_the_last_lap_and_an_sc_lap():
    tables = backward(exact_attack_track(), Scenario(55.0, ((3, 1),)), TINY_GRID)
    b = tables.boxes
    for k in (0, 3):  # lap 1: no activation yet; last lap: AM 0 and 1 tie (V_N = 0) -> AM 0
        st = states(k, [1.0 if k == 0 else b.soc_lo[k] + 4 * b.h_soc], [55.0 + 0.5 * k], 0, 0)
        rank = check_ranking(tables, k, st, np.zeros(1, bool), 1)
        assert rank.command.attack_mode.tolist() == [0]
    # lap 3 is an SC lap: an activated car (high in the box, cold), which off an SC lap must
    # attack, and a free one; on it the command is AM 0
    st = states(2, [b.soc_lo[2] + 6 * b.h_soc] * 2, 55.0, [1, 0], [1, 0])
    assert rank_commands(tables, 2, st, np.zeros(2, bool)).command.attack_mode[0] == 2
    rank = rank_commands(tables, 2, st, np.ones(2, bool))
    assert rank.command.attack_mode.tolist() == [0, 0]
    assert best_command(tables, 2, st, np.ones(2, bool)).attack_mode.tolist() == [0, 0]
    be, _ = refined_controls(tables, 1)
    assert np.isin(rank.command.be_lap_kwh, be).all()  # default: the grid's own controls


def test_refined_controls_insert_points_in_every_interval():
    tables = backward(tiny_track(), Scenario(55.0), TINY_GRID)
    be, tm = refined_controls(tables, 3)
    assert np.allclose(be, np.linspace(1.2, 2.0, 7)) and np.allclose(tm, [0.0, 1.0, 2.0, 3.0])


# -- forward pass and solve ---------------------------------------------------------------------
def on(values, grid):
    return bool(np.all(np.min(np.abs(np.asarray(values)[:, None] - grid[None]), axis=1) < 1e-9))


def test_forward_and_solve_search_the_refined_control_set():
    """On the curved track the optimum lies between the DP's BE points: the forward pass picks
    from ``refine`` times finer controls (``forward``: 1, the grid's own; ``solve``: 4)."""
    track, scen = curved_track(), Scenario(55.0, ((3, 1),))
    tables = backward(track, scen, TINY_GRID)
    grid_be = refined_controls(tables, 1)[0]
    assert on(forward(tables)[0], grid_be)
    start, sc = initial_state(track, [55.0]), np.zeros(1, bool)
    assert not on(rank_commands(tables, 0, start, sc, 2).command.be_lap_kwh, grid_be)
    assert on(rank_commands(tables, 0, start, sc).command.be_lap_kwh, grid_be)
    assert on(best_command(tables, 0, start, sc).be_lap_kwh, grid_be)
    for refine in (2, 4):
        fine = refined_controls(tables, refine)[0]
        be = solve(track, scen, TINY_GRID, refine=refine).be_lap_kwh
        assert on(be, fine) and not on(be, grid_be)
    assert on(solve(track, scen, TINY_GRID).be_lap_kwh, refined_controls(tables, 4)[0])
    r = solve(track, scen)  # the paper's grid by default, tables not kept
    assert r.grid == GRID_PRESETS["paper"] and r.tables is None and r.feasible


def test_solve_reports_the_race_it_drove():
    track, scen = curved_track(), Scenario(55.0, ((3, 1),))
    seen = []
    t = time.perf_counter()
    r = solve(track, scen, TINY_GRID, keep_tables=True, refine=2, progress=seen.append)
    wall = time.perf_counter() - t
    assert seen == [1, 2, 3, 4] and r.grid == TINY_GRID and r.tables.grid == TINY_GRID
    assert r.feasible is True and r.reason == r.log.reasons[0] and r.log.strategy == "dp"
    assert 0.0 < r.compute_time_s <= wall
    assert r.race_time_s == pytest.approx(r.log.race_time_s[0])
    assert r.value_s == pytest.approx(r.weighted_cost_s, rel=2e-3)
    assert np.array_equal(r.attack_mode, r.log.attack_mode[0])
    racing = ~r.log.safety_car[0]
    assert np.array_equal(r.thermal_mode[racing], r.log.thermal_mode[0][racing])
    assert np.array_equal(r.be_lap_kwh[racing], r.log.be_lap_kwh[0][racing])


def test_infeasibility_names_each_end_constraint_at_its_boundary():
    """Each end constraint is named when it fails by a little and not when it holds exactly
    (least energy = battery; T0 = the hottest start from which TM max every lap finishes)."""
    scen_sc = ((2, 1),)
    boxes = state_boxes(tiny_track(), Scenario(55.0, scen_sc), TINY_GRID)
    need, top = boxes.energy_min_kwh[0], boxes.temp_top[0]
    assert (need, top) == pytest.approx((4.0, 57.0))  # 3 x 1.2 + 0.4 kWh; 58 - 1.5 + 0.5 C
    track, scen = tiny_track(battery_kwh=need - 0.1), Scenario(top, scen_sc)
    t = time.perf_counter()
    r = solve(track, scen, TINY_GRID, keep_tables=True)
    wall = time.perf_counter() - t
    assert r.feasible is False and r.grid == TINY_GRID and r.tables is not None
    assert 0.0 < r.compute_time_s <= wall
    assert "SOC(N) > 0 is impossible" in r.reason and "T(N)" not in r.reason
    assert r.reason == infeasibility(track, scen, r.tables)
    assert "needs at least 4.00 kWh" in r.reason  # the least energy of the whole race
    assert solve(track, scen, TINY_GRID).tables is None  # not kept unless asked
    track, scen = tiny_track(battery_kwh=need), Scenario(top + 0.1, scen_sc)
    why = infeasibility(track, scen, backward(track, scen, TINY_GRID))
    assert "T(N) <= 58 C is impossible" in why and "SOC" not in why
    assert "ends at 58.10 C" in why  # T0 + the least heating: 3 x 0.5 - 0.5 C
    track = tiny_track(battery_kwh=need - 0.1)  # both fail: both named, in that order
    why = infeasibility(track, scen, backward(track, scen, TINY_GRID))
    assert why.index("SOC(N) > 0 is impossible") < why.index("; T(N) <= 58 C is impossible")


# -- helpers the SDP, the policies and the reports use ------------------------------------------
def test_grid_label_and_dict_round_trip():
    assert DPGrid.parse("paper").label() == "paper (BE 21, SOC 210, T 31, TM 7)"
    assert DPGrid(3, 17, 7, 2).label() == "custom (BE 3, SOC 17, T 7, TM 2)"
    for grid in (*GRID_PRESETS.values(), TINY_GRID):
        assert DPGrid(**grid.as_dict()) == grid


def test_extended_boxes_keep_the_nodes_and_the_feasibility_boundary():
    boxes = state_boxes(tiny_track(), Scenario(55.0, ((2, 2),)), TINY_GRID)
    ext = boxes.extended(2, 3)
    assert (ext.n_soc, ext.n_temp) == (boxes.n_soc + 2, boxes.n_temp + 3)
    for k in range(5):
        soc = boxes.soc_lo[k] + boxes.h_soc * np.arange(boxes.n_soc)
        temp = boxes.temp_top[k] - boxes.h_temp * np.arange(boxes.n_temp)
        assert np.allclose(boxes.soc_nodes(k), soc) and np.allclose(boxes.temp_nodes(k), temp)
        assert np.allclose(ext.soc_nodes(k)[2:], soc) and np.allclose(ext.temp_nodes(k)[3:], temp)
        assert ext.soc_nodes(k)[0] == pytest.approx(soc[0] - 2 * boxes.h_soc)
    assert np.array_equal(ext.soc_floor, boxes.soc_lo)
    assert np.array_equal(ext.temp_allow, boxes.temp_top)
    assert np.array_equal(ext.energy_min_kwh, boxes.energy_min_kwh)


def test_summary_reports_the_result():
    track = curved_track()
    r = solve(track, Scenario(55.0, ((3, 1),)), TINY_GRID, refine=2)
    out = r.summary()
    assert out["feasible"] is True and out["grid"] == TINY_GRID.as_dict()
    assert (out["race_time_s"], out["weighted_cost_s"], out["dp_value_s"]) == \
        (r.race_time_s, r.weighted_cost_s, r.value_s)
    assert out["resim_gap_pct"] == pytest.approx(
        abs(r.value_s - r.weighted_cost_s) / r.weighted_cost_s * 100)
    assert out["compute_time_s"] == r.compute_time_s and out["infeasible_reason"] == r.reason
    bad = solve(track.with_changes(battery_kwh=4.0), Scenario(55.0), TINY_GRID).summary()
    assert bad["feasible"] is False and "SOC(N) > 0" in bad["infeasible_reason"]
    assert "race_time_s" not in bad
    r.extra["laps_run"] = 4
    assert r.summary()["laps_run"] == 4
