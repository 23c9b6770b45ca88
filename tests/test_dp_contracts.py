"""Exact contracts of the DP solver, written to kill the mutants that survived the DP mutation
run (docs/architecture.md, "Mutation score"): grid parsing, the per-lap state boxes, the
value-table lookup and the recursion's helpers, the backward pass (last lap by enumeration,
a neutralisation plan by brute force), the one-lap lookahead and its runner-up against
enumeration through the plant, and what ``solve`` reports."""

import itertools
import time
from dataclasses import replace

import numpy as np
import pytest
from test_dp import TINY_GRID, tiny_track

from fe_strategy_ros.core import attack
from fe_strategy_ros.core.laptime import LapTimeTable
from fe_strategy_ros.core.plant import Command, PlantState, initial_state, lap_dynamics, lap_step
from fe_strategy_ros.core.scenarios import Scenario
from fe_strategy_ros.core.track import AttackMode
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.solvers.dp.forward import (
    best_command,
    forward,
    infeasibility,
    rank_commands,
    refined_controls,
    solve,
)
from fe_strategy_ros.solvers.dp.grid import GRID_PRESETS, DPGrid, LapPlan, state_boxes
from fe_strategy_ros.solvers.dp.solver import LapProblem, _pad_front, _shift, backward


def exact_attack_track(**kw):
    """The tiny track with attack multipliers 2: attack successors still land on nodes (SOC
    step 0.4 kWh, T step 1/6 C), so the DP stays exact and must equal brute force."""
    return tiny_track(attack=AttackMode(soc_mult=2.0, temp_mult=2.0, time_mult=0.97,
                                        max_activations=1, max_laps=1, min_laps=1,
                                        first_lap=2), **kw)


def curved_track():
    """The tiny track with a convex lap time on 9 BE breakpoints and 6 kWh: its optimum lies
    between the DP's three BE points, so a finer forward control set changes the commands."""
    be = np.round(np.arange(1.2, 2.01, 0.1), 10)
    times = 80.0 + 6.0 * (2.0 - be) ** 2
    return tiny_track(battery_kwh=6.0, battery_temp_max_c=70.0,
                      lap_time=LapTimeTable(be, np.array([0.0, 3.0]),
                                            np.stack([times, times + 0.5], axis=1)))


# -- grid ---------------------------------------------------------------------------------------
def test_grid_parse_separators_bounds_and_garbage():
    assert DPGrid.parse("5x50x11x3") == DPGrid(5, 50, 11, 3)
    assert DPGrid.parse("2,2,2,2") == DPGrid(2, 2, 2, 2)  # the documented least count is 2
    for bad in ("a,b,c,d", "1,50,11,3"):
        with pytest.raises(ConfigError, match="four integers"):
            DPGrid.parse(bad)


def soc_box_is_tight(boxes, extra=0):
    """SOC 1 is inside the lap-0 box, with at most one node above it (plus ``extra``)."""
    top = boxes.soc_lo[0] + (boxes.n_soc - 1 - extra) * boxes.h_soc
    return top >= 1.0 - 1e-9 and top - boxes.h_soc < 1.0 + 1e-9


@pytest.mark.parametrize("scen, battery_kwh", [(Scenario(55.0), 6.4),
                                               (Scenario(55.0, ((2, 2),)), 6.4),
                                               (Scenario(55.0), 4.85)])
def test_soc_box_covers_the_reachable_band_and_no_more(scen, battery_kwh):
    """4.85 kWh: the band (0.05 kWh over the least energy) is narrower than one SOC step."""
    track = tiny_track(battery_kwh=battery_kwh)
    for grid in (TINY_GRID, DPGrid(3, 23, 7, 2)):
        boxes = state_boxes(track, scen, grid)
        assert boxes.h_soc == pytest.approx(1.0 / (grid.n_soc - 1))
        assert soc_box_is_tight(boxes)
        more = state_boxes(track, scen, grid, soc_above_nodes=3)
        assert more.n_soc == boxes.n_soc + 3 and np.array_equal(more.soc_lo, boxes.soc_lo)
        assert soc_box_is_tight(backward(track, scen, grid).boxes)  # backward: the same box
    # the floor is the energy of the laps to go at least BE (SC laps: their own energy)
    boxes = state_boxes(track, Scenario(55.0, ((2, 2),)), TINY_GRID)
    assert boxes.soc_lo * battery_kwh == pytest.approx([3.2, 2.0, 1.6, 1.2, 0.0])


def test_temperature_box_has_the_grid_count():
    boxes = state_boxes(tiny_track(), Scenario(55.0), DPGrid(3, 17, 2, 2))
    assert boxes.n_temp == 2 and boxes.h_temp == pytest.approx(1.0)  # slack 58 - 2 - 55


def test_wide_temperature_grid_for_policies():
    """``temp_floor_c``: spacing of n_temp points over [T0 - SC cooling, T_max], nodes down to
    the floor and one more SC period's cooling below it."""
    track = tiny_track()
    boxes = state_boxes(track, Scenario(55.0), TINY_GRID, temp_floor_c=56.0)
    assert boxes.h_temp == pytest.approx(0.5) and boxes.n_temp == 7  # 55..58 exactly
    for floor_c in (50.0, 54.3, 60.0):
        scen = Scenario(55.0, ((2, 2),))  # 2 SC laps of 0.5 C cooling
        boxes = state_boxes(track, scen, TINY_GRID, temp_floor_c=floor_c)
        assert boxes.h_temp == pytest.approx((58.0 - 54.0) / 6)
        bottom = min(54.0, floor_c) - 1.0
        coldest = boxes.temp_top.max() - (boxes.n_temp - 1) * boxes.h_temp
        assert bottom - boxes.h_temp < coldest <= bottom + 1e-9
        tables = backward(track, scen, TINY_GRID, temp_floor_c=floor_c)
        assert tables.boxes.n_temp == boxes.n_temp == tables.value[0].shape[2]


# -- helpers of the recursion -------------------------------------------------------------------
def test_shift_interpolates_and_clamps_past_the_end():
    row = np.array([0.0, 1.0, 4.0, 9.0, 16.0])
    a = np.stack([row, 2 * row])  # interpolate along axis 1
    for pos in (0.0, 1.25, 2.0, 2.5, 3.75):
        want = np.interp(pos + np.arange(3), np.arange(5), row)  # np.interp clamps at the end
        assert np.allclose(_shift(a, pos, 3, axis=1), [want, 2 * want])


def test_pad_front_with_a_value_or_the_edge():
    a = np.arange(24.0).reshape(2, 3, 4)
    for axis in (1, 2):
        edge = np.take(a, [0], axis=axis)
        out = _pad_front(a, 2, axis, value=None)
        assert np.array_equal(out, np.concatenate([edge, edge, a], axis=axis))
        out = _pad_front(a, 2, axis, value=-1.0)
        assert np.array_equal(out, np.concatenate([np.full_like(edge, -1.0)] * 2 + [a], axis))


def test_d_index_clips_out_of_range_pairs():
    tables = backward(tiny_track(), Scenario(55.0), TINY_GRID)
    ph, act = tables.phases, tables.activations
    assert tables.d_index(np.array([-1, ph + 3, 1]), np.array([-2, act + 5, 0])).tolist() == \
        [0, (ph - 1) * (act + 1) + act, act + 1]


# -- value-table lookup -------------------------------------------------------------------------
def bilinear_tables():
    """Tables of the tiny track whose lap-1 value is the bilinear f(d, i, j) of the node
    indices: bilinear interpolation must reproduce f exactly between the nodes."""
    tables = backward(tiny_track(), Scenario(55.0), TINY_GRID)
    shape = tables.value[1].shape
    d, i, j = np.meshgrid(*(np.arange(n) for n in shape), indexing="ij")
    tables.value[1] = 10.0 * d + 2.0 * i + 3.0 * j + 0.5 * i * j
    return tables, shape


def at(tables, d, ps, pt, k=1):
    """lookup at fractional node positions (SOC index ps, T index pt)."""
    b = tables.boxes
    return tables.lookup(k, d, b.soc_lo[k] + np.asarray(ps) * b.h_soc,
                         b.temp_top[k] - np.asarray(pt) * b.h_temp)


def test_lookup_is_exact_on_a_bilinear_table():
    tables, (nd, ns, nt) = bilinear_tables()
    rng = np.random.default_rng(3)
    d = rng.integers(0, nd, 200)
    ps = np.concatenate([rng.uniform(0, ns - 1, 194), [0, ns - 1, ns - 1.5, ns - 1, 0, 0.5]])
    pt = np.concatenate([rng.uniform(0, nt - 1, 194), [0, nt - 1, nt - 1.5, 0.3, nt - 1, 0.5]])
    f = 10.0 * d + 2.0 * ps + 3.0 * pt + 0.5 * ps * pt
    assert np.allclose(at(tables, d, ps, pt), f, rtol=0, atol=1e-9)
    # colder than the grid: the coldest node's value; outside the SOC box or hotter: inf
    assert at(tables, 0, 2.0, nt + 1.5) == pytest.approx(2.0 * 2 + 3.0 * (nt - 1) + (nt - 1))
    assert np.all(np.isinf(at(tables, 0, [ns - 0.5, ns + 0.5, -0.01, 1.0], [1, 1, 1, -0.01])))


def test_lookup_snaps_to_nodes_within_rounding():
    """A state a rounding error outside the box, or next to an infeasible node, is valued at
    the node it is on (the feasibility boundary lies on a node, docs/dp.md)."""
    tables, (_, ns, nt) = bilinear_tables()
    eps = 1e-11
    assert at(tables, 0, -eps, -eps) == pytest.approx(0.0, abs=1e-6)
    v = tables.value[1]
    v[:, :3, :] = np.inf  # SOC nodes 0..2 infeasible, node 3 feasible
    v[:, :, 5:] = np.inf  # T nodes 5.. infeasible
    assert at(tables, 0, 3 - eps, 4 + eps) == pytest.approx(2.0 * 3 + 3.0 * 4 + 6.0, abs=1e-6)
    assert at(tables, 0, 3.0, 4.0) == pytest.approx(24.0)  # on a node beside inf nodes
    assert np.all(np.isinf(at(tables, 0, [2.5, 3.5, 3.0], [4.0, 4.5, 4.2])))


# -- backward pass ------------------------------------------------------------------------------
@pytest.mark.parametrize("pad", [np.inf, None])
def test_a_racing_lap_by_enumeration(pad):
    """Lap 3 of 4 against a random next-lap value, every node by hand: the least weighted lap
    time plus V_{k+1} at the (on-node) successor over the allowed (AM, BE, TM). A successor
    off the front of the box (SOC under the floor, T over the limit) is infeasible, or, with
    ``pad_value=None``, takes the edge node's value."""
    track = exact_attack_track()
    boxes = state_boxes(track, Scenario(55.0), TINY_GRID)
    prob = LapProblem(track, TINY_GRID, boxes, pad_value=pad)
    k, w = 2, 0.8
    v_next = np.random.default_rng(1).uniform(0, 5, (prob.n_d, boxes.n_soc, boxes.n_temp))
    got = prob.racing_lap(k, v_next, w)
    want = np.full(got.shape, np.inf)
    for d, i, j in itertools.product(*(range(n) for n in got.shape)):
        ph, us = prob.phase_of[d], prob.used_of[d]
        ok = attack.allowed_am(track.attack, k + 1, np.array([ph]), np.array([us]),
                               np.array([False]))[0]
        for am, be, tm in itertools.product(np.flatnonzero(ok), prob.be, prob.tm):
            d_soc, d_t, t = lap_dynamics(track, be, tm, am == 2)
            si = (boxes.soc_lo[k] + i * boxes.h_soc + d_soc - boxes.soc_lo[k + 1]) / boxes.h_soc
            tj = (boxes.temp_top[k + 1] - boxes.temp_top[k] + j * boxes.h_temp - d_t) \
                / boxes.h_temp
            si, tj = round(si), round(tj)
            if min(si, tj) < 0 and pad is not None:
                continue
            nph, nus = attack.transition(track.attack, np.array([ph]), np.array([us]),
                                         np.array([am]), np.array([False]))
            dn = int(nph[0]) * prob.n_used + int(nus[0])
            val = w * t + v_next[dn, max(si, 0), min(max(tj, 0), boxes.n_temp - 1)]
            want[d, i, j] = min(want[d, i, j], val)
    assert np.allclose(got, want, rtol=0, atol=1e-9)
    assert np.isfinite(want).any() and (pad is None or np.isinf(want).any())


def plan_brute_force(track, t0, plan):
    """Best weighted cost over every (BE, TM, AM) sequence through the plant, neutralised laps
    drawing the plan's energy and time (the plant itself checks the end of race)."""
    per_lap = list(itertools.product([1.2, 1.6, 2.0], [0.0, 3.0], (0, 1, 2)))
    seqs = np.array(list(itertools.product(per_lap, repeat=track.laps)))
    n = seqs.shape[0]
    st = initial_state(track, np.full(n, t0))
    for k in range(track.laps):
        cmd = Command(seqs[:, k, 0], seqs[:, k, 1], seqs[:, k, 2].astype(np.int64))
        neutral = (np.full(n, plan.energy_kwh[k]), np.full(n, plan.time_s[k]))
        st = lap_step(track, st, cmd, np.full(n, plan.neutral[k]), plan.weights[k],
                      neutral).state
    ok = (st.soc >= -1e-9) & (st.battery_temp_c <= track.battery_temp_max_c + 1e-9)
    return float(st.weighted_cost_s[ok].min())


def replay(track, t0, plan, be, tm, am):
    """Drive the commands through the plant with the plan's neutralised laps."""
    st = initial_state(track, [t0])
    for k in range(track.laps):
        cmd = Command(be[k:k + 1], tm[k:k + 1], am[k:k + 1])
        st = lap_step(track, st, cmd, plan.neutral[k:k + 1], plan.weights[k],
                      (plan.energy_kwh[k:k + 1], plan.time_s[k:k + 1])).state
    return st


@pytest.mark.parametrize("t0, energy_kwh", [(55.0, 0.8), (55.5, 0.8), (55.0, 2.0)])
def test_a_neutralisation_plan_equals_brute_force(t0, energy_kwh):
    """A regulations' plan (issue 12) replaces the SC laps: a neutralised lap 3 drawing 0.8 or
    (a deduction at the restart included) 2.0 kWh in 120 s (the track's SC lap: 0.4 kWh,
    100 s), and weights of its own. With 2.0 kWh the last lap cannot afford BE max, so a
    forward pass that drove the track's SC lap instead would end under SOC 0."""
    track = exact_attack_track()
    plan = LapPlan(neutral=np.array([False, False, True, False]),
                   energy_kwh=np.array([0.0, 0.0, energy_kwh, 0.0]),
                   time_s=np.array([0.0, 0.0, 120.0, 0.0]),
                   weights=np.array([0.9, 0.6, 1.0, 1.0]))
    tables = backward(track, Scenario(t0), TINY_GRID, plan=plan)
    assert tables.boxes.soc_lo[2] * 6.4 == pytest.approx(energy_kwh + 1.2)  # to go
    best = plan_brute_force(track, t0, plan)
    assert float(tables.lookup(0, 0, 1.0, t0)) == pytest.approx(best, abs=1e-9)
    be, tm, am = forward(tables, refine=1)
    st = replay(track, t0, plan, be, tm, am)
    assert st.soc[0] >= -1e-9 and st.battery_temp_c[0] <= 58.0 + 1e-9
    assert st.weighted_cost_s[0] == pytest.approx(best, abs=1e-9)


def test_backward_records_its_inputs_and_reports_progress():
    track, scen = tiny_track(), Scenario(55.0, ((3, 1),))
    seen = []
    tables = backward(track, scen, TINY_GRID, soc_above_nodes=2, progress=seen.append)
    assert seen == [1, 2, 3, 4]  # laps done, once per lap
    assert tables.grid == TINY_GRID and tables.plan is None
    assert len(tables.value) == track.laps + 1
    boxes = state_boxes(track, scen, TINY_GRID, soc_above_nodes=2)
    assert tables.boxes.n_soc == boxes.n_soc
    assert all(v.shape[1:] == (boxes.n_soc, boxes.n_temp) for v in tables.value)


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
