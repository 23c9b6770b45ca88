"""Grid-sensitivity study of the DP (paper Fig. 3): race time and compute time per grid."""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable
from pathlib import Path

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


def write_csv(rows: list[dict], path: Path) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def plot_sweep(rows: list[dict], path: Path, title: str) -> None:
    from fe_strategy_ros.io.plots import _pyplot

    plt = _pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    for nb in sorted({r["n_be"] for r in rows}):
        sel = [r for r in rows if r["n_be"] == nb]
        nt = [r["n_temp"] for r in sel]
        ax1.plot(nt, [r["race_time_s"] for r in sel], "-o", ms=3, label=f"BE {nb}")
        ax2.plot(nt, [r["compute_time_s"] for r in sel], "-o", ms=3, label=f"BE {nb}")
    ax1.set_xlabel("T points")
    ax1.set_ylabel("estimated race time [s]")
    ax2.set_xlabel("T points")
    ax2.set_ylabel("compute time [s]")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
