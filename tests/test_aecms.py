"""A-ECMS controller (eq. 6), tables, attack decision, safety layer, batching (no ROS)."""

from dataclasses import replace

import numpy as np
import pytest

from fe_strategy_ros.core import plant
from fe_strategy_ros.core.laptime import LapTimeTable
from fe_strategy_ros.core.race import Observation, simulate
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch, paper_scenarios
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.strategies.aecms.controller import CandidateGrid, eq6_cost
from fe_strategy_ros.strategies.aecms.strategy import AecmsStrategy
from fe_strategy_ros.strategies.aecms.tables import (
    LAP_BREAKPOINTS,
    SOC_BREAKPOINTS,
    TEMP_BREAKPOINTS_C,
    EquivalenceTables,
    interpolate,
)


@pytest.fixture(scope="module")
def track():
    return load_track("marrakesh")


def test_eq6_hand_computed():
    # (1 - .5)(1 - .2) * 80 + .5 * .03 + .2 * .9 / 36 = 32 + .015 + .005
    assert eq6_cost(0.5, 0.2, 80.0, 0.03, 0.9, 36.0) == pytest.approx(32.02, abs=1e-12)
    # s = 0: pure lap time; s_SOC = 1: pure depletion; s_T = 1: pure relative heating
    assert eq6_cost(0.0, 0.0, 81.3, 0.5, 9.0, 30.0) == pytest.approx(81.3)
    assert eq6_cost(1.0, 0.0, 81.3, 0.04, 9.0, 30.0) == pytest.approx(0.04)
    assert eq6_cost(0.0, 1.0, 81.3, 0.04, 0.9, 30.0) == pytest.approx(0.03)
    # vectorised
    j = eq6_cost(np.array([0.0, 0.5]), 0.0, np.array([80.0, 80.0]), 0.02, 1.0, 36.0)
    np.testing.assert_allclose(j, [80.0, 40.01])


def _linear_tables():
    s, t, k = np.meshgrid(SOC_BREAKPOINTS, TEMP_BREAKPOINTS_C, LAP_BREAKPOINTS, indexing="ij")
    return EquivalenceTables(0.1 + 0.2 * s + 0.003 * t + 0.004 * k,
                             0.5 - 0.1 * s + 0.001 * t - 0.002 * k)


def test_interpolation_exact_at_breakpoints_and_linear_between():
    rng = np.random.default_rng(3)
    tab = EquivalenceTables(rng.random((5, 5, 5)), rng.random((5, 5, 5)))
    i, j, k = np.meshgrid(range(5), range(5), range(5), indexing="ij")
    i, j, k = i.ravel(), j.ravel(), k.ravel()
    s_soc, s_t = interpolate(tab, np.array(SOC_BREAKPOINTS)[i], np.array(TEMP_BREAKPOINTS_C)[j],
                             np.array(LAP_BREAKPOINTS)[k])
    np.testing.assert_array_equal(s_soc, tab.s_soc[i, j, k])
    np.testing.assert_array_equal(s_t, tab.s_t[i, j, k])
    # halfway between two SOC breakpoints: the mean of the two entries
    mid, _ = interpolate(tab, 0.375, 39.0, 18.0)
    assert mid[0] == pytest.approx(0.5 * (tab.s_soc[1, 2, 2] + tab.s_soc[2, 2, 2]))
    # a trilinear-linear function is reproduced exactly anywhere inside
    lin = _linear_tables()
    soc, temp, lap = rng.random(50), rng.uniform(20, 58, 50), rng.uniform(1, 35, 50)
    a, b = interpolate(lin, soc, temp, lap)
    np.testing.assert_allclose(a, 0.1 + 0.2 * soc + 0.003 * temp + 0.004 * lap, atol=1e-12)
    np.testing.assert_allclose(b, 0.5 - 0.1 * soc + 0.001 * temp - 0.002 * lap, atol=1e-12)
    # clipped outside the breakpoints
    out, _ = interpolate(lin, [-0.5, 1.5], [10.0, 70.0], [0.0, 40.0])
    np.testing.assert_allclose(out, [0.1 + 0.06 + 0.004, 0.1 + 0.2 + 0.003 * 58 + 0.004 * 35])


def test_interpolation_batched_tables_by_index():
    rng = np.random.default_rng(4)
    x = rng.random((3, 250))
    tabs = EquivalenceTables.from_vectors(x)
    soc, temp = rng.random(6), rng.uniform(20, 58, 6)
    idx = np.array([2, 0, 1, 1, 2, 0])
    a, b = interpolate(tabs, soc, temp, 7.0, idx)
    for r in range(6):
        a1, b1 = interpolate(tabs.select(idx[r]), soc[r:r + 1], temp[r:r + 1], 7.0)
        assert a[r] == a1[0] and b[r] == b1[0]
    np.testing.assert_array_equal(EquivalenceTables.from_vectors(x).to_vectors(), x)


def with_cross_term(track, cross_s: float):
    """``track`` with a BE x TM cross term of ``cross_s`` s in its lap-time table (0: as is):
    the table is then not separable and the controller takes its full-grid path."""
    if not cross_s:
        return track
    lt = track.lap_time
    be, tm = np.meshgrid(lt.be_lap_kwh, lt.thermal_mode, indexing="ij")
    return track.with_changes(lap_time=LapTimeTable(
        lt.be_lap_kwh, lt.thermal_mode, lt.lap_time_s + cross_s * (2.0 - be) * tm / 3.0))


@pytest.mark.parametrize("cross_s", [0.0, 0.4])
def test_minimiser_matches_eq6_brute_force(track, cross_s):
    """The controller's per-mode minimum is the eq.-6 minimum over the candidate grid, for a
    separable lap-time table (1-D fast path) and one with a BE x TM cross term (full grid)."""
    track = with_cross_term(track, cross_s)
    grid = CandidateGrid.build(track, 33, 31)
    assert grid.separable == (cross_s == 0.0)
    rng = np.random.default_rng(5)
    s_soc = rng.uniform(0.97, 0.999, 400)
    s_t = rng.uniform(0.0, 0.6, 400)
    span = rng.uniform(20.0, 38.0, 400)
    a = (1 - s_soc) * (1 - s_t)
    idx, val = grid.minimise(s_soc / a, s_t / (a * span))
    be, tm = np.meshgrid(grid.be_lap_kwh, grid.thermal_mode, indexing="ij")
    for mode in (0, 1):
        d_soc, d_temp, lt = plant.lap_dynamics(track, be.ravel(), tm.ravel(), mode == 1)
        j_all = eq6_cost(s_soc[:, None], s_t[:, None], lt[None], -d_soc[None], d_temp[None],
                         span[:, None])
        j_min = j_all.min(axis=1)
        j_got = j_all[np.arange(400), idx[:, mode]]
        np.testing.assert_allclose(a * val[:, mode], j_got, rtol=1e-9)
        # within float noise / the documented separable-residual tolerance of the optimum
        assert np.all(j_got - j_min <= a * 2e-4 + 1e-12)
        assert np.mean(j_got == j_min) > 0.9


def _obs(track, lap, n=1, soc=0.8, temp=30.0, phase=0, used=0, sc=False):
    st = plant.initial_state(track, np.full(n, 26.0))
    st = replace(st, lap=lap - 1, soc=np.full(n, soc), battery_temp_c=np.full(n, temp),
                 am_phase=np.full(n, phase, dtype=np.int64),
                 am_used=np.full(n, used, dtype=np.int64))
    return Observation(lap=lap, total_laps=track.laps, state=st, sc_now=np.full(n, sc))


def test_attack_decision_wins_and_loses(track):
    # s = 0: J is the lap time alone, and attack mode (x 0.983) is faster -> attack wins.
    win = AecmsStrategy(track, EquivalenceTables.constant(0.0, 0.0), safety_layer=False)
    assert win.decide(track, _obs(track, lap=5)).attack_mode[0] == 1
    assert win.decide(track, _obs(track, lap=2)).attack_mode[0] == 0  # not allowed on lap 2
    assert win.decide(track, _obs(track, lap=6, phase=2, used=1)).attack_mode[0] == 2
    assert win.decide(track, _obs(track, lap=6, used=2)).attack_mode[0] == 0  # none left
    assert win.decide(track, _obs(track, lap=6, sc=True)).attack_mode[0] == 0  # SC lap
    # s_SOC -> 1: energy dominates; attack's 7.9 % extra energy costs more than its 1.7 %.
    lose = AecmsStrategy(track, EquivalenceTables.constant(0.9999, 0.0), safety_layer=False)
    assert lose.decide(track, _obs(track, lap=5)).attack_mode[0] == 0
    assert lose.decide(track, _obs(track, lap=6, phase=2, used=1)).attack_mode[0] == 0
    # an activated car must attack even when attack loses
    cmd = lose.decide(track, _obs(track, lap=6, phase=1, used=1))
    assert cmd.attack_mode[0] == 2


def test_batched_equals_one_by_one(track):
    rng = np.random.default_rng(11)
    x = np.concatenate([rng.uniform(0.975, 0.998, (3, 125)), rng.uniform(0, 0.5, (3, 125))], 1)
    tabs = EquivalenceTables.from_vectors(x)
    scen = paper_scenarios()
    batch = ScenarioBatch.from_scenarios(scen, track.laps).repeat(3)
    for safety in (True, False):
        log = simulate(track, batch, AecmsStrategy(track, tabs, safety_layer=safety))
        for p in (0, 2):
            for i in (0, 5, 11):
                one = ScenarioBatch.from_scenarios([scen[i]], track.laps)
                lg1 = simulate(track, one, AecmsStrategy(track, tabs.select(p), safety))
                r = p * 12 + i
                assert lg1.race_time_s[0] == log.race_time_s[r]
                np.testing.assert_array_equal(lg1.be_lap_kwh[0], log.be_lap_kwh[r])
                np.testing.assert_array_equal(lg1.attack_mode[0], log.attack_mode[r])


def test_safety_layer_prevents_violation(track):
    """Raw s = 0 tables drive flat out and run out of energy and overheat; the layer prevents
    both."""
    tabs = EquivalenceTables.constant(0.0, 0.0)
    batch = ScenarioBatch.from_scenarios([Scenario(22.0), Scenario(30.0)], track.laps)
    raw = simulate(track, batch, AecmsStrategy(track, tabs, safety_layer=False))
    assert not raw.feasible.any()
    assert raw.soc[0, -1] < 0 and raw.battery_temp_c[1, -1] > track.battery_temp_max_c
    safe = simulate(track, batch, AecmsStrategy(track, tabs, safety_layer=True))
    assert safe.feasible.all()
    assert np.all(safe.soc >= -1e-9)
    assert np.all(safe.battery_temp_c <= track.battery_temp_max_c + 1e-9)
    # with the layer the car still uses (almost) all its energy: it is not simply timid
    assert safe.soc[0, -1] < 0.03


def test_registry_factory(track, tmp_path):
    from fe_strategy_ros.io.files import save_params
    from fe_strategy_ros.strategies import registry

    p = tmp_path / "p.yaml"
    save_params(p, EquivalenceTables.constant(0.995, 0.2), safety_layer=False, track=track)
    assert "aecms" in registry.names()
    s = registry.make_strategy("aecms", track, params=str(p), learn_car=False)
    assert isinstance(s, AecmsStrategy) and not s.safety_layer
    s = registry.make_strategy("aecms", track, params=str(p), safety_layer=True)
    assert isinstance(s.inner, AecmsStrategy) and s.safety_layer  # wrapped: it learns the car


def test_sc_reserve_absorbs_a_late_safety_car(track):
    """The plain layer cannot foresee an SC; the optional R-lap reserve can absorb one."""
    tabs = EquivalenceTables.constant(0.0, 0.0)
    batch = ScenarioBatch.from_scenarios([Scenario(22.0, ((28, 3),))], track.laps)
    plain = simulate(track, batch, AecmsStrategy(track, tabs, safety_layer=True))
    assert not plain.feasible[0] and plain.soc[0, -1] < 0
    res = simulate(track, batch, AecmsStrategy(track, tabs, safety_layer=True,
                                               sc_reserve_laps=3))
    assert res.feasible[0]


def test_safety_caps_count_the_extra_energy_and_heat_of_forced_attack_laps(track):
    """Activating (AM = 1) makes the next lap an attack lap: the energy and heating caps of AM = 1
    are lower than those of AM = 0 by exactly the attack multipliers' extra on min_laps laps at
    BE_min / TM_max (section 2, Table 1); a car already in its last allowed attack lap has no
    forced lap left."""
    from fe_strategy_ros.strategies.aecms import safety

    soc, temp = np.array([0.4]), np.array([40.0])
    cap_s, cap_t = safety.caps(track, 20, soc, temp, np.array([0]), np.array([False]))
    rules = track.attack
    extra_kwh = rules.min_laps * (rules.soc_mult - 1.0) * track.be_lap_min_kwh
    h_min = track.temp_rise_c_per_lap * track.thermal_base ** track.thermal_mode_max
    extra_c = rules.min_laps * (rules.temp_mult - 1.0) * h_min
    assert (cap_s[0, 0] - cap_s[0, 1]) * track.battery_kwh == pytest.approx(extra_kwh, rel=1e-12)
    assert cap_t[0, 0] - cap_t[0, 1] == pytest.approx(extra_c, rel=1e-12)
    laps_after = track.laps - 20
    assert cap_s[0, 0] * track.battery_kwh == pytest.approx(
        soc[0] * track.battery_kwh - laps_after * track.be_lap_min_kwh, rel=1e-12)
    # an attack lap when min_laps (1) are already done forces nothing more
    cap_s2, _ = safety.caps(track, 20, soc, temp, np.array([2]), np.array([False]))
    assert cap_s2[0, 2] == pytest.approx(cap_s[0, 0], rel=1e-12)
