"""One race driven lap by lap under its regulations: what the live plant needs.

:func:`~fe_strategy_ros.core.race.simulate` runs a whole batch at once; the ROS plant gets one
command at a time, so it keeps a :class:`RaceSession`: a batch-of-one
:class:`~fe_strategy_ros.core.lap.RaceRun`, stepped by the same lap function as offline (the
rules' deductions, Extra Time and added laps, and the real car, exactly as offline).
"""

from __future__ import annotations

import numpy as np

from fe_strategy_ros.core import plant, record
from fe_strategy_ros.core.car import CarRealisation
from fe_strategy_ros.core.lap import RaceRun
from fe_strategy_ros.core.scenarios import Scenario
from fe_strategy_ros.core.track import Track


class RaceSession:
    """The SC/FCY laps, the rules' bookkeeping and the deductions so far of one race."""

    def __init__(self, track: Track, scenario: Scenario, car: CarRealisation | None = None):
        self.track, self.regs = track, track.regulations
        from fe_strategy_ros.core import race_rules

        n = race_rules.horizon_laps(track, self.regs)
        fcy = scenario.fcy_mask(n)[None, :] if scenario.fcy_periods else None
        self.run = RaceRun(track, self.regs, scenario.sc_mask(n)[None, :], fcy,
                           [scenario.t0_c], car)
        self.neutral = self.run.neutral[0]
        self.deducted_kwh = 0.0
        self.events: list[int] = []
        self.last_lap: dict | None = None  # the record's lap series of the last lap driven

    def neutral_lap(self, lap: int) -> bool:
        """Is lap ``lap`` (1-based) run behind the SC or under FCY?"""
        return bool(self.neutral[lap - 1]) if lap <= self.neutral.size else False

    def finished(self, laps_done: int) -> bool:
        return bool(self.run.done()[0]) if laps_done else False

    def total_laps(self, laps_done: int) -> int:
        """The race distance as known after ``laps_done`` laps."""
        if self.finished(laps_done):
            return laps_done
        return int(np.asarray(self.run.total_laps(laps_done)).reshape(-1)[0])

    def reported(self, state: plant.PlantState) -> plant.PlantState:
        """What the car reports of ``state`` (its sensors' view)."""
        return self.run.reported(state)

    def step(self, state: plant.PlantState, cmd: plant.Command) -> plant.LapResult:
        """Drive lap ``state.lap + 1``; the result's state carries any restart deduction, and
        :attr:`last_lap` the lap's values of the record's lap series (what CarState sends)."""
        lap = self.run.step(state, cmd, state.lap)
        ded = float(lap.deduction_kwh[0] - self.run.paper_ded[0, state.lap])
        self.deducted_kwh += ded
        self.events.append(int(lap.events[0]))
        self.last_lap = record.lap_row(lap, self.run, state.lap)
        return lap.result
