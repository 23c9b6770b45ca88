"""Exact contracts of the core model, written to kill the mutants that survived the first mutation
run (docs/architecture.md): attack-mode bookkeeping, command sanitising, the SC lap, the
end-of-race slack, scenario validation bounds, mu_SC weights, the random SC generator's
statistics and the safety layer's caps."""

import numpy as np
import pytest

from fe_strategy_ros.core import attack, plant
from fe_strategy_ros.core.plant import Command, CommandFlag
from fe_strategy_ros.core.scenarios import Scenario, ScenarioDistribution, sc_weights
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.strategies.aecms import safety

TRACK = load_track("marrakesh")
RULES = TRACK.attack
N = TRACK.laps


# -- attack mode ------------------------------------------------------------------------------
def test_attack_laps_left_through_an_activation():
    used = np.zeros(1, np.int64)
    phase = np.zeros(1, np.int64)
    seen = []
    for am in (1, 2, 2):
        phase, used = attack.transition(RULES, phase, used, np.array([am]), np.array([False]))
        assert phase.dtype == np.int64 and used.dtype == np.int64
        seen.append(int(attack.attack_laps_left(RULES, phase)[0]))
    # activated: 2 attack laps to come; after one: 1; after two: free (0)
    assert seen == [2, 1, 0] and used.tolist() == [1]


def test_allowed_am_table():
    phase = np.array([0, 1, 2, 0, 0])
    used = np.array([0, 1, 1, 2, 0])
    ok = attack.allowed_am(RULES, 10, phase, used, np.zeros(5, bool))
    assert ok.shape == (5, 3)
    assert ok.tolist() == [
        [True, True, False],   # free: normal or activate
        [False, False, True],  # activated last lap: must attack
        [True, False, True],   # one attack lap done (min 1): stop or go on
        [True, False, False],  # both activations used
        [True, True, False],
    ]
    ok_sc = attack.allowed_am(RULES, 10, phase, used, np.ones(5, bool))
    assert ok_sc.tolist() == [[True, False, False]] * 5  # SC lap: AM 0 only
    early = attack.allowed_am(RULES, RULES.first_lap - 1, phase[:1], used[:1], np.zeros(1, bool))
    assert early.tolist() == [[True, False, False]]


def test_resolve_am_refuses_values_outside_0_to_2():
    phase = np.array([2, 0, 0])
    am, _, _, corrected = attack.resolve_am(RULES, 10, phase, np.array([1, 0, 0]),
                                            np.array([3, -1, 0]), np.zeros(3, bool))
    assert am.tolist() == [0, 0, 0] and corrected.tolist() == [True, True, False]
    am, ph, _, corrected = attack.resolve_am(RULES, 10, np.array([1]), np.array([1]),
                                             np.array([0]), np.array([True]))
    assert am.tolist() == [0] and ph.tolist() == [attack.PHASE_FREE] and not corrected[0]


# -- plant --------------------------------------------------------------------------------------
@pytest.mark.parametrize("field", ["be_lap_kwh", "thermal_mode", "attack_mode"])
def test_each_non_finite_field_alone_is_replaced_and_flagged(field):
    values = {"be_lap_kwh": 1.5, "thermal_mode": 1.0, "attack_mode": 0.0}
    values[field] = np.nan
    clean, flags = plant.sanitize(TRACK, Command(*(np.array([values[k]]) for k in values)), 1)
    assert flags[0] & CommandFlag.NAN_REPLACED
    assert clean.be_lap_kwh[0] == (TRACK.be_lap_min_kwh if field == "be_lap_kwh" else 1.5)
    assert clean.thermal_mode[0] == (TRACK.thermal_mode_max if field == "thermal_mode" else 1.0)
    assert clean.attack_mode.dtype == np.int64 and clean.attack_mode[0] == 0


def test_out_of_range_commands_are_clamped_at_both_ends():
    cmd = Command(np.array([0.5, 3.0]), np.array([-1.0, 7.0]), np.array([1.5, 5.0]))
    clean, flags = plant.sanitize(TRACK, cmd, 2)
    assert clean.be_lap_kwh.tolist() == [TRACK.be_lap_min_kwh, TRACK.be_lap_max_kwh]
    assert clean.thermal_mode.tolist() == [TRACK.thermal_mode_min, TRACK.thermal_mode_max]
    assert clean.attack_mode.tolist() == [0, 0]
    want = CommandFlag.BE_CLAMPED | CommandFlag.TM_CLAMPED | CommandFlag.AM_CORRECTED
    assert all(int(f) == int(want) for f in flags)


def test_lap_step_weighted_cost_am_last_and_the_sc_lap_record():
    st = plant.initial_state(TRACK, [25.0, 25.0])
    cmd = Command(np.array([1.6, 1.6]), np.array([2.0, 2.0]), np.array([0, 0]))
    r = plant.lap_step(TRACK, st, cmd, np.array([False, True]), weight=0.5)
    t_race = TRACK.lap_time(1.6, 2.0)
    assert r.state.race_time_s.tolist() == [t_race, TRACK.safety_car.lap_time_s]
    assert r.state.weighted_cost_s.tolist() == [0.5 * t_race, 0.5 * TRACK.safety_car.lap_time_s]
    assert r.state.am_last.tolist() == [0, 0]
    # the SC lap records what it did: the SC energy and TM 0, not the ignored command
    assert r.applied.be_lap_kwh.tolist() == [1.6, TRACK.safety_car.energy_kwh_per_lap]
    assert r.applied.thermal_mode.tolist() == [2.0, 0.0]
    st2 = plant.lap_step(TRACK, plant.initial_state(TRACK, [25.0]),
                         Command(np.array([1.5]), np.array([1.0]), np.array([0])), False).state
    r2 = plant.lap_step(TRACK, st2, Command(np.array([1.5]), np.array([1.0]), np.array([0])),
                        False)
    st3 = plant.lap_step(TRACK, r2.state, Command(np.array([1.5]), np.array([1.0]),
                                                  np.array([1])), False).state
    assert st3.am_last.tolist() == [1]


def test_end_of_race_slack_is_inclusive_and_reasons_are_joined():
    ok, why = plant.end_of_race_check(
        TRACK, np.array([-plant.SOC_TOLERANCE, -0.2]),
        np.array([TRACK.battery_temp_max_c + plant.TEMP_TOLERANCE_C, 70.0]))
    assert ok.tolist() == [True, False]
    assert why[0] == "" and "; " in why[1] and "SOC(N)" in why[1] and "T(N)" in why[1]


# -- scenarios ----------------------------------------------------------------------------------
@pytest.mark.parametrize("t0", [-30.0, 80.0])
def test_t0_bounds_are_inclusive(t0):
    Scenario(t0).validate(N)


@pytest.mark.parametrize("t0", [-30.01, 80.01, float("nan")])
def test_t0_outside_the_bounds_is_refused(t0):
    with pytest.raises(ConfigError, match="t0_c = "):
        Scenario(t0).validate(N)


def test_sc_period_bounds():
    Scenario(25.0, ((N, 1),)).validate(N)  # an SC on the last lap only
    Scenario(25.0, ((5, 1), (6, 2))).validate(N)  # back to back periods
    for periods, field in ((((5, 0),), "laps = 0"), (((5, 3), (7, 1)), "overlaps"),
                           (((0, 1),), "start_lap = 0")):
        with pytest.raises(ConfigError, match=field):
            Scenario(25.0, periods).validate(N)


def test_sc_weights_batched_per_race():
    mask = np.zeros((2, 6), bool)
    mask[0, 3:5] = True
    w = sc_weights(mask, 0.3)
    assert w.tolist() == [[0.3, 0.3, 0.3, 1, 1, 1], [1] * 6]


def test_random_sc_generator_statistics():
    """Over 4000 draws: no SC starts on the last lap or overruns the flag, starts fall in the
    race-progress bins with the configured shares, lap 1 has its share, no SC is shorter than
    the shortest length with a probability, gaps exceed min_gap_laps."""
    dist = ScenarioDistribution()
    scen = dist.sample(np.random.default_rng(3), 4000, N)
    starts, n_per = [], []
    for s in scen:
        assert 20.0 <= s.t0_c <= 30.0 and round(s.t0_c, 2) == s.t0_c
        n_per.append(len(s.sc_periods))
        for (a, la), (b, _lb) in zip(s.sc_periods, s.sc_periods[1:], strict=False):
            assert b - (a + la - 1) > dist.min_gap_laps
        for start, laps in s.sc_periods:
            assert 1 <= start <= N - 1 and start + laps - 1 <= N
            assert laps >= 2 or start + laps - 1 == N  # P(1-lap SC) = 0 unless cut at the flag
            starts.append(start)
    starts = np.array(starts)
    share_lap1 = np.mean(starts == 1)
    p = np.concatenate([[dist.p_start_lap1], dist.start_bins_p])
    p = p / p.sum()
    # (a second period drawn on lap 1 is redrawn: the share comes out a little under p[0];
    # 3.7 standard errors of 0.0091 under it for this seed)
    assert starts.size == 2807 and int((starts == 1).sum()) == 910
    assert p[0] - 0.045 < share_lap1 < p[0]
    later = starts[starts > 1]
    # bin of a start s >= 2: floor((s - 1) / N * 5) (the generator draws u in a bin, s = u + 1)
    bins = np.clip(((later - 1) / N * 5).astype(int), 0, 4)
    counts = np.bincount(bins, minlength=5)
    assert counts.tolist() == [354, 407, 267, 581, 288]  # seed 3: exact
    np.testing.assert_allclose(counts / starts.size, p[1:], atol=0.02)  # redraws shift some
    n_counts = np.bincount(n_per, minlength=4)
    assert n_counts.tolist() == [1840, 1640, 393, 127]
    np.testing.assert_allclose(n_counts / len(n_per),
                               np.asarray(dist.n_periods_p) / sum(dist.n_periods_p), atol=0.006)


# -- safety layer -------------------------------------------------------------------------------
def test_forced_attack_laps_exact():
    phase = np.array([0, 1, 2])
    assert safety.forced_attack_laps(TRACK, 10, phase, 0).tolist() == [0, 0, 0]
    assert safety.forced_attack_laps(TRACK, 10, phase, 1).tolist() == [RULES.min_laps] * 3
    # AM 2 from the activated phase completes the one required lap; later nothing is forced
    assert safety.forced_attack_laps(TRACK, 10, phase, 2).tolist() == [0, 0, 0]
    # no lap is forced past the flag
    assert safety.forced_attack_laps(TRACK, N, phase, 1).tolist() == [0, 0, 0]


def test_caps_exact_on_a_racing_lap_and_an_sc_lap():
    soc, temp = np.array([0.4, 0.4, 0.05]), np.array([40.0, 40.0, 40.0])
    lap = 20
    laps_after = N - lap
    cap_s, cap_t = safety.caps(TRACK, lap, soc, temp, np.zeros(3, int),
                               np.array([False, True, True]))
    assert cap_s.shape == cap_t.shape == (3, 3)
    need_kwh = laps_after * TRACK.be_lap_min_kwh
    assert cap_s[0, 0] == pytest.approx((0.4 * TRACK.battery_kwh - need_kwh) / TRACK.battery_kwh,
                                        rel=1e-12)
    h = TRACK.min_heating_c_per_lap
    assert cap_t[0, 0] == pytest.approx(TRACK.battery_temp_max_c - 40.0 - laps_after * h,
                                        rel=1e-12)
    # SC lap: the command is ignored; the race is lost only if the SC lap's energy plus the rest
    # at BE_min exceeds what is left
    left_kwh = 0.4 * TRACK.battery_kwh - TRACK.safety_car.energy_kwh_per_lap - need_kwh
    assert left_kwh > 0 and np.all(cap_s[1] == np.inf) and np.all(cap_t[1:] == np.inf)
    assert np.all(cap_s[2] == -np.inf)  # 2.6 kWh cannot pay for the SC lap and 15 laps
    be, tm = safety.safest_command(TRACK, 2)
    assert be.tolist() == [TRACK.be_lap_min_kwh] * 2 and tm.tolist() == [TRACK.thermal_mode_max] * 2


# -- A-ECMS candidate minimisation with the safety caps -------------------------------------
@pytest.mark.parametrize("cross_s", [0.0, 0.4])
def test_capped_minimum_is_the_brute_force_minimum_over_the_allowed_candidates(cross_s):
    """minimise(..., caps) returns, per race and mode, the cheapest candidate whose depletion and
    heating are within the caps (both the separable fast path and the full-grid path), +inf
    where none is allowed; ``mode`` restricts the work to one mode."""
    from test_aecms import with_cross_term

    from fe_strategy_ros.strategies.aecms.controller import CandidateGrid

    track = with_cross_term(TRACK, cross_s)
    grid = CandidateGrid.build(track, 17, 13)
    assert grid.separable == (cross_s == 0.0)
    rng = np.random.default_rng(9)
    n = 4200  # more than one block of races on both paths (512 full grid, 4096 separable)
    lam, mu = rng.uniform(80.0, 400.0, n), rng.uniform(0.0, 8.0, n)
    cap_s = rng.uniform(grid.dsoc.min() - 0.002, grid.dsoc.max(), (n, 2))
    cap_t = rng.uniform(grid.dtemp_c.min() - 0.05, grid.dtemp_c.max(), (n, 2))
    idx, val = grid.minimise(lam, mu, cap_dsoc=cap_s, cap_dtemp_c=cap_t)
    assert idx.shape == val.shape == (n, 2)
    for m in (0, 1):
        score = (grid.f_s[m][None] + lam[:, None] * grid.dsoc[m][None]
                 + mu[:, None] * grid.dtemp_c[m][None])
        allowed = (grid.dsoc[m][None] <= cap_s[:, m:m + 1]) & (grid.dtemp_c[m][None]
                                                                <= cap_t[:, m:m + 1])
        best = np.where(allowed, score, np.inf).min(axis=1)
        none = ~allowed.any(axis=1)
        assert none.any() and (~none).any()
        assert np.all(np.isinf(val[none, m]))
        ok = ~none
        got = idx[ok, m]
        assert np.all(allowed[ok][np.arange(ok.sum()), got]), "a capped candidate was chosen"
        np.testing.assert_allclose(val[ok, m], score[ok][np.arange(ok.sum()), got], rtol=1e-12)
        assert np.all(val[ok, m] - best[ok] <= 2e-4 * np.abs(best[ok]))
    i1, v1 = grid.minimise(lam, mu, mode=1, cap_dsoc=cap_s, cap_dtemp_c=cap_t)
    assert np.all(np.isinf(v1[:, 0]))
    np.testing.assert_array_equal(i1[:, 1], idx[:, 1])


def test_candidate_grid_needs_two_points_per_axis():
    from fe_strategy_ros.strategies.aecms.controller import CandidateGrid

    CandidateGrid.build(TRACK, 2, 2)
    for n_be, n_tm in ((1, 5), (5, 1)):
        with pytest.raises(ValueError, match="at least 2"):
            CandidateGrid.build(TRACK, n_be, n_tm)


@pytest.mark.parametrize("which", ["dsoc", "dtemp"])
def test_one_cap_alone_is_applied_and_a_cap_equal_to_a_candidate_allows_it(which):
    from fe_strategy_ros.strategies.aecms.controller import CandidateGrid

    grid = CandidateGrid.build(TRACK, 9, 7)
    n = 5
    lam, mu = np.full(n, 60.0), np.full(n, 0.5)  # cheap energy: the unconstrained pick is BE max
    free_idx, _ = grid.minimise(lam, mu)
    axis = grid.be_axis_dsoc if which == "dsoc" else grid.tm_axis_dtemp_c
    values = np.sort(np.unique(axis[0]))
    cap = np.full((n, 2), values[len(values) // 2])  # exactly a candidate's value
    kw = {"cap_dsoc": cap} if which == "dsoc" else {"cap_dtemp_c": cap}
    idx, val = grid.minimise(lam, mu, **kw)
    used = grid.dsoc if which == "dsoc" else grid.dtemp_c
    assert np.all(used[0][idx[:, 0]] <= cap[:, 0])
    assert np.all(np.isfinite(val[:, 0]))
    if which == "dsoc":
        assert np.all(used[0][idx[:, 0]] == cap[:, 0])  # the equal candidate is allowed, and best
        assert np.all(idx[:, 0] != free_idx[:, 0])


def test_forced_laps_and_allowed_am_when_two_attack_laps_are_compulsory():
    from dataclasses import replace

    track = TRACK.with_changes(attack=replace(RULES, min_laps=2))
    phase = np.array([0, 1, 2])
    assert safety.forced_attack_laps(track, 10, phase, 1).tolist() == [2, 2, 2]
    # from the activated phase an attack lap leaves one more compulsory; after it, none
    assert safety.forced_attack_laps(track, 10, phase, 2).tolist() == [1, 1, 0]
    ok = attack.allowed_am(track.attack, 10, phase, np.array([0, 1, 1]), np.zeros(3, bool))
    assert ok[:, 0].tolist() == [True, False, False]  # one attack lap done of 2: go on
    assert ok[:, 2].tolist() == [False, True, True]


def test_sc_reserve_kwh_exact():
    extra = TRACK.safety_car.energy_kwh_per_lap - TRACK.be_lap_min_kwh
    got = plant.sc_reserve_kwh(TRACK, np.array([0, 2, 10]), 3)
    np.testing.assert_allclose(got, np.array([0, 2, 3]) * extra, rtol=1e-12)
    assert np.all(plant.sc_reserve_kwh(TRACK, np.array([5]), -2) == 0)


def test_initial_state_and_command_defaults():
    st = plant.initial_state(TRACK, [21.0, 27.0])
    for name in ("race_time_s", "weighted_cost_s", "energy_used_kwh"):
        assert getattr(st, name).tolist() == [0.0, 0.0]
    for name in ("am_phase", "am_used", "am_last"):
        assert getattr(st, name).dtype == np.int64 and getattr(st, name).tolist() == [0, 0]
    assert st.soc.tolist() == [1.0, 1.0] and st.battery_temp_start_c.tolist() == [21.0, 27.0]
    assert plant.Command.constant(2, 1.5, 1.0).attack_mode.tolist() == [0, 0]


def test_caps_on_an_sc_lap_that_the_rest_could_pay_for_but_not_the_sc_lap():
    lap = 20
    need_kwh = (N - lap) * TRACK.be_lap_min_kwh
    soc = np.array([(need_kwh + 1.0) / TRACK.battery_kwh])  # 1 kWh spare < the SC lap's 2.11
    cap_s, _ = safety.caps(TRACK, lap, soc, np.array([40.0]), np.zeros(1, int), np.array([True]))
    assert np.all(cap_s == -np.inf)


def test_scenario_validation_flag_and_types():
    with pytest.raises(ConfigError, match="past the flag"):
        Scenario(25.0, ((N, 2),)).validate(N)
    with pytest.raises(ConfigError, match="past the flag"):
        Scenario(25.0, ((30, 10),)).validate(N)
    for bad in ("x", True):
        with pytest.raises(ConfigError, match="t0_c = "):
            Scenario(bad).validate(N)


def test_batch_repeat_and_paper_names():
    from fe_strategy_ros.core.scenarios import ScenarioBatch, paper_scenarios

    scen = paper_scenarios()
    assert [s.name for s in scen[:2]] == ["T0=22C noSC", "T0=22C SC7-9"]
    batch = ScenarioBatch.from_scenarios(scen[:3], N)
    rep = batch.repeat(2)
    assert rep.scenarios == tuple(scen[:3]) * 2 and rep.sc.shape == (6, N)


def test_sc_generator_options_and_rare_values():
    """Lengths are cut at max_duration_laps; probabilities need not be normalised; T0 keeps two
    decimals; starts on lap 2 and lap N - 1 and 2-lap gaps do occur."""
    dist = ScenarioDistribution(max_duration_laps=3, n_periods_p=(1.0, 1.0, 1.0, 0.0),
                                start_bins_p=(2.0, 2.0, 2.0, 2.0, 2.0), p_start_lap1=1.0)
    scen = dist.sample(np.random.default_rng(4), 3000, N)
    lengths = [n for s in scen for _, n in s.sc_periods]
    assert max(lengths) == 3
    n_p = np.bincount([len(s.sc_periods) for s in scen], minlength=4) / len(scen)
    np.testing.assert_allclose(n_p, [1 / 3, 1 / 3, 1 / 3, 0], atol=0.04)
    t0 = np.array([s.t0_c for s in scen])
    assert np.mean(t0 != np.round(t0)) > 0.9
    starts = [a for s in scen for a, _ in s.sc_periods]
    assert 2 in starts and N - 1 in starts
    gaps = [b[0] - (a[0] + a[1] - 1) for s in scen for a, b in zip(s.sc_periods,
                                                                    s.sc_periods[1:],
                                                                    strict=False)]
    assert min(gaps) == 2


def test_lap_step_weight_defaults_to_one():
    st = plant.initial_state(TRACK, [25.0])
    r = plant.lap_step(TRACK, st, Command(np.array([1.5]), np.array([1.0]), np.array([0])), False)
    assert r.state.weighted_cost_s.tolist() == r.state.race_time_s.tolist()
