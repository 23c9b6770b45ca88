"""The closed loop: what a strategy sees (Observation), the Strategy interface, and the batched
race simulation (scenarios x strategy -> per-lap arrays)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from fe_strategy_ros.core import race_rules
from fe_strategy_ros.core.plant import (
    Command,
    PlantState,
    end_of_race_check,
    initial_state,
    lap_step,
)
from fe_strategy_ros.core.regulations import Regulations, RuleEvent
from fe_strategy_ros.core.scenarios import ScenarioBatch
from fe_strategy_ros.core.track import Track


@dataclass(frozen=True)
class Observation:
    """Everything known before lap ``lap`` (1-based): the car state and the SC flag for it.

    No future SC knowledge: ``sc_now`` is only whether the SC is on track for the coming lap.
    ``total_laps`` is the race distance as known so far: an int for the paper's fixed race, an
    array [B] under a timed or extended race (:mod:`.race_rules`), where it can still change.
    """

    lap: int
    total_laps: int | np.ndarray
    state: PlantState
    sc_now: np.ndarray

    @property
    def laps_left(self) -> int:
        """Laps still to drive, the coming one included."""
        return self.total_laps - self.lap + 1


#: RuleEvent bits that concern the SC/FCY energy rule (the race dict's ``deductions``)
ENERGY_EVENTS = (RuleEvent.DEDUCTED | RuleEvent.WAIVED_RACE_ENDED | RuleEvent.WAIVED_LATE
                 | RuleEvent.SC_LAP_ENERGY)


class Strategy(Protocol):
    """Maps the (batched) observation to a command for the coming lap."""

    name: str

    def decide(self, track: Track, obs: Observation) -> Command: ...


@dataclass
class RaceLog:
    """Per-lap arrays ``[batch, laps]`` (states ``[batch, laps + 1]``, index 0 = grid)."""

    be_lap_kwh: np.ndarray
    thermal_mode: np.ndarray
    attack_mode: np.ndarray
    lap_time_s: np.ndarray
    soc: np.ndarray
    battery_temp_c: np.ndarray
    safety_car: np.ndarray
    flags: np.ndarray
    race_time_s: np.ndarray
    weighted_cost_s: np.ndarray
    feasible: np.ndarray
    reasons: list[str]
    strategy: str = ""
    #: per lap, the strategy's ``explain`` dict (``simulate(..., explain=True)``), else None
    explanations: list[dict] | None = None
    laps_run: np.ndarray | None = None  # [batch] laps each race ran (its flag lap)
    deduction_kwh: np.ndarray | None = None  # [batch, laps] energy the rules took after a lap
    rule_events: np.ndarray | None = None  # [batch, laps] RuleEvent bits per lap
    fcy: np.ndarray | None = None  # [batch, laps] laps under FCY (a subset of safety_car)
    regulations: str = "paper"
    extra: dict = field(default_factory=dict)  # [batch] arrays: added time, clock, ...

    def __post_init__(self):
        b, n = self.lap_time_s.shape
        if self.laps_run is None:
            self.laps_run = np.full(b, n, dtype=np.int64)
        if self.deduction_kwh is None:
            self.deduction_kwh = np.zeros((b, n))
        if self.rule_events is None:
            self.rule_events = np.zeros((b, n), dtype=np.int64)
        if self.fcy is None:
            self.fcy = np.zeros((b, n), dtype=bool)

    @property
    def batch(self) -> int:
        return self.race_time_s.shape[0]

    def race(self, i: int = 0) -> dict:
        """One race as the JSON dict of ``fe-strategy simulate --json`` (its laps only)."""
        n = int(self.laps_run[i])
        ded = self.deduction_kwh[i, :n]
        ev = self.rule_events[i, :n]
        return {
            "strategy": self.strategy,
            "regulations": self.regulations,
            "laps_run": n,
            "energy_deducted_kwh": float(ded.sum()),
            "deductions": [{"after_lap": k + 1, "kwh": float(ded[k]),
                            "at_restart": bool(ev[k] & RuleEvent.DEDUCTED),
                            "why": RuleEvent.describe(ev[k] & ENERGY_EVENTS)}
                           for k in range(n) if ev[k] & ENERGY_EVENTS],
            "rule_log": [{"after_lap": k + 1, "events": int(ev[k]),
                          "why": RuleEvent.describe(ev[k])} for k in range(n) if ev[k]],
            "rule_events": [int(x) for x in ev],
            "full_course_yellow": [bool(x) for x in self.fcy[i, :n]],
            **{k: float(v[i]) for k, v in self.extra.items()},
            "race_time_s": float(self.race_time_s[i]),
            "weighted_cost_s": float(self.weighted_cost_s[i]),
            "feasible": bool(self.feasible[i]),
            "infeasible_reason": self.reasons[i],
            "be_lap_kwh": self.be_lap_kwh[i, :n].tolist(),
            "thermal_mode": self.thermal_mode[i, :n].tolist(),
            "attack_mode": [int(x) for x in self.attack_mode[i, :n]],
            "lap_time_s": self.lap_time_s[i, :n].tolist(),
            "soc": self.soc[i, :n + 1].tolist(),
            "battery_temp_c": self.battery_temp_c[i, :n + 1].tolist(),
            "safety_car": [bool(x) for x in self.safety_car[i, :n]],
            "command_flags": [int(x) for x in self.flags[i, :n]],
            **({"reasons": [_one(e, i) for e in self.explanations]}
               if self.explanations is not None else {}),
        }


def _one(explained: dict, i: int) -> dict:
    """Race ``i`` of a batched ``explain`` dict, as plain Python values (NaN = "does not
    apply" becomes None: JSON-clean, and equal to itself)."""
    out = {}
    for k, v in explained.items():
        x = v[i] if isinstance(v, list) else np.asarray(v).reshape(-1)[i].item()
        out[k] = None if isinstance(x, float) and not np.isfinite(x) else x
    return out


def simulate(track: Track, scenarios: ScenarioBatch, strategy: Strategy,
             explain: bool = False, regulations: Regulations | None = None) -> RaceLog:
    """Run every scenario of the batch to the flag under ``strategy`` (closed loop).

    ``explain``: also keep, per lap, what the strategy was trading (its ``explain(track, obs,
    cmd)``, issue 11) in ``RaceLog.explanations`` (the paper's rules only).
    ``regulations`` (default: the track's) decide where each race ends and what a
    neutralisation costs; the paper's rules run the original fixed-lap loop unchanged.
    """
    regs = regulations or track.regulations
    if not regs.is_paper or scenarios.fcy is not None:
        return simulate_regulated(track, scenarios, strategy, regs)
    why = [] if explain and hasattr(strategy, "explain") else None
    n, b = track.laps, scenarios.batch
    if scenarios.sc.shape != (b, n):
        raise ValueError(f"scenario SC mask has shape {scenarios.sc.shape}, expected {(b, n)}")
    weights = scenarios.weights(track.safety_car.weight_before)
    state = initial_state(track, scenarios.t0_c)
    log = {k: np.zeros((b, n)) for k in ("be", "tm", "lt")}
    am = np.zeros((b, n), dtype=np.int64)
    flags = np.zeros((b, n), dtype=np.int64)
    soc = np.zeros((b, n + 1))
    temp = np.zeros((b, n + 1))
    soc[:, 0], temp[:, 0] = state.soc, state.battery_temp_c
    for k in range(n):
        obs = Observation(lap=k + 1, total_laps=n, state=state, sc_now=scenarios.sc[:, k])
        cmd = strategy.decide(track, obs)
        if why is not None:
            why.append(strategy.explain(track, obs, cmd))
        res = lap_step(track, state, cmd, scenarios.sc[:, k], weights[:, k])
        state = res.state
        log["be"][:, k], log["tm"][:, k] = res.applied.be_lap_kwh, res.applied.thermal_mode
        am[:, k], log["lt"][:, k], flags[:, k] = res.applied.attack_mode, res.lap_time_s, res.flags
        soc[:, k + 1], temp[:, k + 1] = state.soc, state.battery_temp_c
    feasible, reasons = end_of_race_check(track, state.soc, state.battery_temp_c)
    # the paper's deduction is part of each SC lap's energy: logged, not applied again
    ded = scenarios.sc * track.safety_car.deduction_kwh_per_min * track.safety_car.lap_time_s / 60
    ev = np.where(scenarios.sc, int(RuleEvent.SC_LAP_ENERGY), 0)
    return RaceLog(log["be"], log["tm"], am, log["lt"], soc, temp, scenarios.sc.copy(), flags,
                   state.race_time_s, state.weighted_cost_s, feasible, reasons,
                   getattr(strategy, "name", type(strategy).__name__), why,
                   deduction_kwh=ded, rule_events=ev)


def simulate_regulated(track: Track, scenarios: ScenarioBatch, strategy: Strategy,
                       regs: Regulations) -> RaceLog:
    """The closed loop under any regulations: arrays as long as the longest possible race
    (:func:`.race_rules.horizon_laps`); a race that has taken the flag is frozen (masked)."""
    h, b = race_rules.horizon_laps(track, regs), scenarios.batch
    sc, fcy = _pad(scenarios.sc, h), _pad(scenarios.fcy_or_none, h)
    neutral = sc | fcy
    rules = race_rules.RuleState(track, regs, b)
    state = initial_state(track, scenarios.t0_c)
    log = {k: np.zeros((b, h)) for k in ("be", "tm", "lt", "ded")}
    ints = {k: np.zeros((b, h), dtype=np.int64) for k in ("am", "flags", "ev")}
    soc, temp = np.zeros((b, h + 1)), np.zeros((b, h + 1))
    soc[:, 0], temp[:, 0] = state.soc, state.battery_temp_c
    n_e = race_rules.neutral_lap_energy_kwh(track, regs, fcy)
    n_t = race_rules.neutral_lap_time_s(track, regs, fcy)
    drive_kwh = track.safety_car.drive_energy_kwh_per_lap
    for k in range(h):
        active = ~rules.done
        if not active.any():
            break
        left = rules.laps_left_estimate()
        obs = Observation(lap=k + 1, total_laps=k + left, state=state, sc_now=neutral[:, k])
        res = lap_step(track, state, strategy.decide(track, obs), neutral[:, k], 1.0,
                       (n_e[:, k], n_t[:, k]))
        nxt = neutral[:, k + 1] if k + 1 < h else np.zeros(b, bool)
        ded, ev = rules.after_lap(k + 1, res.lap_time_s, neutral[:, k], fcy[:, k], nxt)
        new = replace(res.state, soc=res.state.soc - ded / track.battery_kwh,
                      energy_used_kwh=res.state.energy_used_kwh + ded)
        state = _freeze(state, new, active)
        paper_part = np.where(neutral[:, k], n_e[:, k] - drive_kwh, 0.0)  # drawn with the lap
        _log_lap(log, ints, k, res, ded + paper_part, ev, active)
        soc[:, k + 1], temp[:, k + 1] = state.soc, state.battery_temp_c
    feasible, reasons = end_of_race_check(track, state.soc, state.battery_temp_c)
    unfinished = ~rules.done
    for i in np.flatnonzero(unfinished):
        reasons[i] = (reasons[i] + "; " if reasons[i] else "") + "race did not reach the flag"
    return RaceLog(log["be"], log["tm"], ints["am"], log["lt"], soc, temp, neutral, ints["flags"],
                   state.race_time_s, state.race_time_s, feasible & ~unfinished, reasons,
                   getattr(strategy, "name", type(strategy).__name__), None, rules.laps_run,
                   log["ded"], ints["ev"], fcy, regs.name,
                   {"extra_time_s": rules.added_s, "race_clock_s": rules.clock_s})


def _pad(mask: np.ndarray, h: int) -> np.ndarray:
    b, n = mask.shape
    if n >= h:
        return mask[:, :h].copy()
    return np.concatenate([mask, np.zeros((b, h - n), dtype=bool)], axis=1)


def _freeze(old: PlantState, new: PlantState, active: np.ndarray) -> PlantState:
    """``new`` for the races still running, ``old`` for those past the flag."""
    fields = {f: np.where(active, getattr(new, f), getattr(old, f))
              for f in ("soc", "battery_temp_c", "battery_temp_start_c", "am_phase", "am_used",
                        "am_last", "race_time_s", "weighted_cost_s", "energy_used_kwh")}
    return PlantState(lap=new.lap, **fields)


def _log_lap(log, ints, k, res, ded, ev, active) -> None:
    log["be"][:, k] = np.where(active, res.applied.be_lap_kwh, 0.0)
    log["tm"][:, k] = np.where(active, res.applied.thermal_mode, 0.0)
    log["lt"][:, k] = np.where(active, res.lap_time_s, 0.0)
    log["ded"][:, k] = ded
    ints["am"][:, k] = np.where(active, res.applied.attack_mode, 0)
    ints["flags"][:, k] = np.where(active, res.flags, 0)
    ints["ev"][:, k] = np.where(active, ev, 0)


class OpenLoopStrategy:
    """Replays fixed per-lap controls ``[batch, laps]`` (e.g. a DP solution)."""

    name = "open_loop"

    def __init__(self, be_lap_kwh, thermal_mode, attack_mode, name: str = "open_loop"):
        self.be = np.atleast_2d(be_lap_kwh)
        self.tm = np.atleast_2d(thermal_mode)
        self.am = np.atleast_2d(attack_mode)
        self.name = name

    def decide(self, track: Track, obs: Observation) -> Command:
        k = obs.lap - 1
        return Command(self.be[:, k], self.tm[:, k], self.am[:, k])
