"""Table 3 (DP vs A-ECMS on the 12 paper scenarios), Figs. 8-11, and generalisation to random
scenarios (section 5). The DP is the clairvoyant optimum of :mod:`fe_strategy_ros.dp`."""

from __future__ import annotations

import numpy as np

from fe_strategy_ros.core.race import simulate
from fe_strategy_ros.core.scenarios import (
    Scenario,
    ScenarioBatch,
    ScenarioDistribution,
    paper_scenarios,
)
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.strategies.aecms.controller import N_BE_DEFAULT, N_TM_DEFAULT
from fe_strategy_ros.strategies.aecms.strategy import AecmsStrategy
from fe_strategy_ros.strategies.aecms.tables import EquivalenceTables

#: Anselma 2022 Table 3, ERT [s]: (T0, SC start lap or None) -> (DP, A-ECMS).
PAPER_TABLE3 = {
    (22.0, None): (2810.0, 2856.7), (22.0, 7): (2918.9, 2943.7),
    (22.0, 15): (2924.8, 2943.7), (22.0, 23): (2938.4, 2952.8),
    (26.0, None): (2812.5, 2850.3), (26.0, 7): (2918.4, 2939.6),
    (26.0, 15): (2926.4, 2939.1), (26.0, 23): (2939.0, 2949.6),
    (30.0, None): (2818.7, 2857.7), (30.0, 7): (2916.8, 2941.4),
    (30.0, 15): (2924.1, 2941.4), (30.0, 23): (2935.4, 2953.6),
}


def _progress(it, enabled: bool, **kw):
    if not enabled:
        return it
    from tqdm import tqdm

    return tqdm(it, **kw)


def run_aecms(track: Track, tables: EquivalenceTables, scenarios: list[Scenario],
              safety_layer: bool, n_be: int = N_BE_DEFAULT, n_tm: int = N_TM_DEFAULT,
              sc_reserve_laps: int = 0):
    """All scenarios in one batched simulation -> RaceLog."""
    batch = ScenarioBatch.from_scenarios(scenarios, track.laps)
    strat = AecmsStrategy(track, tables, safety_layer=safety_layer, n_be=n_be, n_tm=n_tm,
                          table_index=np.zeros(batch.batch, dtype=np.int64),
                          sc_reserve_laps=sc_reserve_laps)
    return simulate(track, batch, strat)


def solve_dp(track: Track, scenarios: list[Scenario], grid: str, progress: bool = True,
             desc: str = "DP"):
    from fe_strategy_ros.solvers.dp import solve

    return [solve(track, s, grid) for s in _progress(scenarios, progress, desc=desc,
                                                       unit="race")]


def _gap(a: float, d: float) -> float | None:
    if not (np.isfinite(a) and np.isfinite(d)):
        return None
    return (a - d) / d * 100.0


def table3(track: Track, tables: EquivalenceTables, grid: str = "paper",
           safety_layer: bool = True, progress: bool = True, n_be: int = N_BE_DEFAULT,
           n_tm: int = N_TM_DEFAULT, sc_reserve_laps: int = 0) -> dict:
    """12 rows: DP and A-ECMS race time and gap %, with safety layer as selected and both."""
    from fe_strategy_ros.studies.montecarlo import race_time_track

    scens = paper_scenarios()
    dp = solve_dp(track, scens, grid, progress)
    # the least race time the car could drive knowing the SC laps (mu_SC = 1)
    least = solve_dp(race_time_track(track), scens, grid, progress, desc="DP (mu_SC = 1)")
    logs = {on: run_aecms(track, tables, scens, on, n_be, n_tm, sc_reserve_laps if on else 0)
            for on in (True, False)}
    rows = []
    for i, s in enumerate(scens):
        start = s.sc_periods[0][0] if s.sc_periods else None
        p_dp, p_ae = PAPER_TABLE3[(s.t0_c, start)]
        d = dp[i]
        dp_t = d.race_time_s if d.feasible else float("nan")
        least_t = least[i].race_time_s if least[i].feasible else float("nan")
        row = {"label": s.label(), "t0_c": s.t0_c, "sc_start_lap": start,
               "sc_laps": s.sc_periods[0][1] if s.sc_periods else 0,
               "dp_race_time_s": dp_t, "dp_feasible": bool(d.feasible),
               "least_race_time_s": least_t}
        for on, log in logs.items():
            key = "on" if on else "off"
            t = float(log.race_time_s[i])
            row[f"aecms_safety_{key}_race_time_s"] = t
            row[f"aecms_safety_{key}_feasible"] = bool(log.feasible[i])
            row[f"aecms_safety_{key}_gap_pct"] = _gap(t, dp_t)
            row[f"aecms_safety_{key}_gap_to_least_pct"] = _gap(t, least_t)
            row[f"aecms_safety_{key}_final_soc"] = float(log.soc[i, -1])
            row[f"aecms_safety_{key}_final_temp_c"] = float(log.battery_temp_c[i, -1])
        sel = "on" if safety_layer else "off"
        row["aecms_race_time_s"] = row[f"aecms_safety_{sel}_race_time_s"]
        row["gap_pct"] = row[f"aecms_safety_{sel}_gap_pct"]
        row["gap_to_least_pct"] = row[f"aecms_safety_{sel}_gap_to_least_pct"]
        row["feasible"] = bool(row[f"aecms_safety_{sel}_feasible"] and d.feasible)
        row.update(paper_dp_s=p_dp, paper_aecms_s=p_ae, paper_gap_pct=(p_ae - p_dp) / p_dp * 100)
        rows.append(row)
    summary = {}
    for key in ("on", "off"):
        ok = [r[f"aecms_safety_{key}_feasible"] for r in rows]
        out = {"n_feasible": int(sum(ok)), "n_scenarios": len(rows)}
        for name, col in (("", "gap_pct"), ("_to_least", "gap_to_least_pct")):
            gaps = [r[f"aecms_safety_{key}_{col}"] for r in rows]
            g = [x for x, f in zip(gaps, ok, strict=True) if f and x is not None]
            out[f"max_gap{name}_pct"] = max(g) if g else None
            out[f"mean_gap{name}_pct"] = float(np.mean(g)) if g else None
        summary[f"safety_{key}"] = out
    return {"track": track.name, "grid": grid, "safety_layer": safety_layer,
            "sc_reserve_laps": sc_reserve_laps, "rows": rows,
            "summary": summary, "dp_compute_time_s": [d.compute_time_s for d in dp],
            "logs": logs, "dp": dp}


def table3_markdown(res: dict) -> str:
    sel = "on" if res["safety_layer"] else "off"
    lines = [f"# Table 3: DP vs A-ECMS, {res['track']} (DP grid {res['grid']}, "
             f"safety layer {sel})", "",
             "Race time (ERT) [s]. Paper = Anselma 2022 Table 3. Two gaps, labelled by what they "
             "are measured against:", "",
             "- **gap to least %** = (A-ECMS - least) / least, least = the clairvoyant DP with "
             "mu_SC = 1: the least race time the car could drive knowing the SC laps.",
             "- **gap to weighted DP %** = (A-ECMS - DP) / DP, DP = the race time of the "
             "mu_SC-weighted DP of eq. 3 (the paper's convention; that DP is slower than the "
             "least race time when an SC comes).", "",
             "| scenario | least s | weighted DP s | A-ECMS s | gap to least % | gap to "
             "weighted DP % | feasible | safety off: A-ECMS s | gap to least % | paper DP | "
             "paper A-ECMS | paper gap % |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]

    def f(x, nd=1):
        return "n/a" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"

    for r in res["rows"]:
        off_ok = "" if r["aecms_safety_off_feasible"] else " (INFEASIBLE)"
        lines.append(
            f"| {r['label']} | {f(r['least_race_time_s'])} | {f(r['dp_race_time_s'])} | "
            f"{f(r['aecms_race_time_s'])} | {f(r['gap_to_least_pct'], 2)} | "
            f"{f(r['gap_pct'], 2)} | {'yes' if r['feasible'] else 'NO'} | "
            f"{f(r['aecms_safety_off_race_time_s'])}{off_ok} | "
            f"{f(r['aecms_safety_off_gap_to_least_pct'], 2)} | {r['paper_dp_s']:.1f} | "
            f"{r['paper_aecms_s']:.1f} | {r['paper_gap_pct']:.2f} |")
    lines.append("")
    for key, s in res["summary"].items():
        lines.append(f"- {key.replace('_', ' ')}, over the {s['n_feasible']} of "
                     f"{s['n_scenarios']} races finished: gap to least mean "
                     f"{f(s['mean_gap_to_least_pct'], 2)} % (max {f(s['max_gap_to_least_pct'], 2)} "
                     f"%); gap to weighted DP mean {f(s['mean_gap_pct'], 2)} % (max "
                     f"{f(s['max_gap_pct'], 2)} %)")
    paper = [r["paper_gap_pct"] for r in res["rows"]]
    lines.append(f"- paper (its gap to its weighted DP), 12 races: max {max(paper):.2f} %, mean "
                 f"{np.mean(paper):.2f} %")
    return "\n".join(lines) + "\n"


FIGURE_CASES = ((None, "Fig. 11"), (7, "Fig. 8"), (15, "Fig. 9"), (23, "Fig. 10"))


def figure_races(track: Track, tables: EquivalenceTables, grid: str = "paper",
                 safety_layer: bool = True, t0_c: float = 26.0,
                     progress: bool = True,
                 n_be: int = N_BE_DEFAULT, n_tm: int = N_TM_DEFAULT,
                 sc_reserve_laps: int = 0) -> list[dict]:
    """Per-lap DP and A-ECMS races at T0 = 26 C for each SC case of Figs. 8-11."""
    scens = [Scenario(t0_c, () if s is None else ((s, 3),)) for s, _ in FIGURE_CASES]
    dp = solve_dp(track, scens, grid, progress)
    log = run_aecms(track, tables, scens, safety_layer, n_be, n_tm, sc_reserve_laps)
    out = []
    for i, (s, fig) in enumerate(FIGURE_CASES):
        races = {"A-ECMS": log.race(i)}
        if dp[i].feasible:
            races = {"DP": dp[i].log.race(0), **races}
        out.append({"scenario": scens[i], "paper_figure": fig, "sc_start_lap": s,
                    "races": races})
    return out


def generalise(track: Track, tables: EquivalenceTables, n: int, seed: int,
               grid: str = "paper", progress: bool = True, n_be: int = N_BE_DEFAULT,
               n_tm: int = N_TM_DEFAULT, distribution: ScenarioDistribution | None = None,
               sc_reserve_laps: tuple[int, ...] = ()) -> dict:
    """Shipped tables on ``n`` seeded random scenarios; clairvoyant DP per scenario.

    Settings: safety layer ``on`` and ``off``, plus ``on_reserveR`` for each R in
    ``sc_reserve_laps`` (the optional SC energy reserve of :mod:`.safety`).
    """
    rng = np.random.default_rng(seed)
    scens = (distribution or ScenarioDistribution()).sample(rng, n, track.laps)
    # reference: the least race time knowing the SC laps (mu_SC = 1), as the Monte Carlo does
    from fe_strategy_ros.studies.montecarlo import race_time_track

    dp = solve_dp(race_time_track(track), scens, grid, progress, desc="DP (random scenarios)")
    settings = {"on": (True, 0), "off": (False, 0)}
    settings.update({f"on_reserve{r}": (True, int(r)) for r in sc_reserve_laps if r > 0})
    logs = {key: run_aecms(track, tables, scens, on, n_be, n_tm, r)
            for key, (on, r) in settings.items()}
    rows = []
    for i, s in enumerate(scens):
        d = dp[i]
        row = {"t0_c": s.t0_c, "sc_periods": [list(p) for p in s.sc_periods],
               "dp_feasible": bool(d.feasible),
               "dp_race_time_s": d.race_time_s if d.feasible else None}
        for key, log in logs.items():
            t = float(log.race_time_s[i])
            row[f"safety_{key}"] = {
                "race_time_s": t, "feasible": bool(log.feasible[i]),
                "reason": log.reasons[i],
                "gap_pct": _gap(t, d.race_time_s) if d.feasible else None}
        rows.append(row)
    summary = {"n": n, "seed": seed, "dp_feasible": int(sum(r["dp_feasible"] for r in rows)),
               "settings": list(settings)}
    for key in settings:
        gaps = [r[f"safety_{key}"]["gap_pct"] for r in rows
                if r["dp_feasible"] and r[f"safety_{key}"]["feasible"]]
        viol = [r for r in rows if not r[f"safety_{key}"]["feasible"]]
        summary[f"safety_{key}"] = {
            "mean_gap_pct": float(np.mean(gaps)) if gaps else None,
            "median_gap_pct": float(np.median(gaps)) if gaps else None,
            "worst_gap_pct": float(np.max(gaps)) if gaps else None,
            "n_compared": len(gaps),
            "constraint_violations": len(viol),
            "violations_where_dp_feasible": int(sum(r["dp_feasible"] for r in viol)),
            "soc_violations": int(sum("SOC" in r[f"safety_{key}"]["reason"] for r in viol)),
            "temp_violations": int(sum("T(N)" in r[f"safety_{key}"]["reason"] for r in viol)),
        }
    return {"track": track.name, "grid": grid, "summary": summary, "rows": rows}


def generalise_markdown(res: dict) -> str:
    s = res["summary"]
    lines = [f"# A-ECMS generalisation: {s['n']} random scenarios (seed {s['seed']}), "
             f"{res['track']}", "",
             "Scenarios from ScenarioDistribution (F1 2014-2019 SC statistics, T0 uniform "
             f"{ScenarioDistribution().t0_range_c[0]:g}-{ScenarioDistribution().t0_range_c[1]:g}"
             " C); reference: clairvoyant DP per scenario with mu_SC = 1 (grid "
             f"{res['grid']}); DP feasible in {s['dp_feasible']}/{s['n']}.", "",
             "Gap = (A-ECMS - DP) / DP over the races both finish; a violation is a race ending "
             "with SOC <= 0 or T > T_max (SOC / T columns). on_reserveR: safety layer with an "
             "energy reserve for an R-lap SC.", "",
             "| safety layer | mean gap % | median gap % | worst gap % | compared | "
             "violations | of which DP-feasible | SOC | T |",
             "|---|---|---|---|---|---|---|---|---|"]

    def f(x):
        return "n/a" if x is None else f"{x:.2f}"

    for key in s["settings"]:
        v = s[f"safety_{key}"]
        lines.append(f"| {key} | {f(v['mean_gap_pct'])} | {f(v['median_gap_pct'])} | "
                     f"{f(v['worst_gap_pct'])} | {v['n_compared']} | "
                     f"{v['constraint_violations']} | {v['violations_where_dp_feasible']} | "
                     f"{v['soc_violations']} | {v['temp_violations']} |")
    return "\n".join(lines) + "\n"
