"""One lap under any rules: the step every race loop drives (offline batch, live plant, DP
re-simulation).

:class:`RaceRun` holds what a batch of races knows in advance (its SC/FCY laps, the rules'
bookkeeping :class:`~.race_rules.RuleState`, the real car :class:`~.car.CarRealisation`) and
:meth:`RaceRun.step` drives lap k of every race: the plant of eq. 1-2 (:func:`.plant.lap_step`)
with the neutralised-lap model of the rules, the mu_SC weight of eq. 3 (paper rules), then the
rules' deduction, Extra Time and flag after the lap; races past their flag are frozen.
:meth:`RaceRun.observe` is what the car reports before a lap: the truth plus the car's sensor
error, and nothing of the future.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from fe_strategy_ros.core import car as car_model
from fe_strategy_ros.core import race_rules
from fe_strategy_ros.core.plant import Command, LapResult, PlantState, initial_state, lap_step
from fe_strategy_ros.core.regulations import Regulations
from fe_strategy_ros.core.scenarios import sc_weights
from fe_strategy_ros.core.track import Track

#: PlantState's per-race fields (everything but ``lap``)
STATE_FIELDS = tuple(f.name for f in fields(PlantState) if f.name != "lap")


def take_state(state: PlantState, idx, lap: int | None = None) -> PlantState:
    """The races ``idx`` of a batched state (as after ``lap`` laps; default: its own)."""
    return PlantState(lap=state.lap if lap is None else lap,
                      **{f: getattr(state, f)[idx] for f in STATE_FIELDS})


def freeze(old: PlantState, new: PlantState, active: np.ndarray) -> PlantState:
    """``new`` for the races still running, ``old`` for those past the flag."""
    return PlantState(lap=new.lap, **{f: np.where(active, getattr(new, f), getattr(old, f))
                                      for f in STATE_FIELDS})


def pad(mask: np.ndarray, h: int) -> np.ndarray:
    """A ``[B, laps]`` mask cut or padded (False) to ``h`` laps."""
    b, n = mask.shape
    if n >= h:
        return mask[:, :h].copy()
    return np.concatenate([mask, np.zeros((b, h - n), dtype=bool)], axis=1)


@dataclass
class Lap:
    """What lap k did, per race: the plant's result (its state carries the rules' deduction),
    the deduction logged for the lap, the rule events, which races were still running."""

    result: LapResult
    deduction_kwh: np.ndarray
    events: np.ndarray
    active: np.ndarray
    energy_drawn_kwh: np.ndarray


class RaceRun:
    """A batch of races under ``regs``, driven lap by lap (see the module doc)."""

    def __init__(self, track: Track, regs: Regulations, sc: np.ndarray, fcy: np.ndarray | None,
                 t0_c, car: car_model.CarRealisation | None = None):
        self.track, self.regs = track, regs
        b = sc.shape[0]
        self.fixed_paper = regs.is_paper and fcy is None  # eq. 3 exactly: mu_SC weights apply
        self.horizon = h = race_rules.horizon_laps(track, regs)
        self.sc = pad(sc, h)
        self.fcy = pad(np.zeros_like(sc) if fcy is None else fcy, h)
        self.neutral = self.sc | self.fcy
        self.weights = (sc_weights(self.sc, track.safety_car.weight_before)
                        if self.fixed_paper else np.ones((b, h)))
        self.n_e = race_rules.neutral_lap_energy_kwh(track, regs, self.fcy)
        self.n_t = race_rules.neutral_lap_time_s(track, regs, self.fcy)
        # the paper's per-lap deduction is drawn with the SC lap: logged, not applied again
        rate = race_rules.deduction_rate(track, regs)
        self.paper_ded = (np.where(self.neutral, rate * self.n_t / 60, 0.0)
                          if regs.energy.in_lap else np.zeros((b, h)))
        self.rules = race_rules.RuleState(track, regs, b)
        if car is not None and car.laps < h:
            raise ValueError(f"car realisation has {car.laps} laps, the race may run {h}")
        self.car = car
        self.state = initial_state(track, t0_c)

    @property
    def batch(self) -> int:
        return self.sc.shape[0]

    def done(self) -> np.ndarray:
        return self.rules.done

    def total_laps(self, k: int):
        """The race distance as known before lap ``k + 1``: an int for a fixed distance, else
        per race (timed and extended races, where it can still change)."""
        if self.regs.length.fixed:
            return race_rules.base_laps(self.track, self.regs)
        return k + self.rules.laps_left_estimate()

    def reported(self, state: PlantState) -> PlantState:
        """``state`` as the car reports it: SOC and temperature with the sensor's error, the
        energy used as the reported SOC implies, and no weighted cost (the race time: only
        the future knows mu_SC)."""
        k = state.lap
        soc_err = 0.0 if self.car is None else self.car.soc_sensor[:, k]
        temp_err = 0.0 if self.car is None else self.car.temp_sensor_c[:, k]
        t0_err = 0.0 if self.car is None else self.car.temp_sensor_c[:, 0]
        return replace(state, soc=state.soc + soc_err,
                       battery_temp_c=state.battery_temp_c + temp_err,
                       battery_temp_start_c=state.battery_temp_start_c + t0_err,
                       energy_used_kwh=state.energy_used_kwh - soc_err * self.track.battery_kwh,
                       weighted_cost_s=state.race_time_s)

    def step(self, state: PlantState, cmd: Command, k: int) -> Lap:
        """Drive lap ``k + 1`` (0-based ``k``) of every race from ``state`` with ``cmd``."""
        h = self.horizon
        active = ~self.rules.done
        car_k = None if self.car is None else self.car.lap(k)
        res = lap_step(self.track, state, cmd, self.neutral[:, k], self.weights[:, k],
                       (self.n_e[:, k], self.n_t[:, k]), car_k)
        drawn = res.state.energy_used_kwh - state.energy_used_kwh
        nxt = self.neutral[:, k + 1] if k + 1 < h else np.zeros(self.batch, bool)
        ded, ev = self.rules.after_lap(k + 1, res.lap_time_s, self.neutral[:, k],
                                       self.fcy[:, k], nxt)
        if self.fixed_paper:  # no restart deduction, every race runs every lap: no freezing
            new = res.state
        else:
            new = freeze(state, replace(res.state, soc=res.state.soc - ded / self.track.battery_kwh,
                                        energy_used_kwh=res.state.energy_used_kwh + ded), active)
        return Lap(replace(res, state=new), ded + self.paper_ded[:, k], ev, active, drawn)
