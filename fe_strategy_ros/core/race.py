"""The closed loop: what a strategy sees (Observation), the Strategy interface, and the batched
race simulation (scenarios x strategy -> per-lap arrays)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from fe_strategy_ros.core import record
from fe_strategy_ros.core.car import CarRealisation
from fe_strategy_ros.core.lap import RaceRun
from fe_strategy_ros.core.plant import Command, PlantState, end_of_race_check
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
    """Maps the (batched) observation to a command for the coming lap; ``explain`` gives its
    reasons for that command (a dict of batched values, :mod:`strategies.reasons`) or None
    when it has none. Every registered strategist derives from
    ``strategies.interface.Strategist``, which implements both (and more)."""

    name: str

    def decide(self, track: Track, obs: Observation) -> Command: ...

    def explain(self, track: Track, obs: Observation, cmd: Command | None = None) -> dict | None:
        """Reasons for ``cmd`` (None: this strategy gives none)."""
        return None


class RaceLog:
    """A batch of races as run: every series of :mod:`.record` ``[batch, horizon (+ 1)]``
    (state index 0 = the grid), and per race the totals, feasibility and laps run.

    The series are attributes too (``log.soc``); ``flags`` and ``fcy`` are the short names of
    ``command_flags`` and ``full_course_yellow``.
    """

    _ALIASES = {"flags": "command_flags", "fcy": "full_course_yellow"}

    def __init__(self, series: dict[str, np.ndarray], race_time_s, weighted_cost_s, feasible,
                 reasons: list[str], strategy: str = "", explanations: list[dict] | None = None,
                 laps_run=None, regulations: str = "paper", extra: dict | None = None,
                 car: dict | None = None):
        self.series = series
        self.race_time_s, self.weighted_cost_s = race_time_s, weighted_cost_s
        self.feasible, self.reasons, self.strategy = feasible, reasons, strategy
        #: per lap, the strategy's ``explain`` dict (``simulate(..., explain=True)``), else None
        self.explanations = explanations
        b, n = series["lap_time_s"].shape
        self.laps_run = np.full(b, n, dtype=np.int64) if laps_run is None else laps_run
        self.regulations = regulations
        self.extra = extra or {}  # [batch] arrays: added time, clock, ...
        #: the real car: its profile name and per-race truths (``None``: the model itself)
        self.car = car

    def __getattr__(self, name: str):
        series = self.__dict__.get("series", {})
        key = self._ALIASES.get(name, name)
        if key in series:
            return series[key]
        raise AttributeError(name)

    @property
    def batch(self) -> int:
        return self.race_time_s.shape[0]

    def race(self, i: int = 0) -> dict:
        """One race as the JSON dict of ``fe-strategy simulate --json`` (its laps only)."""
        n = int(self.laps_run[i])
        ded = self.series["deduction_kwh"][i, :n]
        ev = self.series["rule_events"][i, :n]
        out = {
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
            **{k: float(v[i]) for k, v in self.extra.items()},
            "race_time_s": float(self.race_time_s[i]),
            "weighted_cost_s": float(self.weighted_cost_s[i]),
            "feasible": bool(self.feasible[i]),
            "infeasible_reason": self.reasons[i],
            **record.race_series(self.series, i, n),
        }
        if self.car is not None:
            out["car"] = {k: (v if isinstance(v, str) else float(np.asarray(v)[i]))
                          for k, v in self.car.items()}
        if self.explanations is not None:
            out["reasons"] = [_one(e, i) for e in self.explanations[:n]]
        return out


def _one(explained: dict, i: int) -> dict:
    """Race ``i`` of a batched ``explain`` dict, as plain Python values (NaN = "does not
    apply" becomes None: JSON-clean, and equal to itself)."""
    out = {}
    for k, v in explained.items():
        x = v[i] if isinstance(v, list) else np.asarray(v).reshape(-1)[i].item()
        out[k] = None if isinstance(x, float) and not np.isfinite(x) else x
    return out


def simulate(track: Track, scenarios: ScenarioBatch, strategy: Strategy,
             explain: bool = False, regulations: Regulations | None = None,
             car: CarRealisation | None = None) -> RaceLog:
    """Run every scenario of the batch to the flag under ``strategy`` (closed loop).

    ``regulations`` (default: the track's) decide where each race ends and what a
    neutralisation costs (:class:`.lap.RaceRun`); the arrays are as long as the longest
    possible race, a race past its flag is frozen. ``car``: the real car of each race
    (:mod:`.car`; ``None``: the model itself); the strategy sees what the car reports.
    ``explain``: also keep, per lap, what the strategy was trading (its ``explain(track, obs,
    cmd)``) in ``RaceLog.explanations``.
    """
    regs = regulations or track.regulations
    if regs.is_paper and scenarios.fcy is None and scenarios.sc.shape != (scenarios.batch,
                                                                           track.laps):
        raise ValueError(f"scenario SC mask has shape {scenarios.sc.shape}, expected "
                         f"{(scenarios.batch, track.laps)}")
    run = RaceRun(track, regs, scenarios.sc, scenarios.fcy, scenarios.t0_c, car)
    why = [] if explain else None
    h, b = run.horizon, run.batch
    log = record.empty(b, h)
    state = run.state
    seen = run.reported(state)  # what the car reports of each state, computed once
    record.log_state(log, 0, state, seen)
    for k in range(h):
        if run.done().all():
            break
        obs = Observation(lap=k + 1, total_laps=run.total_laps(k), state=seen,
                          sc_now=run.neutral[:, k])
        cmd = strategy.decide(track, obs)
        if why is not None:
            why.append(strategy.explain(track, obs, cmd))
        lap = run.step(state, cmd, k)
        state = lap.result.state
        record.log_lap(log, k, lap, run)
        seen = run.reported(state)
        record.log_state(log, k + 1, state, seen)
    feasible, reasons = end_of_race_check(track, state.soc, state.battery_temp_c)
    unfinished = ~run.done()
    for i in np.flatnonzero(unfinished):
        reasons[i] = (reasons[i] + "; " if reasons[i] else "") + "race did not reach the flag"
    extra = None if run.fixed_paper else {"extra_time_s": run.rules.added_s,
                                          "race_clock_s": run.rules.clock_s}
    if why is not None and all(w is None for w in why):
        why = None  # a strategy without reasons: none kept
    truths = None if car is None else {"profile": car.profile, "energy_bias": car.energy_bias,
                                       "heat_bias": car.heat_bias,
                                       "lap_time_offset_s": car.lap_time_offset_s}
    return RaceLog(log, state.race_time_s, state.weighted_cost_s, feasible & ~unfinished, reasons,
                   strategy.name, why, run.rules.laps_run,
                   regs.name, extra, truths)


class OpenLoopStrategy(Strategy):
    """Replays fixed per-lap controls ``[batch, laps]`` (e.g. a DP solution); no reasons."""

    name = "open_loop"

    def __init__(self, be_lap_kwh, thermal_mode, attack_mode, name: str = "open_loop"):
        self.be = np.atleast_2d(be_lap_kwh)
        self.tm = np.atleast_2d(thermal_mode)
        self.am = np.atleast_2d(attack_mode)
        self.name = name

    def decide(self, track: Track, obs: Observation) -> Command:
        k = obs.lap - 1
        return Command(self.be[:, k], self.tm[:, k], self.am[:, k])
