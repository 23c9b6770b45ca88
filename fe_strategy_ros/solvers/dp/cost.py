"""Memory and time of a DP solve, estimated before any table is allocated.

The value tables are ``laps + 1`` arrays of ``discrete states x SOC nodes x T nodes`` doubles;
one racing lap also holds about ``3 x n_tm`` such arrays of candidates (``solver._q_mode``). The
node counts come from :func:`~.grid.state_boxes`, which costs O(laps). Measured on the paper,
coarse and fine grids the memory model is within 10 % of ``tracemalloc``'s peak; the time model
(seconds per cell update, plus a per-lap overhead) is labelled "about" wherever it is shown.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from fe_strategy_ros.core import attack
from fe_strategy_ros.core.scenarios import Scenario
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.solvers.dp.grid import DPGrid, state_boxes

SECONDS_PER_UPDATE = 5e-9  # one (state node, control) pair, measured on the fine grid
SECONDS_PER_CONTROL = 2e-5  # numpy call overhead per (lap, BE, TM)
SECONDS_FIXED = 0.3  # forward pass and re-simulation
#: Refused without ``--force`` past these (memory: also never more than half of the RAM).
MEMORY_LIMIT_BYTES = 4 * 2**30
TIME_LIMIT_S = 600.0


@dataclass(frozen=True)
class Cost:
    """An estimate: peak memory [bytes] and compute time [s] (``runs`` solves in all)."""

    memory_bytes: float
    time_s: float
    runs: int = 1

    def label(self) -> str:
        runs = f" for {self.runs} DP solves" if self.runs > 1 else ""
        return (f"about {_bytes(self.memory_bytes)} of memory and {_duration(self.time_s)} of "
                f"compute{runs}")


def _bytes(n: float) -> str:
    for unit, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20)):
        if n >= size:
            return f"{n / size:,.1f} {unit}"
    return f"{n / 1024:.0f} KiB"


def _duration(s: float) -> str:
    if s >= 86400:
        return f"{s / 86400:,.1f} days"
    if s >= 3600:
        return f"{s / 3600:.1f} h"
    return f"{s / 60:.1f} min" if s >= 60 else f"{s:.1f} s"


def estimate(track: Track, scenario: Scenario, grid: str | DPGrid,
             temp_floor_c: float | None = None) -> Cost:
    """Peak memory and time of ``solve(track, scenario, grid)`` (or, with ``temp_floor_c``, of
    a DP policy's wide tables), without solving. Under rules other than the paper's the race's
    real horizon counts: :func:`~.regulated.solve_regulated` may try every lap count from the
    most laps the race can run to the fewest, each a fixed-laps DP (a timed race of 5 hours is
    estimated as ~230 laps, not the track file's ``laps``)."""
    grid = DPGrid.parse(grid)
    regs = track.regulations
    if temp_floor_c is None and not (regs.is_paper and not scenario.fcy_periods):
        return _regulated(track, scenario, grid)
    return _fixed(track, scenario, grid, temp_floor_c)


def _regulated(track: Track, scenario: Scenario, grid: DPGrid) -> Cost:
    """Every candidate lap count of a regulated solve, one fixed-laps DP each (worst case)."""
    from fe_strategy_ros.core.regulations import PRESETS
    from fe_strategy_ros.solvers.dp.regulated import lap_count_range

    n_lo, n_hi = lap_count_range(track, scenario, track.regulations)  # one where known
    paper = PRESETS["paper"]
    costs = [_fixed(track.with_changes(laps=n, regulations=paper), scenario, grid, None)
             for n in sorted({n_hi, n_lo})]
    n_runs = n_hi - n_lo + 1
    return Cost(max(c.memory_bytes for c in costs),
                max(c.time_s for c in costs) * n_runs)


def _fixed(track: Track, scenario: Scenario, grid: DPGrid,
           temp_floor_c: float | None) -> Cost:
    """One fixed-laps DP of ``track.laps`` laps."""
    boxes = state_boxes(track, scenario, grid, temp_floor_c)
    n_d = attack.n_phases(track.attack) * (track.attack.max_activations + 1)
    cells = float(n_d) * boxes.n_soc * boxes.n_temp
    memory = 8.0 * cells * ((track.laps + 1) + 3 * grid.n_tm + 3)
    controls = float(track.laps) * grid.n_be * grid.n_tm
    time_s = SECONDS_FIXED + controls * (SECONDS_PER_CONTROL + cells * SECONDS_PER_UPDATE)
    return Cost(memory, time_s)


def combine(per_run: Cost, runs: int, parallel: int = 1) -> Cost:
    """``runs`` solves, ``parallel`` at a time (memory of the parallel ones, time shared)."""
    parallel = max(1, min(parallel, runs))
    return Cost(per_run.memory_bytes * parallel, per_run.time_s * runs / parallel, runs)


def memory_limit_bytes() -> float:
    try:
        ram = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return MEMORY_LIMIT_BYTES
    return min(MEMORY_LIMIT_BYTES, 0.5 * ram)


def check(cost: Cost, force: bool = False, field: str = "grid", value: str = "") -> Cost:
    """Refuse a run past the memory or time limit (ConfigError with the estimate)."""
    if force:
        return cost
    mem_lim = memory_limit_bytes()
    if cost.memory_bytes > mem_lim or cost.time_s > TIME_LIMIT_S:
        raise ConfigError(
            f"{field} = {value!r}: needs {cost.label()}; the limit is {_bytes(mem_lim)} and "
            f"{_duration(TIME_LIMIT_S)} (expected a smaller grid/count, or --force to run it "
            f"anyway)")
    return cost
