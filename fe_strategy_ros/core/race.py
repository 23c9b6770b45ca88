"""The closed loop: what a strategy sees (Observation), the Strategy interface, and the batched
race simulation (scenarios x strategy -> per-lap arrays)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from fe_strategy_ros.core.plant import (
    Command,
    PlantState,
    end_of_race_check,
    initial_state,
    lap_step,
)
from fe_strategy_ros.core.scenarios import ScenarioBatch
from fe_strategy_ros.core.track import Track


@dataclass(frozen=True)
class Observation:
    """Everything known before lap ``lap`` (1-based): the car state and the SC flag for it.

    No future SC knowledge: ``sc_now`` is only whether the SC is on track for the coming lap.
    """

    lap: int
    total_laps: int
    state: PlantState
    sc_now: np.ndarray

    @property
    def laps_left(self) -> int:
        """Laps still to drive, the coming one included."""
        return self.total_laps - self.lap + 1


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

    @property
    def batch(self) -> int:
        return self.race_time_s.shape[0]

    def race(self, i: int = 0) -> dict:
        """One race as the JSON dict of ``fe-strategy simulate --json``."""
        return {
            "strategy": self.strategy,
            "race_time_s": float(self.race_time_s[i]),
            "weighted_cost_s": float(self.weighted_cost_s[i]),
            "feasible": bool(self.feasible[i]),
            "infeasible_reason": self.reasons[i],
            "be_lap_kwh": self.be_lap_kwh[i].tolist(),
            "thermal_mode": self.thermal_mode[i].tolist(),
            "attack_mode": [int(x) for x in self.attack_mode[i]],
            "lap_time_s": self.lap_time_s[i].tolist(),
            "soc": self.soc[i].tolist(),
            "battery_temp_c": self.battery_temp_c[i].tolist(),
            "safety_car": [bool(x) for x in self.safety_car[i]],
            "command_flags": [int(x) for x in self.flags[i]],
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
             explain: bool = False) -> RaceLog:
    """Run every scenario of the batch to the flag under ``strategy`` (closed loop).

    ``explain``: also keep, per lap, what the strategy was trading (its ``explain(track, obs,
    cmd)``, issue 11) in ``RaceLog.explanations``.
    """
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
    return RaceLog(log["be"], log["tm"], am, log["lt"], soc, temp, scenarios.sc.copy(), flags,
                   state.race_time_s, state.weighted_cost_s, feasible, reasons,
                   getattr(strategy, "name", type(strategy).__name__), why)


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
