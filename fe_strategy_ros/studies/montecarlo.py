"""Held-out Monte Carlo benchmark: real-time strategists vs the clairvoyant DP of each scenario.

Reference: the DP of eq. 3 with mu_SC = 1, i.e. the least race time a strategist that knew the
SC laps in advance could reach (the paper's mu_SC < 1 weighting is a planning device, not the
race result, so it is switched off for the reference). Scenarios where even that DP cannot
finish are counted apart ("impossible for anyone"); gaps and violations are over the rest.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace

import numpy as np

from fe_strategy_ros.core.plant import CommandFlag
from fe_strategy_ros.core.race import simulate
from fe_strategy_ros.core.scenarios import (
    Scenario,
    ScenarioBatch,
    ScenarioDistribution,
    paper_scenarios,
)
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.solvers.dp import DPGrid, solve
from fe_strategy_ros.strategies import registry

MC_DISTRIBUTION = ScenarioDistribution(max_duration_laps=6)  # issue 6: SC periods of 1-6 laps


def race_time_track(track: Track) -> Track:
    """The track with mu_SC = 1: the DP then minimises the race time itself."""
    return track.with_changes(safety_car=replace(track.safety_car, weight_before=1.0))


def _dp_reference(args) -> tuple[bool, float]:
    track, scen, grid = args
    r = solve(track, scen, grid)
    return r.feasible, r.race_time_s


def dp_references(track: Track, scenarios: list[Scenario], grid: DPGrid, workers: int = 2,
                  progress: Callable | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Clairvoyant DP (mu_SC = 1) race time per scenario, ``workers`` processes."""
    ref_track = race_time_track(track)
    jobs = [(ref_track, s, grid) for s in scenarios]
    if workers > 1:
        with ProcessPoolExecutor(workers) as pool:
            it = pool.map(_dp_reference, jobs, chunksize=4)
            out = list(progress(it, total=len(jobs)) if progress else it)
    else:
        it = map(_dp_reference, jobs)
        out = list(progress(it, total=len(jobs)) if progress else it)
    return np.array([o[0] for o in out]), np.array([o[1] for o in out])


def strategist_stats(track: Track, scenarios: list[Scenario], strategy, ref_ok: np.ndarray,
                     ref_time_s: np.ndarray) -> dict:
    """Gap statistics of one strategist over the scenarios the reference can finish."""
    t0 = time.perf_counter()
    log = simulate(track, ScenarioBatch.from_scenarios(scenarios, track.laps), strategy)
    elapsed = time.perf_counter() - t0
    ok = ref_ok & log.feasible
    gap = (log.race_time_s - ref_time_s) / ref_time_s * 100.0
    corrected = (log.flags & ~int(CommandFlag.SAFETY_CAR)) != 0
    g = gap[ok]
    return {
        "scenarios": int(ref_ok.sum()),
        "mean_gap_pct": float(g.mean()) if g.size else float("nan"),
        "p95_gap_pct": float(np.percentile(g, 95)) if g.size else float("nan"),
        "worst_gap_pct": float(g.max()) if g.size else float("nan"),
        "mean_race_time_s": float(log.race_time_s[ok].mean()) if g.size else float("nan"),
        "violations": int((ref_ok & ~log.feasible).sum()),
        "violations_impossible_anyway": int((~ref_ok & ~log.feasible).sum()),
        "fallback_or_corrected_laps": int(corrected[ref_ok].sum()),
        "gaps_pct": [float(x) for x in gap],
        "feasible": [bool(x) for x in log.feasible],
        "sim_time_s": elapsed,
    }


def run_montecarlo(track: Track, n: int, seed: int, strategists: list[str],
                   grid: str | DPGrid = "paper", workers: int = 2,
                   strategy_options: dict[str, dict] | None = None,
                   progress: Callable | None = None) -> dict:
    """The whole report (JSON-ready). Same seed, same report (timings under ``timing``)."""
    rng = np.random.default_rng(seed)
    grid = DPGrid.parse(grid)
    sets = {"random": MC_DISTRIBUTION.sample(rng, n, track.laps), "paper": paper_scenarios()}
    t_ref = time.perf_counter()
    refs = {k: dp_references(track, v, grid, workers, progress if k == "random" else None)
            for k, v in sets.items()}
    timing = {"dp_references_s": time.perf_counter() - t_ref}
    report = {"track": track.name, "n": n, "seed": seed, "grid": grid.as_dict(),
              "reference": "clairvoyant DP, mu_SC = 1 (least race time knowing the SC laps)",
              "scenarios": {k: [{"t0_c": s.t0_c, "sc_periods": [list(p) for p in s.sc_periods]}
                                for s in v] for k, v in sets.items()},
              "impossible_for_anyone": {k: int((~refs[k][0]).sum()) for k in sets},
              "dp_race_time_s": {k: [float(x) for x in refs[k][1]] for k in sets},
              "results": {}}
    for name in strategists:
        t0 = time.perf_counter()
        strat = registry.make_strategy(name, track, **(strategy_options or {}).get(name, {}))
        timing[f"{name}_build_s"] = time.perf_counter() - t0
        report["results"][name] = {}
        for k, scen in sets.items():
            stats = strategist_stats(track, scen, strat, *refs[k])
            timing[f"{name}_{k}_sim_s"] = stats.pop("sim_time_s")
            report["results"][name][k] = stats
    report["timing"] = timing
    return report


def markdown_table(report: dict) -> str:
    lines = [f"# Monte Carlo benchmark: {report['track']}, N = {report['n']}, "
             f"seed {report['seed']}", "",
             f"Reference: {report['reference']}. Scenarios impossible for anyone: "
             f"{report['impossible_for_anyone']['random']} of {report['n']} random, "
             f"{report['impossible_for_anyone']['paper']} of 12 paper.", "",
             "| strategist | set | mean gap % | p95 gap % | worst gap % "
             "| mean race time s (finished) | violations | corrected laps |",
             "|---|---|---|---|---|---|---|---|"]
    for name, by_set in report["results"].items():
        for k, r in by_set.items():
            lines.append(f"| {name} | {k} ({r['scenarios']}) | {r['mean_gap_pct']:.3f} | "
                         f"{r['p95_gap_pct']:.3f} | {r['worst_gap_pct']:.3f} | "
                         f"{r['mean_race_time_s']:.1f} | {r['violations']} | "
                         f"{r['fallback_or_corrected_laps']} |")
    return "\n".join(lines) + "\n"
