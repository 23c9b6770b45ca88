"""Strategists learn the real car from what it reports and keep a margin sized from what is still
unknown: the estimates converge to the truth, the margin shrinks when the car is the model, a
reused strategist starts each race from nothing, and every shipped strategist finishes races
its model-trusting self runs flat."""

import numpy as np
import pytest

from fe_strategy_ros.core import car as C
from fe_strategy_ros.core.race import simulate
from fe_strategy_ros.core.regulations import preset
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.strategies.car_learner import CarLearner, CarPrior
from fe_strategy_ros.strategies.registry import make_strategy

TRACK = load_track("marrakesh")
SCEN = [Scenario(t0, sc) for t0 in (22.0, 26.0) for sc in ((), ((15, 3),))]


def _batch(scen=SCEN):
    return ScenarioBatch.from_scenarios(scen, TRACK.laps)


def test_learns_a_fixed_energy_and_heating_bias():
    car = C.draw(C.load_profile("exact", ["energy_bias=0.03", "heat_bias=-0.05"]),
                 range(4), TRACK.laps, 0)
    s = make_strategy("baseline", TRACK)
    simulate(TRACK, _batch(), s, car=car)
    got = s.learnt()
    # noiseless reports: the filter pins the biases down (well inside its own spread)
    np.testing.assert_allclose(got["energy_bias_est"], 0.03, atol=5e-4)
    np.testing.assert_allclose(got["heat_bias_est"], -0.05, atol=5e-3)
    assert np.all(got["energy_bias_sd"] < 0.003)


def test_margin_falls_when_the_car_is_the_model():
    s = make_strategy("baseline", TRACK)
    margins = []
    inner = s.model_view

    def spy(track, obs):
        view = inner(track, obs)
        margins.append(float(s.margins[0][0]))
        return view

    s.model_view = spy
    log = simulate(TRACK, _batch(), s)
    assert margins[0] > 0.3 and margins[-1] < 0.5 * margins[0]
    assert log.feasible.all()
    # the reports never surprised it: the hypotheses of the least spread carry the race
    assert float(s._e.process_scale[0]) < 0.2


def test_the_laps_spread_and_the_sensor_noise_are_learnt_apart():
    """A car whose laps spread 2 % (twice the prior) read by a perfect sensor: the filter learns
    the per-lap spread, not a better sensor, so its estimate of the energy used follows the
    readings (one shared scale took the spread for 0.5 % and lagged 0.16 kWh at the flag);
    the model's car read by a 0.4 % sensor: the spread is not taken for the car's."""
    scen = [Scenario(24.0 + 0.05 * i) for i in range(64)]
    spread = C.draw(C.load_profile("exact", ["sigma_e=0.02"]), range(64), TRACK.laps, 5)
    s = make_strategy("baseline", TRACK)
    log = simulate(TRACK, _batch(scen), s, car=spread)
    assert np.median(s._e.process_scale) > 2.0
    used = TRACK.battery_kwh * (1.0 - log.soc[:, TRACK.laps - 1])  # learnt before lap 35
    err = s._e.level - used
    assert np.sqrt(np.mean(err ** 2)) < 0.03  # kWh: a 2 % lap is 0.03-0.04 kWh
    noisy = C.draw(C.load_profile("exact", ["soc_sensor_sigma=0.004"]), range(64), TRACK.laps,
                   5)
    s = make_strategy("baseline", TRACK)
    simulate(TRACK, _batch(scen), s, car=noisy)
    assert np.median(s._e.rows.r_scale.reshape(64, -1)[np.arange(64),
                                                       s._e.weights.argmax(1)]) >= 4.0
    # told the spreads (tools/bias_floor.py): one filter, the spreads as given
    told = CarLearner(make_strategy("baseline", TRACK, learn_car=False),
                      prior=CarPrior(learn_noise_scales=False))
    simulate(TRACK, _batch(scen[:4]), told, car=noisy.take([0, 1, 2, 3]))
    assert told._e.n_models == 1 and told._t.n_models == 1


def test_a_reused_strategist_starts_every_race_from_nothing():
    biased = C.draw(C.load_profile("exact", ["energy_bias=0.04"]), range(4), TRACK.laps, 0)
    s = make_strategy("baseline", TRACK)
    fresh = make_strategy("baseline", TRACK)
    simulate(TRACK, _batch(), s, car=biased)  # learns +4 %
    a = simulate(TRACK, _batch(SCEN[:2]), s)  # another race, another batch size
    b = simulate(TRACK, _batch(SCEN[:2]), fresh)
    np.testing.assert_array_equal(a.be_lap_kwh, b.be_lap_kwh)
    np.testing.assert_array_equal(a.race_time_s, b.race_time_s)


@pytest.mark.parametrize("name", ["baseline", "aecms", "dp_policy", "sdp"])
def test_every_shipped_strategist_survives_a_car_using_more_energy(name):
    """A car drawing 2 % more than the model on every lap: trusting the model runs the battery
    flat (or, for the SDP, into its SC reserve); learning it finishes every race."""
    car = C.draw(C.load_profile("exact", ["energy_bias=0.02"]), range(4), TRACK.laps, 0)
    # no SC reserve on either side (a reserve would absorb 2 % too): only the learning differs
    learn = simulate(TRACK, _batch(), make_strategy(name, TRACK, sc_reserve_quantile=0.0),
                     car=car)
    trust = simulate(TRACK, _batch(), make_strategy(name, TRACK, learn_car=False), car=car)
    assert learn.feasible.all(), learn.reasons
    if name != "sdp":  # the SDP's own SC reserve absorbs 2 % here
        assert not trust.feasible.all()
    assert isinstance(make_strategy(name, TRACK), CarLearner)


def test_reasons_carry_what_was_learnt():
    car = C.draw(C.load_profile("typical"), [0], TRACK.laps, 5)
    log = simulate(TRACK, _batch(SCEN[:1]), make_strategy("aecms", TRACK), explain=True, car=car)
    last = log.race(0)["reasons"][-1]
    assert abs(last["energy_bias_est"] - car.energy_bias[0]) < 3 * last["energy_bias_sd"] + 1e-3
    assert last["car_energy_margin_kwh"] > 0 and last["car_thermal_margin_c"] > 0
    assert last["s_soc"] is not None  # the inner A-ECMS's own reasons are still there


def test_finish_risk_is_validated():
    from fe_strategy_ros.core.validation import ConfigError

    with pytest.raises(ConfigError, match=r"baseline.finish_risk = 0.7: expected a number"):
        make_strategy("baseline", TRACK, finish_risk=0.7)


def test_pit_wall_is_warned_when_the_car_differs_from_the_model():
    from fe_strategy_ros.strategies.car_learner import car_warning

    s = make_strategy("baseline", TRACK)
    assert s.learnt() is None and car_warning(s.learnt()) == ""
    simulate(TRACK, _batch(SCEN[:1]), s)
    assert car_warning(s.learnt()) == ""  # the model's car: nothing to say
    car = C.draw(C.load_profile("exact", ["energy_bias=0.02"]), [0], TRACK.laps, 0)
    simulate(TRACK, _batch(SCEN[:1]), s, car=car)
    assert car_warning(s.learnt()).startswith("the car uses +2.0 % energy against the model")


def test_a_strategist_taking_over_mid_race_starts_from_what_the_car_reports():
    """A restarted strategist node sees lap 20 first: it takes the energy used from the report
    (not a full battery) and still finishes the race."""
    from fe_strategy_ros.core.race import OpenLoopStrategy

    n = TRACK.laps
    first = OpenLoopStrategy(np.full((1, n), 1.5), np.zeros((1, n)), np.zeros((1, n), int))
    late = make_strategy("baseline", TRACK)

    class Takeover:
        name = "takeover"

        def decide(self, track, obs):
            return (first if obs.lap < 20 else late).decide(track, obs)

    log = simulate(TRACK, _batch(SCEN[:1]), Takeover())
    assert log.feasible[0], log.reasons
    assert float(late._e.level[0]) == pytest.approx(TRACK.battery_kwh * (1 - log.soc[0, -2]),
                                                    abs=0.2)


def test_the_team_can_tell_it_what_it_already_knows():
    """'The car is using 2 % more than we modelled': with that prior the estimate starts there
    and the first laps already keep the energy for it."""
    car = C.draw(C.load_profile("exact", ["energy_bias=0.02"]), [0], TRACK.laps, 0)
    told = make_strategy("baseline", TRACK, energy_bias_prior=0.02)
    blind = make_strategy("baseline", TRACK)
    a = simulate(TRACK, _batch(SCEN[:1]), told, car=car)
    b = simulate(TRACK, _batch(SCEN[:1]), blind, car=car)
    assert told.learnt_history()[0][0] == pytest.approx(0.02, abs=2e-3)
    assert a.be_lap_kwh[0, 0] < b.be_lap_kwh[0, 0]  # it plans for the 2 % from lap 1
    assert a.feasible[0] and b.feasible[0]
    # '... to half a percent': the bias is as uncertain as that before lap 1, so the first
    # laps keep a smaller margin for it (the option's defaults are the learner's own)
    sure = make_strategy("baseline", TRACK, energy_bias_prior=0.02, energy_bias_prior_sd=0.005)
    c = simulate(TRACK, _batch(SCEN[:1]), sure, car=car)
    assert c.feasible[0] and c.be_lap_kwh[0, 1] > a.be_lap_kwh[0, 1]
    assert sure.learnt_history()[0][0] == pytest.approx(0.02, abs=2e-3)
    from fe_strategy_ros.strategies.options import CAR_OPTIONS

    defaults = {o.name: o.default for o in CAR_OPTIONS}
    assert (defaults["energy_bias_prior_sd"], defaults["heat_bias_prior_sd"]) == (
        CarPrior.energy_bias_sd, CarPrior.heat_bias_sd)


LATE_SC = [Scenario(26.0, ((s, n),)) for s, n in ((28, 4), (30, 4), (31, 3), (29, 5))]


@pytest.mark.parametrize("name", ["aecms", "baseline", "dp_policy"])
def test_the_default_sc_reserve_pays_for_a_late_safety_car(name):
    """A 3-5-lap SC in the last 8 laps runs every strategist that plans no SC flat; with its
    default reserve every race finishes, and the reasons say how much is held back: after lap
    20 the SC laps that 15 laps hold at the strategist's quantile (0.995 for A-ECMS: 7 laps,
    0.99: 6), none after the last lap."""
    batch = ScenarioBatch.from_scenarios(LATE_SC, TRACK.laps)
    bare = simulate(TRACK, batch, make_strategy(name, TRACK, sc_reserve_quantile=0.0))
    kept = simulate(TRACK, batch, make_strategy(name, TRACK), explain=True)
    assert not bare.feasible.any()
    assert kept.feasible.all(), kept.reasons
    reserve = [w["sc_reserve_kwh"] for w in kept.race(0)["reasons"]]
    extra = TRACK.safety_car.energy_kwh_per_lap - TRACK.be_lap_min_kwh
    laps = 7 if name == "aecms" else 6
    assert reserve[19] == pytest.approx(laps * extra, rel=1e-9)
    assert reserve[-1] == pytest.approx(0.0, abs=1e-12)  # no lap after the last
    assert f"SC reserve {laps * extra:.2f} kWh" in kept.race(0)["reasons"][19]["note"]


def test_the_sc_reserve_defaults_per_strategist_and_is_off_under_a_preset():
    def reserve(name, regs=None, **given):
        return make_strategy(name, TRACK, regs, **given).sc_reserve_quantile

    assert [reserve(n) for n in ("aecms", "baseline", "dp_policy", "sdp")] == [0.995, 0.99,
                                                                              0.99, 0.0]
    assert reserve("aecms", preset("s8")) == 0  # a preset prices an SC lap its own way
    assert reserve("aecms", preset("s8"), sc_reserve_quantile=0.9) == 0.9
    with pytest.raises(ConfigError, match="aecms.sc_reserve_quantile = 1"):
        make_strategy("aecms", TRACK, sc_reserve_quantile=1)


def test_the_sc_reserve_never_leaves_the_model_race_unfinishable():
    """After an SC has eaten the reserve the view keeps what the model needs to finish (the
    reserve is clipped), so the strategist still plans a race rather than none."""
    batch = ScenarioBatch.from_scenarios([Scenario(26.0, ((20, 6),))], TRACK.laps)
    log = simulate(TRACK, batch, make_strategy("baseline", TRACK, sc_reserve_quantile=0.9999),
                   explain=True)
    assert log.feasible.all()
    for k, why in enumerate(log.race(0)["reasons"]):
        assert why["energy_margin_kwh"] >= -1e-9, (k, why)


def test_energy_the_flag_would_waste_is_spent_on_the_last_laps():
    """BE moves no heat, so energy the laps after this one could not spend even at BE_max is
    spent now: with the SC reserve released on the last laps A-ECMS used to cross the line with
    about 3.7 kWh; raised to that floor it keeps less, is faster and still finishes."""
    batch = ScenarioBatch.from_scenarios([Scenario(26.0), Scenario(26.0, ((10, 3),))],
                                         TRACK.laps)
    ae = make_strategy("aecms", TRACK)
    ae.spend_at_flag = False
    kept = simulate(TRACK, batch, ae)
    spent = simulate(TRACK, batch, make_strategy("aecms", TRACK))
    assert spent.feasible.all() and kept.feasible.all()
    left_kept, left_spent = kept.race(0)["soc"][-1], spent.race(0)["soc"][-1]
    assert left_spent < left_kept - 0.01  # > 0.5 kWh less left at the flag
    assert (spent.race_time_s < kept.race_time_s - 1.0).all()
    assert spent.race(0)["be_lap_kwh"][-1] == pytest.approx(TRACK.be_lap_max_kwh)


def test_window_sc_laps_is_the_quantile_of_every_path():
    """The forward pass against brute force: every SC start / length path of a 5-lap race with
    a hazard per lap and periods of 1-2 laps, its probability and its SC laps in the last n."""
    import itertools

    from fe_strategy_ros.strategies.sc_reserve import window_sc_laps

    start_p, dur_p = np.array([0.3, 0.2, 0.25, 0.1, 0.4]), np.array([0.6, 0.4])
    for n in range(1, 6):
        dist = np.zeros(n + 1)
        # each lap of the window: green, or an SC starting with length d (when green before)
        for path in itertools.product((0, 1, 2), repeat=n):
            p, left, c, ok = 1.0, 0, 0, True
            for j, step in enumerate(path, start=5 - n):
                if left > 0:  # a period runs on: only "0" continues it
                    if step != 0:
                        ok = False
                        break
                    left, c = left - 1, c + 1
                elif step == 0:
                    p *= 1 - start_p[j]
                else:
                    p *= start_p[j] * dur_p[step - 1]
                    left, c = step - 1, c + 1
            if ok:
                dist[c] += p
        cdf = np.cumsum(dist)
        for q in (0.5, 0.9, 0.99):
            want = int(np.searchsorted(cdf, q - 1e-12))
            assert window_sc_laps(start_p, dur_p, q)[n] == want, (n, q, dist)


def test_an_sc_period_costs_the_energy_filter_nothing_it_had_learnt():
    """Under the paper's rules an SC lap draws the rules' deduction plus its driving energy x
    (1 + m): the filter predicts it instead of re-anchoring on the readings after it (which
    threw away what the laps before the SC had taught it)."""
    n = 64
    car = C.draw(C.load_profile("exact", ["energy_bias=0.02", "soc_sensor_sigma=0.002"]),
                 range(n), TRACK.laps, 3)
    s = make_strategy("baseline", TRACK)
    assert s.neutral_energy_known and not make_strategy(
        "baseline", TRACK, regulations=preset("s6")).neutral_energy_known
    simulate(TRACK, _batch([Scenario(26.0, ((4, 5),))] * n), s, car=car)
    err_pct = 100 * np.abs(s.learnt_history()[11] - 0.02)
    # the noisy SOC sensor's floor; re-anchoring after the SC laps gave 1.28 % here
    assert np.median(err_pct) < 0.9


def test_a_car_needing_less_than_the_model_still_pays_the_rules_sc_deduction():
    """The model view scales energy by 1 / (1 + m), so on a car needing 2.5 % less it prices an
    SC lap's deduction 2.5 % low; the learner holds that back for the SC laps to come (this
    race ran flat, SOC -0.002, when it did not)."""
    car = C.draw(C.load_profile("exact", ["energy_bias=-0.025"]), range(1), TRACK.laps, 0)
    s = make_strategy("sdp", TRACK)
    log = simulate(TRACK, _batch([Scenario(26.0, ((21, 6), (32, 4)))]), s, car=car)
    assert log.feasible[0], log.reasons[0]


def test_a_parameter_set_mid_race_keeps_what_was_learnt():
    """The strategist node rebuilds its strategist when a parameter is set. The new one learns
    the race so far again (``continue_race``): with a new prior it knows the car exactly as if
    the prior had been given before lap 1; rebuilt without that (the node before this), it
    knew nothing of the 10 laps driven."""
    from fe_strategy_ros.core.race import OpenLoopStrategy

    n = TRACK.laps
    car = C.draw(C.load_profile("typical"), [0, 1], n, 3)
    scen = _batch(SCEN[:2])
    plan = OpenLoopStrategy(np.full((2, n), 1.45), np.zeros((2, n)), np.zeros((2, n), int))

    def learner(**prior):  # commands that do not depend on what it learnt: the same laps
        return CarLearner(plan, spend_at_flag=False, prior=CarPrior(**prior))

    class Rebuilt:  # the node: its parameter set before lap 11
        name = "rebuilt"

        def __init__(self, new, carry):
            self.now, self.new, self.carry = learner(), new, carry

        def decide(self, track, obs):
            if obs.lap == 11:
                if self.carry:
                    self.new.continue_race(track, self.now)
                self.now = self.new
            return self.now.decide(track, obs)

    told = learner(energy_bias_mean=0.02)
    simulate(TRACK, scen, told, car=car)
    kept = Rebuilt(learner(energy_bias_mean=0.02), carry=True)
    simulate(TRACK, scen, kept, car=car)
    for a, b in zip(kept.now.learnt_history(), told.learnt_history(), strict=True):
        assert np.array_equal(a, b)
    assert np.array_equal(kept.now._e.level, told._e.level)
    assert np.array_equal(kept.now._t.bias, told._t.bias)
    # the same with a learner that raced another car before (nothing of it carries over)
    used = learner(energy_bias_mean=0.02)
    simulate(TRACK, scen, used, car=C.draw(C.load_profile("typical"), [5, 6], n, 3))
    again = Rebuilt(used, carry=True)
    simulate(TRACK, scen, again, car=car)
    assert np.array_equal(again.now._e.bias, told._e.bias)
    lost = Rebuilt(learner(energy_bias_mean=0.02), carry=False)
    simulate(TRACK, scen, lost, car=car)
    assert len(lost.now.learnt_history()) == len(told.learnt_history()) - 10
    assert not np.allclose(lost.now._e.bias, told._e.bias, atol=1e-4)
    # not a learner in a race (the first decision yet to come, or no learner): nothing to take
    fresh = learner()
    fresh.continue_race(TRACK, plan)
    fresh.continue_race(TRACK, learner())
    assert fresh._e is None
