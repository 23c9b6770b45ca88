"""What-if replay (issue 11): a recorded race's conditions re-run with another strategist.

The conditions are what no strategist chooses: the track, T0 (the grid CarState's battery
temperature) and the laps run behind the safety car as they happened (CarState
``safety_car_last_lap``). The replay drives the same plant under them, and the report sets it
beside the recorded race lap by lap, with the clairvoyant DP of the same conditions as the bound:
eq. 3 with mu_SC = 1 (:func:`.montecarlo.race_time_track`), the least race time a strategist
knowing the SC laps in advance could reach on the DP grid. Time won is measured against the
recorded race; each race's gap against that bound. A race that does not finish is reported as
such, never dropped: its time is not compared as if it had.
"""

from __future__ import annotations

import numpy as np

from fe_strategy_ros.core.plant import end_of_race_check
from fe_strategy_ros.core.race import simulate
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch, periods_of
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.solvers.dp import DPGrid, solve
from fe_strategy_ros.strategies import registry
from fe_strategy_ros.studies.montecarlo import race_time_track


def conditions(track: Track, race: dict) -> Scenario:
    """The recorded race's scenario: T0 and its SC laps (ConfigError if not this track's)."""
    laps = len(race["lap_time_s"])
    if laps != track.laps:
        raise ConfigError(f"track = {track.name}: has {track.laps} laps but the recording has "
                          f"{laps}; pass the race's track (--track)")
    return Scenario(float(race["battery_temp_c"][0]),
                    periods_of(race["safety_car"])).validate(track.laps)


def with_feasibility(track: Track, race: dict) -> dict:
    """A recorded race with ``feasible`` known (a car_state-only recording has none)."""
    if race.get("feasible") is not None:
        return race
    ok, why = end_of_race_check(track, race["soc"][-1], race["battery_temp_c"][-1])
    return {**race, "feasible": bool(ok[0]), "infeasible_reason": why[0]}


def replay_offline(track: Track, scenario: Scenario, strategist: str,
                   options: dict | None = None) -> dict:
    """The race under ``strategist`` (core.race.simulate), with its reasons per lap."""
    strategy = registry.make_strategy(strategist, track, **(options or {}))
    log = simulate(track, ScenarioBatch.from_scenarios([scenario], track.laps), strategy,
                   explain=True)
    return log.race(0)


def bound(track: Track, scenario: Scenario, grid: str | DPGrid = "paper") -> dict:
    """The clairvoyant DP (mu_SC = 1) of the conditions: the race dict, or why there is none."""
    res = solve(race_time_track(track), scenario, grid)
    if not res.feasible:
        return {"strategy": "dp (clairvoyant, mu_SC = 1)", "feasible": False,
                "infeasible_reason": res.reason, "race_time_s": float("nan")}
    race = res.log.race(0)
    race["strategy"] = "dp (clairvoyant, mu_SC = 1)"
    return race


def _summary(race: dict, ref: dict) -> dict:
    out = {"strategy": race.get("strategy", ""), "race_time_s": race["race_time_s"],
           "feasible": race["feasible"], "infeasible_reason": race.get("infeasible_reason", "")}
    if race["feasible"] and ref["feasible"]:
        out["gap_to_bound_s"] = race["race_time_s"] - ref["race_time_s"]
        out["gap_to_bound_pct"] = out["gap_to_bound_s"] / ref["race_time_s"] * 100.0
    return out


def per_lap(recorded: dict, replayed: dict) -> list[dict]:
    """One row per lap: both races' controls and states, and the replay's cumulative gain."""
    gain = np.cumsum(recorded["lap_time_s"]) - np.cumsum(replayed["lap_time_s"])
    rows = []
    for k in range(len(recorded["lap_time_s"])):
        row = {"lap": k + 1, "safety_car": bool(recorded["safety_car"][k])}
        for tag, race in (("recorded", recorded), ("replay", replayed)):
            row.update({f"{tag}_be_lap_kwh": race["be_lap_kwh"][k],
                        f"{tag}_thermal_mode": race["thermal_mode"][k],
                        f"{tag}_attack_mode": int(race["attack_mode"][k]),
                        f"{tag}_lap_time_s": race["lap_time_s"][k],
                        f"{tag}_soc": race["soc"][k + 1],
                        f"{tag}_battery_temp_c": race["battery_temp_c"][k + 1]})
        row["replay_gain_s"] = float(gain[k])
        rows.append(row)
    return rows


def compare(track: Track, scenario: Scenario, recorded: dict, replayed: dict,
            dp: dict) -> dict:
    """The side-by-side report (JSON-ready)."""
    recorded = with_feasibility(track, recorded)
    both = recorded["feasible"] and replayed["feasible"]
    won = recorded["race_time_s"] - replayed["race_time_s"] if both else None
    return {
        "track": track.name, "t0_c": scenario.t0_c,
        "sc_periods": [list(p) for p in scenario.sc_periods],
        "bound": "clairvoyant DP of these conditions, mu_SC = 1 (least race time knowing the "
                 "SC laps in advance)",
        "recorded": _summary(recorded, dp), "replay": _summary(replayed, dp),
        "dp": {k: dp[k] for k in ("strategy", "race_time_s", "feasible", "infeasible_reason")},
        "time_won_s": won,
        "verdict": verdict(recorded, replayed, won),
        "laps": per_lap(recorded, replayed),
    }


def verdict(recorded: dict, replayed: dict, won: float | None) -> str:
    """One honest line: who was faster, by how much, or who did not finish."""
    a, b = recorded.get("strategy") or "recorded", replayed.get("strategy") or "replay"
    if won is None:
        unfinished = [n for n, r in ((a, recorded), (b, replayed)) if not r["feasible"]]
        return f"not comparable on time: {' and '.join(unfinished)} did not finish"
    if abs(won) < 1e-9:
        return f"{b} drives the same race time as {a}"
    return (f"{b} {'wins' if won > 0 else 'loses'} {abs(won):.3f} s against {a} "
            f"({abs(won) / recorded['race_time_s'] * 100:.3f} % of the recorded race time)")
