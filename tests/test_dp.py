"""DP optimality: brute force, the analytic convex optimum, baseline, infeasibility, grids."""

import itertools

import numpy as np
import pytest

from fe_strategy_ros.core.laptime import LapTimeTable
from fe_strategy_ros.core.plant import Command, initial_state, lap_step
from fe_strategy_ros.core.race import simulate
from fe_strategy_ros.core.reconstruct import LapTimeModel
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch, paper_scenarios
from fe_strategy_ros.core.track import AttackMode, SafetyCar, Track, load_track
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.solvers.dp import DPGrid, solve
from fe_strategy_ros.strategies import EvenSpreadStrategy


def tiny_track(**kw) -> Track:
    """4 laps, BE {1.2, 1.6, 2.0} on an SOC grid of exactly 0.4 kWh, thermal limit binding.

    Chosen so that every successor of a grid node lands on a node: the DP is then exact and
    must equal brute-force enumeration.
    """
    args = dict(
        name="tiny", laps=4, battery_kwh=6.4, battery_temp_max_c=58.0, temp_rise_c_per_lap=1.0,
        thermal_base=0.5 ** (1 / 3), be_lap_min_kwh=1.2, be_lap_max_kwh=2.0,
        thermal_mode_min=0.0, thermal_mode_max=3.0,
        attack=AttackMode(soc_mult=1.0, temp_mult=1.0, time_mult=0.98, max_activations=1,
                          max_laps=1, min_laps=1, first_lap=2),
        safety_car=SafetyCar(lap_time_s=100.0, cooling_c_per_lap=0.5,
                             drive_energy_kwh_per_lap=0.4, deduction_kwh_per_min=0.0,
                             weight_before=0.7),
        lap_time=LapTimeTable(np.array([1.2, 1.6, 2.0]), np.array([0.0, 3.0]),
                              np.array([[82.0, 83.0], [80.0, 80.7], [79.2, 79.8]])),
    )
    args.update(kw)
    return Track(**args)


TINY_GRID = DPGrid(3, 17, 7, 2)  # SOC step 1/16 * 6.4 = 0.4 kWh; T step (58 - 55) / 6 = 0.5


def brute_force(track: Track, scen: Scenario) -> float:
    """Best weighted cost over every (BE, TM, AM) sequence on the DP's control grid."""
    be, tm = [1.2, 1.6, 2.0], [0.0, 3.0]
    per_lap = list(itertools.product(be, tm, (0, 1, 2)))
    seqs = np.array(list(itertools.product(per_lap, repeat=track.laps)))  # [S, laps, 3]
    n = seqs.shape[0]
    batch = ScenarioBatch.from_scenarios([scen], track.laps)
    weights = batch.weights(track.safety_car.weight_before)[0]
    st = initial_state(track, np.full(n, scen.t0_c))
    any_corrected = np.zeros(n, bool)
    for k in range(track.laps):
        cmd = Command(seqs[:, k, 0], seqs[:, k, 1], seqs[:, k, 2].astype(int))
        res = lap_step(track, st, cmd, batch.sc[0, k], weights[k])
        any_corrected |= res.applied.attack_mode != cmd.attack_mode
        st = res.state
    ok = (st.soc >= -1e-9) & (st.battery_temp_c <= track.battery_temp_max_c + 1e-9)
    return float(st.weighted_cost_s[ok].min())


@pytest.mark.parametrize("scen", [Scenario(55.0), Scenario(55.0, ((3, 1),)),
                                  Scenario(55.5, ((2, 1),))])
def test_dp_equals_brute_force_on_a_tiny_instance(scen):
    track = tiny_track()
    res = solve(track, scen, TINY_GRID, refine=1)
    assert res.feasible
    best = brute_force(track, scen)
    assert res.value_s == pytest.approx(best, abs=1e-9)
    assert res.weighted_cost_s == pytest.approx(best, abs=1e-9)


def test_dp_matches_the_analytic_convex_optimum():
    """No attack mode, no thermal limit, convex f: equal energy per lap is optimal."""
    base = load_track("marrakesh")
    model = LapTimeModel(74.3, 8.87, 0.0)
    track = base.with_changes(lap_time=model.table(), battery_temp_max_c=150.0,
                              attack=AttackMode(max_activations=0))
    res = solve(track, Scenario(26.0), "paper")
    analytic = track.laps * model(track.battery_kwh / track.laps, 0.0)
    assert res.feasible
    assert res.race_time_s >= analytic - 1e-6  # nothing beats the analytic optimum
    # grid tolerance: BE step 0.04 kWh and the table's 0.05 kWh breakpoints
    assert res.race_time_s == pytest.approx(analytic, rel=2e-4)
    assert np.all(np.abs(res.be_lap_kwh - track.battery_kwh / track.laps) <= 2 * 0.04 + 1e-9)


@pytest.fixture(scope="module")
def marrakesh():
    return load_track("marrakesh")


def test_dp_is_never_worse_than_the_baseline(marrakesh):
    """The baseline picks continuous controls, the DP grid ones: allow the grid tolerance."""
    scen = paper_scenarios()
    base = simulate(marrakesh, ScenarioBatch.from_scenarios(scen, marrakesh.laps),
                    EvenSpreadStrategy())
    tol = 5e-4  # relative: interpolation tolerance of the paper grid (docs/dp.md)
    for i, s in enumerate(scen):
        r = solve(marrakesh, s, "paper")
        assert r.feasible
        if not base.feasible[i]:
            continue
        # the DP minimises the mu_SC-weighted cost of eq. 3 ...
        assert r.weighted_cost_s <= base.weighted_cost_s[i] * (1 + tol)
        # ... which is the race time itself when there is no SC
        if not s.sc_periods:
            assert r.race_time_s <= base.race_time_s[i] * (1 + tol)


def test_dp_resimulation_reproduces_the_dp_cost(marrakesh):
    r = solve(marrakesh, Scenario(30.0, ((15, 3),)), "paper")
    assert r.feasible
    assert r.resim_gap_pct < 0.05
    assert r.log.race_time_s[0] == pytest.approx(r.race_time_s)
    assert r.log.soc[0, -1] >= 0 and r.log.battery_temp_c[0, -1] <= 58.0


def test_infeasible_scenarios_are_reported_not_crashed(marrakesh):
    r = solve(marrakesh, Scenario(26.0, ((3, 10), (16, 10))), "coarse")
    assert not r.feasible and "SOC(N) > 0 is impossible" in r.reason
    r = solve(marrakesh, Scenario(57.9), "coarse")
    assert not r.feasible and "T(N) <= 58" in r.reason
    assert np.isnan(r.race_time_s)


def test_finer_grids_are_not_worse(marrakesh):
    """Documented tolerance: 0.05 % of the race time (interpolation between grid nodes)."""
    scen = Scenario(30.0, ((15, 3),))
    costs = {g: solve(marrakesh, scen, g).weighted_cost_s for g in ("coarse", "paper", "fine")}
    tol = 5e-4 * costs["coarse"]
    assert costs["paper"] <= costs["coarse"] + tol
    assert costs["fine"] <= costs["paper"] + tol


def test_grid_parsing():
    assert DPGrid.parse("paper") == DPGrid(21, 210, 31, 7)
    assert DPGrid.parse("5,50,11,3") == DPGrid(5, 50, 11, 3)
    with pytest.raises(ConfigError, match="four integers"):
        DPGrid.parse("5,50")


def test_nothing_assumes_marrakesh():
    track = load_track("synthetic_street")
    scen = Scenario(25.0, ((10, 3),))
    r = solve(track, scen, "coarse")
    assert r.feasible and r.be_lap_kwh.size == track.laps == 30
    base = simulate(track, ScenarioBatch.from_scenarios([scen], track.laps), EvenSpreadStrategy())
    assert r.weighted_cost_s <= base.weighted_cost_s[0] * (1 + 5e-4)
