"""Forward pass: optimal per-lap controls from the value tables, re-simulated through the plant."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from fe_strategy_ros.core import attack
from fe_strategy_ros.core.car import CarRealisation
from fe_strategy_ros.core.plant import Command, PlantState, initial_state, lap_dynamics, lap_step
from fe_strategy_ros.core.race import OpenLoopStrategy, RaceLog, simulate
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.solvers.dp.grid import DPGrid
from fe_strategy_ros.solvers.dp.solver import ValueTables, backward


@dataclass
class DPResult:
    """The clairvoyant optimum of one scenario (or the reason there is none)."""

    feasible: bool
    reason: str
    grid: DPGrid
    compute_time_s: float
    value_s: float = float("nan")  # the DP's own optimal weighted cost V_0(SOC0, T0)
    race_time_s: float = float("nan")  # re-simulated through the plant
    weighted_cost_s: float = float("nan")
    be_lap_kwh: np.ndarray = field(default_factory=lambda: np.zeros(0))
    thermal_mode: np.ndarray = field(default_factory=lambda: np.zeros(0))
    attack_mode: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    log: RaceLog | None = None
    tables: ValueTables | None = None
    extra: dict = field(default_factory=dict)  # regulations: laps run, candidates tried

    @property
    def resim_gap_pct(self) -> float:
        """|V_0 - re-simulated weighted cost| in % (target: < 0.05 %)."""
        return abs(self.value_s - self.weighted_cost_s) / self.weighted_cost_s * 100.0

    def summary(self) -> dict:
        out = {"feasible": self.feasible, "infeasible_reason": self.reason,
               "grid": self.grid.as_dict(), "compute_time_s": self.compute_time_s}
        if self.feasible:
            out.update(race_time_s=self.race_time_s, weighted_cost_s=self.weighted_cost_s,
                       dp_value_s=self.value_s, resim_gap_pct=self.resim_gap_pct)
        out.update(self.extra)
        return out


def refined_controls(tables: ValueTables, refine: int) -> tuple[np.ndarray, np.ndarray]:
    """The control grid with ``refine - 1`` extra points in every BE and TM interval."""
    be, tm = tables.be_lap_kwh, tables.thermal_mode
    return (np.linspace(be[0], be[-1], (be.size - 1) * refine + 1),
            np.linspace(tm[0], tm[-1], (tm.size - 1) * refine + 1))


@dataclass(frozen=True)
class Ranking:
    """The lookahead's choice and its runner-up, per race: costs are weighted seconds to the
    flag (lap cost + value of the next state); ``runner_up_ok`` False where none was scored."""

    command: Command
    value_s: np.ndarray
    runner_up: Command
    runner_up_value_s: np.ndarray
    runner_up_ok: np.ndarray


def _totals(tables: ValueTables, k: int, state: PlantState, be, tm) -> np.ndarray:
    """Cost to the flag ``[batch, 3 (AM), n_be, n_tm]`` of every control (inf = unsafe)."""
    track = tables.track
    b = state.batch
    out = np.empty((b, 3, be.size, tm.size))
    floor = tables.boxes.soc_floor[k + 1] + tables.soc_reserve[k + 1]
    car = tables.car
    mult = () if car is None else (car.energy_mult[0, k], car.heat_mult[0, k])
    for am in (0, 1, 2):
        d_soc, d_temp, t_lap = lap_dynamics(track, be[:, None], tm[None, :], am == 2, *mult)
        if car is not None:
            t_lap = t_lap + car.lap_time_add_s[0, k]
        ph, us = attack.transition(track.attack, state.am_phase, state.am_used, np.full(b, am),
                                   np.zeros(b, bool))
        d_next = tables.d_index(ph, us)
        soc1 = state.soc[:, None, None] + d_soc[None]
        t1 = state.battery_temp_c[:, None, None] + d_temp[None]
        v = tables.lookup(k + 1, d_next[:, None, None], soc1, t1)
        # hard safety: never leave the set from which a race without further SC can finish
        safe = (soc1 >= floor - 1e-12) & (t1 <= tables.boxes.temp_allow[k + 1] + 1e-9)
        out[:, am] = np.where(safe, tables.weights[k] * t_lap[None] + v, np.inf)
    return out


def rank_commands(tables: ValueTables, k: int, state: PlantState, sc_now: np.ndarray,
                  refine: int = 1) -> Ranking:
    """One-lap lookahead on the value tables: the DP's optimal command for lap k+1, and the
    runner-up (the best other allowed AM, else the best control at another BE_lap).

    Vectorised over the batch of ``state``; on an SC lap the command is irrelevant (AM 0).
    ``refine > 1`` searches a finer control set than the backward pass (same value function).
    """
    b = state.batch
    be, tm = refined_controls(tables, refine)
    ok = attack.allowed_am(tables.track.attack, k + 1, state.am_phase, state.am_used, sc_now)
    totals = _totals(tables, k, state, be, tm)
    flat = totals.reshape(b, 3, -1)
    idx = np.argmin(flat, axis=2)
    val = np.take_along_axis(flat, idx[:, :, None], axis=2)[:, :, 0]
    best = np.full(b, np.inf)
    am_best = np.full(b, -1)
    for am in (0, 1, 2):  # ties go to the lower AM
        better = ok[:, am] & (val[:, am] < best - 1e-12)
        best = np.where(better, val[:, am], best)
        am_best = np.where(better, am, am_best)
    rows = np.arange(b)
    found = am_best >= 0
    ib, it = np.unravel_index(idx[rows, np.maximum(am_best, 0)], (be.size, tm.size))
    cmd = Command(np.where(found, be[ib], be[0]), np.where(found, tm[it], tm[-1]),
                  np.maximum(am_best, 0).astype(np.int64))
    # runner-up: another allowed AM first; else the chosen AM at another BE_lap
    other = np.where(ok & (np.arange(3)[None] != am_best[:, None]), val, np.inf)
    am_r = np.argmin(other, axis=1)
    v_r = other[rows, am_r]
    same = np.take_along_axis(totals, np.maximum(am_best, 0)[:, None, None, None], 1)[:, 0]
    same = np.where(np.arange(be.size)[None, :, None] == ib[:, None, None], np.inf, same)
    i_same = np.argmin(same.reshape(b, -1), axis=1)
    use_same = ~np.isfinite(v_r) & found
    v_r = np.where(use_same, same.reshape(b, -1)[rows, i_same], v_r)
    i_r = np.where(use_same, i_same, idx[rows, am_r])
    am_r = np.where(use_same, am_best, am_r)
    jb, jt = np.unravel_index(i_r, (be.size, tm.size))
    runner = Command(be[jb], tm[jt], am_r.astype(np.int64))
    return Ranking(cmd, best, runner, v_r, found & np.isfinite(v_r))


def best_command(tables: ValueTables, k: int, state: PlantState, sc_now: np.ndarray,
                 refine: int = 1) -> Command:
    """The optimal command of :func:`rank_commands` (the DP's forward step)."""
    return rank_commands(tables, k, state, sc_now, refine).command


def forward(tables: ValueTables, refine: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll the optimal policy from the grid to the flag: per-lap (BE, TM, AM)."""
    track, scen = tables.track, tables.scenario
    n = track.laps
    state = initial_state(track, [scen.t0_c])
    be, tm, am = np.zeros(n), np.zeros(n), np.zeros(n, dtype=np.int64)
    for k in range(n):
        sc_now = tables.sc[k:k + 1]
        cmd = best_command(tables, k, state, sc_now, refine)
        plan = tables.plan
        neutral = None if plan is None else (plan.energy_kwh[k:k + 1], plan.time_s[k:k + 1])
        car = None if tables.car is None else tables.car.lap(k)
        res = lap_step(track, state, cmd, sc_now, tables.weights[k], neutral, car)
        state = res.state
        be[k], tm[k], am[k] = cmd.be_lap_kwh[0], cmd.thermal_mode[0], res.applied.attack_mode[0]
    return be, tm, am


def infeasibility(track: Track, scenario: Scenario, tables: ValueTables) -> str:
    """Which end constraint no strategy can meet, with the numbers."""
    b = tables.boxes
    why = []
    energy, hot = b.cannot_finish(track.battery_kwh, scenario.t0_c)
    if energy:
        why.append(f"SOC(N) > 0 is impossible: the race needs at least "
                   f"{b.energy_min_kwh[0]:.2f} kWh at minimum BE ({int(tables.sc.sum())} SC laps "
                   f"at {track.safety_car.energy_kwh_per_lap:.2f} kWh) but the battery holds "
                   f"{track.battery_kwh:g} kWh")
    if hot:
        why.append(f"T(N) <= {track.battery_temp_max_c:g} C is impossible: from T0 = "
                   f"{scenario.t0_c:g} C even TM = {track.thermal_mode_max:g} on every lap ends "
                   f"at {scenario.t0_c - b.temp_top[0] + track.battery_temp_max_c:.2f} C")
    return "; ".join(why) or "no feasible control sequence on this grid"


def solve(track: Track, scenario: Scenario, grid: str | DPGrid = "paper",
          keep_tables: bool = False, refine: int = 4, progress=None,
          car: CarRealisation | None = None) -> DPResult:
    """Clairvoyant DP optimum of eq. 3 for one scenario, re-simulated through the plant.

    The backward pass runs on ``grid``; the forward pass picks each lap's command from a
    control set ``refine`` times finer (``refine=1``: the grid's own controls, as DPM does).
    The paper's rules; :func:`.regulated.solve` (the package's ``solve``) handles every preset.
    ``car``: the real car of this race (batch 1), known to the DP lap by lap, and the car the
    controls are re-simulated on (``None``: the model).
    """
    grid = DPGrid.parse(grid)
    scenario.validate(track.laps)
    t_start = time.perf_counter()
    tables = backward(track, scenario, grid, progress=progress, car=car)
    v0 = float(tables.lookup(0, 0, 1.0, scenario.t0_c))
    if not np.isfinite(v0):
        return DPResult(False, infeasibility(track, scenario, tables), grid,
                        time.perf_counter() - t_start, tables=tables if keep_tables else None)
    be, tm, am = forward(tables, refine)
    elapsed = time.perf_counter() - t_start
    batch = ScenarioBatch.from_scenarios([scenario], track.laps)
    log = simulate(track, batch, OpenLoopStrategy(be, tm, am, name="dp"), car=car)
    res = DPResult(bool(log.feasible[0]), log.reasons[0], grid, elapsed, v0,
                   float(log.race_time_s[0]), float(log.weighted_cost_s[0]), be, tm, am, log,
                   tables if keep_tables else None)
    return res
