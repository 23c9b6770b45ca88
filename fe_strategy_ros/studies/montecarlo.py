"""Held-out Monte Carlo benchmark: real-time strategists vs the clairvoyant DP of each scenario.

Reference: the DP of eq. 3 with mu_SC = 1, i.e. the least race time a strategist that knew the
SC laps in advance could reach (the paper's mu_SC < 1 weighting is a planning device, not the
race result, so it is switched off for the reference). Scenarios where even that DP cannot
finish are counted apart ("impossible for anyone"); every other race counts for every
strategist: a race it does not finish is a DNF, scored with a stated penalty (:data:`DNF_GAP_PCT`),
never dropped. References are solved per SC mask (:mod:`fe_strategy_ros.solvers.dp.batch`) and
strategists run in batches; both are cut into the same tasks whatever the backend.
"""

from __future__ import annotations

import hashlib
import pickle
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from fe_strategy_ros.core import car as car_model
from fe_strategy_ros.core import race_rules
from fe_strategy_ros.core.car import car_record
from fe_strategy_ros.core.plant import CommandFlag
from fe_strategy_ros.core.race import simulate
from fe_strategy_ros.core.scenarios import SC_LAWS, Scenario, ScenarioBatch, paper_scenarios
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.solvers.dp import DPGrid, kernel, solve
from fe_strategy_ros.solvers.dp.batch import plan_tasks, solve_task
from fe_strategy_ros.solvers.dp.expost import expost_bound
from fe_strategy_ros.strategies import registry
from fe_strategy_ros.studies.backend import LocalBackend

MC_DISTRIBUTION = SC_LAWS["mc"]  # SC periods of 1-6 laps
#: Gap charged for a DNF in the penalised mean (a DNF scores nothing: 10 % is ~280 s, 20x the
#: worst gap of any finishing strategist measured here).
DNF_GAP_PCT = 10.0
REF_CHUNK = 256  # scenarios per reference task (one backward pass per task)
SIM_CHUNK = 250  # races per strategist task
#: race index of the first paper scenario on a drawn car (past --n's largest: never a random
#: race's index, and independent of N)
PAPER_RACE_ID0 = 100_000
BOUND_CHUNK = 100  # races per ex-post bound task


def race_time_track(track: Track) -> Track:
    """The track with mu_SC = 1: the DP then minimises the race time itself."""
    return track.with_changes(safety_car=replace(track.safety_car, weight_before=1.0))


def _dp_reference(args) -> tuple[bool, float]:
    track, scen, grid = args
    r = solve(track, scen, grid)
    return r.feasible, r.race_time_s


def dp_references_per_scenario(track: Track, scenarios: list[Scenario], grid: DPGrid,
                               backend=None) -> tuple[np.ndarray, np.ndarray]:
    """The former way (one :func:`solve` per scenario), kept for ``fe-strategy bench``."""
    backend = backend or LocalBackend(1)
    out = backend.map(_dp_reference, [(race_time_track(track), s, grid) for s in scenarios])
    return np.array([o[0] for o in out]), np.array([o[1] for o in out])


def _ref_task(args) -> dict:
    track, task, grid, car = args
    return solve_task(track, task, grid, car=car)


def shared_bounds(track: Track, scenarios: list[Scenario], grid: DPGrid, backend=None,
                  progress: Callable | None = None, car=None, desc: str = "DP refs") -> dict:
    """Clairvoyant DP (mu_SC = 1) of every scenario, batched by SC mask: ``feasible``,
    ``race_time_s``, ``energy`` / ``temperature`` (unfinishable for that). ``car``: ``None``
    (the model) or one car (batch 1) that runs every race the same
    (:attr:`~fe_strategy_ros.core.car.CarProfile.same_every_race`)."""
    backend = backend or LocalBackend(1)
    ref_track = race_time_track(track)
    tasks = plan_tasks(scenarios, track.laps, REF_CHUNK)
    out = backend.map(_ref_task, [(ref_track, t, grid, car) for t in tasks],
                      [t.size for t in tasks], progress, desc)
    b = len(scenarios)
    res = {"feasible": np.zeros(b, bool), "race_time_s": np.full(b, np.nan),
           "energy": np.zeros(b, bool), "temperature": np.zeros(b, bool)}
    for r in out:
        idx = list(r["index"])
        for k in res:
            res[k][idx] = r[k]
    return res


def dp_references(track: Track, scenarios: list[Scenario], grid: DPGrid, backend=None,
                  progress: Callable | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Clairvoyant DP (mu_SC = 1) feasibility and race time per scenario, batched by SC mask."""
    b = shared_bounds(track, scenarios, grid, backend, progress)
    return b["feasible"], b["race_time_s"]


def reference_backward_passes(track: Track, n: int, seed: int, sc_law: str = "mc") -> int:
    """About how many backward passes the references of a run need: one per distinct SC mask
    (the same draw as :func:`run_montecarlo`), for the CLI's cost guard."""
    scen = SC_LAWS[sc_law].sample(np.random.default_rng(seed), n, track.laps) + \
        paper_scenarios()
    return len({s.sc_mask(track.laps).tobytes() for s in scen})


_BUILT: dict[str, object] = {}  # per process: strategists built once, reused by every task


def build_cached(name: str, track: Track, options: dict):
    key = hashlib.sha1(pickle.dumps((name, track, sorted(options.items())))).hexdigest()
    if key not in _BUILT:
        _BUILT[key] = registry.make_strategy(name, track, **options)
    return _BUILT[key]


def _sim_task(args) -> dict:
    track, name, options, scenarios, *on_car = args  # on_car: (profile, race ids, car seed)
    strat = build_cached(name, track, options)
    car = None
    if on_car:
        profile, ids, seed = on_car
        car = draw_cars(profile, ids, track, seed)
    log = simulate(track, ScenarioBatch.from_scenarios(scenarios, track.laps), strat, car=car)
    corrected = ((log.flags & ~int(CommandFlag.SAFETY_CAR)) != 0).sum(axis=1)
    out = {"race_time_s": log.race_time_s, "feasible": log.feasible, "corrected": corrected}
    if car is not None:  # why a race was not finished, on the truth
        end = (np.arange(log.batch), log.laps_run)
        out["energy_out"] = log.soc[end] < -1e-9
        out["temp_out"] = log.battery_temp_c[end] > track.battery_temp_max_c + 1e-9
    return out


def run_strategist(track: Track, name: str, options: dict, scenarios: list[Scenario],
                   backend, progress: Callable | None = None, desc: str = "",
                   car: tuple | None = None) -> dict:
    """Race times, finish flags and corrected-lap counts of one strategist, in tasks.
    ``car``: ``(profile, race ids, car seed)``, every race on its own drawn car (and
    ``energy_out`` / ``temp_out`` per race); None: the model's car."""
    chunks = [(i, min(i + SIM_CHUNK, len(scenarios))) for i in range(0, len(scenarios),
                                                                      SIM_CHUNK)]
    tasks = [(track, name, options, scenarios[a:b])
             + (() if car is None else (car[0], list(car[1][a:b]), car[2])) for a, b in chunks]
    out = backend.map(_sim_task, tasks, [b - a for a, b in chunks], progress, desc)
    return {k: np.concatenate([o[k] for o in out]) for k in out[0]}


def draw_cars(profile, ids, track: Track, seed: int):
    """The cars of races ``ids`` (:func:`core.car.draw`, over the race's horizon): race i's
    car depends only on ``(seed, i)``, whatever the batch, worker or backend."""
    return car_model.draw(profile, ids, race_rules.horizon_laps(track, track.regulations), seed)


def bound_task(args) -> dict:
    """A worker's unit: ``(track, scenarios, race ids, profile, car seed, grid)`` -> the
    ex-post bound of each of those races on its car, with its ``ids``."""
    track, scen, ids, profile, seed, grid = args
    out = expost_bound(race_time_track(track), scen, draw_cars(profile, ids, track, seed),
                       grid=grid)
    return {"ids": np.asarray(ids), **out}


def by_race_id(out: list[dict]) -> dict:
    """Tasks' outputs concatenated in race-id order."""
    order = np.argsort(np.concatenate([o["ids"] for o in out]), kind="stable")
    return {k: np.concatenate([np.atleast_1d(o[k]) for o in out])[order] for k in out[0]}


def bounds_shared(profile, track: Track, scenarios=()) -> bool:
    """Whether :func:`car_bounds` bounds these races per SC mask: a car that runs every race the
    same (:attr:`~fe_strategy_ros.core.car.CarProfile.same_every_race`: fixed biases, no
    per-lap spread, any sensors), under the paper's rules, no FCY."""
    return (profile.same_every_race and track.regulations.is_paper
            and not any(s.fcy_periods for s in scenarios))


def car_bounds(track: Track, scenarios: list[Scenario], ids: list[int], profile, seed: int,
               grid: DPGrid, backend, progress: Callable | None = None,
               desc: str = "bounds") -> dict:
    """The ex-post bound of every race on its own drawn car (the robustness study's tasks):
    ``feasible``, ``race_time_s``, ``energy`` / ``temperature`` (unfinishable for that). Where
    :func:`bounds_shared`, like the model's car, one backward pass per SC mask
    (:func:`shared_bounds`); otherwise one per race."""
    if bounds_shared(profile, track, scenarios):
        car = None if profile.is_exact else draw_cars(profile, [0], track, seed)
        return shared_bounds(track, scenarios, grid, backend, progress, car, desc)
    tasks = [(track, scenarios[i:i + BOUND_CHUNK], list(ids[i:i + BOUND_CHUNK]), profile, seed,
              grid) for i in range(0, len(scenarios), BOUND_CHUNK)]
    return by_race_id(backend.map(bound_task, tasks, [len(t[1]) for t in tasks], progress,
                                  desc))


def car_note(car: dict | None) -> str:
    """One line of a table saying which car its figures are on."""
    if not car:
        return "Car: the model's (exact)."
    sets = ", ".join(car.get("overrides") or []) or "none"
    return (f"Car: **{car['profile']}** (overrides: {sets}; car seed {car['seed']}), every race "
            f"on its own car drawn from (car seed, race index); references and finishable are "
            f"the ex-post bound of each race's car.")


def strategist_stats(sim: dict, ref_ok: np.ndarray, ref_time_s: np.ndarray) -> dict:
    """Scores of one strategist over the scenarios the reference can finish (DNFs counted)."""
    gap = (sim["race_time_s"] - ref_time_s) / ref_time_s * 100.0
    fin = ref_ok & sim["feasible"]
    g = gap[fin]
    n_ok, n_fin = int(ref_ok.sum()), int(fin.sum())
    penalised = np.where(sim["feasible"], gap, DNF_GAP_PCT)[ref_ok]
    return {
        "scenarios": n_ok,
        "finished": n_fin,
        "finished_fraction": n_fin / n_ok if n_ok else float("nan"),
        "mean_gap_pct": float(g.mean()) if g.size else float("nan"),
        "p95_gap_pct": float(np.percentile(g, 95)) if g.size else float("nan"),
        "worst_gap_pct": float(g.max()) if g.size else float("nan"),
        "penalised_mean_gap_pct": float(penalised.mean()) if n_ok else float("nan"),
        "mean_race_time_s": float(sim["race_time_s"][fin].mean()) if g.size else float("nan"),
        "violations": int((ref_ok & ~sim["feasible"]).sum()),
        "violations_impossible_anyway": int((~ref_ok & ~sim["feasible"]).sum()),
        "fallback_or_corrected_laps": int(sim["corrected"][ref_ok].sum()),
        "gaps_pct": [float(x) for x in gap],
        "feasible": [bool(x) for x in sim["feasible"]],
    }


def dnf_class(scen: Scenario, laps: int) -> str:
    """Why a finishable race was not finished, from its SC laps."""
    mask = scen.sc_mask(laps)
    late = int(mask[-8:].sum())
    if late >= 4:
        return "long SC in the last 8 laps (>= 4 SC laps there)"
    if len(scen.sc_periods) >= 2 and mask.sum() >= 8:
        return "several SC periods, >= 8 SC laps in all"
    if late >= 1:
        return "short SC in the last 8 laps"
    return "other"


def dnf_classes(scenarios: list[Scenario], unfinished: np.ndarray, laps: int) -> dict:
    """Count of each :func:`dnf_class` among the unfinished races, with up to 3 examples."""
    out: dict[str, dict] = {}
    counts = Counter()
    for i in np.flatnonzero(unfinished):
        c = dnf_class(scenarios[i], laps)
        counts[c] += 1
        ex = out.setdefault(c, {"count": 0, "examples": []})
        if len(ex["examples"]) < 3:
            ex["examples"].append({"t0_c": scenarios[i].t0_c,
                                   "sc_periods": [list(p) for p in scenarios[i].sc_periods]})
    for c, n in counts.items():
        out[c]["count"] = n
    return out


def run_montecarlo(track: Track, n: int, seed: int, strategists: list[str],
                   grid: str | DPGrid = "paper", workers: int = 2,
                   strategy_options: dict[str, dict] | None = None,
                   progress: Callable | None = None, backend=None, car=None,
                   car_seed: int = 0, sc_law: str = "mc") -> dict:
    """The whole report (JSON-ready). Same seed, same report (timings under ``timing``),
    whatever the backend. ``progress(total=, desc=)`` makes a bar (tqdm's signature).
    ``car``: a :class:`~fe_strategy_ros.core.car.CarProfile`; a non-exact one races random
    race i on the car of ``(car_seed, i)`` (paper scenario j: ``PAPER_RACE_ID0 + j``), against
    the ex-post bound of that car; None or exact: the model's car, today's report.
    ``sc_law``: the random races' SC law (:data:`~fe_strategy_ros.core.scenarios.SC_LAWS`;
    ``mc``, the default, is the SDP's model of the SC); the paper's 12 are as published."""
    kernel.load()  # thousands of DPs: the compiled step from the start, before workers fork
    own = backend is None
    backend = backend or LocalBackend(workers)
    car = None if car is None or car.is_exact else car
    try:
        return _run(track, n, seed, strategists, DPGrid.parse(grid), strategy_options or {},
                    progress, backend, car, car_seed, sc_law)
    finally:
        if own:
            backend.close()


def _run(track, n, seed, strategists, grid, options, progress, backend, car=None,
         car_seed=0, sc_law="mc") -> dict:
    t_start = time.perf_counter()
    rng = np.random.default_rng(seed)
    sets = {"random": SC_LAWS[sc_law].sample(rng, n, track.laps), "paper": paper_scenarios()}
    ids = {"random": list(range(n)), "paper": [PAPER_RACE_ID0 + j for j in range(12)]}
    if isinstance(backend, LocalBackend):  # build here: forked workers inherit the tables
        for name in strategists:
            build_cached(name, track, options.get(name, {}))
    t_builds = time.perf_counter() - t_start
    if car is None:
        refs = {k: dp_references(track, v, grid, backend, progress if k == "random" else None)
                for k, v in sets.items()}
    else:
        bounds = {k: car_bounds(track, v, ids[k], car, car_seed, grid, backend,
                                progress if k == "random" else None) for k, v in sets.items()}
        refs = {k: (b["feasible"], b["race_time_s"]) for k, b in bounds.items()}
    timing = {"backend": backend.describe(), "strategist_builds_s": t_builds,
              "dp_references_s": time.perf_counter() - t_start - t_builds}
    report = {"track": track.name, "n": n, "seed": seed, "grid": grid.as_dict(),
              "sc_law": sc_law,
              "reference": "clairvoyant DP, mu_SC = 1 (least race time knowing the SC laps)",
              "dnf_gap_pct": DNF_GAP_PCT,
              "scenarios": {k: [{"t0_c": s.t0_c, "sc_periods": [list(p) for p in s.sc_periods]}
                                for s in v] for k, v in sets.items()},
              "impossible_for_anyone": {k: int((~refs[k][0]).sum()) for k in sets},
              "dp_race_time_s": {k: [float(x) for x in refs[k][1]] for k in sets},
              "results": {}}
    if car is not None:
        report["reference"] = ("ex-post clairvoyant DP of each race's real car (SC laps, "
                               "biases and every lap's disturbance known), mu_SC = 1")
        report["car"] = car_record(car, car_seed)
        report["impossible_by_cause"] = {
            k: {"energy": int((~b["feasible"] & b["energy"]).sum()),
                "temperature": int((~b["feasible"] & b["temperature"]).sum())}
            for k, b in bounds.items()}
    for name in strategists:
        t0 = time.perf_counter()
        report["results"][name] = {}
        for k, scen in sets.items():
            on_car = None if car is None else (car, ids[k], car_seed)
            sim = run_strategist(track, name, options.get(name, {}), scen, backend,
                                 progress if k == "random" else None, name, on_car)
            st = report["results"][name][k] = strategist_stats(sim, *refs[k])
            st["dnf_classes"] = dnf_classes(scen, refs[k][0] & ~sim["feasible"], track.laps)
            if car is not None:
                st["violations_energy"] = int((refs[k][0] & sim["energy_out"]).sum())
                st["violations_temperature"] = int((refs[k][0] & sim["temp_out"]).sum())
        timing[f"{name}_s"] = time.perf_counter() - t0
    timing["total_s"] = time.perf_counter() - t_start
    timing["races_per_s"] = (n + 12) / timing["total_s"]
    report["ranking"] = {k: ranking(report, k) for k in sets}
    report["timing"] = timing
    return report


def _split(r: dict) -> str:
    if "violations_energy" not in r:
        return ""
    return f" ({r['violations_energy']} / {r['violations_temperature']})"


def ranking(report: dict, key: str = "random") -> list[str]:
    """Strategists best first by the penalised mean gap (DNF = :data:`DNF_GAP_PCT`)."""
    res = report["results"]
    return sorted(res, key=lambda s: (res[s][key]["penalised_mean_gap_pct"], s))


def markdown_table(report: dict) -> str:
    imp = report["impossible_for_anyone"]
    n_paper = len(report["scenarios"]["paper"])
    dnf = report.get("dnf_gap_pct", DNF_GAP_PCT)
    car = report.get("car")
    cause = report.get("impossible_by_cause")
    why = "" if not cause else (f" (energy / temp.: {cause['random']['energy']} / "
                                f"{cause['random']['temperature']} random, "
                                f"{cause['paper']['energy']} / {cause['paper']['temperature']} "
                                f"paper)")
    law = report.get("sc_law", "mc")
    lines = [f"# Monte Carlo benchmark: {report['track']}, N = {report['n']}, "
             f"seed {report['seed']}" + ("" if law == "mc" else f", SC law {law} (the random "
                                         f"races; not the SDP's model)"), "",
             *([car_note(car), ""] if car else []),
             f"Reference: {report['reference']}. Scenarios impossible for anyone: "
             f"{imp['random']} of {report['n']} random, {imp['paper']} of {n_paper} paper"
             f"{why}; every other race counts for every strategist.", "",
             f"Ranked by the **penalised mean gap**: the mean over every finishable race, a "
             f"race the strategist did not finish (DNF) counted as a {dnf:g} % gap. The mean, "
             f"p95 and worst gaps are over the races the strategist finished (their number is "
             f"given).", "",
             "| rank in set | strategist | set (finishable) | finished | penalised mean gap % "
             f"| mean gap % (finished) | p95 gap % | worst gap % | DNF"
             f"{' (energy / temp.)' if car else ''} | corrected laps |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for k in ("random", "paper"):
        for rank, name in enumerate(ranking(report, k), 1):
            r = report["results"][name][k]
            lines.append(
                f"| {rank} | {name} | {k} ({r['scenarios']}) | {r['finished']} "
                f"({100 * r['finished_fraction']:.2f} %) | {r['penalised_mean_gap_pct']:.3f} | "
                f"{r['mean_gap_pct']:.3f} (over {r['finished']}) | {r['p95_gap_pct']:.3f} | "
                f"{r['worst_gap_pct']:.3f} | {r['violations']}{_split(r)} | "
                f"{r['fallback_or_corrected_laps']} |")
    lines += ["", "Finishable races not finished (random set), by class of their SC laps:", ""]
    for name in ranking(report, "random"):
        cls = report["results"][name]["random"].get("dnf_classes", {})
        text = "; ".join(f"{c}: {v['count']}" for c, v in cls.items()) or "none"
        lines.append(f"- {name}: {text}")
    t = report.get("timing", {})
    if "total_s" in t:
        lines += ["", f"Wall time {t['total_s']:.0f} s ({t['races_per_s']:.1f} races/s, "
                      f"{t['backend']})."]
    return "\n".join(lines) + "\n"
