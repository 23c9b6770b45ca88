"""The real car as data: profiles validated field by field, draws per race, the plant applying
them, the truth kept apart from what the car reports."""

import numpy as np
import pytest

from fe_strategy_ros.core import car as C
from fe_strategy_ros.core.lap import STATE_FIELDS
from fe_strategy_ros.core.plant import Command, initial_state, lap_step
from fe_strategy_ros.core.race import OpenLoopStrategy, simulate
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch, paper_scenarios
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.strategies.registry import make_strategy

TRACK = load_track("marrakesh")


@pytest.mark.parametrize("d, field", [
    ({"sigmae": 0.01}, "car.sigmae: unknown key"),
    ({"sigma_e": -0.01}, "car.sigma_e = -0.01: out of range"),
    ({"energy_bias": [-0.3, 0.0]}, "car.energy_bias[0] = -0.3: out of range"),
    ({"heat_bias": 0.25}, "car.heat_bias = 0.25: out of range"),
    ({"energy_bias": [0.02, 0.01]}, "expected lo <= hi"),
    ({"sigma_t_s": "fast"}, "car.sigma_t_s = 'fast'"),
    ({"name": "\x1b[31mred"}, "car.name"),
])
def test_bad_profile_fields_are_refused_naming_the_field(d, field):
    with pytest.raises(ConfigError, match=field.replace("[", r"\[").replace("]", r"\]")):
        C.profile_from_dict(d)


def test_profile_of_another_tracks_car_is_refused(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("name: v\ntrack: valencia_synthetic\nsigma_e: 0.01\n")
    with pytest.raises(ConfigError, match="track = 'valencia_synthetic'.*marrakesh"):
        C.load_profile(str(f), track="marrakesh")
    assert C.load_profile(str(f), track="valencia_synthetic").sigma_e == 0.01


def test_overrides_and_shipped_profiles():
    typ = C.load_profile("typical")
    assert typ.energy_bias == (-0.03, 0.03) and typ.sigma_e == 0.01
    assert C.load_profile("exact").is_exact and not typ.is_exact
    fixed = C.load_profile("exact", ["energy_bias=0.02"])
    assert fixed.energy_bias == (0.02, 0.02) and fixed.name == "exact+custom"
    assert C.load_profile("typical", ["sigma_e=0.02"]).sigma_e == 0.02
    with pytest.raises(ConfigError, match="car-set.nope: unknown key"):
        C.load_profile("typical", ["nope=1"])
    # a car that runs every race the same (its bound is shared by SC mask): fixed biases, no
    # per-lap spread; its sensors may differ, they change what it reports, not what it does
    assert C.load_profile("exact").same_every_race and fixed.same_every_race
    assert C.load_profile("exact", ["heat_bias=-0.1", "soc_sensor_sigma=0.003",
                                    "soc_sensor_bias=-0.01:0.01"]).same_every_race
    for moving in ("sigma_e=0.005", "sc_sigma_h=0.1", "sigma_t_s=0.3",
                   "energy_bias=0:0.01"):
        assert not C.load_profile("exact", [moving]).same_every_race, moving
    assert not typ.same_every_race


def test_a_race_gets_the_same_car_in_any_batch():
    p = C.load_profile("typical")
    one = C.draw(p, [5], 40, seed=3)
    many = C.draw(p, [3, 4, 5, 6], 40, seed=3)
    for name in ("energy_mult", "heat_mult", "soc_sensor", "lap_time_add_s", "energy_bias"):
        np.testing.assert_array_equal(getattr(one, name)[0], getattr(many, name)[2])
    assert not np.array_equal(many.energy_mult[0], many.energy_mult[1])
    assert np.all(np.abs(many.energy_bias) <= 0.03)


def test_plant_applies_the_car_to_energy_heat_and_time_only_where_it_should():
    st = initial_state(TRACK, [30.0, 30.0])
    cmd = Command(np.array([1.5, 1.5]), np.array([1.0, 1.0]), np.array([0, 0]))
    sc = np.array([False, True])
    model = lap_step(TRACK, st, cmd, sc)
    lap = C.LapDisturbance(np.array([1.03, 1.03]), np.array([1.1, 1.1]), np.array([1.2, 1.2]),
                           np.array([0.5, 0.5]), np.array([0.7, 0.7]))
    real = lap_step(TRACK, st, cmd, sc, car=lap)
    used = 1 - real.state.soc
    assert used[0] == pytest.approx((1 - model.state.soc[0]) * 1.03, rel=1e-12)
    drive = TRACK.safety_car.drive_energy_kwh_per_lap
    assert used[1] * TRACK.battery_kwh == pytest.approx(
        TRACK.safety_car.energy_kwh_per_lap + drive * 0.1, rel=1e-12)  # deduction unscaled
    rise = real.state.battery_temp_c - 30.0
    assert rise[0] == pytest.approx((model.state.battery_temp_c[0] - 30.0) * 1.2, rel=1e-12)
    assert rise[1] == pytest.approx((model.state.battery_temp_c[1] - 30.0) * 0.5, rel=1e-12)
    assert real.lap_time_s[0] == pytest.approx(model.lap_time_s[0] + 0.7, abs=1e-12)
    assert real.lap_time_s[1] == model.lap_time_s[1]  # the SC sets the lap time


def test_exact_car_is_the_model_bit_for_bit():
    scen = paper_scenarios()
    b = ScenarioBatch.from_scenarios(scen, TRACK.laps)
    strat = make_strategy("aecms", TRACK, learn_car=False)
    a = simulate(TRACK, b, strat)
    e = simulate(TRACK, b, strat, car=C.exact(b.batch, TRACK.laps))
    for name, arr in a.series.items():
        np.testing.assert_array_equal(arr, e.series[name], err_msg=name)
    np.testing.assert_array_equal(a.race_time_s, e.race_time_s)


def test_end_check_is_on_the_truth_and_strategist_sees_the_reports():
    seen = []

    class Spy(OpenLoopStrategy):
        def decide(self, track, obs):
            seen.append(float(obs.state.soc[0]))
            return super().decide(track, obs)

    n = TRACK.laps
    be = np.full((1, n), 52.0 / n)  # spends the battery to the last Wh in the model
    car = C.draw(C.load_profile("exact", ["soc_sensor_bias=0.004"]), [0], n, 1)
    log = simulate(TRACK, ScenarioBatch.from_scenarios([Scenario(22.0)], n),
                   Spy(be, np.zeros((1, n)), np.zeros((1, n), int)), car=car)
    assert seen[0] == pytest.approx(1.004) and log.soc[0, 0] == 1.0
    assert log.soc_reported[0, -1] == pytest.approx(log.soc[0, -1] + 0.004)
    assert log.race(0)["soc_reported"][0] == pytest.approx(1.004)


def test_offline_observation_cannot_tell_races_apart_before_they_differ():
    """Two races identical until an SC on lap 20: every Observation field a strategist can read
    is the same on laps 1-19 (the mu_SC weight of a future SC is not in the state)."""
    views = {}

    class Spy(OpenLoopStrategy):
        def decide(self, track, obs):
            st = obs.state
            views.setdefault(obs.lap, []).append(
                (obs.total_laps, bool(obs.sc_now[0]),
                 *(np.asarray(getattr(st, f)).tolist() for f in ("lap", *STATE_FIELDS))))
            return super().decide(track, obs)

    n = TRACK.laps
    ctrl = (np.full((1, n), 1.4), np.ones((1, n)), np.zeros((1, n), int))
    for scen in (Scenario(26.0), Scenario(26.0, ((20, 3),))):
        simulate(TRACK, ScenarioBatch.from_scenarios([scen], n), Spy(*ctrl))
    for lap in range(1, 20):
        a, b = views[lap]
        assert a == b, f"lap {lap}: the observation differs before the races do"
    assert views[20][0] != views[20][1]


def test_a_disturbed_profile_without_a_description_is_not_described_as_the_model():
    prof = C.profile_from_dict({"name": "mine", "sigma_e": 0.01})
    assert "model itself" not in prof.description
    assert "model itself" in C.profile_from_dict({"name": "mine"}).description
