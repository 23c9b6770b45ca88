"""DP-policy and stochastic-DP strategists."""

import numpy as np
import pytest

from fe_strategy_ros.core.race import simulate
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch, ScenarioDistribution
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.solvers.dp import solve
from fe_strategy_ros.solvers.dp.stochastic import SCHazard
from fe_strategy_ros.strategies import registry
from fe_strategy_ros.strategies.dp_policy import dp_policy, sdp_policy


@pytest.fixture(scope="module")
def track():
    return load_track("marrakesh")


@pytest.fixture(scope="module")
def no_sc():
    return [Scenario(22.0), Scenario(26.0), Scenario(30.0)]


def race(track, scenarios, strategy):
    return simulate(track, ScenarioBatch.from_scenarios(scenarios, track.laps), strategy)


def test_dp_policy_reproduces_the_dp_optimum_without_sc(track, no_sc):
    for s in no_sc:
        # solved for this race's T0 on the same nodes as solve()
        pol = dp_policy(track, grid="paper", t_ref_c=s.t0_c, temp_floor_c=None)
        log = race(track, [s], pol)
        assert log.race_time_s[0] == pytest.approx(solve(track, s, "paper").race_time_s,
                                                   abs=1e-9)


def test_sdp_with_zero_hazard_equals_the_deterministic_dp(track, no_sc):
    sdp = sdp_policy(track, grid="paper", hazard=SCHazard.zero(track.laps))
    det = dp_policy(track, grid="paper")
    a, b = race(track, no_sc, sdp), race(track, no_sc, det)
    np.testing.assert_allclose(a.race_time_s, b.race_time_s, rtol=0, atol=1e-9)
    s0 = no_sc[1]
    v_sdp = sdp.tables.lookup(0, 0, 1.0, s0.t0_c)
    v_dp = det.tables.lookup(0, 0, 1.0, s0.t0_c)
    assert float(v_sdp) == pytest.approx(float(v_dp), abs=1e-9)


def test_hazard_from_the_statistics(track):
    h = SCHazard.from_distribution(ScenarioDistribution(), track.laps)
    assert h.start_p.sum() == pytest.approx(0.71, abs=0.01)  # mean SC periods per race
    assert h.start_p[0] == pytest.approx(0.71 * 0.364, abs=1e-6)  # lap 1
    assert h.start_p[-1] == 0.0  # no SC starts on the last lap
    assert h.duration_p.sum() == pytest.approx(1.0) and h.duration_p[0] == 0.0


def test_sdp_respects_the_end_constraints_on_random_scenarios(track):
    """The SDP hedges against SCs it cannot foresee. (The no-SC DP policy does not: a late or
    long SC can leave it short of energy; the Monte Carlo report gives its violation rate.)"""
    rng = np.random.default_rng(2024)
    scen = ScenarioDistribution().sample(rng, 40, track.laps)
    # some SC sequences make finishing impossible for anyone: leave those out
    scen = [s for s in scen if solve(track, s, "coarse").feasible]
    assert len(scen) >= 30
    log = race(track, scen, registry.make_strategy("sdp", track, grid="coarse"))
    assert log.feasible.all(), [r for r in log.reasons if r]


def test_sc_reserve_holds_energy_back(track):
    scen = [Scenario(26.0, ((33, 3),))]
    plain = race(track, scen, dp_policy(track, grid="coarse"))
    reserve = race(track, scen, dp_policy(track, grid="coarse", reserve_sc_laps=3.0))
    assert not plain.feasible[0]  # caught out by an SC at the end
    assert reserve.feasible[0]


def test_policies_are_registered(track):
    assert {"aecms", "baseline", "dp_policy", "sdp"} <= set(registry.names())


def finishable(track, laps_done, soc, temp_c, sc_next=None):
    """Can the race still be finished if no SC comes beyond what is known (``sc_next``)?"""
    left = track.laps - laps_done
    sc_next = np.zeros_like(soc, bool) if sc_next is None else sc_next
    scm = track.safety_car
    need_kwh = np.where(sc_next, scm.energy_kwh_per_lap + (left - 1) * track.be_lap_min_kwh,
                        left * track.be_lap_min_kwh)
    min_heat = track.temp_rise_c_per_lap * track.thermal_base ** track.thermal_mode_max
    heat_c = np.where(sc_next, -scm.cooling_c_per_lap + (left - 1) * min_heat, left * min_heat)
    return (soc * track.battery_kwh >= need_kwh - 1e-9) & \
        (temp_c + heat_c <= track.battery_temp_max_c + 1e-9)


@pytest.mark.parametrize("name", registry.default_set("montecarlo"))
def test_every_strategist_keeps_the_race_finishable(track, name):
    """No strategist ever chooses a command that makes the end constraints unreachable with
    what it knows (the SC laps announced so far). Only an SC it could not foresee can do that,
    and a race without SC is always finished."""
    rng = np.random.default_rng(11)
    scen = ScenarioDistribution().sample(rng, 40, track.laps)
    kw = {} if name == "aecms" else {"grid": "coarse"}
    log = race(track, scen, registry.make_strategy(name, track, **kw))
    for k in range(track.laps):
        pre = finishable(track, k, log.soc[:, k], log.battery_temp_c[:, k], log.safety_car[:, k])
        post = finishable(track, k + 1, log.soc[:, k + 1], log.battery_temp_c[:, k + 1])
        assert np.all(post[pre]), (name, k, np.flatnonzero(pre & ~post))
    no_sc = ~log.safety_car.any(axis=1)
    assert no_sc.sum() >= 10 and log.feasible[no_sc].all()
