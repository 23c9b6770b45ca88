"""Grid-sensitivity study of the DP (paper Fig. 3): race time and compute time per grid."""

from __future__ import annotations

import math
from collections.abc import Iterable

from fe_strategy_ros.core.scenarios import Scenario
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.solvers.dp.forward import solve
from fe_strategy_ros.solvers.dp.grid import DPGrid

#: The paper's sweep: BE points, SOC = 10 x BE, T points, TM = ceil(T / 5).
PAPER_BE_POINTS = (6, 11, 16, 21, 26, 31)
PAPER_TEMP_POINTS = (11, 21, 31, 41, 51, 61, 71, 81, 91, 101)


def paper_sweep_grids(be_points: Iterable[int] = PAPER_BE_POINTS,
                      temp_points: Iterable[int] = PAPER_TEMP_POINTS) -> list[DPGrid]:
    return [DPGrid(nb, 10 * nb, nt, math.ceil(nt / 5)) for nb in be_points for nt in temp_points]


def run_sweep(track: Track, scenario: Scenario, grids: list[DPGrid], progress=None) -> list[dict]:
    """One DP per grid; rows of the CSV (``progress`` wraps the iterable, e.g. tqdm)."""
    rows = []
    it = progress(grids) if progress else grids
    for g in it:
        r = solve(track, scenario, g)
        rows.append({**g.as_dict(), "feasible": r.feasible,
                     "race_time_s": r.race_time_s, "weighted_cost_s": r.weighted_cost_s,
                     "compute_time_s": r.compute_time_s})
    return rows
