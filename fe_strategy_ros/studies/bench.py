"""A-ECMS timings for ``fe-strategy bench``: particle evaluation and the paper-size PSO.

Paper (section 4.2, i7-8700, MATLAB): 0.5 s per particle (12 races), PSO 5000 x 25 ~ 17 h.
"""

from __future__ import annotations

import os
import time

import numpy as np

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
    track = load_track(track_file or "marrakesh")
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
