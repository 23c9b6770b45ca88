"""The ex-post bound: the clairvoyant DP of the car as it really ran.

It knows every race's SC laps, the car's biases and every lap's disturbance
(:class:`~fe_strategy_ros.core.car.CarRealisation`), and minimises the race time itself
(mu_SC = 1, as the Monte Carlo references do). No strategist, which learns the car only from
what it reports, can beat it on that race; a race is *finishable* when this DP finishes it. One
backward pass per race (each race has its own car: only the car-free work is shared), then the
Monte Carlo references' fast forward pass (several races stepped together,
:mod:`.forward_many`) and the re-simulation, on the same car (the exact car gives
:func:`.batch.solve_many`'s numbers). Where no control sequence finishes, the
reason is classed: ``energy`` (the car's least energy over the race exceeds the battery),
``temperature`` (its least heating from T0 ends above T_max), both, or ``grid`` (neither alone,
but no sequence on this grid).

:func:`expost_task` is the unit of work a studies backend sends to its workers (picklable
arguments, a dict of arrays back); :func:`expost_bound` runs the tasks in this process or over
such a backend, with the same numbers either way.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from fe_strategy_ros.core.car import CarRealisation
from fe_strategy_ros.core.race import OpenLoopStrategy, simulate
from fe_strategy_ros.core.regulations import Regulations
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.solvers.dp.forward_many import forward_races
from fe_strategy_ros.solvers.dp.grid import DPGrid, state_boxes
from fe_strategy_ros.solvers.dp.regulated import solve_regulated
from fe_strategy_ros.solvers.dp.solver import LapProblem, backward

#: races per task sent to a worker (a bound is about 0.11 s of CPU on the paper grid)
RACES_PER_TASK = 8
#: races whose forward passes run together (their value tables are kept until then: ~3 MB
#: each on the paper grid)
FORWARD_GROUP = 8
#: classes of an unfinishable race (``why``); "" = finishable
WHY = ("", "energy", "temperature", "energy+temperature", "grid")


def race_time_track(track: Track) -> Track:
    """The track with mu_SC = 1: the DP then minimises the race time itself."""
    return track.with_changes(safety_car=replace(track.safety_car, weight_before=1.0))


def _why(energy: bool, temperature: bool) -> str:
    if energy and temperature:
        return "energy+temperature"
    return "energy" if energy else "temperature" if temperature else "grid"


def reason_class(reason: str) -> tuple[bool, bool]:
    """(energy, temperature) from an end-of-race or infeasibility message."""
    return "SOC" in reason, "T(N)" in reason


def bound_one(track: Track, scenario: Scenario, car: CarRealisation,
              regulations: Regulations | None = None, grid: str | DPGrid = "paper",
              refine: int = 4) -> dict:
    """The ex-post bound of one race on its car (batch 1): feasible, race time, value, why."""
    return bound_races(track, [scenario], car, regulations, grid, refine)[0]


def bound_races(track: Track, scenarios: list[Scenario], car: CarRealisation,
                regulations: Regulations | None = None, grid: str | DPGrid = "paper",
                refine: int = 4) -> list[dict]:
    """:func:`bound_one` of every race (``car``: one row per scenario), with the same numbers:
    the car-free work of the DP is done once, the forward passes of up to
    :data:`FORWARD_GROUP` races run together (:func:`.forward_many.forward_races`) and the
    races under the paper's rules are re-simulated in one batch (the plant is per race)."""
    regs = regulations or track.regulations
    track = race_time_track(track).with_changes(regulations=regs)
    grid = DPGrid.parse(grid)
    rows: list[dict] = [{} for _ in scenarios]
    pending: list[tuple] = []  # (race, tables) awaiting their forward pass
    replay: list[tuple] = []  # (race, controls) awaiting the re-simulation
    like = None  # the LapProblem whose car-free work every race reuses
    for i, scenario in enumerate(scenarios):
        t_start = time.perf_counter()
        if regs.is_paper and not scenario.fcy_periods:
            if like is None:
                like = LapProblem(track, grid, state_boxes(track, scenario, grid))
            feasible, value_s, energy, temperature, tables = _paper_backward(
                track, scenario, car.take([i]), grid, like)
            rows[i] = _row(feasible, np.nan, value_s, 0, energy, temperature)
            if tables is not None:
                pending.append((i, tables))
        else:
            res = solve_regulated(track, scenario, regs, grid, refine, car=car.take([i]))
            energy, temperature = reason_class(res.reason)
            if not res.feasible and not (energy or temperature) and res.log is not None:
                energy, temperature = reason_class(res.log.reasons[0])
            laps = int(res.log.laps_run[0]) if res.log is not None else 0
            rows[i] = _row(res.feasible, res.race_time_s, res.value_s, laps, energy, temperature)
        rows[i]["solve_time_s"] = time.perf_counter() - t_start
        if pending and (len(pending) >= FORWARD_GROUP or i == len(scenarios) - 1):
            replay += _forward(pending, car, refine, rows)
            pending = []
    if replay:
        _replay(track, scenarios, car, replay, rows)
    for r in rows:
        r.pop("_energy"), r.pop("_temperature")
    return rows


def _forward(pending: list[tuple], car: CarRealisation, refine: int, rows: list[dict]):
    """The forward passes of ``pending`` races together: ``[(race, (BE, TM, AM))]``."""
    t_start = time.perf_counter()
    idx = [i for i, _ in pending]
    be, tm, am = forward_races([t for _, t in pending], car.take(idx), refine)
    share_s = (time.perf_counter() - t_start) / len(idx)
    for i in idx:
        rows[i]["solve_time_s"] += share_s
    return [(i, (be[j:j + 1], tm[j:j + 1], am[j:j + 1])) for j, i in enumerate(idx)]


def _replay(track: Track, scenarios, car: CarRealisation, replay: list[tuple],
            rows: list[dict]) -> None:
    """Re-simulate the planned races in one batch on their cars; fill their rows."""
    t_start = time.perf_counter()
    idx = [i for i, _ in replay]
    be, tm, am = (np.concatenate([c[j] for _, c in replay]) for j in range(3))
    log = simulate(track, ScenarioBatch.from_scenarios([scenarios[i] for i in idx],
                                                       track.laps),
                   OpenLoopStrategy(be, tm, am, name="expost"), car=car.take(idx))
    share_s = (time.perf_counter() - t_start) / len(idx)
    for j, i in enumerate(idx):
        energy, temperature = rows[i]["_energy"], rows[i]["_temperature"]
        if not log.feasible[j]:  # the plant's own end-of-race check
            energy, temperature = reason_class(log.reasons[j])
        solve_s = rows[i]["solve_time_s"] + share_s
        rows[i] = _row(log.feasible[j], log.race_time_s[j], rows[i]["value_s"],
                       int(log.laps_run[j]), energy, temperature)
        rows[i]["solve_time_s"] = solve_s


def _row(feasible, race_time_s, value_s, laps: int, energy: bool, temperature: bool) -> dict:
    return {"feasible": bool(feasible),
            "race_time_s": float(race_time_s) if feasible else float("nan"),
            "value_s": float(value_s), "laps_run": laps,
            "why": "" if feasible else _why(energy, temperature),
            "_energy": energy, "_temperature": temperature}


def _paper_backward(track: Track, scenario: Scenario, car: CarRealisation, grid: DPGrid,
                    like: LapProblem):
    """The paper's rules: the backward pass on the car, ``(feasible, V_0, energy,
    temperature, tables)``; the tables (None where V_0 is infinite) go on to the forward pass
    of the Monte Carlo references (:func:`.batch.forward_batch`, here for many races at once)
    and the re-simulation on the car."""
    tables = backward(track, scenario, grid, car=car, like=like, from_start=True)
    energy, temperature = map(bool, tables.boxes.cannot_finish(track.battery_kwh,
                                                                 scenario.t0_c))
    v0 = float(tables.lookup(0, 0, 1.0, scenario.t0_c))
    if not np.isfinite(v0):
        return False, v0, energy, temperature, None
    return True, v0, energy, temperature, tables


def expost_task(args: tuple) -> dict:
    """A worker's unit: ``(track, scenarios, car, regulations, grid, refine, index)`` ->
    ``{"index": positions, field: array}`` for those races (``car``: their cars, one row per
    scenario)."""
    track, scenarios, car, regulations, grid, refine, index = args
    if car.batch != len(scenarios):
        raise ValueError(f"{len(scenarios)} scenarios but a car of batch {car.batch}")
    rows = bound_races(track, list(scenarios), car, regulations, grid, refine)
    out = {k: np.array([r[k] for r in rows]) for k in rows[0]} if rows else {}
    out["index"] = tuple(index)
    return out


def plan_tasks(track: Track, scenarios: list[Scenario], car: CarRealisation,
               regulations: Regulations | None = None, grid: str | DPGrid = "paper",
               refine: int = 4, per_task: int = RACES_PER_TASK) -> list[tuple]:
    """The arguments of :func:`expost_task` for every ``per_task`` races, in order."""
    if car.batch != len(scenarios):
        raise ValueError(f"{len(scenarios)} scenarios but a car of batch {car.batch}")
    grid = DPGrid.parse(grid)
    tasks = []
    for lo in range(0, len(scenarios), max(int(per_task), 1)):
        idx = tuple(range(lo, min(lo + per_task, len(scenarios))))
        tasks.append((track, tuple(scenarios[i] for i in idx), car.take(list(idx)),
                      regulations, grid, refine, idx))
    return tasks


def expost_bound(track: Track, scenarios: list[Scenario], car: CarRealisation,
                 regulations: Regulations | None = None, grid: str | DPGrid = "paper",
                 refine: int = 4, backend=None, progress=None) -> dict:
    """The ex-post bound of every race ``[B]``: ``feasible`` (finishable), ``race_time_s``
    (NaN where not), ``value_s`` (the DP's own V_0), ``laps_run``, ``why`` (one of
    :data:`WHY`), ``energy`` / ``temperature`` (bool: unfinishable for that reason) and
    ``solve_time_s``. ``backend``: anything with the studies backends' ``map`` (``None``: this
    process); the numbers do not depend on it."""
    tasks = plan_tasks(track, scenarios, car, regulations, grid, refine)
    if backend is None:
        out = [expost_task(t) for t in tasks]
    else:
        out = backend.map(expost_task, tasks, [len(t[6]) for t in tasks], progress, "bounds")
    b = len(scenarios)
    res = {"feasible": np.zeros(b, bool), "race_time_s": np.full(b, np.nan),
           "value_s": np.full(b, np.nan), "laps_run": np.zeros(b, np.int64),
           "why": np.full(b, "", dtype=object), "solve_time_s": np.zeros(b)}
    for r in out:
        idx = list(r["index"])
        for k in res:
            res[k][idx] = r[k]
    why = res["why"]
    res["energy"] = np.array([w.startswith("energy") for w in why], bool)
    res["temperature"] = np.array(["temperature" in w for w in why], bool)
    return res
