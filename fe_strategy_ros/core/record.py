"""The race record: every per-lap and per-state series of a race, declared once.

A race log (:class:`~.race.RaceLog`), the race dict of ``simulate --json``, the messages of the
graph (:mod:`fe_strategy_ros.io.messages`), the bag reader, the replay's per-lap table and the
plots all take their series from :data:`SERIES`. Adding a series is one line here (plus, for a
new quantity, the model's equation that fills it and, for a new message field, the ``.msg``).

``per``: ``LAP`` series have one value per lap driven (index k = lap k + 1), ``STATE`` series one
per state (index 0 = the grid, k = after lap k). ``msg``: the ``CarState`` field that carries the
value (of the state after the lap for ``LAP`` series); ``truth``: the series is the real car's
truth, sent on the simulator's ground-truth topic, not what the car reports.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LAP, STATE = "lap", "state"


@dataclass(frozen=True)
class Series:
    name: str
    unit: str
    per: str
    dtype: str  # "float", "int" or "bool"
    msg: str | None
    doc: str
    truth: bool = False  # on the ground-truth topic (the plant's truth), not on car_state
    plot: bool = False  # drawn per lap by io.plots

    @property
    def np_dtype(self):
        return {"float": float, "int": np.int64, "bool": bool}[self.dtype]

    def length(self, laps: int) -> int:
        return laps + 1 if self.per == STATE else laps

    def to_json(self, values) -> list:
        cast = {"float": float, "int": int, "bool": bool}[self.dtype]
        return [cast(v) for v in values]


SERIES: tuple[Series, ...] = (
    Series("be_lap_kwh", "kWh", LAP, "float", "last_be_lap_kwh",
           "energy target applied (SC lap: the lap's model energy)", plot=True),
    Series("thermal_mode", "-", LAP, "float", "last_thermal_mode", "thermal mode applied",
           plot=True),
    Series("attack_mode", "-", LAP, "int", "am_state", "attack mode of the lap (0, 1, 2)",
           plot=True),
    Series("lap_time_s", "s", LAP, "float", "last_lap_time_s", "lap time", plot=True),
    Series("soc", "-", STATE, "float", "soc", "state of charge (the truth)", truth=True,
           plot=True),
    Series("battery_temp_c", "C", STATE, "float", "battery_temp_c",
           "battery temperature (the truth)", truth=True, plot=True),
    Series("soc_reported", "-", STATE, "float", "soc", "SOC as the car reports it"),
    Series("battery_temp_reported_c", "C", STATE, "float", "battery_temp_c",
           "battery temperature as the car reports it"),
    Series("energy_drawn_kwh", "kWh", LAP, "float", None,
           "energy the lap really drew from the battery (rules' deductions not included)"),
    Series("safety_car", "-", LAP, "bool", "safety_car_last_lap", "lap run neutralised"),
    Series("command_flags", "-", LAP, "int", "command_flags",
           "CommandFlag bits: what the plant did to the command"),
    Series("rule_events", "-", LAP, "int", None, "RuleEvent bits: what the rules did"),
    Series("full_course_yellow", "-", LAP, "bool", None, "lap under FCY (subset of safety_car)"),
    Series("deduction_kwh", "kWh", LAP, "float", None,
           "energy the rules took with or after the lap"),
)

BY_NAME = {s.name: s for s in SERIES}
LAP_SERIES = tuple(s for s in SERIES if s.per == LAP)
STATE_SERIES = tuple(s for s in SERIES if s.per == STATE)
#: series that stay out of the race dict as lists (the dict says them another way)
NOT_IN_DICT = ("deduction_kwh",)


def empty(batch: int, horizon: int) -> dict[str, np.ndarray]:
    """Zeroed arrays ``[batch, horizon (+ 1)]`` for every series."""
    return {s.name: np.zeros((batch, s.length(horizon)), dtype=s.np_dtype) for s in SERIES}


def race_series(arrays: dict[str, np.ndarray], i: int, laps: int) -> dict[str, list]:
    """Race ``i``'s series of its ``laps`` laps, JSON-ready."""
    return {s.name: s.to_json(arrays[s.name][i, :s.length(laps)]) for s in SERIES
            if s.name not in NOT_IN_DICT}
