"""Strategists on a real car: every shipped strategist raced on disturbed cars, measured against
the ex-post bound of the car as it really ran.

Per car case (a profile of ``config/cars/``, :mod:`fe_strategy_ros.core.car`) every race gets
its own car, drawn from ``(seed, race index)`` alone: the same car for every strategist, batch,
worker and backend. The bound is the clairvoyant DP that knows the SC laps, the car's biases and
every lap's disturbance, with mu_SC = 1 (:mod:`fe_strategy_ros.solvers.dp.expost`): nobody can
beat it, and a race is *finishable* when it finishes. Every finishable race counts for every
strategist; unfinished ones are counted (by energy and by temperature), never dropped. Gaps are
over the races the strategist finished; ``loss_vs_exact_pct`` is the mean, over the races
finished on both cars, of the race time lost against the same race on the exact car.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from fe_strategy_ros.core import car as car_model
from fe_strategy_ros.core.race import simulate
from fe_strategy_ros.core.scenarios import SC_LAWS, Scenario, ScenarioBatch
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.solvers.dp import DPGrid, kernel
from fe_strategy_ros.studies.backend import LocalBackend
from fe_strategy_ros.studies.montecarlo import bounds_shared, build_cached, car_bounds
from fe_strategy_ros.studies.montecarlo import by_race_id as _cat
from fe_strategy_ros.studies.montecarlo import draw_cars as _car

CHUNK = 100  # races per task
SHARED_PASSES = "one backward pass per SC mask (the car runs every race the same)"


def scenarios(track: Track, n: int, seed: int, sc_law: str = "mc") -> list[Scenario]:
    """The study's races: ``n`` draws of the SC law (seeded)."""
    return SC_LAWS[sc_law].sample(np.random.default_rng(seed), n, track.laps)


def _race_task(args) -> dict:
    track, name, options, scen, ids, profile, seed = args
    strat = build_cached(name, track, options)
    car = _car(profile, ids, track, seed)
    log = simulate(track, ScenarioBatch.from_scenarios(scen, track.laps), strat, car=car)
    n = log.laps_run
    rows = np.arange(log.batch)
    soc_end = log.soc[rows, n]
    temp_end = log.battery_temp_c[rows, n]
    est = strat.learnt_history()
    at10 = (est[9] if est is not None and len(est) >= 10 else np.full(log.batch, np.nan))
    return {"ids": np.asarray(ids), "race_time_s": log.race_time_s, "feasible": log.feasible,
            "energy_out": soc_end < -1e-9,
            "temp_out": temp_end > track.battery_temp_max_c + 1e-9,
            "soc_end": soc_end, "temp_end_c": temp_end, "bias_est_lap10": at10,
            "energy_bias": car.energy_bias}


def _stats(track: Track, sim: dict, bound: dict, exact: dict | None) -> dict:
    ok = bound["feasible"]
    fin = ok & sim["feasible"]
    gap = (sim["race_time_s"] - bound["race_time_s"]) / bound["race_time_s"] * 100.0
    g = gap[fin]
    n_ok = int(ok.sum())
    out = {
        "finishable": n_ok, "finished": int(fin.sum()),
        "unfinished": int((ok & ~sim["feasible"]).sum()),
        "unfinished_energy": int((ok & sim["energy_out"]).sum()),
        "unfinished_temperature": int((ok & sim["temp_out"]).sum()),
        "unfinished_pct": 100.0 * (ok & ~sim["feasible"]).sum() / n_ok if n_ok else float("nan"),
        "mean_gap_pct": float(g.mean()) if g.size else float("nan"),
        "p95_gap_pct": float(np.percentile(g, 95)) if g.size else float("nan"),
        "margin_at_flag_kwh_mean": float(sim["soc_end"][fin].mean() * track.battery_kwh)
        if g.size else float("nan"),
        "thermal_margin_at_flag_c_mean": float(track.battery_temp_max_c
                                               - sim["temp_end_c"][fin].mean())
        if g.size else float("nan"),
    }
    if exact is not None:
        both = fin & exact["feasible"]
        loss = (sim["race_time_s"] - exact["race_time_s"]) / exact["race_time_s"] * 100.0
        out["loss_vs_exact_pct"] = float(loss[both].mean()) if both.any() else float("nan")
    err = (sim["bias_est_lap10"] - sim["energy_bias"]) * 100.0
    if np.isfinite(err).any():
        e = np.abs(err[np.isfinite(err)])
        out["bias_error_lap10_pct"] = {"median_abs": float(np.median(e)),
                                       "p90_abs": float(np.percentile(e, 90)),
                                       "within_0.5": float((e <= 0.5).mean())}
    return out


def run_robustness(track: Track, n: int, seed: int, cars: dict[str, car_model.CarProfile],
                   strategists: list[str], sc_law: str = "mc", grid: str | DPGrid = "paper",
                   workers: int = 2, strategy_options: dict[str, dict] | None = None,
                   progress: Callable | None = None, backend=None) -> dict:
    """The whole report (JSON-ready); the same seed gives the same report on any backend."""
    kernel.load()  # thousands of DPs: the compiled step from the start, before workers fork
    own = backend is None
    backend = backend or LocalBackend(workers)
    try:
        return _run(track, n, seed, cars, strategists, sc_law, DPGrid.parse(grid),
                    strategy_options or {}, progress, backend)
    finally:
        if own:
            backend.close()


def _tasks(scen: list[Scenario]):
    for i in range(0, len(scen), CHUNK):
        yield scen[i:i + CHUNK], list(range(i, min(i + CHUNK, len(scen))))


def _run(track, n, seed, cars, strategists, sc_law, grid, options, progress, backend) -> dict:
    t_start = time.perf_counter()
    scen = scenarios(track, n, seed, sc_law)
    if isinstance(backend, LocalBackend):  # forked workers inherit the built tables
        for name in strategists:
            build_cached(name, track, options.get(name, {}))
    report = {"track": track.name, "n": n, "seed": seed, "sc_law": sc_law,
              "grid": grid.as_dict(), "strategists": strategists,
              "cars": {k: p.as_dict() for k, p in cars.items()},
              "bound": "ex-post clairvoyant DP of each race's real car (SC laps, biases and "
                       "every lap's disturbance known), mu_SC = 1",
              "results": {}, "timing": {"backend": backend.describe()}}
    sims: dict[str, dict[str, dict]] = {}
    for label, prof in cars.items():
        t0 = time.perf_counter()
        tasks = list(_tasks(scen))
        # one backward pass per race, or per SC mask where the car runs every race the same
        # (the model's car: the Monte Carlo's references)
        bound = car_bounds(track, scen, list(range(n)), prof, seed, grid, backend, progress,
                           f"{label}: bounds")
        report["timing"][f"{label}_bounds_s"] = time.perf_counter() - t0
        res = report["results"][label] = {
            "finishable": int(bound["feasible"].sum()),
            "unfinishable_energy": int((~bound["feasible"] & bound.get(
                "energy", np.zeros(n, bool))).sum()),
            "unfinishable_temperature": int((~bound["feasible"] & bound.get(
                "temperature", np.zeros(n, bool))).sum()),
            "bound_passes": (SHARED_PASSES if bounds_shared(prof, track, scen)
                             else "one backward pass per race"),
            "strategists": {}}
        sims[label] = {}
        for name in strategists:
            t1 = time.perf_counter()
            sim = _cat(backend.map(
                _race_task, [(track, name, options.get(name, {}), s, i, prof, seed)
                             for s, i in tasks], [len(s) for s, _ in tasks], progress,
                f"{label}: {name}"))
            sims[label][name] = sim
            exact = sims.get("exact", {}).get(name)
            res["strategists"][name] = _stats(track, sim, bound, exact)
            report["timing"][f"{label}_{name}_s"] = time.perf_counter() - t1
    total = time.perf_counter() - t_start
    report["timing"]["total_s"] = total
    report["timing"]["races_per_s"] = n * len(cars) / total
    exact = next((label for label, p in cars.items() if p.is_exact), None)
    report["timing"].update(_case_speeds(report["timing"], n, list(cars), strategists, exact))
    return report


def _case_speeds(timing: dict, n: int, labels: list[str], strategists: list[str],
                 exact: str | None) -> dict:
    """Races per second of each car case (its bounds and its strategists, in this run); the
    case of the model's car (``exact``, if any) is the Monte Carlo's work on these races (its
    references, shared by SC mask, and every strategist): ``montecarlo_races_per_s``."""
    case_s = {label: timing[f"{label}_bounds_s"] + sum(timing[f"{label}_{name}_s"]
                                                       for name in strategists)
              for label in labels}
    out = {"case_races_per_s": {label: n / s if s > 0 else float("nan")
                                for label, s in case_s.items()}}
    if exact is not None:
        out["montecarlo_races_per_s"] = out["case_races_per_s"][exact]
    return out


def markdown_table(report: dict) -> str:
    lines = [f"# Robustness: {report['track']}, N = {report['n']} races per car, seed "
             f"{report['seed']}, SC law {report['sc_law']}", "",
             f"Bound: {report['bound']}. Unfinished counts are of the finishable races (the "
             "bound finishes them); gaps are over the races the strategist finished.", "",
             "| car | strategist | finishable | unfinished (energy / temp.) | unfinished % | "
             "mean gap % | p95 gap % | loss vs exact car % | margin at flag kWh | "
             "bias error at lap 10 (median abs, %) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for label, res in report["results"].items():
        for name, r in res["strategists"].items():
            be = r.get("bias_error_lap10_pct", {}).get("median_abs", float("nan"))
            lines.append(
                f"| {label} | {name} | {r['finishable']} | {r['unfinished']} "
                f"({r['unfinished_energy']} / {r['unfinished_temperature']}) | "
                f"{r['unfinished_pct']:.2f} | {r['mean_gap_pct']:.3f} | {r['p95_gap_pct']:.3f} | "
                f"{r.get('loss_vs_exact_pct', float('nan')):.3f} | "
                f"{r['margin_at_flag_kwh_mean']:.3f} | {be:.2f} |")
    shared = [label for label, res in report["results"].items()
              if res.get("bound_passes") == SHARED_PASSES]
    if shared:
        lines += ["", f"Bounds shared by SC mask (one backward pass per mask: the car runs "
                      f"every race the same, only its sensors differ): {', '.join(shared)}; "
                      f"the other cases one per race."]
    t = report["timing"]
    lines += ["", f"Wall time {t['total_s']:.0f} s ({t['races_per_s']:.1f} races/s per car "
                  f"case, bound included; {t['backend']})."]
    if "case_races_per_s" in t:
        cases = ", ".join(f"{k} {v:.1f}" for k, v in t["case_races_per_s"].items())
        lines[-1] += f" Per case, races/s: {cases}"
        if "montecarlo_races_per_s" in t:
            lines[-1] += (f"; the Monte Carlo's work on these races (the model's car) "
                          f"{t['montecarlo_races_per_s']:.1f}")
        lines[-1] += "."
    return "\n".join(lines) + "\n"
