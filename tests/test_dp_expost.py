"""The ex-post bound: the clairvoyant DP of the car as it really ran (mu_SC = 1)."""

from dataclasses import replace

import numpy as np
import pytest

from fe_strategy_ros.core import car as car_model
from fe_strategy_ros.core.race import OpenLoopStrategy, simulate
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.solvers.dp import solve, solver
from fe_strategy_ros.solvers.dp.batch import solve_many
from fe_strategy_ros.solvers.dp.expost import (
    expost_bound,
    expost_task,
    plan_tasks,
    race_time_track,
)
from fe_strategy_ros.solvers.dp.grid import state_boxes
from fe_strategy_ros.strategies.registry import make_strategy

SCENARIOS = [Scenario(22.0, ()), Scenario(30.0, ((23, 3),)), Scenario(24.0, ((2, 2), (20, 4)))]


@pytest.fixture(scope="module")
def track():
    return load_track("marrakesh")


def uniform_car(b: int, laps: int, energy=1.0, heat=1.0, add_s=0.0, sc_energy=None):
    """A car that differs from the model by the same factor on every lap."""
    ex = car_model.exact(b, laps)
    full = np.full((b, laps), 1.0)
    return replace(ex, energy_mult=full * energy,
                   sc_energy_mult=full * (energy if sc_energy is None else sc_energy),
                   heat_mult=full * heat, lap_time_add_s=np.full((b, laps), float(add_s)),
                   profile="uniform")


def test_exact_car_is_the_clairvoyant_dp_bit_for_bit(track):
    """With the exact car the bound is the Monte Carlo references' DP (solve_many, mu_SC = 1;
    one scenario per SC-lap count, so each gets the single-race grid) exactly, and the same
    optimum as solve (whose forward pass differs only by rounding)."""
    car = car_model.draw(car_model.CarProfile(), range(len(SCENARIOS)), track.laps, seed=3)
    b = expost_bound(track, SCENARIOS, car)
    ok, rt = solve_many(race_time_track(track), SCENARIOS)
    assert b["feasible"].tolist() == ok.tolist() == [True] * 3
    assert b["race_time_s"].tolist() == rt.tolist()
    assert b["why"].tolist() == [""] * 3
    ref = [solve(race_time_track(track), s) for s in SCENARIOS]
    assert b["value_s"].tolist() == [r.value_s for r in ref]
    np.testing.assert_allclose(b["race_time_s"], [r.race_time_s for r in ref], rtol=0,
                               atol=1e-6)


def test_a_car_the_same_in_every_race_is_bounded_per_sc_mask(track):
    """A car with fixed biases and no per-lap spread (CarProfile.same_every_race) gets the
    Monte Carlo references' batching: one scenario alone in its family gets exactly its
    ex-post bound; a shared family (two T0s of one mask, and a T0 so hot for this car that it
    cannot finish: it must not coarsen the others' grid) stays within 0.01 % of it."""
    car = uniform_car(1, track.laps, energy=1.02, heat=1.05)
    scen = [Scenario(24.0, ((2, 2), (20, 4))),  # alone in its family
            Scenario(29.2), Scenario(25.0), Scenario(29.99),  # no SC: 29.99 C is too hot
            Scenario(26.0, ((30, 3),)), Scenario(22.0, ((30, 3),))]
    ok, rt = solve_many(race_time_track(track), scen, car=car)
    b = expost_bound(track, scen, car.take([0] * len(scen)))
    assert ok.tolist() == b["feasible"].tolist() == [True, True, True, False, True, True]
    assert rt[0] == b["race_time_s"][0]
    np.testing.assert_allclose(rt[ok], b["race_time_s"][ok], rtol=1e-4, atol=0)
    assert not np.array_equal(rt[ok], solve_many(race_time_track(track), scen)[1][ok])


def test_energy_bias_is_a_smaller_battery(track):
    """A car needing x energy on every lap (the SC lap's driving part too) races the model
    on a battery of battery_kwh / x whose SC deduction is / x: same SOC steps, same DP."""
    energy = 1.03
    car = uniform_car(len(SCENARIOS), track.laps, energy=energy)
    b = expost_bound(track, SCENARIOS, car)
    scm = track.safety_car
    model = race_time_track(track.with_changes(
        battery_kwh=track.battery_kwh / energy,
        safety_car=replace(scm, deduction_kwh_per_min=scm.deduction_kwh_per_min / energy)))
    ref = [solve(model, s) for s in SCENARIOS]
    assert b["feasible"].tolist() == [r.feasible for r in ref] == [True] * 3
    np.testing.assert_allclose(b["race_time_s"], [r.race_time_s for r in ref], atol=1e-6)


def test_heating_bias_is_a_hotter_eq2_and_lap_time_offset_adds_per_racing_lap(track):
    """x heating on every racing lap = the model with temp_rise x; + c s per racing lap leaves
    the controls and adds c per racing lap to the race time."""
    car = uniform_car(len(SCENARIOS), track.laps, heat=1.08, add_s=0.4)
    b = expost_bound(track, SCENARIOS, car)
    hot = race_time_track(track.with_changes(
        temp_rise_c_per_lap=track.temp_rise_c_per_lap * 1.08))
    racing = np.array([track.laps - s.sc_mask(track.laps).sum() for s in SCENARIOS])
    ref = np.array([solve(hot, s).race_time_s for s in SCENARIOS])
    np.testing.assert_allclose(b["race_time_s"], ref + 0.4 * racing, atol=1e-6)


def test_no_closed_loop_strategist_beats_the_bound(track):
    """Strategists that learn the car from what it reports finish no race the bound calls
    unfinishable and are never faster than it on the car as it ran."""
    scen = SCENARIOS
    car = car_model.draw(car_model.load_profile("typical"), range(len(scen)), track.laps,
                         seed=11)
    b = expost_bound(track, scen, car)
    assert b["feasible"].all()
    batch = ScenarioBatch.from_scenarios(scen, track.laps)
    for name in ("sdp", "aecms"):
        log = simulate(track, batch, make_strategy(name, track, learn_car=False), car=car)
        fin = log.feasible
        assert np.all(log.race_time_s[fin] >= b["race_time_s"][fin] * (1 - 1e-4)), name


def test_a_car_needing_20_pct_more_energy_is_unfinishable_by_energy(track):
    scen = [Scenario(26.0, ((7, 3),)), Scenario(26.0, ())]
    assert all(solve(race_time_track(track), s).feasible for s in scen)
    b = expost_bound(track, scen, uniform_car(2, track.laps, energy=1.2))
    # 32 laps x 1.2 x 1.2 kWh + 3 SC laps (0.23 x 1.2 + 1.88 kWh) > 52 kWh; without an SC
    # 35 x 1.44 = 50.4 kWh still fits
    assert b["feasible"].tolist() == [False, True]
    assert b["why"].tolist() == ["energy", ""]
    assert b["energy"].tolist() == [True, False] and not b["temperature"].any()
    assert np.isnan(b["race_time_s"][0])


def test_a_car_heating_too_much_is_unfinishable_by_temperature(track):
    b = expost_bound(track, [Scenario(30.0, ())], uniform_car(1, track.laps, heat=1.6))
    assert b["why"].tolist() == ["temperature"] and b["temperature"].tolist() == [True]


def test_tasks_split_the_races_and_give_the_same_numbers(track):
    """The backend's unit (picklable arguments) gives per race what the whole call gives."""
    import pickle

    car = car_model.draw(car_model.load_profile("typical"), range(3), track.laps, seed=5)
    scen = [Scenario(26.0, ())] * 3
    tasks = plan_tasks(track, scen, car, per_task=2)
    assert [t[6] for t in tasks] == [(0, 1), (2,)]
    out = [expost_task(pickle.loads(pickle.dumps(t))) for t in tasks]
    whole = expost_bound(track, scen, car)
    got = np.concatenate([o["race_time_s"] for o in out])
    assert got.tolist() == whole["race_time_s"].tolist()
    with pytest.raises(ValueError, match="batch"):
        plan_tasks(track, scen, car.take([0, 1]))


def test_under_a_preset_the_bound_is_the_regulated_dp_of_the_car(track):
    """gen3 (laps plus neutralised laps, FCY): with the exact car the bound is the regulated
    DP (mu_SC = 1) exactly; on a typical car no strategist runs more laps, or the same laps
    faster."""
    from fe_strategy_ros.core.race_rules import horizon_laps
    from fe_strategy_ros.core.regulations import PRESETS

    regs = PRESETS["gen3"]
    h = horizon_laps(track, regs)
    scen = [Scenario(24.0, (), fcy_periods=((12, 2),)), Scenario(26.0, ((7, 3),))]
    exact = expost_bound(track, scen, car_model.exact(2, h), regulations=regs)
    ref = [solve(race_time_track(track), s, regulations=regs) for s in scen]
    assert exact["race_time_s"].tolist() == [r.race_time_s for r in ref]
    assert exact["laps_run"].tolist() == [r.extra["laps"] for r in ref] == [37, 38]
    car = car_model.draw(car_model.load_profile("typical"), range(2), h, seed=5)
    b = expost_bound(track, scen, car, regulations=regs)
    assert b["feasible"].all() and not np.allclose(b["race_time_s"], exact["race_time_s"])
    batch = ScenarioBatch.from_scenarios(scen, h)
    finished = 0
    for name in ("sdp", "aecms"):
        log = simulate(track, batch, make_strategy(name, track, regulations=regs,
                                                   learn_car=False), regulations=regs, car=car)
        for i in np.flatnonzero(log.feasible):
            finished += 1
            assert (-log.laps_run[i], log.race_time_s[i]) >= \
                (-b["laps_run"][i], b["race_time_s"][i] * (1 - 1e-4)), name
    assert finished == 4


def q_mode_loop(v_next, boxes, k, terms, weight, pad_value=np.inf, corner=(0, 0)):
    """The recursion's inner step as first written: one :func:`solver._shift` per TM, then
    one per BE point, with fresh arrays, on every node (the reference the buffered form must
    equal)."""
    assert tuple(corner) == (0, 0)
    d_soc, d_temp, t_lap = terms
    ns, nt = v_next.shape[1], v_next.shape[2]
    s = (boxes.soc_lo[k] + d_soc - boxes.soc_lo[k + 1]) / boxes.h_soc
    r = (boxes.temp_top[k + 1] - boxes.temp_top[k] - d_temp) / boxes.h_temp
    pad_s = int(np.ceil(max(0.0, -s.min()))) + 1
    pad_t = int(np.ceil(max(0.0, -r.min()))) + 1
    vp = solver._pad_front(v_next, pad_t, axis=2, value=pad_value)
    by_tm = np.stack([solver._shift(vp, pad_t + rm, nt, axis=2) for rm in r], axis=0)
    by_tm = solver._pad_front(by_tm, pad_s, axis=2, value=pad_value)
    cost = weight * t_lap
    best = np.full(v_next.shape, np.inf)
    for b, sb in enumerate(s):
        cand = solver._shift(by_tm, pad_s + sb, ns, axis=2)
        cand += cost[b][:, None, None, None]
        np.minimum(best, cand.min(axis=0), out=best)
    return best


@pytest.mark.parametrize("pad", [np.inf, None])
def test_the_recursion_step_equals_its_loop_form_bit_for_bit(track, pad):
    """Random next-lap values with infeasible cells, SOC shifts on and past the nodes (the
    clamp at the end included), both pad rules: the same array, to the last bit."""
    scen = Scenario(24.0, ((20, 4),))
    grid = solver.DPGrid.parse("paper")
    boxes = state_boxes(race_time_track(track), scen, grid)
    prob = solver.LapProblem(track, grid, boxes)
    rng = np.random.default_rng(7)
    v = rng.uniform(0, 900, (5, boxes.n_soc, boxes.n_temp))
    v[rng.random(v.shape) < 0.05] = np.inf
    d_soc, d_temp, t_lap = prob.modes["normal"]
    for k, shift in ((3, 0.0), (3, 0.4 * boxes.h_soc), (10, 2.0 * boxes.h_soc)):
        terms = (d_soc + shift, d_temp * 1.03, t_lap + 0.25)
        want = q_mode_loop(v, boxes, k, terms, 0.9, pad)
        got = solver._q_mode(v, boxes, k, terms, 0.9, pad)
        assert np.isinf(want).any() and np.isfinite(want).any()
        assert got.shape == want.shape and np.array_equal(got, want)


def test_the_batched_bound_equals_one_plain_dp_per_race(track, monkeypatch):
    """A task's races (shared car-free work, forward passes in groups, one re-simulation for
    all) against each race alone as first computed (the loop-form recursion, its own
    forward_batch and simulation): the same controls, race time, value, laps and feasibility,
    bit for bit, on disturbed cars (race 28 of seed 1 is unfinishable by temperature)."""
    from fe_strategy_ros.solvers.dp import expost
    from fe_strategy_ros.solvers.dp.batch import forward_batch
    from fe_strategy_ros.solvers.dp.forward_many import (
        forward_races,
        lap_arrays,
        successor_values_many,
    )
    from fe_strategy_ros.solvers.dp.lookahead import successor_values
    from fe_strategy_ros.studies.montecarlo import draw_cars
    from fe_strategy_ros.studies.robustness import scenarios

    ids = [0, 5, 28, 6, 9]
    scen = [scenarios(track, 29, 1)[i] for i in ids]
    car = draw_cars(car_model.load_profile("typical"), ids, track, 1)
    monkeypatch.setattr(expost, "FORWARD_GROUP", 3)  # a group of 3, then one of 2
    fast = expost_bound(track, scen, car)
    assert fast["why"].tolist() == ["", "", "temperature", "", ""]
    monkeypatch.setattr(solver, "_q_mode", q_mode_loop)
    tr = race_time_track(track)
    tables = [solver.backward(tr, s, solver.DPGrid.parse("paper"), car=car.take([i]))
              for i, s in enumerate(scen)]
    v0 = [float(t.lookup(0, 0, 1.0, s.t0_c)) for t, s in zip(tables, scen, strict=True)]
    assert fast["value_s"].tolist() == v0 and not np.isfinite(v0[2])  # race 28: no plan
    run = [0, 1, 3, 4]
    # the stacked lookup: each race's own V_{k+1}, boxes and spacings, to the last bit
    rng = np.random.default_rng(2)
    d_next = np.array([0, 3, 1, 4])
    for k in (3, 20):
        bx = [tables[i].boxes for i in run]  # states across (and a little past) each box
        soc1 = np.array([b.soc_lo[k + 1] + b.h_soc * rng.uniform(-0.5, b.n_soc - 0.5, 6)
                         for b in bx])
        t1 = np.array([b.temp_top[k + 1] - b.h_temp * rng.uniform(-0.5, b.n_temp - 0.5, 5)
                       for b in bx])
        lap = lap_arrays([tables[i] for i in run], k)
        got = successor_values_many(lap, np.arange(4), d_next, soc1, t1)
        want = np.concatenate([successor_values(tables[i], k, d_next[j:j + 1], soc1[j:j + 1],
                                                t1[j:j + 1]) for j, i in enumerate(run)])
        assert np.isfinite(want).any() and np.array_equal(got, want)
    plain = [forward_batch(tables[i], np.array([scen[i].t0_c]), 4) for i in run]
    together = forward_races([tables[i] for i in run], car.take(run), 4)
    for j in range(3):
        assert np.array_equal(together[j], np.concatenate([p[j] for p in plain]))
    log = [simulate(tr, ScenarioBatch.from_scenarios([scen[i]], tr.laps),
                    OpenLoopStrategy(*p), car=car.take([i]))
           for i, p in zip(run, plain, strict=True)]
    assert fast["feasible"][run].tolist() == [bool(g.feasible[0]) for g in log] == [True] * 4
    assert fast["laps_run"].tolist() == [35, 35, 0, 35, 35]
    assert [int(g.laps_run[0]) for g in log] == [track.laps] * 4
    assert fast["race_time_s"][run].tolist() == [g.race_time_s[0] for g in log]


def test_tables_from_the_start_equal_the_full_tables_where_computed(track):
    """``from_start`` computes only the nodes a race from SOC 1 and its T0 reaches or reads
    (the ex-post bound's tables): there every value equals the full tables' bit for bit, and
    the nodes left out are +inf (or, after an SC lap, still the full value)."""
    from fe_strategy_ros.studies.montecarlo import draw_cars

    tr = race_time_track(track)
    scen = Scenario(23.0, ((2, 2), (20, 4)))
    car = draw_cars(car_model.load_profile("typical"), [3], track, 1)
    grid = solver.DPGrid.parse("paper")
    full = solver.backward(tr, scen, grid, car=car)
    part = solver.backward(tr, scen, grid, car=car, from_start=True)
    region = solver.LapProblem(tr, grid, full.boxes, car=car).start_region(
        scen.t0_c, scen.sc_mask(tr.laps))
    # closed under the DP's stencil: the lowest SOC / hottest T node any control of any mode
    # reads from a lap's region lies in the next lap's, and the start lies in lap 0's
    prob, b = solver.LapProblem(tr, grid, full.boxes, car=car), full.boxes
    assert (1.0 - b.soc_lo[0]) / b.h_soc >= region[0, 0] + 1
    assert (b.temp_top[0] - scen.t0_c) / b.h_temp >= region[0, 1] + 1
    for k in np.flatnonzero(~scen.sc_mask(tr.laps)):
        for mode in ("normal", "attack"):
            d_soc, d_temp, _ = prob.terms(k, mode)
            s_min = ((b.soc_lo[k] + d_soc - b.soc_lo[k + 1]) / b.h_soc).min()
            r_min = ((b.temp_top[k + 1] - b.temp_top[k] - d_temp) / b.h_temp).min()
            assert np.floor(region[k, 0] + s_min) >= region[k + 1, 0] + 1 or \
                region[k + 1, 0] == 0, (k, mode)
            assert np.floor(region[k, 1] + r_min) >= region[k + 1, 1] + 1 or \
                region[k + 1, 1] == 0, (k, mode)
    left_out = 0
    for k, (i, j) in enumerate(region):
        assert np.array_equal(part.value[k][:, i:, j:], full.value[k][:, i:, j:]), k
        same = (part.value[k] == full.value[k]) | np.isinf(part.value[k])
        assert same.all(), k
        left_out += int((np.isinf(part.value[k]) & np.isfinite(full.value[k])).sum())
    assert left_out > 0.1 * sum(v.size for v in full.value)  # it does leave nodes out
    with pytest.raises(ValueError, match="from_start"):
        solver.backward(tr, scen, grid, temp_floor_c=20.0, from_start=True)
