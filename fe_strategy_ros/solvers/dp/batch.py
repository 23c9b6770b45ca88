"""Clairvoyant DP optimum for many scenarios at once (Monte Carlo references).

The backward pass of :mod:`.solver` depends on a scenario's SC mask and on T0 only through the
temperature nodes: T0 sets the bottom of the thermal band. Scenarios with the same number of SC
laps (a family) get one grid, laid on a band reaching down to the family's coldest T0 (T spacing
at most ``h_temp_max_c``, never coarser than the single-scenario grid). With mu_SC = 1 and that
grid, V_k depends only on the SC laps after lap k, so masks sharing a tail share those tables
(:func:`shared_backward`), and every T0 of a mask is a lookup of V_0 and a forward pass, batched.
A family of one scenario gets exactly the grid of :func:`.forward.solve`. Results do not depend
on how families are cut into tasks, so any backend and any number of workers give the same
numbers.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from fe_strategy_ros.core.car import CarRealisation
from fe_strategy_ros.core.plant import initial_state, lap_step
from fe_strategy_ros.core.race import OpenLoopStrategy, simulate
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.solvers.dp.expost import reason_class
from fe_strategy_ros.solvers.dp.grid import DPGrid, state_boxes
from fe_strategy_ros.solvers.dp.lookahead import best_command_fast
from fe_strategy_ros.solvers.dp.solver import LapProblem, ValueTables, backward

#: Largest T spacing of a shared band (C), and at most half the thermal slack of the family's
#: hottest T0: the race time moves by < 0.03 s between 31 T nodes and 3 nodes across the slack
#: (T spacing = slack / 2), far inside the 0.01 % target (~0.3 s; docs/scale.md).
H_TEMP_MAX_C = 0.5


@dataclass(frozen=True)
class RefTask:
    """SC masks of one family (equal SC-lap count: equal grid) and the T0s each serves."""

    sc_periods: tuple[tuple[tuple[int, int], ...], ...]  # one entry per mask
    t0_c: tuple[tuple[float, ...], ...]  # T0s per mask
    index: tuple[tuple[int, ...], ...]  # positions in the caller's scenario list, per mask
    family_size: int  # scenarios in the family
    family_t0s_c: tuple[float, ...]  # every T0 of the family (sorted, distinct): its grid

    @property
    def size(self) -> int:
        return sum(len(i) for i in self.index)

    @property
    def family_t0_min_c(self) -> float:
        return self.family_t0s_c[0]


def family_grid(track: Track, scenario: Scenario, grid: DPGrid, family_size: int,
                family_t0s_c: tuple[float, ...], h_temp_max_c: float = H_TEMP_MAX_C,
                car: CarRealisation | None = None) -> DPGrid:
    """The grid of a family whose coldest T0 is ``scenario.t0_c``: more T nodes when shared
    (one scenario alone gets exactly the grid of :func:`.forward.solve`). The spacing is set
    by the hottest T0 of ``family_t0s_c`` that leaves a slack (the hottest of all if none
    does): a hotter one cannot finish, or only just, and would otherwise coarsen the band for
    all the others (a car heating 5 % more than the model at T0 30 C: 0.125 % on a race at
    29.2 C)."""
    if family_size <= 1:
        return grid
    top = state_boxes(track, scenario, grid, car=car).temp_top[0]
    with_slack = [t for t in family_t0s_c if top - t > 0.05]
    t0_max_c = max(with_slack or family_t0s_c)
    slack = top - t0_max_c
    h = min(h_temp_max_c, slack / 2) if slack > 0.05 else h_temp_max_c
    n_temp = int(np.ceil(max(top - scenario.t0_c, 0.0) / h - 1e-9)) + 1
    return replace(grid, n_temp=max(grid.n_temp, n_temp))


#: Most SC masks (backward passes) in one task: tasks of similar cost balance the workers.
MASKS_PER_TASK = 16


def plan_tasks(scenarios: list[Scenario], laps: int, chunk: int = 256,
               masks_per_task: int = MASKS_PER_TASK) -> list[RefTask]:
    """Scenarios by SC mask, masks by family (SC-lap count), sorted so that masks with equal
    tails follow each other; cut into tasks of at most ``chunk`` scenarios and
    ``masks_per_task`` masks, the costliest (most masks, then most scenarios) first."""
    by_mask: dict[bytes, list[int]] = {}
    for i, s in enumerate(scenarios):
        by_mask.setdefault(s.sc_mask(laps).tobytes(), []).append(i)
    families: dict[int, list[bytes]] = {}
    for key in by_mask:
        families.setdefault(sum(key), []).append(key)
    tasks = []
    for keys in families.values():
        keys.sort(key=lambda m: m[::-1])  # equal tails next to each other
        t0s = [scenarios[i].t0_c for m in keys for i in by_mask[m]]
        size, distinct = len(t0s), tuple(sorted({float(t) for t in t0s}))
        units = [by_mask[m][c:c + chunk] for m in keys for c in range(0, len(by_mask[m]), chunk)]
        cur: list[list[int]] = []
        for unit in units + [None]:
            full = unit is None or (cur and (len(cur) >= masks_per_task or
                                             sum(map(len, cur)) + len(unit) > chunk))
            if full and cur:
                tasks.append(RefTask(
                    tuple(scenarios[u[0]].sc_periods for u in cur),
                    tuple(tuple(scenarios[i].t0_c for i in u) for u in cur),
                    tuple(tuple(u) for u in cur), size, distinct))
                cur = []
            if unit is not None:
                cur.append(unit)
    tasks.sort(key=lambda t: (-len(t.index), -t.size, t.index[0][0]))
    return tasks


def shared_backward(track: Track, task: RefTask, grid: DPGrid,
                    car: CarRealisation | None = None):
    """Value tables of every mask of a task; laps whose SC tail equals the previous mask's
    reuse its tables (with mu_SC = 1 and the family grid, V_k depends on the tail only).
    ``car``: one car (batch 1) that runs every race of the task, the same on every lap
    (:attr:`~fe_strategy_ros.core.car.CarProfile.same_every_race`), or ``None``: the model.
    Its laps then differ from the model's by the same factors everywhere, so the tail
    argument holds as it does for the model."""
    n = track.laps
    rep = Scenario(task.family_t0_min_c, task.sc_periods[0])
    g = family_grid(track, rep, grid, task.family_size, task.family_t0s_c, car=car)
    prev_sc, prev_values, prob = None, None, None
    for periods in task.sc_periods:
        scen = Scenario(task.family_t0_min_c, periods)
        if track.safety_car.weight_before != 1.0:  # mu_SC < 1 weights the prefix: no sharing
            yield backward(track, scen, g, car=car)
            continue
        sc = scen.sc_mask(n)
        boxes = state_boxes(track, scen, g, car=car)
        if prob is None:
            prob = LapProblem(track, g, boxes, car=car)
        prob.boxes = boxes
        values = [None] * (n + 1)
        values[n] = np.zeros((prob.n_d, boxes.n_soc, boxes.n_temp))
        j = n
        while prev_sc is not None and j > 0 and sc[j - 1] == prev_sc[j - 1]:
            j -= 1
        values[j:] = prev_values[j:] if j < n else values[j:]
        for k in range(j - 1, -1, -1):
            if sc[k]:
                values[k] = track.safety_car.lap_time_s + values[k + 1][prob.sc_target]
            else:
                values[k] = prob.racing_lap(k, values[k + 1], 1.0)
        prev_sc, prev_values = sc, values
        yield ValueTables(track, scen, g, boxes, values, prob.be, prob.tm, sc, np.ones(n),
                          prob.n_ph, track.attack.max_activations, car=car)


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
        car = None if tables.car is None else tables.car.lap(k)  # one race's own car
        res = lap_step(track, state, cmd, sc_now, tables.weights[k], car=car)
        state = res.state
        be[:, k], tm[:, k] = cmd.be_lap_kwh, cmd.thermal_mode
        am[:, k] = res.applied.attack_mode
    return be, tm, am


def solve_task(track: Track, task: RefTask, grid: DPGrid, refine: int = 4,
               car: CarRealisation | None = None) -> dict:
    """Race time (re-simulated) and feasibility of the clairvoyant optimum for a task's T0s,
    and why a race is unfinishable (``energy`` / ``temperature``: the least energy of its laps
    exceeds the battery / its least heating from T0 ends above T_max, as
    :mod:`.expost` classes them). ``car``: as in :func:`shared_backward`."""
    v0s, cmds, scens, energy, temperature = [], [], [], [], []
    for tables, periods, t0s in zip(shared_backward(track, task, grid, car), task.sc_periods,
                                    task.t0_c, strict=True):
        t0 = np.array(t0s, dtype=float)
        v0s.append(tables.lookup(0, np.zeros(t0.size, int), np.ones(t0.size), t0))
        cmds.append(forward_batch(tables, t0, refine))
        scens += [Scenario(t, periods) for t in t0s]
        out_of_energy, too_hot = tables.boxes.cannot_finish(track.battery_kwh, t0)
        energy.append(np.full(t0.size, out_of_energy))
        temperature.append(too_hot)
    be, tm, am = (np.concatenate([c[i] for c in cmds]) for i in range(3))
    v0 = np.concatenate(v0s)
    on_car = None if car is None else car.take(np.zeros(len(scens), dtype=np.int64))
    log = simulate(track, ScenarioBatch.from_scenarios(scens, track.laps),
                   OpenLoopStrategy(be, tm, am, name="dp"), car=on_car)
    energy, temperature = np.concatenate(energy), np.concatenate(temperature)
    for j in np.flatnonzero(np.isfinite(v0) & ~log.feasible):  # the plant's own check
        energy[j], temperature[j] = reason_class(log.reasons[j])
    return {"index": sum(task.index, ()), "feasible": np.isfinite(v0) & log.feasible,
            "race_time_s": np.where(np.isfinite(v0), log.race_time_s, np.nan), "value_s": v0,
            "energy": energy, "temperature": temperature}


def solve_many(track: Track, scenarios: list[Scenario], grid: str | DPGrid = "paper",
               refine: int = 4, chunk: int = 256, car: CarRealisation | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """In-process: (feasible [B], race_time_s [B]) of every scenario's clairvoyant optimum
    (``car``: one car that runs every race the same, as in :func:`shared_backward`)."""
    grid = DPGrid.parse(grid)
    ok, rt = np.zeros(len(scenarios), bool), np.full(len(scenarios), np.nan)
    for task in plan_tasks(scenarios, track.laps, chunk):
        r = solve_task(track, task, grid, refine, car)
        ok[list(r["index"])], rt[list(r["index"])] = r["feasible"], r["race_time_s"]
    return ok, rt
