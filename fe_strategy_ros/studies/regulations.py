"""Strategists and the clairvoyant DP under each race format: the paper's 12
scenarios, the Valencia-2021-like stress set and seeded random scenarios, per preset.

Reference: the clairvoyant DP under the same rules with mu_SC = 1 (the least race time; the
paper's mu_SC < 1 is a planning weight, docs/model.md), solved per scenario. A timed race is won
on distance first: a strategist that finishes with fewer laps than the DP is a lap down (counted,
no time gap); gaps are over the races finished with the DP's laps. A violation is a race the DP
finishes and the strategist does not. Returns data; the CLI writes the files.

On a drawn car (:func:`race_cars`): race i of the set runs on the car of (car seed, i) under
every preset, the reference is the clairvoyant DP of that car (the ex-post bound, the same
``solve`` given the car) and the violations are split by energy and by temperature.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from fe_strategy_ros.core import car as car_model
from fe_strategy_ros.core import race_rules
from fe_strategy_ros.core.race import simulate
from fe_strategy_ros.core.regulations import Regulations
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch, ScenarioDistribution
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.solvers.dp import solve
from fe_strategy_ros.strategies import registry

#: Random scenarios: the Monte Carlo benchmark's model (F1 statistics, SC of 1-6 laps) with a
#: share of the periods run as FCY (no Formula E statistics: an assumption).
RANDOM_DISTRIBUTION = ScenarioDistribution(max_duration_laps=6, fcy_share=0.25)


def race_time_track(track: Track) -> Track:
    """The track with mu_SC = 1: the DP then minimises the race time itself."""
    return track.with_changes(safety_car=replace(track.safety_car, weight_before=1.0))


def random_scenarios(track: Track, n: int, rng: np.random.Generator) -> list[Scenario]:
    """``n`` random scenarios over the track's nominal laps (the same set for every preset)."""
    return RANDOM_DISTRIBUTION.sample(rng, n, track.laps)


def race_cars(track: Track, presets: list[Regulations], profile: car_model.CarProfile,
              n: int, seed: int) -> car_model.CarRealisation | None:
    """Race i's car drawn from ``(seed, i)`` (:func:`core.car.draw`), as long as the longest
    race of any of ``presets``: the same car under every format; None: the model's car."""
    if profile.is_exact:
        return None
    laps = max(race_rules.horizon_laps(track, r) for r in presets)
    return car_model.draw(profile, list(range(n)), laps, seed)


def dp_references(track: Track, regs: Regulations, scenarios: list[Scenario],
                  grid: str = "paper", progress=None,
                  car: car_model.CarRealisation | None = None) -> list:
    """The clairvoyant DP (mu_SC = 1) of each scenario under ``regs``: the reference (on
    ``car``, one row per scenario: the ex-post bound of each race's car)."""
    ref = race_time_track(track)
    it = progress(scenarios) if progress else scenarios
    if car is None:
        return [solve(ref, s, grid, regulations=regs) for s in it]
    return [solve(ref, s, grid, regulations=regs, car=car.take([i])) for i, s in enumerate(it)]


def run_preset(track: Track, regs: Regulations, scenarios: list[Scenario],
               strategists=None, grid: str = "paper", options: dict | None = None,
               progress=None, dps: list | None = None,
               car: car_model.CarRealisation | None = None) -> dict:
    """DP reference and every strategist on ``scenarios`` under ``regs`` (``dps``: the
    :func:`dp_references` already solved, e.g. to run strategists with several options;
    ``strategists`` None: the registry's default set of this study; ``car``: the races'
    cars, :func:`race_cars`)."""
    strategists = registry.default_set("regulations") if strategists is None else strategists
    ref = race_time_track(track)
    dps = dps or dp_references(track, regs, scenarios, grid, progress, car)
    batch = ScenarioBatch.from_scenarios(scenarios, race_rules.horizon_laps(ref, regs))
    logs, warnings = {}, {}
    for name in strategists:  # built for the track as it is (mu_SC plays no part in them)
        strat = registry.make_strategy(name, track, regulations=regs,
                                       **(options or {}).get(name, {}))
        warnings[name] = list(strat.warnings)
        logs[name] = simulate(ref, batch, strat, regulations=regs, car=car)
    races = [_race_row(s, dps[i], {n: (lg, i) for n, lg in logs.items()})
             for i, s in enumerate(scenarios)]
    if car is not None:  # why a race was not finished, on the truth (and the DP's why)
        for name, log in logs.items():
            end = (np.arange(log.batch), log.laps_run)
            e_out = log.soc[end] < -1e-9
            t_out = log.battery_temp_c[end] > track.battery_temp_max_c + 1e-9
            for i, row in enumerate(races):
                row[name].update(energy_out=bool(e_out[i]), temp_out=bool(t_out[i]))
        for row in races:
            row["dp"].update(energy=not row["dp"]["feasible"] and "SOC" in row["dp"]["reason"],
                             temperature=not row["dp"]["feasible"]
                             and "T(N)" in row["dp"]["reason"])
    return {"regulations": regs.as_dict(), "races": races, "warnings": warnings,
            "dp_compute_s": {"mean": float(np.mean([d.compute_time_s for d in dps])),
                             "max": float(np.max([d.compute_time_s for d in dps]))},
            "summary": {n: summarise(races, n) for n in strategists}}


def _race_row(scen: Scenario, dp, logs: dict) -> dict:
    row = {"scenario": scen.label(), "t0_c": scen.t0_c,
           "sc_periods": [list(p) for p in scen.sc_periods],
           "fcy_periods": [list(p) for p in scen.fcy_periods],
           "dp": {"feasible": bool(dp.feasible), "reason": dp.reason,
                  "laps": int(dp.log.laps_run[0]) if dp.feasible else None,
                  "race_time_s": float(dp.race_time_s) if dp.feasible else None,
                  "energy_deducted_kwh": _deducted(dp.log, 0) if dp.feasible else None,
                  "compute_time_s": dp.compute_time_s}}
    for name, (log, i) in logs.items():
        laps, t = int(log.laps_run[i]), float(log.race_time_s[i])
        same = dp.feasible and log.feasible[i] and laps == row["dp"]["laps"]
        row[name] = {"feasible": bool(log.feasible[i]), "laps": laps, "race_time_s": t,
                     "energy_deducted_kwh": _deducted(log, i),
                     "gap_pct": (t / dp.race_time_s - 1) * 100 if same else None,
                     "laps_vs_dp": laps - row["dp"]["laps"] if dp.feasible else None,
                     "reason": log.reasons[i]}
    return row


def _deducted(log, i: int) -> float:
    """Energy the rules took at restarts (the paper's per-SC-lap share is in the lap energy)."""
    n = int(log.laps_run[i])
    from fe_strategy_ros.core.regulations import RuleEvent

    applied = (log.rule_events[i, :n] & RuleEvent.DEDUCTED) > 0
    return float(log.deduction_kwh[i, :n][applied].sum())


def summarise(races: list[dict], name: str) -> dict:
    """Counts and gaps of one strategist over ``races`` (see the module doc)."""
    gaps = [r[name]["gap_pct"] for r in races if r[name]["gap_pct"] is not None]
    dp_ok = [r for r in races if r["dp"]["feasible"]]
    split = {}
    if races and "energy_out" in races[0][name]:  # on a drawn car
        split = {"violations_energy": sum(r[name]["energy_out"] for r in dp_ok),
                 "violations_temperature": sum(r[name]["temp_out"] for r in dp_ok),
                 "dp_unfinishable_energy": sum(r["dp"]["energy"] for r in races),
                 "dp_unfinishable_temperature": sum(r["dp"]["temperature"] for r in races)}
    return {
        "races": len(races), "dp_finishable": len(dp_ok),
        "finished": sum(r[name]["feasible"] for r in races),
        "violations": sum(not r[name]["feasible"] for r in dp_ok),
        "laps_down": sum(r[name]["feasible"] and r[name]["laps_vs_dp"] < 0 for r in dp_ok),
        "same_laps": len(gaps),
        "mean_gap_pct": float(np.mean(gaps)) if gaps else None,
        "p95_gap_pct": float(np.percentile(gaps, 95)) if gaps else None,
        "max_gap_pct": float(np.max(gaps)) if gaps else None,
        **split,
    }


def markdown(report: dict, title: str, car: dict | None = None) -> str:
    """Summary table per preset and strategist (``car``: the report's car, said above it)."""
    from fe_strategy_ros.studies.montecarlo import car_note

    split = " (energy / temp.)" if car else ""
    lines = [f"## {title}", "", *([car_note(car), ""] if car else []),
             f"| preset | strategist | finished | violations{split} | laps down | "
             "mean gap % | p95 gap % | max gap % |", "|---|---|---|---|---|---|---|---|"]
    for preset, rep in report.items():
        for name, s in rep["summary"].items():
            def f(x):
                return "-" if x is None else f"{x:.3f}"
            lines.append(f"| {preset} | {name} | {s['finished']}/{s['races']} (DP "
                         f"{s['dp_finishable']}) | {s['violations']}{_split(s)} | "
                         f"{s['laps_down']} | "
                         f"{f(s['mean_gap_pct'])} | {f(s['p95_gap_pct'])} | "
                         f"{f(s['max_gap_pct'])} |")
    return "\n".join(lines) + "\n"


def _split(s: dict) -> str:
    if "violations_energy" not in s:
        return ""
    return f" ({s['violations_energy']} / {s['violations_temperature']})"


def per_scenario_table(report: dict, a: str, b: str, names) -> str:
    """How the optimum and each strategist change from preset ``a`` to ``b``, per scenario:
    laps and race time (and the gap to that preset's DP)."""
    head = "| scenario | " + " | ".join(f"{who} {a} | {who} {b}" for who in ("DP", *names)) + " |"
    lines = [f"## {a} vs {b} per scenario: laps / race time s (gap to the DP %)", "", head,
             "|---|" + "---|" * (2 * (1 + len(names)))]

    def cell(r, who):
        x = r[who]
        if not x["feasible"]:
            return "DNF"
        gap = "" if who == "dp" or x.get("gap_pct") is None else f" ({x['gap_pct']:+.2f})"
        return f"{x['laps']} / {x['race_time_s']:.1f}{gap}"

    for ra, rb in zip(report[a]["races"], report[b]["races"], strict=True):
        cells = [f"{cell(ra, w)} | {cell(rb, w)}" for w in ("dp", *names)]
        lines.append(f"| {ra['scenario']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
