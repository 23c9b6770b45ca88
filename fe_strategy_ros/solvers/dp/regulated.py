"""The clairvoyant DP under any regulations.

Clairvoyant: the neutralised laps are known. Under a fixed or extended distance (paper, gen3)
the race length follows from the scenario alone. Under a timed race it depends on the lap
times chosen, since the leader's clock (our car) decides when the last lap starts. The
formulation (docs/regulations.md): for each candidate lap count N, from the most laps any pace
allows down to the fewest, solve the fixed-N DP (the paper's DP, with the restarts'
deductions as energy drawn on each period's last lap) and re-simulate its controls under the
real rules; keep the first N whose re-simulated race runs exactly N laps and finishes. The
objective is lexicographic: the most laps, then the least race time (a timed race is won on
distance; minimising time alone would make a car dawdle to lose a lap). The deductions that
depend on the clock (s7 cut-off) are planned from a nominal clock and re-planned once from the
re-simulated one when they differ. Each candidate is one fixed-N DP (0.3 s on the paper grid),
and only 2-3 lap counts are possible.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from fe_strategy_ros.core import race_rules
from fe_strategy_ros.core.car import CarRealisation
from fe_strategy_ros.core.race import OpenLoopStrategy, simulate
from fe_strategy_ros.core.regulations import PRESETS, Regulations
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.solvers.dp.forward import DPResult, forward, infeasibility
from fe_strategy_ros.solvers.dp.forward import solve as solve_paper
from fe_strategy_ros.solvers.dp.grid import DPGrid, LapPlan
from fe_strategy_ros.solvers.dp.solver import backward


def neutral_masks(scenario: Scenario, laps: int) -> tuple[np.ndarray, np.ndarray]:
    fcy = scenario.fcy_mask(laps)
    return scenario.sc_mask(laps) | fcy, fcy


def lap_plan(track: Track, scenario: Scenario, regs: Regulations, n: int,
             clock_s: np.ndarray) -> LapPlan:
    """Neutralised laps of an ``n``-lap race and what each costs; ``clock_s[k]`` = the
    leader's clock after lap k+1 (for the s7 cut-off). A period's restart deduction is drawn
    on its last lap, by the rule the simulator applies (``EnergyRule.at_restart``)."""
    neutral, fcy = neutral_masks(scenario, n)
    energy = np.array(race_rules.neutral_lap_energy_kwh(track, regs, fcy), dtype=float)
    t = np.array(race_rules.neutral_lap_time_s(track, regs, fcy), dtype=float)
    rate = race_rules.deduction_rate(track, regs)
    k = 0
    while k < n:
        if not neutral[k]:
            k += 1
            continue
        j = k
        while j + 1 < n and neutral[j + 1]:
            j += 1
        ded, _events = regs.energy.at_restart(
            rate, np.array([t[k:j + 1].sum()]), np.array([clock_s[j]]),
            regs.deduction_cutoff_s, np.array([True]), np.array([j == n - 1]))
        energy[j] += ded[0]  # nothing when the race ends neutralised (no restart follows)
        k = j + 1
    return LapPlan(neutral, energy, t, np.ones(n))


def lap_count_range(track: Track, scenario: Scenario, regs: Regulations,
                    car: CarRealisation | None = None) -> tuple[int, int]:
    """Fewest and most laps the race can run (slowest and fastest constant green pace; the
    laps themselves where the neutralised laps decide them; on ``car``, its slowest and
    fastest added lap time too)."""
    h = race_rules.horizon_laps(track, regs)
    neutral, fcy = neutral_masks(scenario, h)
    known = regs.length.known_laps(track, regs, neutral)
    if known is not None:
        return known, known
    lt = track.lap_time.lap_time_s
    paces = np.array([float(np.max(lt)), float(np.min(lt)) * track.attack.time_mult])
    if car is not None:
        add = car.lap_time_add_s[0, :h]
        paces = paces + np.array([max(float(add.max()), 0.0), min(float(add.min()), 0.0)])
    rules = race_rules.RuleState(track, regs, paces.size)
    t_n = race_rules.neutral_lap_time_s(track, regs, fcy)
    for k in range(h):
        nxt = np.full(paces.size, neutral[k + 1] if k + 1 < h else False)
        rules.after_lap(k + 1, np.where(neutral[k], t_n[k], paces), np.full(2, neutral[k]),
                        np.full(2, fcy[k]), nxt)
    return int(rules.laps_run[0]), int(rules.laps_run[1])


def nominal_clock(track: Track, scenario: Scenario, regs: Regulations, n: int) -> np.ndarray:
    neutral, fcy = neutral_masks(scenario, n)
    green = regs.leader_lap_time_s or race_rules.nominal_lap_time_s(track)
    return np.cumsum(np.where(neutral, race_rules.neutral_lap_time_s(track, regs, fcy), green))


def resimulate(track: Track, scenario: Scenario, regs: Regulations, be, tm, am,
               car: CarRealisation | None = None):
    """The DP's controls (padded to the longest race) through the regulated plant (on
    ``car``: the real car of this race; ``None``: the model)."""
    h = race_rules.horizon_laps(track, regs)
    pad = h - be.size
    ctrl = [np.concatenate([x, np.full(pad, fill)]) for x, fill in
            ((be, track.be_lap_min_kwh), (tm, track.thermal_mode_max), (am, 0))]
    batch = ScenarioBatch.from_scenarios([scenario], h)
    return simulate(track, batch, OpenLoopStrategy(*ctrl, name="dp"), regulations=regs, car=car)


def solve(track: Track, scenario: Scenario, grid: str | DPGrid = "paper",
          keep_tables: bool = False, refine: int = 4, progress=None,
          regulations: Regulations | None = None,
          car: CarRealisation | None = None) -> DPResult:
    """Clairvoyant DP optimum under ``regulations`` (default: the track's); the paper's rules
    run :func:`.forward.solve` unchanged (Table 3). ``progress``: the paper's path only (a
    timed race solves several lap counts). ``car``: of that real car (the ex-post bound)."""
    regs = regulations or track.regulations
    track = track.with_changes(regulations=regs)  # the re-simulation runs under these rules
    if regs.is_paper and not scenario.fcy_periods:
        return solve_paper(track, scenario, grid, keep_tables, refine, progress, car)
    scenario.validate(race_rules.horizon_laps(track, regs))
    return solve_regulated(track, scenario, regs, DPGrid.parse(grid), refine, keep_tables, car)


def solve_regulated(track: Track, scenario: Scenario, regs: Regulations, grid: DPGrid,
                    refine: int = 4, keep_tables: bool = False,
                    car: CarRealisation | None = None):
    """Clairvoyant optimum under ``regs``: a :class:`~.forward.DPResult` whose ``extra`` says
    the laps run and every candidate lap count tried. Every candidate's controls are a real
    race once re-simulated (a plan for N laps may run N - 1 when it is too slow); the best
    finished race wins: most laps, then least time. The search stops at the first N whose
    plan runs N laps and finishes: no N-lap race is faster than the fixed-N DP, and every
    larger N was tried before. ``car``: the real car of this race (batch 1, as long as the
    longest race), known lap by lap and re-simulated on (``None``: the model)."""
    t_start = time.perf_counter()
    n_lo, n_hi = lap_count_range(track, scenario, regs, car)
    tried, best, reason = [], None, ""
    for n in range(n_hi, n_lo - 1, -1):
        out = _candidate(track, scenario, regs, grid, refine, n, car)
        tried.append(out["entry"])
        if "log" not in out:
            reason = reason or out["reason"]
            continue
        log = out["log"]
        key = (-int(log.laps_run[0]), float(log.race_time_s[0]))
        if log.feasible[0] and (best is None or key < best[0]):
            best = (key, out)
        reason = reason or log.reasons[0]
        if log.feasible[0] and int(log.laps_run[0]) == n:
            break  # the fixed-n DP is the least time of any n-lap race: fewer laps lose
    elapsed = time.perf_counter() - t_start
    if best is None:
        res = DPResult(False, reason or "no consistent lap count", grid, elapsed)
        res.extra = {"regulations": regs.name, "candidates": tried}
        return res
    o = best[1]
    log = o["log"]
    res = DPResult(True, "", grid, elapsed, o["v0"], float(log.race_time_s[0]),
                   float(log.weighted_cost_s[0]), o["be"], o["tm"], o["am"], log,
                   o["tables"] if keep_tables else None)
    res.extra = {"laps": int(log.laps_run[0]), "planned_laps": o["entry"]["laps"],
                 "regulations": regs.name, "candidates": tried}
    return res


def _candidate(track: Track, scenario: Scenario, regs: Regulations, grid: DPGrid,
               refine: int, n: int, car: CarRealisation | None = None) -> dict:
    """The fixed-``n`` DP under the rules' deductions, re-simulated under the real rules;
    then the two timing constraints min-time cannot see (:func:`_slow_down`)."""
    clock = nominal_clock(track, scenario, regs, n)
    for _replan in range(3):
        plan = lap_plan(track, scenario, regs, n, clock)
        out = _solve_plan(track, scenario, regs, grid, refine, n, plan, car=car)
        if "log" not in out:
            return out
        log = out["log"]
        ran = int(log.laps_run[0])
        sc = log.safety_car[0, :ran]
        drawn = log.deduction_kwh[0, :ran][sc].sum() + \
            track.safety_car.drive_energy_kwh_per_lap * sc.sum()
        if ran != n or abs(plan.energy_kwh[plan.neutral].sum() - drawn) < 1e-6:
            break
        clock = np.cumsum(log.lap_time_s[0, :n])  # the cut-off moved: re-plan on the clock
    timed_by_us = regs.length.by_clock and regs.leader_lap_time_s is None
    if timed_by_us and ran > n:  # too fast: it would run n + 1 laps on n laps' energy
        d_s = regs.race_duration_s + float(log.extra["extra_time_s"][0])
        out = _slow_down(track, scenario, regs, grid, refine, n, plan, n - 1, d_s,
                         car=car) or out
    if timed_by_us and regs.deduction_cutoff_s is not None:
        out = _try_waiver(track, scenario, regs, grid, refine, n, out, car)
    log = out["log"]
    out["entry"] = {"laps": n, "laps_run": int(log.laps_run[0]),
                    "feasible": bool(log.feasible[0]), "race_time_s": float(log.race_time_s[0]),
                    **({"slowed": {"weight": out["weight"], "unused_kwh": out["reserve_kwh"]}}
                       if "weight" in out else {})}
    return out


def _solve_plan(track: Track, scenario: Scenario, regs: Regulations, grid: DPGrid,
                refine: int, n: int, plan: LapPlan, reserve_kwh: float = 0.0,
                car: CarRealisation | None = None) -> dict:
    """The fixed-``n`` DP of ``plan``, leaving ``reserve_kwh`` unused, re-simulated."""
    track_n = track.with_changes(laps=n, regulations=PRESETS["paper"],
                                 battery_kwh=track.battery_kwh - reserve_kwh)
    tables = backward(track_n, scenario, grid, plan=plan, car=car)
    v0 = float(tables.lookup(0, 0, 1.0, scenario.t0_c))
    if not np.isfinite(v0):
        return {"entry": {"laps": n, "outcome": "infeasible"},
                "reason": infeasibility(track_n, scenario, tables)}
    be, tm, am = forward(tables, refine)
    log = resimulate(track, scenario, regs, be, tm, am, car)
    return {"log": log, "be": be, "tm": tm, "am": am, "v0": v0, "tables": tables}


def _slow_down(track, scenario, regs, grid, refine, n, plan: LapPlan, laps_before: int,
               clock_min_s: float, steps: int = 8, car=None) -> dict | None:
    """The least slow-down that puts the leader's clock after ``laps_before`` laps at or past
    ``clock_min_s`` (a race that must end at ``n`` laps, or an SC period that must end after
    the s7 cut-off) and runs ``n`` laps. First a Lagrange weight w in [0.5, 1) on those laps
    (energy moves to the later laps), else energy left unused at the flag (the DP on a
    smaller battery, up to what the race can spare), each by bisection. ``None`` if neither
    meets it."""
    def attempt(w=1.0, r=0.0):
        weights = plan.weights.copy()
        weights[:laps_before] = w
        out = _solve_plan(track, scenario, regs, grid, refine, n,
                          replace(plan, weights=weights), r, car)
        if "log" not in out:
            return out, False
        log = out["log"]
        clock = float(np.cumsum(log.lap_time_s[0])[laps_before - 1])
        out.update(weight=w, reserve_kwh=r, v0=float(log.race_time_s[0]))
        return out, clock >= clock_min_s - 1e-9 and bool(log.feasible[0]) and \
            int(log.laps_run[0]) == n

    floor_kwh = float(np.where(plan.neutral, plan.energy_kwh, track.be_lap_min_kwh).sum())
    spare = max(track.battery_kwh - floor_kwh - 0.05, 0.0)
    for make, good, bad in ((lambda x: attempt(w=x), 0.5, 1.0),
                            (lambda x: attempt(r=x), spare, 0.0)):
        best, ok = make(good)
        if not ok:
            continue
        for _ in range(steps):
            mid = 0.5 * (good + bad)
            out, ok = make(mid)
            best, good, bad = (out, mid, bad) if ok else (best, good, mid)
        return best
    return None


def _try_waiver(track, scenario, regs, grid, refine, n, out: dict, car=None) -> dict:
    """s7: a period ending just before the cut-off is deducted; ending it after the cut-off
    (driving slower before it) may finish a race the deduction makes impossible, or faster."""
    log = out.get("log")
    if log is None:
        return out
    ran = int(log.laps_run[0])
    clock = np.cumsum(log.lap_time_s[0, :ran])
    ends = np.flatnonzero(log.deduction_kwh[0, :ran] > 0)
    ends = [j for j in ends if regs.deduction_cutoff_s - 120.0 <= clock[j]
            <= regs.deduction_cutoff_s]
    if not ends:
        return out
    j = int(ends[-1])
    fake = nominal_clock(track, scenario, regs, n)
    fake[j] = regs.deduction_cutoff_s + 1.0  # plan that period's deduction waived
    plan = lap_plan(track, scenario, regs, n, fake)
    alt = _solve_plan(track, scenario, regs, grid, refine, n, plan, car=car)
    if "log" in alt and int(alt["log"].laps_run[0]) > n:  # the saved energy makes it too fast
        alt = _slow_down(track, scenario, regs, grid, refine, n, plan, n - 1,
                         regs.race_duration_s, car=car) or alt
    if "log" not in alt or alt["log"].deduction_kwh[0, j] > 0:  # the period still ended early
        alt = _slow_down(track, scenario, regs, grid, refine, n, plan, j + 1,
                         regs.deduction_cutoff_s + 1e-6, car=car)
    if alt is None or "log" not in alt:
        return out
    return alt if _rank(alt) < _rank(out) else out


def _rank(o: dict) -> tuple:
    """Finished first, then most laps, then least time."""
    log = o["log"]
    return (not log.feasible[0], -int(log.laps_run[0]), float(log.race_time_s[0]))
