"""What-if replay: a recorded race's conditions re-run with another strategist.

The conditions are what no strategist chooses: the track, T0 (the grid CarState's battery
temperature) and the laps run behind the safety car as they happened (CarState
``safety_car_last_lap``). The replay drives the same plant under them, and the report sets it
beside the recorded race lap by lap, with the clairvoyant DP of the same conditions as the bound:
eq. 3 with mu_SC = 1 (:func:`.montecarlo.race_time_track`), the least race time a strategist
knowing the SC laps in advance could reach on the DP grid. Time won is measured against the
recorded race; each race's gap against that bound. A race that does not finish is reported as
such, never dropped: its time is not compared as if it had.

Under the rules the race was run with (CarState ``regulations``: the track's own, or a preset
applied to it): the replay and the bound run them too, so a timed race may end on another lap.
Races of different lengths are not compared on time (a timed race is won on distance).
"""

from __future__ import annotations

import numpy as np

from fe_strategy_ros.core import race_rules, record
from fe_strategy_ros.core.plant import end_of_race_check
from fe_strategy_ros.core.race import simulate
from fe_strategy_ros.core.regulations import PRESETS, Regulations, for_track
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch, periods_of
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.solvers.dp import DPGrid, solve
from fe_strategy_ros.strategies import registry
from fe_strategy_ros.studies.montecarlo import race_time_track


def rules_of(track: Track, race: dict) -> Regulations:
    """The rules the recorded race ran under: the track's, or a preset on this track."""
    name = race.get("regulations") or "paper"
    if name == track.regulations.name:
        return track.regulations
    if name in PRESETS:
        return for_track(name, track.regulations)
    raise ConfigError(f"regulations = {name!r}: the recording's race format is neither this "
                      f"track's ({track.regulations.name}) nor a preset "
                      f"({', '.join(PRESETS)}); pass the race's track (--track)")


def conditions(track: Track, race: dict, regs: Regulations | None = None) -> Scenario:
    """The recorded race's scenario: T0 and its SC laps (ConfigError if not this track's)."""
    regs = regs or track.regulations
    laps = len(race["lap_time_s"])
    if regs.length.fixed and laps != race_rules.base_laps(track, regs):
        raise ConfigError(f"track = {track.name}: has {track.laps} laps but the recording has "
                          f"{laps}; pass the race's track (--track)")
    most = race_rules.horizon_laps(track, regs)
    if laps > most:
        raise ConfigError(f"track = {track.name}: at most {most} laps under {regs.name}, but "
                          f"the recording has {laps}; pass the race's track (--track)")
    return Scenario(float(race["battery_temp_c"][0]),
                    periods_of(race["safety_car"])).validate(laps)


def with_feasibility(track: Track, race: dict) -> dict:
    """A recorded race with ``feasible`` known (a car_state-only recording has none)."""
    if race.get("feasible") is not None:
        return race
    ok, why = end_of_race_check(track, race["soc"][-1], race["battery_temp_c"][-1])
    return {**race, "feasible": bool(ok[0]), "infeasible_reason": why[0]}


def recorded_profile(track: Track, meta: dict, notes: list | None = None):
    """The real car the recording raced, as data: ``(CarProfile, seed)``; None: the model's
    car (or none recorded). The resolved profile (``car_profile_json``) is checked as a
    profile file is; a bag that records only a name (from before the resolved profile was
    recorded) names a shipped profile. No file is ever opened from a bag. Where the name is a
    shipped profile that differs from the resolved one, the resolved one wins and ``notes``
    gets one line saying so."""
    from fe_strategy_ros.core import car as car_model
    from fe_strategy_ros.core.validation import printable

    meta = meta or {}
    name, text = meta.get("car_profile"), meta.get("car_profile_json")
    if not name and not text:
        return None
    names = car_model.profile_names()
    field = "bag fe_strategy_race.car_profile"
    if text:
        prof = car_model.profile_from_json(text, f"{field}_json")
        if prof.track is not None and prof.track != track.name:
            raise ConfigError(f"{field}_json.track = {printable(prof.track, 80)!r}: the race "
                              f"runs on {track.name!r} (a car profile belongs to its track's "
                              f"car)")
        if name and str(name) in names:
            shipped = car_model.load_profile(str(name))
            if shipped != prof and notes is not None:
                notes.append(f"{field} = {str(name)!r}, but {field}_json records another car "
                             f"({_differences(shipped, prof)}): replaying {field}_json")
    elif str(name) not in names:  # a bag names a shipped profile, never a file to open
        raise ConfigError(f"{field} = {printable(name, 80)!r}: not a shipped car profile, "
                          f"expected one of {', '.join(names)}")
    raw_seed = str(meta.get("car_seed", "0"))
    if not raw_seed.isdigit() or int(raw_seed) >= 2**31:
        raise ConfigError(f"bag fe_strategy_race.car_seed = {printable(raw_seed, 40)!r}: "
                          f"expected an integer in [0, 2147483647]")
    if not text:
        prof = car_model.load_profile(str(name), track=track.name)
    return prof, int(raw_seed)


def _differences(a, b, most: int = 3) -> str:
    """``sigma_e 0.01 -> 0.02, ...``: the fields where profile ``b`` differs from ``a``."""
    from fe_strategy_ros.core.validation import printable

    da, db = a.as_dict(), b.as_dict()
    diff = [f"{k} {printable(da[k], 40)} -> {printable(db[k], 40)}" for k in da
            if k not in ("name", "description") and da[k] != db[k]]
    more = f", {len(diff) - most} more" if len(diff) > most else ""
    return ", ".join(diff[:most]) + more if diff else "its name or description"


def draw_recorded(track: Track, profile, seed: int, regs: Regulations | None = None):
    """The car of ``profile`` and ``seed`` drawn again as the plant drew it (race 0 of the
    seed, over the race's horizon); None for the model itself."""
    from fe_strategy_ros.core import car as car_model

    if profile.is_exact:
        return None
    return car_model.draw(profile, [0], race_rules.horizon_laps(track, regs or
                                                                track.regulations), seed)


def recorded_car(track: Track, meta: dict, regs: Regulations | None = None,
                 notes: list | None = None):
    """The real car the recording raced (:func:`recorded_profile`), drawn again as the plant
    drew it; None: the model's car (or none recorded)."""
    rec = recorded_profile(track, meta, notes)
    return None if rec is None else draw_recorded(track, *rec, regs)


def replay_offline(track: Track, scenario: Scenario, strategist: str,
                   options: dict | None = None, regs: Regulations | None = None,
                   car=None) -> dict:
    """The race under ``strategist`` (core.race.simulate) on ``car`` (the recorded real car;
    None: the model's), with its reasons per lap."""
    regs = regs or track.regulations
    strategy = registry.make_strategy(strategist, track, regulations=regs, **(options or {}))
    batch = ScenarioBatch.from_scenarios([scenario], race_rules.horizon_laps(track, regs))
    return simulate(track, batch, strategy, explain=True, regulations=regs, car=car).race(0)


def bound(track: Track, scenario: Scenario, grid: str | DPGrid = "paper",
          regs: Regulations | None = None, car=None) -> dict:
    """The clairvoyant DP (mu_SC = 1) of the conditions (on ``car``: the ex-post bound of that
    car): the race dict, or why there is none."""
    res = solve(race_time_track(track), scenario, grid, regulations=regs or track.regulations,
                car=car)
    if not res.feasible:
        return {"strategy": "dp (clairvoyant, mu_SC = 1)", "feasible": False,
                "infeasible_reason": res.reason, "race_time_s": float("nan")}
    race = res.log.race(0)
    race["strategy"] = "dp (clairvoyant, mu_SC = 1)"
    return race


def _summary(race: dict, ref: dict) -> dict:
    out = {"strategy": race.get("strategy", ""), "race_time_s": race["race_time_s"],
           "laps_run": len(race["lap_time_s"]),
           "feasible": race["feasible"], "infeasible_reason": race.get("infeasible_reason", "")}
    if race["feasible"] and ref["feasible"] and out["laps_run"] == len(ref["lap_time_s"]):
        out["gap_to_bound_s"] = race["race_time_s"] - ref["race_time_s"]
        out["gap_to_bound_pct"] = out["gap_to_bound_s"] / ref["race_time_s"] * 100.0
    elif race["feasible"] and ref["feasible"]:  # a timed race: fewer laps than the bound
        out["laps_vs_bound"] = out["laps_run"] - len(ref["lap_time_s"])
    return out


def per_lap(recorded: dict, replayed: dict) -> list[dict]:
    """One row per lap: both races' controls and states (the record's plotted series), and the
    replay's cumulative gain (laps one race did not run are None: a timed race may end on
    another lap)."""
    lap_keys = [s.name for s in record.PLOTTED if s.per == record.LAP]
    state_keys = [s.name for s in record.PLOTTED if s.per == record.STATE]
    n_rec, n_rep = len(recorded["lap_time_s"]), len(replayed["lap_time_s"])
    gain = np.cumsum(recorded["lap_time_s"][:n_rep]) - np.cumsum(replayed["lap_time_s"][:n_rec])
    rows = []
    for k in range(max(n_rec, n_rep)):
        sc = recorded["safety_car"] if k < n_rec else replayed["safety_car"]
        row = {"lap": k + 1, "safety_car": bool(sc[k])}
        for tag, race, n in (("recorded", recorded, n_rec), ("replay", replayed, n_rep)):
            for key in lap_keys:
                v = race[key][k] if k < n else None
                row[f"{tag}_{key}"] = None if v is None else record.BY_NAME[key].to_json([v])[0]
            for key in state_keys:
                row[f"{tag}_{key}"] = race[key][k + 1] if k < n else None
        row["replay_gain_s"] = float(gain[k]) if k < len(gain) else None
        rows.append(row)
    return rows


def compare(track: Track, scenario: Scenario, recorded: dict, replayed: dict,
            dp: dict) -> dict:
    """The side-by-side report (JSON-ready)."""
    recorded = with_feasibility(track, recorded)
    both = recorded["feasible"] and replayed["feasible"]
    same_laps = len(recorded["lap_time_s"]) == len(replayed["lap_time_s"])
    won = recorded["race_time_s"] - replayed["race_time_s"] if both and same_laps else None
    return {
        "track": track.name, "t0_c": scenario.t0_c,
        "sc_periods": [list(p) for p in scenario.sc_periods],
        "regulations": recorded.get("regulations") or "paper",
        "bound": "clairvoyant DP of these conditions, mu_SC = 1 (least race time knowing the "
                 "SC laps in advance), under the same rules",
        "recorded": _summary(recorded, dp), "replay": _summary(replayed, dp),
        "dp": {**{k: dp[k] for k in ("strategy", "race_time_s", "feasible", "infeasible_reason")},
               "laps_run": len(dp["lap_time_s"]) if dp["feasible"] else None},
        "time_won_s": won,
        "verdict": verdict(recorded, replayed, won),
        "laps": per_lap(recorded, replayed),
    }


def verdict(recorded: dict, replayed: dict, won: float | None) -> str:
    """One honest line: who was faster, by how much, or who did not finish."""
    a, b = recorded.get("strategy") or "recorded", replayed.get("strategy") or "replay"
    unfinished = [n for n, r in ((a, recorded), (b, replayed)) if not r["feasible"]]
    if won is None and unfinished:
        return f"not comparable on time: {' and '.join(unfinished)} did not finish"
    if won is None:
        n_a, n_b = len(recorded["lap_time_s"]), len(replayed["lap_time_s"])
        return (f"{b} runs {n_b} laps, {a} {n_a}: {b} {'wins' if n_b > n_a else 'loses'} on "
                f"distance (a timed race is won on laps, not compared on time)")
    if abs(won) < 1e-9:
        return f"{b} drives the same race time as {a}"
    return (f"{b} {'wins' if won > 0 else 'loses'} {abs(won):.3f} s against {a} "
            f"({abs(won) / recorded['race_time_s'] * 100:.3f} % of the recorded race time)")
