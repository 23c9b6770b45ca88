"""A-ECMS timings for ``fe-strategy bench``: particle evaluation and the paper-size PSO.

Paper (section 4.2, i7-8700, MATLAB): 0.5 s per particle (12 races), PSO 5000 x 25 ~ 17 h.
"""

from __future__ import annotations

import os
import time

import numpy as np

from fe_strategy_ros.core import resources
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.solvers.pso import PsoConfig, run_pso
from fe_strategy_ros.studies.aecms_cost import SwarmCost, default_bounds

PAPER_PARTICLE_S = 0.5
PAPER_PSO_S = 17 * 3600.0  # 61200 s
TARGET_PARTICLE_MS = 5.0
TARGET_PSO_S = 300.0


def _particles(track, n: int, seed: int) -> np.ndarray:
    lo, hi = default_bounds(track)
    rng = np.random.default_rng(seed)
    return lo + (hi - lo) * rng.random((n, lo.size))


def bench_aecms(quick: bool = False, track_file: str | None = None, seed: int = 0) -> dict:
    """Measure the 12-race evaluation of one particle and the paper-size PSO.

    ``quick``: the PSO is run at swarm 250 x 3 iterations and extrapolated to 5000 x 25
    (labelled ``pso_extrapolated``); otherwise the full 125 000 particle evaluations are run.
    """
    track = load_track(track_file or resources.DEFAULT_TRACK)
    cost = SwarmCost(track)
    x = _particles(track, 260, seed)
    cost(x[:1])  # warm-up: candidate grid, imports
    reps = 7 if quick else 21
    single = []
    for i in range(reps):
        t = time.perf_counter()
        cost(x[i % x.shape[0]][None])
        single.append(time.perf_counter() - t)
    t = time.perf_counter()
    cost(x[:250])
    batch_s = time.perf_counter() - t
    amortised_ms = batch_s / 250 * 1e3
    single_ms = float(np.median(single) * 1e3)

    cfg = PsoConfig(swarm=250, iters=3) if quick else PsoConfig()
    lo, hi = default_bounds(track)
    t = time.perf_counter()
    st = run_pso(np.random.default_rng(seed), cfg, lo, hi, cost)
    pso_s = time.perf_counter() - t
    n_eval = cfg.swarm * cfg.iters
    full_s = pso_s * (125_000 / n_eval)
    return {
        "cpu_count": os.cpu_count(),
        "particle_eval_single_call_ms_median": single_ms,
        "particle_eval_in_swarm_batch_ms": amortised_ms,
        "particle_eval_target_ms": TARGET_PARTICLE_MS,
        "particle_eval_paper_ms": PAPER_PARTICLE_S * 1e3,
        "particle_speedup_vs_paper_single": PAPER_PARTICLE_S * 1e3 / single_ms,
        "particle_speedup_vs_paper_batched": PAPER_PARTICLE_S * 1e3 / amortised_ms,
        "pso_swarm": cfg.swarm, "pso_iters": cfg.iters, "pso_measured_s": pso_s,
        "pso_extrapolated": bool(quick),
        "pso_full_size_s": full_s,
        "pso_full_size_label": ("EXTRAPOLATED from swarm 250 x 3 iterations" if quick
                                else "measured, swarm 5000 x 25 iterations"),
        "pso_target_s": TARGET_PSO_S,
        "pso_paper_s": PAPER_PSO_S,
        "pso_speedup_vs_paper": PAPER_PSO_S / full_s,
        "pso_best_cost_s": st.gbest_cost,
        "meets_targets": bool(min(single_ms, amortised_ms) < TARGET_PARTICLE_MS
                              and full_s < TARGET_PSO_S),
    }


if __name__ == "__main__":
    import json
    import sys

    print(json.dumps(bench_aecms(quick="--quick" in sys.argv), indent=2))


def _noop(x):
    return x


def _corner_strategy(strat):
    """The same strategist deciding with the former corner-gather lookahead (today's code)."""
    from fe_strategy_ros.solvers.dp.forward import best_command

    class Corner:
        name = strat.name

        def decide(self, track, obs):
            return best_command(strat.tables, obs.lap - 1, obs.state, obs.sc_now, strat.refine)
    return Corner()


def _races_per_s(n: int, seconds: float) -> float:
    return n / seconds if seconds > 0 else float("inf")


def bench_backend_overhead(tasks: int = 200) -> dict:
    """Per-task round trip of a no-op on each backend (local 2 processes, Dask 2 workers)."""
    from fe_strategy_ros.studies.backend import DaskBackend, LocalBackend

    out = {}
    with LocalBackend(2) as b:
        b.map(_noop, range(4))  # start the pool
        t = time.perf_counter()
        b.map(_noop, range(tasks))
        out["local_2_processes_ms_per_task"] = (time.perf_counter() - t) / tasks * 1e3
    try:
        from distributed import LocalCluster
    except ImportError:  # pragma: no cover - declared dependency
        return out
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1",
                           dashboard_address=None)
    with cluster, DaskBackend(cluster.scheduler_address) as b:
        b.map(_noop, range(4))
        t = time.perf_counter()
        b.map(_noop, range(tasks))
        out["dask_2_workers_ms_per_task"] = (time.perf_counter() - t) / tasks * 1e3
    return out


def bench_montecarlo(quick: bool = False, track_file: str | None = None, seed: int = 0,
                     n: int | None = None) -> dict:
    """Monte Carlo races/s, today's code vs the batched one, in the same run.

    Today's code: one ``solve()`` per scenario (timed on a subset, in this process) and the
    corner-gather lookahead for the DP strategists. New: references per SC family with shared
    tails, separable lookahead, strategists in batches; end to end on 1 and 2 local workers.
    """
    from fe_strategy_ros.core.race import simulate
    from fe_strategy_ros.core.scenarios import ScenarioBatch
    from fe_strategy_ros.solvers.dp import DPGrid
    from fe_strategy_ros.strategies import registry
    from fe_strategy_ros.strategies.dp_policy import TablePolicyStrategy
    from fe_strategy_ros.studies.backend import LocalBackend
    from fe_strategy_ros.studies.montecarlo import (
        MC_DISTRIBUTION,
        dp_references,
        dp_references_per_scenario,
        run_montecarlo,
    )

    track = load_track(track_file or resources.DEFAULT_TRACK)
    n = n or (60 if quick else 300)
    grid = DPGrid.parse("paper")
    scen = MC_DISTRIBUTION.sample(np.random.default_rng(seed), n, track.laps)
    sub = scen[:: max(1, n // (8 if quick else 20))]
    t = time.perf_counter()
    old_ok, old_t = dp_references_per_scenario(track, sub, grid)
    old_ref_s = (time.perf_counter() - t) / len(sub)
    t = time.perf_counter()
    new_ok, new_t = dp_references(track, scen, grid)
    new_ref_s = (time.perf_counter() - t) / n
    idx = [scen.index(s) for s in sub]
    agree = np.nanmax(np.abs(new_t[idx] - old_t) / old_t) * 100 if np.isfinite(old_t).any() else 0
    out = {"n": n, "track": track.name, "references": {
        "today_s_per_race": old_ref_s, "batched_s_per_race_1_worker": new_ref_s,
        "speedup": old_ref_s / new_ref_s, "max_diff_pct_vs_today": float(agree),
        "feasibility_agrees": bool(np.array_equal(new_ok[idx], old_ok)),
        "compared_on": len(sub)}, "strategists": {}}
    batch = ScenarioBatch.from_scenarios(scen, track.laps)
    for name in (names := registry.default_set("montecarlo")):
        strat = registry.make_strategy(name, track)
        row = {}
        today = _corner_strategy(strat) if isinstance(strat, TablePolicyStrategy) else strat
        for label, s in (("new", strat), ("today", today)):
            t = time.perf_counter()
            simulate(track, batch, s)
            row[f"{label}_races_per_s"] = _races_per_s(n, time.perf_counter() - t)
        out["strategists"][name] = row
    for workers in (1, 2):
        with LocalBackend(workers) as b:
            rep = run_montecarlo(track, n, seed, names, grid, backend=b)
        out[f"end_to_end_{workers}_workers_races_per_s"] = rep["timing"]["races_per_s"]
    st = out["strategists"]
    today_s = old_ref_s + sum(1.0 / st[k]["today_races_per_s"] for k in st)
    out["end_to_end_today_races_per_s_1_worker"] = 1.0 / today_s
    out["target_races_per_s"] = 20.0
    out["backend_overhead"] = bench_backend_overhead(50 if quick else 200)
    out["lines"] = montecarlo_lines(out)
    return out


def montecarlo_lines(r: dict) -> list[str]:
    ref, st = r["references"], r["strategists"]
    lines = [f"N = {r['n']} random scenarios ({r['track']}); today's code = one DP per "
             f"scenario + corner-gather lookahead (timed in this run)",
             f"references: {1 / ref['today_s_per_race']:.1f} races/s today vs "
             f"{1 / ref['batched_s_per_race_1_worker']:.1f} batched, one worker "
             f"({ref['speedup']:.1f}x); max difference {ref['max_diff_pct_vs_today']:.5f} % on "
             f"{ref['compared_on']} scenarios"]
    for name, row in st.items():
        lines.append(f"{name}: {row['today_races_per_s']:.0f} races/s today vs "
                     f"{row['new_races_per_s']:.0f} now")
    lines.append(f"end to end (3 strategists + references): today ~"
                 f"{r['end_to_end_today_races_per_s_1_worker']:.1f} races/s on one worker; now "
                 f"{r['end_to_end_1_workers_races_per_s']:.1f} (1 worker), "
                 f"{r['end_to_end_2_workers_races_per_s']:.1f} (2 workers); target >= "
                 f"{r['target_races_per_s']:g}")
    lines.append("backend overhead per task: " + ", ".join(
        f"{k} {v:.2f} ms" for k, v in r["backend_overhead"].items()))
    return lines


def bench_bound(quick: bool = False, track_file: str | None = None, seed: int = 1) -> dict:
    """The robustness study's ex-post bound per race (a ``typical`` car each, paper grid, in
    this process) beside the Monte Carlo's references on the same races (the model's car,
    shared by SC mask): what one worker does per race in ``fe-strategy robustness``."""
    from fe_strategy_ros.core import car as car_model
    from fe_strategy_ros.solvers.dp import kernel
    from fe_strategy_ros.solvers.dp.batch import solve_many
    from fe_strategy_ros.solvers.dp.expost import expost_bound, race_time_track
    from fe_strategy_ros.studies.montecarlo import draw_cars
    from fe_strategy_ros.studies.robustness import scenarios

    kernel.load()  # as a study's worker runs after its first few bounds
    track = load_track(track_file or resources.DEFAULT_TRACK)
    n = 16 if quick else 48
    scen = scenarios(track, n, seed)
    cars = draw_cars(car_model.load_profile("typical"), list(range(n)), track, seed)
    out = {"n": n, "track": track.name, "seed": seed, "grid": "paper", "car": "typical"}
    for key, work in (("bound", lambda: expost_bound(track, scen, cars)),
                      ("references", lambda: solve_many(race_time_track(track), scen))):
        wall, cpu = time.perf_counter(), time.process_time()
        work()
        out[f"{key}_ms_per_race"] = (time.perf_counter() - wall) / n * 1e3
        out[f"{key}_cpu_ms_per_race"] = (time.process_time() - cpu) / n * 1e3
    out["lines"] = [
        f"N = {n} races (seed {seed}, {track.name}, paper grid), one process: ex-post bound of "
        f"a typical car {out['bound_ms_per_race']:.0f} ms per race (CPU "
        f"{out['bound_cpu_ms_per_race']:.0f} ms: {1e3 / out['bound_ms_per_race']:.1f} "
        f"bounds/s per worker); the Monte Carlo's references on the same races (model's car, "
        f"shared by SC mask) {out['references_ms_per_race']:.0f} ms per race"]
    return out
