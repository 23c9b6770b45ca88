"""What safety costs: the SDP's unfinished-but-finishable rate against its mean gap to the
clairvoyant DP, for each lever: the terminal penalty ``penalty_s`` of the expected
cost, and the chance constraint ``reserve_sc_laps`` (energy held back for the worst plausible SC
from here). One set of references, every point on the same scenarios.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from fe_strategy_ros.core.track import Track
from fe_strategy_ros.solvers.dp import DPGrid
from fe_strategy_ros.studies.montecarlo import (
    MC_DISTRIBUTION,
    dnf_classes,
    dp_references,
    run_strategist,
    strategist_stats,
)

#: (lever, options) of the default sweep: the DNF price under the former SC model and under the
#: default one, then the chance constraint (SC energy reserve) at a fixed price.
_FORMER = {"hazard_model": "expected_starts", "max_sc_laps": 10}
DEFAULT_POINTS = (
    [("penalty_s, former SC model (expected starts, <= 8 laps)",
      {**_FORMER, "penalty_s": p, "reserve_sc_laps": 0.0}) for p in (30.0, 100.0, 300.0, 1000.0,
                                                                      3000.0)]
    + [("penalty_s, SC hazard given green, <= 6 laps (default)",
        {"penalty_s": p, "reserve_sc_laps": 0.0}) for p in (100.0, 300.0, 1000.0, 3000.0)]
    + [("reserve_sc_laps, default SC model, penalty 300 s",
        {"penalty_s": 300.0, "reserve_sc_laps": r}) for r in (3.0, 6.0)])


def _label(opts: dict) -> str:
    return ", ".join(f"{k}={v:g}" for k, v in opts.items() if isinstance(v, int | float))


def frontier(track: Track, n: int, seed: int, points=DEFAULT_POINTS,
             grid: str | DPGrid = "paper", backend=None,
             progress: Callable | None = None) -> dict:
    """Rows (lever, options, unfinished rate, gaps) for every point, on one scenario draw."""
    grid = DPGrid.parse(grid)
    scen = MC_DISTRIBUTION.sample(np.random.default_rng(seed), n, track.laps)
    ref_ok, ref_t = dp_references(track, scen, grid, backend, progress)
    rows = []
    for lever, opts in points:
        sim = run_strategist(track, "sdp", dict(opts), scen, backend, progress, lever)
        st = strategist_stats(sim, ref_ok, ref_t)
        unfinished = ref_ok & ~sim["feasible"]
        rows.append({
            "lever": lever, "label": _label(opts),
            "hazard_model": "conditional", "max_sc_laps": 6, **opts,
            "finishable": st["scenarios"], "unfinished": st["violations"],
            "unfinished_pct": 100.0 * st["violations"] / max(st["scenarios"], 1),
            "mean_gap_pct": st["mean_gap_pct"], "p95_gap_pct": st["p95_gap_pct"],
            "worst_gap_pct": st["worst_gap_pct"],
            "penalised_mean_gap_pct": st["penalised_mean_gap_pct"],
            "dnf_classes": dnf_classes(scen, unfinished, track.laps)})
    return {"track": track.name, "n": n, "seed": seed, "grid": grid.as_dict(),
            "reference": "clairvoyant DP, mu_SC = 1", "impossible_for_anyone":
            int((~ref_ok).sum()), "rows": rows}
