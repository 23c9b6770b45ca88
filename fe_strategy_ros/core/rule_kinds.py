"""The rule kinds of the regulations: each race-length rule and each energy rule is one object
with its behaviour, selected once by name (:attr:`Regulations.length
<fe_strategy_ros.core.regulations.Regulations.length>`, ``.energy``).

Everything that depends on the kind asks the object: the simulator's per-lap bookkeeping
(:class:`~.race_rules.RuleState`), the strategists' planning frame
(:func:`~.race_rules.planning_track`) and the clairvoyant DP (``solvers/dp/regulated.py``). A new
kind is one class here and one entry of :data:`LENGTH_RULES` or :data:`ENERGY_RULES`; a new
preset of existing kinds is one entry of ``regulations.PRESETS``.

``track`` below is a :class:`~.track.Track`, ``rs`` the :class:`~.race_rules.RuleState` of a
batch of races, ``regs`` a :class:`~.regulations.Regulations` (none imported here: this module
is below all three).
"""

from __future__ import annotations

from enum import IntFlag

import numpy as np

_EPS = 1e-9
#: Extra Time the strategists' horizon makes room for: two typical 3-lap periods' worth (s8)
PLANNED_EXTRA_MINUTES = 10


class RuleEvent(IntFlag):
    """What the regulations did after a lap (per-lap bits in the race log)."""

    DEDUCTED = 1  # energy deducted at this restart (full minutes of the period just ended)
    WAIVED_RACE_ENDED = 2  # the race ended neutralised: no restart, no deduction
    WAIVED_LATE = 4  # s7: the period ended after the cut-off (40th minute): no deduction
    EXTRA_TIME = 8  # s8: time added to the race duration for the period just ended
    EXTRA_TIME_CUTOFF = 16  # s8: some of the period ran after the cut-off and earned nothing
    LAP_ADDED = 32  # gen3: this neutralised lap added a lap to the race distance
    CLOCK_EXPIRED = 64  # timed race: the leader's clock passed the race duration on this lap
    SC_LAP_ENERGY = 128  # paper rule: the deduction is part of this SC lap's energy

    @classmethod
    def describe(cls, bits: int) -> str:
        text = {
            cls.DEDUCTED: "energy deducted at the restart (full minutes neutralised)",
            cls.WAIVED_RACE_ENDED: "no deduction: the race ended neutralised",
            cls.WAIVED_LATE: "no deduction: the period ended after the cut-off",
            cls.EXTRA_TIME: "time added to the race duration (extra time)",
            cls.EXTRA_TIME_CUTOFF: "neutralisation after the extra-time cut-off earns nothing",
            cls.LAP_ADDED: "neutralised lap added to the race distance",
            cls.CLOCK_EXPIRED: "race clock expired: the next lap(s) are the last",
            cls.SC_LAP_ENERGY: "deduction drawn with the SC lap (paper rule)",
        }
        return "; ".join(v for k, v in text.items() if int(bits) & k)


def deduction_rate(track, regs) -> float:
    """kWh per full minute neutralised (the rules' 1 kWh unless overridden)."""
    r = regs.deduction_kwh_per_min
    return track.safety_car.deduction_kwh_per_min if r is None else float(r)


def base_laps(track, regs) -> int:
    return track.laps if regs.laps is None else int(regs.laps)


def nominal_lap_time_s(track) -> float:
    """The green lap a strategist plans with before it knows better: the even energy share
    of the battery (BE = battery / laps, clipped), thermal mode 0."""
    be = np.clip(track.battery_kwh / track.laps, track.be_lap_min_kwh, track.be_lap_max_kwh)
    return float(track.lap_time(be, track.thermal_mode_min))


def timed_laps(duration_s: float, lap_s: float, extra_laps: int) -> int:
    """Laps of a timed race run at a constant lap time: the lap that passes the clock, + extra."""
    return int(np.ceil(duration_s / lap_s - _EPS)) + extra_laps


def _none(b: int) -> np.ndarray:
    return np.zeros(b, dtype=np.int64)


# -- race length -----------------------------------------------------------------------------
class LengthRule:
    """How long a race is. ``by_clock``: the leader's clock decides the distance (timed);
    ``fixed``: the distance is the base laps whatever happens (known before the start)."""

    name = ""
    by_clock = False
    fixed = False

    def horizon_laps(self, track, regs) -> int:
        """Upper bound on the laps any race can run (the length of the batched arrays)."""
        return base_laps(track, regs)

    def planning_laps(self, track, regs) -> int:
        """The strategists' horizon (:func:`~.race_rules.planning_laps`)."""
        return base_laps(track, regs)

    def distance_share(self, track, regs) -> float:
        """Share of a green lap of distance a neutralised lap uses up (planning frame)."""
        return 1.0

    def known_laps(self, track, regs, neutral: np.ndarray) -> int | None:
        """The race's laps given its neutralised laps (over the horizon); None when the pace
        decides them."""
        return base_laps(track, regs)

    def laps_left(self, rs) -> np.ndarray:
        """Laps still to run as known after ``rs.laps_run`` (before the floor of 1)."""
        return rs.base - rs.laps_run

    def add_laps(self, rs, neutral: np.ndarray) -> np.ndarray:
        """Book the laps a neutralised lap adds; the :class:`RuleEvent` bits."""
        return _none(rs.b)

    def check_flag(self, rs, lap: int, active: np.ndarray) -> np.ndarray:
        """Mark the races that took the flag after ``lap`` (``rs.done``); the event bits."""
        rs.done = rs.done | (active & np.full(rs.b, lap >= rs.base))
        return _none(rs.b)


class FixedLaps(LengthRule):
    """The track's (or ``laps``) laps: the paper's race."""

    name = "fixed_laps"
    fixed = True


class LapsPlusNeutralised(LengthRule):
    """gen3: ``laps`` plus one lap per lap run neutralised (up to ``max_added_laps``)."""

    name = "laps_plus_neutralised"

    def horizon_laps(self, track, regs) -> int:
        n = base_laps(track, regs)
        return n + (n if regs.max_added_laps is None else regs.max_added_laps)

    def distance_share(self, track, regs) -> float:
        return 0.0

    def known_laps(self, track, regs, neutral: np.ndarray) -> int:
        """Base laps plus the neutralised laps run within them (a fixed point)."""
        base = base_laps(track, regs)
        cap = base if regs.max_added_laps is None else regs.max_added_laps
        n = base
        for _ in range(len(neutral)):
            nxt = base + min(int(neutral[:n].sum()), cap)
            if nxt == n:
                break
            n = nxt
        return n

    def laps_left(self, rs) -> np.ndarray:
        return rs.base + rs.added_laps - rs.laps_run

    def add_laps(self, rs, neutral: np.ndarray) -> np.ndarray:
        cap = np.inf if rs.regs.max_added_laps is None else rs.regs.max_added_laps
        add = neutral & (rs.added_laps < cap)
        rs.added_laps = rs.added_laps + add
        return np.where(add, RuleEvent.LAP_ADDED, 0)

    def check_flag(self, rs, lap: int, active: np.ndarray) -> np.ndarray:
        rs.done = rs.done | (active & (lap >= rs.base + rs.added_laps))
        return _none(rs.b)


class Timed(LengthRule):
    """``race_duration_s`` (plus Extra Time) on the leader's clock, then ``extra_laps``."""

    name = "timed"
    by_clock = True

    def horizon_laps(self, track, regs) -> int:
        fastest = float(np.min(track.lap_time.lap_time_s)) * track.attack.time_mult
        if regs.leader_lap_time_s is not None:
            fastest = min(fastest, regs.leader_lap_time_s)
        extra = regs.extra_time_s_per_min * regs.extra_time_cutoff_s / 60.0
        return timed_laps(regs.race_duration_s + extra, fastest, regs.extra_laps) + 1

    def planning_laps(self, track, regs) -> int:
        lap_s = regs.leader_lap_time_s or nominal_lap_time_s(track)
        extra_s = regs.extra_time_s_per_min * PLANNED_EXTRA_MINUTES
        return timed_laps(regs.race_duration_s + extra_s, lap_s, regs.extra_laps)

    def distance_share(self, track, regs) -> float:
        scm = track.safety_car
        earned_s = regs.extra_time_s_per_min * (scm.lap_time_s / 60.0)
        green_s = regs.leader_lap_time_s or nominal_lap_time_s(track)
        return min(max((scm.lap_time_s - earned_s) / green_s, 0.0), 1.0)

    def known_laps(self, track, regs, neutral: np.ndarray) -> None:
        return None

    def laps_left(self, rs) -> np.ndarray:
        r = rs.regs
        remaining = r.race_duration_s + rs._extra_s() - rs.clock_s
        more = np.ceil(np.maximum(remaining, 0.0) / rs.green_pace_s() - _EPS) + r.extra_laps
        return np.where(rs.final_lap > 0, rs.final_lap - rs.laps_run, more)

    def check_flag(self, rs, lap: int, active: np.ndarray) -> np.ndarray:
        r = rs.regs
        expired = (rs.final_lap == 0) & active & \
            (rs.clock_s >= r.race_duration_s + rs._extra_s() - _EPS)
        rs.final_lap = np.where(expired, lap + r.extra_laps, rs.final_lap)
        ends = (rs.final_lap > 0) & (lap >= rs.final_lap)
        rs.done = rs.done | (active & ends)
        return np.where(expired, RuleEvent.CLOCK_EXPIRED, 0)


# -- energy ----------------------------------------------------------------------------------
class EnergyRule:
    """What a neutralisation costs in energy (besides driving it). ``in_lap``: the deduction
    is drawn with the neutralised lap itself (the paper's), not at the restart."""

    name = ""
    in_lap = False

    def neutral_lap_extra_kwh(self, rate: float, lap_time_s) -> np.ndarray:
        """Energy drawn with a neutralised lap beyond its driving."""
        return 0.0 * lap_time_s

    def lap_events(self, neutral: np.ndarray) -> np.ndarray:
        """The :class:`RuleEvent` bits of a lap run (``neutral``: neutralised)."""
        return _none(neutral.shape[0])

    def planned_per_lap_kwh(self, rate: float, minutes_per_lap: float) -> float:
        """A neutralised lap's average deduction in the planning frame."""
        return 0.0

    def at_restart(self, rate: float, period_s, clock_s, cutoff_s: float | None, ending,
                   race_over) -> tuple[np.ndarray, np.ndarray]:
        """The deduction [kWh] and event bits for the periods ``ending`` on this lap: ``period_s``
        long, ending at the leader's ``clock_s``; ``race_over``: no restart follows. The one
        rule the simulator applies and the DP plans with."""
        b = np.shape(ending)[0]
        return np.zeros(b), _none(b)


class PerNeutralisedLap(EnergyRule):
    """The paper's: the per-minute deduction drawn with each neutralised lap."""

    name = "per_neutralised_lap"
    in_lap = True

    def neutral_lap_extra_kwh(self, rate: float, lap_time_s) -> np.ndarray:
        return rate * lap_time_s / 60.0

    def lap_events(self, neutral: np.ndarray) -> np.ndarray:
        return np.where(neutral, RuleEvent.SC_LAP_ENERGY, 0)

    def planned_per_lap_kwh(self, rate: float, minutes_per_lap: float) -> float:
        return rate * minutes_per_lap


class FullMinutesAtRestart(EnergyRule):
    """s6/s7: at the restart, the rate per *full* minute of the period; nothing when the race
    ends neutralised or (``deduction_cutoff_s``) the period ends after the cut-off."""

    name = "full_minutes_at_restart"
    #: the period length the planning frame spreads the deduction over [laps]
    TYPICAL_PERIOD_LAPS = 3

    def planned_per_lap_kwh(self, rate: float, minutes_per_lap: float) -> float:
        typical = self.TYPICAL_PERIOD_LAPS
        return rate * np.floor(typical * minutes_per_lap + _EPS) / typical

    def at_restart(self, rate: float, period_s, clock_s, cutoff_s: float | None, ending,
                   race_over) -> tuple[np.ndarray, np.ndarray]:
        b = np.shape(ending)[0]
        minutes = np.floor(period_s / 60.0 + _EPS)
        late = np.zeros(b, bool) if cutoff_s is None else clock_s > cutoff_s + _EPS
        waived_end = ending & race_over & (minutes > 0)
        waived_late = ending & ~race_over & late & (minutes > 0)
        apply = ending & ~race_over & ~late & (minutes > 0)
        ded = np.where(apply, rate * minutes, 0.0)
        events = np.where(apply, RuleEvent.DEDUCTED, 0)
        events |= np.where(waived_end, RuleEvent.WAIVED_RACE_ENDED, 0)
        events |= np.where(waived_late, RuleEvent.WAIVED_LATE, 0)
        return ded, events


class NoDeduction(EnergyRule):
    """s8, gen3: neutralisation costs only the energy of driving it."""

    name = "none"


LENGTH_RULES: dict[str, LengthRule] = {k.name: k for k in (FixedLaps(), Timed(),
                                                          LapsPlusNeutralised())}
ENERGY_RULES: dict[str, EnergyRule] = {k.name: k for k in (
    PerNeutralisedLap(), FullMinutesAtRestart(), NoDeduction())}
