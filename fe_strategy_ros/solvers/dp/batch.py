"""Clairvoyant DP optimum for many scenarios at once (Monte Carlo references, issue 13).

The backward pass of :mod:`.solver` depends on a scenario's SC mask and on T0 only through the
temperature nodes: T0 sets the bottom of the thermal band. Scenarios that share an SC mask
therefore share one backward pass laid on a band reaching down to the group's coldest T0 (at a T
spacing of at most ``h_temp_max_c``, never coarser than the single-scenario grid); each T0 is
then a lookup of V_0 and a forward pass, batched over the group. A group of one scenario gets
exactly the grid of :func:`.forward.solve`. Results do not depend on how the groups are cut
into tasks, so any backend and any number of workers give the same numbers.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from fe_strategy_ros.core.plant import initial_state, lap_step
from fe_strategy_ros.core.race import OpenLoopStrategy, simulate
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.solvers.dp.grid import DPGrid, state_boxes
from fe_strategy_ros.solvers.dp.lookahead import best_command_fast
from fe_strategy_ros.solvers.dp.solver import ValueTables, backward

#: Largest T spacing of a shared band (C). The race time moves by < 0.01 s between 31 and 3
#: T nodes across a 0.6 C band (docs/scale.md), so 0.2 C is far inside the 0.01 % target.
H_TEMP_MAX_C = 0.2


@dataclass(frozen=True)
class RefTask:
    """One backward pass (an SC mask) and the T0s it serves (a chunk of the mask's group)."""

    sc_periods: tuple[tuple[int, int], ...]
    t0_c: tuple[float, ...]
    group_t0_min_c: float  # coldest T0 of the whole group: fixes the grid for every chunk
    group_size: int
    index: tuple[int, ...]  # positions in the caller's scenario list


def group_grid(track: Track, scenario: Scenario, grid: DPGrid, group_size: int,
               h_temp_max_c: float = H_TEMP_MAX_C) -> DPGrid:
    """The grid of a group whose coldest T0 is ``scenario.t0_c``: more T nodes when shared."""
    if group_size <= 1:
        return grid
    band = state_boxes(track, scenario, grid).temp_top[0] - scenario.t0_c
    n_temp = int(np.ceil(max(band, 0.0) / h_temp_max_c - 1e-9)) + 1
    return replace(grid, n_temp=max(grid.n_temp, n_temp))


def plan_tasks(scenarios: list[Scenario], laps: int, chunk: int = 256) -> list[RefTask]:
    """Group scenarios by SC mask, cut groups into chunks; biggest work first (load balance)."""
    by_mask: dict[bytes, list[int]] = {}
    for i, s in enumerate(scenarios):
        by_mask.setdefault(s.sc_mask(laps).tobytes(), []).append(i)
    tasks = []
    for idx in by_mask.values():  # every scenario of a group has the same SC laps
        t0_min = float(min(scenarios[i].t0_c for i in idx))
        for c in range(0, len(idx), chunk):
            part = idx[c:c + chunk]
            tasks.append(RefTask(scenarios[idx[0]].sc_periods,
                                 tuple(scenarios[i].t0_c for i in part), t0_min, len(idx),
                                 tuple(part)))
    tasks.sort(key=lambda t: (-len(t.index), t.index[0]))
    return tasks


def forward_batch(tables: ValueTables, t0_c: np.ndarray, refine: int = 4
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`.forward.forward` for a batch of T0s on one set of tables: [B, laps] controls."""
    track = tables.track
    n, b = track.laps, t0_c.size
    state = initial_state(track, t0_c)
    be, tm, am = np.zeros((b, n)), np.zeros((b, n)), np.zeros((b, n), dtype=np.int64)
    for k in range(n):
        sc_now = np.repeat(tables.sc[k:k + 1], b)
        cmd = best_command_fast(tables, k, state, sc_now, refine)
        res = lap_step(track, state, cmd, sc_now, tables.weights[k])
        state = res.state
        be[:, k], tm[:, k] = cmd.be_lap_kwh, cmd.thermal_mode
        am[:, k] = res.applied.attack_mode
    return be, tm, am


def solve_task(track: Track, task: RefTask, grid: DPGrid, refine: int = 4) -> dict:
    """Race time (re-simulated) and feasibility of the clairvoyant optimum for a task's T0s."""
    rep = Scenario(task.group_t0_min_c, task.sc_periods)
    g = group_grid(track, rep, grid, task.group_size)
    tables = backward(track, rep, g)
    t0 = np.array(task.t0_c, dtype=float)
    v0 = tables.lookup(0, np.zeros(t0.size, int), np.ones(t0.size), t0)
    be, tm, am = forward_batch(tables, t0, refine)
    batch = ScenarioBatch.from_scenarios([Scenario(t, task.sc_periods) for t in task.t0_c],
                                         track.laps)
    log = simulate(track, batch, OpenLoopStrategy(be, tm, am, name="dp"))
    ok = np.isfinite(v0) & log.feasible
    return {"index": task.index, "feasible": ok,
            "race_time_s": np.where(np.isfinite(v0), log.race_time_s, np.nan),
            "value_s": v0}


def solve_many(track: Track, scenarios: list[Scenario], grid: str | DPGrid = "paper",
               refine: int = 4, chunk: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """In-process: (feasible [B], race_time_s [B]) of every scenario's clairvoyant optimum."""
    grid = DPGrid.parse(grid)
    ok, rt = np.zeros(len(scenarios), bool), np.full(len(scenarios), np.nan)
    for task in plan_tasks(scenarios, track.laps, chunk):
        r = solve_task(track, task, grid, refine)
        ok[list(r["index"])], rt[list(r["index"])] = r["feasible"], r["race_time_s"]
    return ok, rt
