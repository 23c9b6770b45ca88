"""``fe-strategy bench``: measured speed against the paper's reported figures, in one run.

Paper figures (i7-8700, MATLAB): DP 21.2 min on the chosen grid (BE 21, SOC 210, T 31, TM 7),
45.2 min with BE 31; A-ECMS 0.5 s for 12 races; PSO about 17 h (section 4.2).
"""

from __future__ import annotations

import importlib
import statistics
import sys
import time
import tracemalloc

import numpy as np

from fe_strategy_ros.cli.args import DEFAULT_TRACK, HelpFormatter, int_arg
from fe_strategy_ros.core.scenarios import Scenario
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.io.files import check_writable, write_json
from fe_strategy_ros.solvers.dp import solve

PAPER_DP_PAPER_GRID_S = 21.2 * 60
PAPER_DP_BE31_S = 45.2 * 60
TARGETS_S = {"paper": 1.0, "fine": 10.0}

#: Optional sections contributed by other modules: (module, function, label).
SECTIONS = (("fe_strategy_ros.studies.bench", "bench_aecms", "A-ECMS / PSO", "aecms"),
            ("fe_strategy_ros.studies.bench", "bench_montecarlo", "Monte Carlo", "montecarlo"),
            ("fe_strategy_ros.studies.bench", "bench_bound", "Robustness bound", "bound"),
            ("fe_strategy_ros.nodes.bench", "bench_ros", "ROS graph", "ros"))


def register(sub) -> None:
    p = sub.add_parser(
        "bench",
        help="measure speed vs the paper's figures (DP, A-ECMS, PSO, Monte Carlo, "
             "robustness bound, ROS graph)",
        description="Times the DP on the paper and fine grids (the paper's DP case: T0 = 30 C, "
                    "SC laps 15-17), the A-ECMS/PSO, the Monte Carlo, the robustness study's "
                    "ex-post bound per race and the ROS graph, and prints each against the "
                    "paper's figure as a ratio where the paper has one.",
        formatter_class=HelpFormatter)
    p.add_argument("--track", default=DEFAULT_TRACK, help="track YAML")
    p.add_argument("--repeats", type=int_arg(1, 100), default=3,
                   help="DP repeats (median reported)")
    p.add_argument("--quick", action="store_true",
                   help="smaller PSO run, extrapolated (labelled as such)")
    p.add_argument("--only", choices=["dp", "aecms", "montecarlo", "bound", "ros"],
                   default=None,
                   help="run one section only")
    p.add_argument("--json", default=None, metavar="PATH", help="write the numbers as JSON")
    p.add_argument("--estimate", action="store_true",
                   help="print how long the chosen sections take and stop")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


#: Wall seconds of each section on the 2-core development machine (full, --quick): the
#: estimate printed before the run and the weights of its progress bar.
NOMINAL_S = {"dp": (15, 15), "aecms": (140, 10), "montecarlo": (230, 50), "bound": (10, 4),
             "ros": (15, 15)}


def sections(only: str | None) -> list[str]:
    return [k for k in NOMINAL_S if only in (None, k)]


def estimate_s(only: str | None, quick: bool) -> float:
    return float(sum(NOMINAL_S[k][1 if quick else 0] for k in sections(only)))


def bench_dp(track_path: str, repeats: int) -> dict:
    track = load_track(track_path)
    scen = Scenario(30.0, ((15, 3),))
    out = {}
    for grid in ("paper", "fine"):
        times = []
        for _ in range(repeats if grid == "paper" else max(1, repeats // 2)):
            t0 = time.perf_counter()
            res = solve(track, scen, grid)
            times.append(time.perf_counter() - t0)
        tracemalloc.start()
        solve(track, scen, grid)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        med = statistics.median(times)
        paper = PAPER_DP_PAPER_GRID_S if grid == "paper" else PAPER_DP_BE31_S
        out[grid] = {"grid": res.grid.as_dict(), "median_s": med, "runs_s": times,
                     "target_s": TARGETS_S[grid], "meets_target": med < TARGETS_S[grid],
                     "paper_s": paper, "speedup_vs_paper": paper / med,
                     "peak_memory_mb": peak / 2**20, "race_time_s": res.race_time_s}
    return out


def bench_policies(track_path: str) -> dict:
    """Start-up (table build) and per-lap decision time of the DP-based live strategists."""
    from fe_strategy_ros.core.plant import initial_state
    from fe_strategy_ros.core.race import Observation
    from fe_strategy_ros.strategies import registry

    track = load_track(track_path)
    out = {}
    for name in [b.name for b in registry.builders() if b.dp_sized]:
        t0 = time.perf_counter()
        strat = registry.make_strategy(name, track)
        build = time.perf_counter() - t0
        obs = Observation(lap=10, total_laps=track.laps, state=initial_state(track, [26.0]),
                          sc_now=np.zeros(1, bool))
        times = []
        for _ in range(50):
            t0 = time.perf_counter()
            strat.decide(track, obs)
            times.append(time.perf_counter() - t0)
        out[name] = {"build_s": build, "decision_median_ms": statistics.median(times) * 1e3}
    return out


def run(args) -> int:
    load_track(args.track)  # a bad track is refused before any timing
    if args.json:
        check_writable(args.json, "--json")
    todo = sections(args.only)
    est = estimate_s(args.only, args.quick)
    print(f"bench: {', '.join(todo)}: about {est / 60:.1f} min (2-core development machine; "
          f"longer when it is busy){'' if args.quick else '; --quick: shorter runs'}",
          flush=True)
    if args.estimate:
        return 0
    from tqdm import tqdm

    bar = tqdm(total=est, desc="bench", unit="s", disable=args.no_progress,
               bar_format="{l_bar}{bar}| {elapsed} elapsed, about {remaining} left")
    report: dict = {}
    for key in todo:
        bar.set_postfix_str(key)
        t0 = time.perf_counter()
        lines = _section(key, args, report)
        report.setdefault("wall_s", {})[key] = time.perf_counter() - t0
        bar.update(NOMINAL_S[key][1 if args.quick else 0])
        for line in lines:
            bar.write(line, file=sys.stdout)
    bar.close()
    if args.json:
        write_json(args.json, report)
    return 0


def _section(key: str, args, report: dict) -> list[str]:
    """Run one section into ``report``; its printed lines."""
    if key == "dp":
        return _dp_section(args, report)
    module, func, label = next((m, f, lab) for m, f, lab, k in SECTIONS if k == key)
    fn = getattr(importlib.import_module(module), func)
    section = fn(args.quick) if key in ("aecms", "montecarlo", "bound") else fn()
    report[key] = section
    lines = section.get("lines") or (_aecms_lines(section) if key == "aecms" else [])
    return [f"{label}:", *(f"  {line}" for line in lines)]


def _dp_section(args, report: dict) -> list[str]:
    from fe_strategy_ros.solvers.dp import kernel

    load_s = kernel.load()  # timed apart: a process pays it once (kernel.LOAD_AFTER_S)
    report["dp_step"] = {"compiled": kernel.AVAILABLE, "load_s": load_s}
    dp = bench_dp(args.track, args.repeats)
    report["dp"] = dp
    step = (f"the DP step compiled (numba), loaded in {load_s:.2f} s before the timings, once "
            f"per process" if kernel.AVAILABLE else "the numpy DP step (numba not installed)")
    lines = ["DP (T0 = 30 C, SC laps 15-17). Paper: 21.2 min on its grid; 45.2 min with BE 31 "
             f"(T 31), a smaller grid than our fine one (T 101, TM 21); {step}"]
    for name, r in dp.items():
        g = r["grid"]
        lines.append(f"  {name:<6} BE {g['n_be']:>2} SOC {g['n_soc']:>3} T {g['n_temp']:>3} "
                     f"TM {g['n_tm']:>2}: {r['median_s']:7.3f} s (target < {r['target_s']:g} s, "
                     f"{'met' if r['meets_target'] else 'MISSED'}), "
                     f"{r['speedup_vs_paper']:,.0f}x faster than the paper's "
                     f"{r['paper_s'] / 60:.1f} min, peak memory {r['peak_memory_mb']:.1f} MB")
    pol = bench_policies(args.track)
    report["policies"] = pol
    lines.append("DP-based live strategists (built at start-up, then one-lap lookahead per lap; "
                 "built here with the compiled step, in a node's own process on numpy, which "
                 "does not load the compiler for one build: about 1.3 s for the SDP)")
    for name, r in pol.items():
        lines.append(f"  {name:<9} build {r['build_s']:.2f} s, decision "
                     f"{r['decision_median_ms']:.2f} ms median")
    return lines


def _aecms_lines(r: dict) -> list[str]:
    """Human summary of :func:`fe_strategy_ros.bench_aecms.bench_aecms`'s numbers."""
    return [
        f"12-race evaluation of one particle: {r['particle_eval_in_swarm_batch_ms']:.2f} ms "
        f"inside a swarm batch (target < {r['particle_eval_target_ms']:g} ms, paper "
        f"{r['particle_eval_paper_ms']:g} ms: {r['particle_speedup_vs_paper_batched']:,.0f}x), "
        f"{r['particle_eval_single_call_ms_median']:.1f} ms as a lone call "
        f"({r['particle_speedup_vs_paper_single']:,.0f}x)",
        f"PSO swarm {r['pso_swarm']} x {r['pso_iters']} iterations: "
        f"{r['pso_full_size_s']:.1f} s ({r['pso_full_size_label']}; target < "
        f"{r['pso_target_s']:g} s, paper ~17 h: {r['pso_speedup_vs_paper']:,.0f}x), "
        f"best cost {r['pso_best_cost_s']:.2f} s",
    ]
