"""Per-lap bookkeeping of the regulations (issue 12), batched over races.

:class:`RuleState` follows each race's leader clock, the neutralisation periods, the energy
deductions at the restarts, the Extra Time and the race distance, lap by lap, and says which
races have taken the flag. Model choices (docs/regulations.md):

* The leader's clock is our car's race time, unless ``leader_lap_time_s`` gives the leader a
  fixed green-lap pace (neutralised laps are the same for everyone).
* Neutralisation is whole laps (SC or FCY); a period's duration is the sum of its laps' times.
  The deduction is applied after the period's last lap (the restart), so the lap after it is
  the first one driven with less energy.
* Timed race: when the leader's clock passes the duration (plus Extra Time) at the end of a
  lap, ``extra_laps`` more laps are run (45 min + 1 lap).
* The strategists' view of the distance (``laps_left_estimate``) is what is known so far: for a
  timed race, the remaining time divided by the leader's green pace, plus the extra laps. The
  pace is conservative: the fastest green lap run so far, never slower than the track's nominal
  green lap (the nominal lap before the first one). A car that can still lap that fast may run
  the extra lap, so the strategist keeps energy for it.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from fe_strategy_ros.core.regulations import PRESETS, Regulations, RuleEvent
from fe_strategy_ros.core.track import Track

_EPS = 1e-9


def deduction_rate(track: Track, regs: Regulations) -> float:
    """kWh per full minute neutralised (the rules' 1 kWh unless overridden)."""
    r = regs.deduction_kwh_per_min
    return track.safety_car.deduction_kwh_per_min if r is None else float(r)


def neutral_lap_time_s(track: Track, regs: Regulations, fcy) -> np.ndarray:
    """SC lap time, or the FCY lap time (ASSUMPTION: the SC's when no value is given)."""
    sc_t = track.safety_car.lap_time_s
    fcy_t = sc_t if regs.fcy_lap_time_s is None else regs.fcy_lap_time_s
    return np.where(np.asarray(fcy, dtype=bool), fcy_t, sc_t)


def neutral_lap_energy_kwh(track: Track, regs: Regulations, fcy) -> np.ndarray:
    """Energy drawn on a neutralised lap: driving, plus the deduction under the paper rule."""
    t = neutral_lap_time_s(track, regs, fcy)
    drive = track.safety_car.drive_energy_kwh_per_lap
    if regs.energy_rule == "per_neutralised_lap":
        return drive + deduction_rate(track, regs) * t / 60.0
    return drive + 0.0 * t


def base_laps(track: Track, regs: Regulations) -> int:
    return track.laps if regs.laps is None else int(regs.laps)


def nominal_lap_time_s(track: Track) -> float:
    """The green lap a strategist plans with before it knows better: the even energy share
    of the battery (BE = battery / laps, clipped), thermal mode 0."""
    be = np.clip(track.battery_kwh / track.laps, track.be_lap_min_kwh, track.be_lap_max_kwh)
    return float(track.lap_time(be, track.thermal_mode_min))


def timed_laps(duration_s: float, lap_s: float, extra_laps: int) -> int:
    """Laps of a timed race run at a constant lap time: the lap that passes the clock, + extra."""
    return int(np.ceil(duration_s / lap_s - _EPS)) + extra_laps


def horizon_laps(track: Track, regs: Regulations) -> int:
    """Upper bound on the laps any race can run (the length of the batched arrays)."""
    n = base_laps(track, regs)
    if regs.length_rule == "fixed_laps":
        return n
    if regs.length_rule == "laps_plus_neutralised":
        return n + (n if regs.max_added_laps is None else regs.max_added_laps)
    fastest = float(np.min(track.lap_time.lap_time_s)) * track.attack.time_mult
    if regs.leader_lap_time_s is not None:
        fastest = min(fastest, regs.leader_lap_time_s)
    extra = regs.extra_time_s_per_min * regs.extra_time_cutoff_s / 60.0
    return timed_laps(regs.race_duration_s + extra, fastest, regs.extra_laps) + 1


#: Extra Time the strategists' horizon makes room for: two typical 3-lap periods' worth (s8)
PLANNED_EXTRA_MINUTES = 10


def planning_laps(track: Track, regs: Regulations) -> int:
    """The strategists' horizon: laps of a race without neutralisation at the nominal pace,
    plus room for ``PLANNED_EXTRA_MINUTES`` of Extra Time where the rules give it (a longer
    race than the horizon is planned as if it had the horizon's laps left)."""
    if regs.length_rule != "timed":
        return base_laps(track, regs)
    lap_s = regs.leader_lap_time_s or nominal_lap_time_s(track)
    extra_s = regs.extra_time_s_per_min * PLANNED_EXTRA_MINUTES
    return timed_laps(regs.race_duration_s + extra_s, lap_s, regs.extra_laps)


def planning_track(track: Track, regs: Regulations | None = None) -> Track:
    """The fixed-lap track a strategist plans on (the paper's: unchanged).

    Laps: the planning horizon. SC lap energy: what one neutralised lap costs in the
    strategist's frame, where laps are counted as laps still to run:
    ``drive + average deduction + (1 - f) * BE_min``. ``f`` is the share of a green lap of
    distance that the neutralised lap uses up: 1 for a fixed distance, 0 for gen3 (the lap is
    added back), ``(t_SC - Extra Time earned) / t_green`` for a timed race, capped at 1 (an SC
    that shortens the race by more than a lap is not counted as a saving). The s6/s7 deduction
    is spread over a typical 3-lap period (full minutes only).
    """
    regs = regs or track.regulations
    if regs.is_paper:
        return track
    scm = track.safety_car
    extra_kwh = _planned_sc_extra_kwh(track, regs)
    sc = replace(scm, deduction_kwh_per_min=float(extra_kwh / (scm.lap_time_s / 60.0)))
    return track.with_changes(laps=planning_laps(track, regs), safety_car=sc,
                              regulations=PRESETS["paper"])


def planning_sc_energy_kwh(track: Track, regs: Regulations) -> np.ndarray:
    """Per planning lap, what a neutralised lap costs (:func:`planning_track`), with the s7
    cut-off: no deduction on a lap whose nominal clock is past it (the stochastic DP's SC)."""
    n = planning_laps(track, regs)
    scm = track.safety_car
    full = scm.drive_energy_kwh_per_lap + _planned_sc_extra_kwh(track, regs)
    out = np.full(n, full)
    if regs.deduction_cutoff_s is not None:
        clock = np.arange(1, n + 1) * (regs.leader_lap_time_s or nominal_lap_time_s(track))
        waived = scm.drive_energy_kwh_per_lap + \
            _planned_sc_extra_kwh(track, replace(regs, energy_rule="none"))
        out = np.where(clock > regs.deduction_cutoff_s, waived, out)
    return out


def _planned_sc_extra_kwh(track: Track, regs: Regulations) -> float:
    """Energy of a neutralised lap beyond its driving, in the laps-to-go frame (see
    :func:`planning_track`)."""
    scm = track.safety_car
    minutes_per_lap = scm.lap_time_s / 60.0
    if regs.energy_rule == "per_neutralised_lap":
        ded_per_lap = deduction_rate(track, regs) * minutes_per_lap
    elif regs.energy_rule == "full_minutes_at_restart":
        typical = 3
        ded_per_lap = deduction_rate(track, regs) * np.floor(typical * minutes_per_lap + _EPS) \
            / typical
    else:
        ded_per_lap = 0.0
    if regs.length_rule == "fixed_laps":
        share = 1.0
    elif regs.length_rule == "laps_plus_neutralised":
        share = 0.0
    else:
        earned_s = regs.extra_time_s_per_min * minutes_per_lap
        green_s = regs.leader_lap_time_s or nominal_lap_time_s(track)
        share = min(max((scm.lap_time_s - earned_s) / green_s, 0.0), 1.0)
    return float(ded_per_lap + (1.0 - share) * track.be_lap_min_kwh)


class RuleState:
    """The regulations' view of a batch of races, advanced lap by lap (see module doc)."""

    def __init__(self, track: Track, regs: Regulations, batch: int):
        self.track, self.regs, self.b = track, regs, batch
        z = np.zeros(batch)
        self.clock_s, self.added_s, self.period_s, self.period_early_s = z, z, z, z
        self.deducted_kwh = z
        self.added_laps = np.zeros(batch, dtype=np.int64)
        self.final_lap = np.zeros(batch, dtype=np.int64)  # 0: not known yet
        self.done = np.zeros(batch, dtype=bool)
        self.laps_run = np.zeros(batch, dtype=np.int64)
        self.rate = deduction_rate(track, regs)
        self.nominal_s = regs.leader_lap_time_s or nominal_lap_time_s(track)
        self.fastest_s = np.full(batch, np.inf)  # fastest green lap so far
        self.base = base_laps(track, regs)

    def laps_left_estimate(self) -> np.ndarray:
        """Laps still to run as known after ``laps_run`` laps (>= 1 while racing)."""
        r = self.regs
        if r.length_rule == "fixed_laps":
            left = self.base - self.laps_run
        elif r.length_rule == "laps_plus_neutralised":
            left = self.base + self.added_laps - self.laps_run
        else:
            remaining = r.race_duration_s + self._extra_s() - self.clock_s
            more = np.ceil(np.maximum(remaining, 0.0) / self.green_pace_s() - _EPS) \
                + r.extra_laps
            left = np.where(self.final_lap > 0, self.final_lap - self.laps_run, more)
        return np.maximum(left, 1).astype(np.int64)

    def green_pace_s(self) -> np.ndarray:
        """The leader's green lap as the distance estimate counts it: the fastest green lap so far,
        capped at the nominal lap (which it is before the first lap)."""
        return np.minimum(self.fastest_s, self.nominal_s)

    def _extra_s(self) -> np.ndarray:
        """Extra Time earned so far: closed periods plus the full minutes of the running one."""
        per_min = self.regs.extra_time_s_per_min
        return self.added_s + per_min * np.floor(self.period_early_s / 60.0 + _EPS)

    def after_lap(self, lap: int, lap_time_s, neutral, fcy, neutral_next):
        """Book lap ``lap`` (1-based) for the races still running.

        Returns ``(deduction_kwh [B], events [B])``: the energy to take from the battery at
        this restart, and :class:`RuleEvent` bits saying what was applied and why.
        """
        r, active = self.regs, ~self.done
        neutral = np.asarray(neutral, bool) & active
        lt = np.asarray(lap_time_s, float)
        if r.leader_lap_time_s is not None:
            lt = np.where(neutral, neutral_lap_time_s(self.track, r, fcy), r.leader_lap_time_s)
        start = self.clock_s
        self.clock_s = np.where(active, self.clock_s + lt, self.clock_s)
        self.laps_run = np.where(active, lap, self.laps_run)
        green = active & ~neutral
        self.fastest_s = np.where(green, np.minimum(self.fastest_s, lt), self.fastest_s)
        events = np.zeros(self.b, dtype=np.int64)
        if r.energy_rule == "per_neutralised_lap":
            events |= np.where(neutral, RuleEvent.SC_LAP_ENERGY, 0)
        self.period_s = np.where(neutral, self.period_s + lt, self.period_s)
        early = np.clip(np.minimum(self.clock_s, r.extra_time_cutoff_s) - start, 0.0, None)
        self.period_early_s = np.where(neutral, self.period_early_s + early, self.period_early_s)
        if r.extra_time_s_per_min > 0:
            events |= np.where(neutral & (early < lt - _EPS), RuleEvent.EXTRA_TIME_CUTOFF, 0)
        if r.length_rule == "laps_plus_neutralised":
            cap = np.inf if r.max_added_laps is None else r.max_added_laps
            add = neutral & (self.added_laps < cap)
            self.added_laps = self.added_laps + add
            events |= np.where(add, RuleEvent.LAP_ADDED, 0)
        events |= self._check_flag(lap, active)
        ded, ev = self._period_end(neutral & (~np.asarray(neutral_next, bool) | self.done))
        return ded, events | ev

    def _check_flag(self, lap: int, active) -> np.ndarray:
        r = self.regs
        if r.length_rule == "fixed_laps":
            ends = np.full(self.b, lap >= self.base)
        elif r.length_rule == "laps_plus_neutralised":
            ends = lap >= self.base + self.added_laps
        else:
            expired = (self.final_lap == 0) & active & \
                (self.clock_s >= r.race_duration_s + self._extra_s() - _EPS)
            self.final_lap = np.where(expired, lap + r.extra_laps, self.final_lap)
            ends = (self.final_lap > 0) & (lap >= self.final_lap)
            self.done = self.done | (active & ends)
            return np.where(expired, RuleEvent.CLOCK_EXPIRED, 0)
        self.done = self.done | (active & ends)
        return np.zeros(self.b, dtype=np.int64)

    def _period_end(self, ending) -> tuple[np.ndarray, np.ndarray]:
        """Deduction and Extra Time for the periods whose last lap this was."""
        r = self.regs
        events = np.zeros(self.b, dtype=np.int64)
        ded = np.zeros(self.b)
        if r.energy_rule == "full_minutes_at_restart":
            minutes = np.floor(self.period_s / 60.0 + _EPS)
            late = np.zeros(self.b, bool) if r.deduction_cutoff_s is None else \
                self.clock_s > r.deduction_cutoff_s + _EPS
            waived_end = ending & self.done & (minutes > 0)
            waived_late = ending & ~self.done & late & (minutes > 0)
            apply = ending & ~self.done & ~late & (minutes > 0)
            ded = np.where(apply, self.rate * minutes, 0.0)
            events |= np.where(apply, RuleEvent.DEDUCTED, 0)
            events |= np.where(waived_end, RuleEvent.WAIVED_RACE_ENDED, 0)
            events |= np.where(waived_late, RuleEvent.WAIVED_LATE, 0)
        if r.extra_time_s_per_min > 0:
            earned = r.extra_time_s_per_min * np.floor(self.period_early_s / 60.0 + _EPS)
            self.added_s = np.where(ending, self.added_s + earned, self.added_s)
            events |= np.where(ending & (earned > 0), RuleEvent.EXTRA_TIME, 0)
        self.deducted_kwh = self.deducted_kwh + ded
        self.period_s = np.where(ending, 0.0, self.period_s)
        self.period_early_s = np.where(ending, 0.0, self.period_early_s)
        return ded, events
