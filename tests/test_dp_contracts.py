"""Exact contracts of the DP solver, part 1 (part 2: ``test_dp_lookahead_contracts.py``), written
to kill the mutants that survived the DP mutation run (docs/architecture.md, "Mutation score"):
grid parsing, the per-lap state boxes, the value-table lookup and the recursion's helpers, and
the backward pass (last lap by enumeration, a neutralisation plan by brute force)."""

import itertools

import numpy as np
import pytest
from test_dp import TINY_GRID, tiny_track

from fe_strategy_ros.core import attack
from fe_strategy_ros.core.laptime import LapTimeTable
from fe_strategy_ros.core.plant import Command, initial_state, lap_dynamics, lap_step
from fe_strategy_ros.core.scenarios import Scenario
from fe_strategy_ros.core.track import AttackMode
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.solvers.dp.forward import (
    forward,
)
from fe_strategy_ros.solvers.dp.grid import DPGrid, LapPlan, state_boxes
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
    """A regulations' plan replaces the SC laps: a neutralised lap 3 drawing 0.8 or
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
