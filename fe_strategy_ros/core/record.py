"""The race record: every per-lap and per-state series of a race, declared once.

A race log (:class:`~.race.RaceLog`), the race dict of ``simulate --json``, the messages of the
graph (:mod:`fe_strategy_ros.io.messages`), the bag reader, the replay's per-lap table and the
plots all take their series from :data:`SERIES`. Adding a series is one line here (plus, for a
new quantity, the model's equation that fills it and, for a new message field, the ``.msg``).

``per``: ``LAP`` series have one value per lap driven (index k = lap k + 1), ``STATE`` series one
per state (index 0 = the grid, k = after lap k). ``msg``: the ``CarState`` field that carries the
value (of the state after the lap for ``LAP`` series); ``truth``: the series is the real car's
truth, sent on the simulator's ground-truth topic, not what the car reports.

The CarState conversions (``io/messages.py``) take every field from here: the state series and
:data:`STATE_MSG_FIELDS` (the PlantState fields a CarState carries that are no series) both ways,
and the lap series of a lap just completed (:func:`lap_row`; a race dict's lap) one way.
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
    #: where the race loop reads it: ("truth" | "reported", PlantState field) for a state,
    #: ("applied", Command field), ("result", LapResult field), ("lap", core.lap.Lap field)
    #: or ("run", core.lap.RaceRun per-lap mask) for a lap
    source: tuple[str, str] = ("truth", "")
    truth: bool = False  # on the ground-truth topic (the plant's truth), not on car_state
    plot: bool = False  # drawn per lap by io.plots
    masked: bool = True  # laps after the race's flag are zero (else: as computed)

    @property
    def np_dtype(self):
        return NP_DTYPE[self.dtype]

    def length(self, laps: int) -> int:
        return laps + 1 if self.per == STATE else laps

    def cast(self, value):
        """One value as the plain Python type of the series."""
        return CAST[self.dtype](value)

    def to_json(self, values) -> list:
        cast = CAST[self.dtype]
        return [cast(v) for v in values]


#: each dtype name as a plain Python type and as a numpy dtype
CAST = {"float": float, "int": int, "bool": bool}
NP_DTYPE = {"float": float, "int": np.int64, "bool": bool}


SERIES: tuple[Series, ...] = (
    Series("be_lap_kwh", "kWh", LAP, "float", "last_be_lap_kwh",
           "energy target applied (SC lap: the lap's model energy)", ("applied", "be_lap_kwh"),
           plot=True),
    Series("thermal_mode", "-", LAP, "float", "last_thermal_mode", "thermal mode applied",
           ("applied", "thermal_mode"), plot=True),
    Series("attack_mode", "-", LAP, "int", "am_state", "attack mode of the lap (0, 1, 2)",
           ("applied", "attack_mode"), plot=True),
    Series("lap_time_s", "s", LAP, "float", "last_lap_time_s", "lap time",
           ("result", "lap_time_s"), plot=True),
    Series("soc", "-", STATE, "float", "soc", "state of charge (the truth)", ("truth", "soc"),
           truth=True, plot=True),
    Series("battery_temp_c", "C", STATE, "float", "battery_temp_c",
           "battery temperature (the truth)", ("truth", "battery_temp_c"), truth=True,
           plot=True),
    Series("soc_reported", "-", STATE, "float", "soc", "SOC as the car reports it",
           ("reported", "soc")),
    Series("battery_temp_reported_c", "C", STATE, "float", "battery_temp_c",
           "battery temperature as the car reports it", ("reported", "battery_temp_c")),
    Series("energy_drawn_kwh", "kWh", LAP, "float", None,
           "energy the lap really drew from the battery (rules' deductions not included)",
           ("lap", "energy_drawn_kwh")),
    Series("safety_car", "-", LAP, "bool", "safety_car_last_lap", "lap run neutralised",
           ("run", "neutral"), masked=False),
    Series("command_flags", "-", LAP, "int", "command_flags",
           "CommandFlag bits: what the plant did to the command", ("result", "flags")),
    Series("rule_events", "-", LAP, "int", None, "RuleEvent bits: what the rules did",
           ("lap", "events")),
    Series("full_course_yellow", "-", LAP, "bool", None, "lap under FCY (subset of safety_car)",
           ("run", "fcy"), masked=False),
    Series("deduction_kwh", "kWh", LAP, "float", None,
           "energy the rules took with or after the lap", ("lap", "deduction_kwh"),
           masked=False),
)



def views(series: tuple[Series, ...]) -> dict:
    """The module's views of a declaration (the names below; a test re-derives them all for a
    copy of the declaration with one more series)."""
    return {
        "BY_NAME": {s.name: s for s in series},
        "RECORDED": tuple(s for s in series if s.msg is not None),
        "PLOTTED": tuple(s for s in series if s.plot),
        "LAP_SERIES": tuple(s for s in series if s.per == LAP),
        "STATE_SERIES": tuple(s for s in series if s.per == STATE),
    }


_VIEWS = views(SERIES)
BY_NAME: dict[str, Series] = _VIEWS["BY_NAME"]
#: the series a recording of the graph carries (a CarState field): what a bag gives back
RECORDED: tuple[Series, ...] = _VIEWS["RECORDED"]
#: what people look at per lap (plots, the replay's table), controls first
PLOTTED: tuple[Series, ...] = _VIEWS["PLOTTED"]
LAP_SERIES: tuple[Series, ...] = _VIEWS["LAP_SERIES"]
STATE_SERIES: tuple[Series, ...] = _VIEWS["STATE_SERIES"]
#: series that stay out of the race dict as lists (the dict says them another way)
NOT_IN_DICT = ("deduction_kwh",)

#: PlantState fields a CarState carries that are no series of the record:
#: CarState field -> (PlantState field, dtype). ``am_state`` (``am_last``) is also the lap's
#: ``attack_mode``; ``am_phase`` (``am_attack_laps_left``, a conversion through the track) and
#: ``weighted_cost_s`` (not sent: the race time) are io/messages.py's.
STATE_MSG_FIELDS: dict[str, tuple[str, str]] = {
    "battery_temp_start_c": ("battery_temp_start_c", "float"),
    "am_state": ("am_last", "int"),
    "am_activations_used": ("am_used", "int"),
    "race_time_s": ("race_time_s", "float"),
    "energy_used_kwh": ("energy_used_kwh", "float"),
}


def state_msg_fields() -> dict[str, tuple[str, str]]:
    """CarState field -> (PlantState field, dtype) of every PlantState field a CarState
    carries: the state series that have a message field, and :data:`STATE_MSG_FIELDS`."""
    out = {s.msg: (s.source[1], s.dtype) for s in STATE_SERIES if s.msg is not None}
    return {**out, **STATE_MSG_FIELDS}


def lap_msg_series() -> tuple[Series, ...]:
    """The lap series a CarState carries of the lap just completed (its field set from the lap,
    not from the state: ``attack_mode`` travels as the state's ``am_last``)."""
    carried = state_msg_fields()
    return tuple(s for s in RECORDED if s.per == LAP and s.msg not in carried)


def log_state(log: dict[str, np.ndarray], k: int, truth, reported) -> None:
    """Fill index ``k`` of every state series from the true and the reported PlantState."""
    for s in STATE_SERIES:
        kind, attr = s.source
        log[s.name][:, k] = getattr(truth if kind == "truth" else reported, attr)


def lap_values(s: Series, lap, run, k: int) -> np.ndarray:
    """Lap ``k`` (0-based) of the lap series ``s`` per race, from the loop's
    :class:`~.lap.Lap` and :class:`~.lap.RaceRun`."""
    kind, attr = s.source
    if kind == "applied":
        v = getattr(lap.result.applied, attr)
    elif kind == "result":
        v = getattr(lap.result, attr)
    elif kind == "lap":
        v = getattr(lap, attr)
    else:
        v = getattr(run, attr)[:, k]
    return np.where(lap.active, v, 0) if s.masked else v


def log_lap(log: dict[str, np.ndarray], k: int, lap, run) -> None:
    """Fill lap ``k`` (0-based) of every lap series from the loop's :class:`~.lap.Lap`."""
    for s in LAP_SERIES:
        log[s.name][:, k] = lap_values(s, lap, run, k)


def lap_row(lap, run, k: int, i: int = 0) -> dict:
    """Race ``i``'s lap ``k`` (0-based) of every recorded lap series, as plain values (what
    its CarState after the lap carries: :func:`lap_msg_series`)."""
    return {s.name: s.cast(lap_values(s, lap, run, k)[i]) for s in RECORDED if s.per == LAP}


def empty(batch: int, horizon: int) -> dict[str, np.ndarray]:
    """Zeroed arrays ``[batch, horizon (+ 1)]`` for every series."""
    return {s.name: np.zeros((batch, s.length(horizon)), dtype=s.np_dtype) for s in SERIES}


def race_series(arrays: dict[str, np.ndarray], i: int, laps: int) -> dict[str, list]:
    """Race ``i``'s series of its ``laps`` laps, JSON-ready."""
    return {s.name: s.to_json(arrays[s.name][i, :s.length(laps)]) for s in SERIES
            if s.name not in NOT_IN_DICT}
