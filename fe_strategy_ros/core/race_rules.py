"""Per-lap bookkeeping of the regulations, batched over races.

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
from fe_strategy_ros.core.rule_kinds import (  # noqa: F401  (public here as before)
    _EPS,
    PLANNED_EXTRA_MINUTES,
    NoDeduction,
    base_laps,
    deduction_rate,
    nominal_lap_time_s,
    timed_laps,
)
from fe_strategy_ros.core.track import Track


def neutral_lap_time_s(track: Track, regs: Regulations, fcy) -> np.ndarray:
    """SC lap time, or the FCY lap time (ASSUMPTION: the SC's when no value is given)."""
    sc_t = track.safety_car.lap_time_s
    fcy_t = sc_t if regs.fcy_lap_time_s is None else regs.fcy_lap_time_s
    return np.where(np.asarray(fcy, dtype=bool), fcy_t, sc_t)


def neutral_lap_energy_kwh(track: Track, regs: Regulations, fcy) -> np.ndarray:
    """Energy drawn on a neutralised lap: driving, plus the deduction under the paper rule."""
    t = neutral_lap_time_s(track, regs, fcy)
    drive = track.safety_car.drive_energy_kwh_per_lap
    return drive + regs.energy.neutral_lap_extra_kwh(deduction_rate(track, regs), t)


def horizon_laps(track: Track, regs: Regulations) -> int:
    """Upper bound on the laps any race can run (the length of the batched arrays)."""
    return regs.length.horizon_laps(track, regs)


def planning_laps(track: Track, regs: Regulations) -> int:
    """The strategists' horizon: laps of a race without neutralisation at the nominal pace,
    plus room for ``PLANNED_EXTRA_MINUTES`` of Extra Time where the rules give it (a longer
    race than the horizon is planned as if it had the horizon's laps left)."""
    return regs.length.planning_laps(track, regs)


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
            _planned_sc_extra_kwh(track, replace(regs, energy_rule=NoDeduction.name))
        out = np.where(clock > regs.deduction_cutoff_s, waived, out)
    return out


def _planned_sc_extra_kwh(track: Track, regs: Regulations) -> float:
    """Energy of a neutralised lap beyond its driving, in the laps-to-go frame (see
    :func:`planning_track`)."""
    minutes_per_lap = track.safety_car.lap_time_s / 60.0
    ded_per_lap = regs.energy.planned_per_lap_kwh(deduction_rate(track, regs), minutes_per_lap)
    share = regs.length.distance_share(track, regs)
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
        self.length, self.energy = regs.length, regs.energy  # the rule kinds, selected once

    def laps_left_estimate(self) -> np.ndarray:
        """Laps still to run as known after ``laps_run`` laps (>= 1 while racing)."""
        return np.maximum(self.length.laps_left(self), 1).astype(np.int64)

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
        events |= self.energy.lap_events(neutral)
        self.period_s = np.where(neutral, self.period_s + lt, self.period_s)
        early = np.clip(np.minimum(self.clock_s, r.extra_time_cutoff_s) - start, 0.0, None)
        self.period_early_s = np.where(neutral, self.period_early_s + early, self.period_early_s)
        if r.extra_time_s_per_min > 0:
            events |= np.where(neutral & (early < lt - _EPS), RuleEvent.EXTRA_TIME_CUTOFF, 0)
        events |= self.length.add_laps(self, neutral)
        events |= self.length.check_flag(self, lap, active)
        ded, ev = self._period_end(neutral & (~np.asarray(neutral_next, bool) | self.done))
        return ded, events | ev

    def _period_end(self, ending) -> tuple[np.ndarray, np.ndarray]:
        """Deduction and Extra Time for the periods whose last lap this was."""
        r = self.regs
        events = np.zeros(self.b, dtype=np.int64)
        ded, ev = self.energy.at_restart(self.rate, self.period_s, self.clock_s,
                                         r.deduction_cutoff_s, ending, self.done)
        events |= ev
        if r.extra_time_s_per_min > 0:
            earned = r.extra_time_s_per_min * np.floor(self.period_early_s / 60.0 + _EPS)
            self.added_s = np.where(ending, self.added_s + earned, self.added_s)
            events |= np.where(ending & (earned > 0), RuleEvent.EXTRA_TIME, 0)
        self.deducted_kwh = self.deducted_kwh + ded
        self.period_s = np.where(ending, 0.0, self.period_s)
        self.period_early_s = np.where(ending, 0.0, self.period_early_s)
        return ded, events
