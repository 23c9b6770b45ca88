"""Plant model: Table 1, eq. 1-2, SC laps, attack-mode rules, end-of-race checks, batching."""

import numpy as np
import pytest

from fe_strategy_ros.core.plant import (
    Command,
    CommandFlag,
    end_of_race_check,
    initial_state,
    lap_step,
)
from fe_strategy_ros.core.race import OpenLoopStrategy, simulate
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch, paper_scenarios
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.strategies import EvenSpreadStrategy


@pytest.fixture(scope="module")
def track():
    return load_track("marrakesh")


def drive(track, state, be, tm, am, sc=False):
    return lap_step(track, state, Command.constant(state.batch, be, tm, am), sc)


def at_lap(track, lap, t0=26.0):
    """A state with ``lap`` laps done (normal laps at BE 1.5, TM 1)."""
    st = initial_state(track, [t0])
    for _ in range(lap):
        st = drive(track, st, 1.5, 1.0, 0).state
    return st


def test_table1_normal_lap(track):
    st = at_lap(track, 3)
    r = drive(track, st, 1.6, 2.0, 0)
    assert r.state.soc[0] == pytest.approx(st.soc[0] - 1.6 / 52.0)  # eq. 1, aSOC = 1
    assert r.state.battery_temp_c[0] == pytest.approx(  # eq. 2, aT = 1
        st.battery_temp_c[0] + track.temp_rise_c_per_lap * 0.95 ** 2.0)
    assert r.lap_time_s[0] == pytest.approx(track.lap_time(1.6, 2.0))  # aTime = 1
    assert r.flags[0] == 0


def test_table1_activation_lap_is_a_normal_lap(track):
    st = at_lap(track, 3)
    r = drive(track, st, 1.6, 2.0, 1)
    assert r.applied.attack_mode[0] == 1
    assert r.state.soc[0] == pytest.approx(st.soc[0] - 1.6 / 52.0)
    assert r.lap_time_s[0] == pytest.approx(track.lap_time(1.6, 2.0))


def test_table1_attack_lap_multipliers(track):
    st = drive(track, at_lap(track, 3), 1.5, 1.0, 1).state
    r = drive(track, st, 1.6, 2.0, 2)
    assert r.applied.attack_mode[0] == 2
    assert r.state.soc[0] == pytest.approx(st.soc[0] - 1.079 * 1.6 / 52.0)
    assert r.state.battery_temp_c[0] == pytest.approx(
        st.battery_temp_c[0] + 1.023 * track.temp_rise_c_per_lap * 0.95 ** 2.0)
    assert r.lap_time_s[0] == pytest.approx(0.983 * track.lap_time(1.6, 2.0))
    # up to 2.16 kWh drawn in attack mode (section 2): what the plant draws at BE max
    st2 = drive(track, drive(track, at_lap(track, 3), 1.5, 1.0, 1).state, 2.0, 0.0, 2).state
    st1 = drive(track, at_lap(track, 3), 1.5, 1.0, 1).state
    assert st2.energy_used_kwh[0] - st1.energy_used_kwh[0] == pytest.approx(2.158)


def test_lap_time_table_monotone(track):
    t = track.lap_time.lap_time_s
    assert np.all(np.diff(t, axis=0) < 0), "f must decrease in BE"
    assert np.all(np.diff(t, axis=1) >= 0), "f must not decrease in TM"


def test_safety_car_lap(track):
    assert track.safety_car.energy_kwh_per_lap == pytest.approx(2.11, abs=0.005)
    st = at_lap(track, 5)
    r = drive(track, st, 2.0, 0.0, 0, sc=True)
    assert r.lap_time_s[0] == pytest.approx(112.91)
    assert st.battery_temp_c[0] - r.state.battery_temp_c[0] == pytest.approx(0.952)
    assert (st.soc[0] - r.state.soc[0]) * 52.0 == pytest.approx(0.23 + 112.91 / 60.0)
    assert r.flags[0] & CommandFlag.SAFETY_CAR


def test_no_activation_on_laps_1_and_2(track):
    st = initial_state(track, [26.0])
    for _lap in (1, 2):
        r = drive(track, st, 1.5, 1.0, 1)
        assert r.applied.attack_mode[0] == 0
        assert r.flags[0] & CommandFlag.AM_CORRECTED
        st = r.state
    r = drive(track, st, 1.5, 1.0, 1)  # lap 3: allowed
    assert r.applied.attack_mode[0] == 1 and r.flags[0] == 0
    assert r.state.am_used[0] == 1


def test_attack_without_activation_is_corrected(track):
    r = drive(track, at_lap(track, 4), 1.5, 1.0, 2)
    assert r.applied.attack_mode[0] == 0
    assert r.flags[0] & CommandFlag.AM_CORRECTED


def test_activation_forces_an_attack_lap(track):
    st = drive(track, at_lap(track, 4), 1.5, 1.0, 1).state
    r = drive(track, st, 1.5, 1.0, 0)  # must attack after activating
    assert r.applied.attack_mode[0] == 2
    assert r.flags[0] & CommandFlag.AM_CORRECTED


def test_at_most_two_attack_laps_per_activation(track):
    st = drive(track, at_lap(track, 4), 1.5, 1.0, 1).state
    for _ in range(2):
        r = drive(track, st, 1.5, 1.0, 2)
        assert r.applied.attack_mode[0] == 2 and r.flags[0] == 0
        st = r.state
    r = drive(track, st, 1.5, 1.0, 2)  # third attack lap: refused
    assert r.applied.attack_mode[0] == 0 and r.flags[0] & CommandFlag.AM_CORRECTED


def test_one_attack_lap_then_stop_is_allowed(track):
    st = drive(track, at_lap(track, 4), 1.5, 1.0, 1).state
    st = drive(track, st, 1.5, 1.0, 2).state
    r = drive(track, st, 1.5, 1.0, 0)
    assert r.applied.attack_mode[0] == 0 and r.flags[0] == 0


def test_at_most_two_activations(track):
    st = at_lap(track, 3)
    for _ in range(2):
        st = drive(track, st, 1.5, 1.0, 1).state
        st = drive(track, st, 1.5, 1.0, 2).state
        st = drive(track, st, 1.5, 1.0, 0).state
    assert st.am_used[0] == 2
    r = drive(track, st, 1.5, 1.0, 1)
    assert r.applied.attack_mode[0] == 0 and r.flags[0] & CommandFlag.AM_CORRECTED


def test_safety_car_ends_an_attack_and_keeps_the_activation_counted(track):
    st = drive(track, at_lap(track, 4), 1.5, 1.0, 1).state
    r = drive(track, st, 1.5, 1.0, 2, sc=True)
    assert r.applied.attack_mode[0] == 0
    assert r.state.am_phase[0] == 0 and r.state.am_used[0] == 1
    r2 = drive(track, at_lap(track, 4), 1.5, 1.0, 1, sc=True)  # no activation under SC
    assert r2.applied.attack_mode[0] == 0 and r2.state.am_used[0] == 0


def test_nan_and_out_of_range_commands_are_replaced_and_flagged(track):
    st = at_lap(track, 3)
    r = lap_step(track, st, Command(np.array([np.nan]), np.array([1.0]), np.array([0])), False)
    assert r.applied.be_lap_kwh[0] == track.be_lap_min_kwh
    assert r.flags[0] & CommandFlag.NAN_REPLACED
    r = drive(track, st, 5.0, -1.0, 0)
    assert r.applied.be_lap_kwh[0] == track.be_lap_max_kwh
    assert r.applied.thermal_mode[0] == track.thermal_mode_min
    assert r.flags[0] & CommandFlag.BE_CLAMPED and r.flags[0] & CommandFlag.TM_CLAMPED
    r = drive(track, st, 1.5, 1.0, 7)
    assert r.applied.attack_mode[0] == 0 and r.flags[0] & CommandFlag.AM_CORRECTED


def test_end_of_race_checks(track):
    # SOC(N) > 0 is checked with a float slack of 1e-9 only: 1 Wh short is a DNF
    ok, _ = end_of_race_check(track, np.array([-1e-12, -1e-6, -2e-5]), np.full(3, 50.0))
    assert ok.tolist() == [True, False, False]
    ok, _ = end_of_race_check(track, np.full(2, 0.5), np.array([58.0 + 1e-12, 58.0 + 1e-6]))
    assert ok.tolist() == [True, False]
    ok, why = end_of_race_check(track, np.array([0.01, -0.01, 0.2]), np.array([57.0, 50.0, 58.5]))
    assert ok.tolist() == [True, False, False]
    assert why[0] == ""
    assert "SOC(N)" in why[1]
    assert "T(N)" in why[2] and "58" in why[2]


def test_batch_equals_single_races(track):
    scen = paper_scenarios()
    batch = simulate(track, ScenarioBatch.from_scenarios(scen, track.laps), EvenSpreadStrategy())
    for i, s in enumerate(scen):
        one = simulate(track, ScenarioBatch.from_scenarios([s], track.laps),
                       EvenSpreadStrategy())
        assert one.race_time_s[0] == batch.race_time_s[i]
        np.testing.assert_array_equal(one.soc[0], batch.soc[i])
        np.testing.assert_array_equal(one.battery_temp_c[0], batch.battery_temp_c[i])


def test_open_loop_replay_reproduces_a_simulation(track):
    s = Scenario(26.0, ((15, 3),))
    b = ScenarioBatch.from_scenarios([s], track.laps)
    a = simulate(track, b, EvenSpreadStrategy())
    r = simulate(track, b, OpenLoopStrategy(a.be_lap_kwh, a.thermal_mode, a.attack_mode))
    assert r.race_time_s[0] == a.race_time_s[0]
    assert a.race_time_s[0] == pytest.approx(a.lap_time_s[0].sum())


def test_sc_cooling_is_floored_at_t0_minus_the_documented_bound():
    """A very cold start under a long SC: the battery cools at most the documented
    bound below T0."""
    track = load_track("marrakesh")
    scen = Scenario(-30.0, ((1, 20),))
    n = track.laps
    log = simulate(track, ScenarioBatch.from_scenarios([scen], n),
                   OpenLoopStrategy(np.full(n, 1.2), np.full(n, 3.0), np.zeros(n, int)))
    temps = log.race(0)["battery_temp_c"]
    bound = track.safety_car.max_cooling_below_t0_c
    assert min(temps) == pytest.approx(-30.0 - bound)  # 20 x 0.952 C would reach -49 C
    assert min(temps) > -30.0 - 20 * track.safety_car.cooling_c_per_lap
