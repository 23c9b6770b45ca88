"""One race driven lap by lap under its regulations: what the live plant needs (issue 12).

:func:`~fe_strategy_ros.core.race.simulate_regulated` runs a whole batch at once; the ROS plant
gets one command at a time, so it keeps a :class:`RaceSession`. Under the ``paper`` preset the
session is exactly the fixed-laps plant of eq. 1-3 (mu_SC weights, SC energy per lap); under the
other presets the race ends where the rules say and the restart deductions, Extra Time and added
laps of :class:`~.race_rules.RuleState` are applied after each lap, as offline.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from fe_strategy_ros.core import plant, race_rules
from fe_strategy_ros.core.scenarios import Scenario, sc_weights
from fe_strategy_ros.core.track import Track


class RaceSession:
    """The SC/FCY laps, the rules' bookkeeping and the deductions so far of one race."""

    def __init__(self, track: Track, scenario: Scenario):
        self.track, self.regs = track, track.regulations
        self.paper = self.regs.is_paper
        n = track.laps if self.paper else race_rules.horizon_laps(track, self.regs)
        self.sc = scenario.sc_mask(n)
        self.fcy = scenario.fcy_mask(n)
        self.neutral = self.sc | self.fcy
        self.weights = (sc_weights(self.sc, track.safety_car.weight_before)[0] if self.paper
                        else np.ones(n))
        self.rules = None if self.paper else race_rules.RuleState(track, self.regs, 1)
        self.deducted_kwh = 0.0
        self.events: list[int] = []

    def neutral_lap(self, lap: int) -> bool:
        """Is lap ``lap`` (1-based) run behind the SC or under FCY?"""
        return bool(self.neutral[lap - 1]) if lap <= self.neutral.size else False

    def finished(self, laps_done: int) -> bool:
        return laps_done >= self.track.laps if self.paper else bool(self.rules.done[0])

    def total_laps(self, laps_done: int) -> int:
        """The race distance as known after ``laps_done`` laps."""
        if self.paper:
            return self.track.laps
        if self.finished(laps_done):
            return laps_done
        return laps_done + int(self.rules.laps_left_estimate()[0])

    def step(self, state: plant.PlantState, cmd: plant.Command) -> plant.LapResult:
        """Drive lap ``state.lap + 1``; the result's state carries any restart deduction."""
        k = state.lap + 1
        if self.paper:
            return plant.lap_step(self.track, state, cmd, self.sc[k - 1:k], self.weights[k - 1])
        fcy = self.fcy[k - 1:k]
        neutral = self.neutral[k - 1:k]
        lap_model = (race_rules.neutral_lap_energy_kwh(self.track, self.regs, fcy),
                     race_rules.neutral_lap_time_s(self.track, self.regs, fcy))
        res = plant.lap_step(self.track, state, cmd, neutral, 1.0, lap_model)
        nxt = self.neutral[k:k + 1] if k < self.neutral.size else np.zeros(1, bool)
        ded, ev = self.rules.after_lap(k, res.lap_time_s, neutral, fcy, nxt)
        self.deducted_kwh += float(ded[0])
        self.events.append(int(ev[0]))
        new = replace(res.state, soc=res.state.soc - ded / self.track.battery_kwh,
                      energy_used_kwh=res.state.energy_used_kwh + ded)
        return replace(res, state=new)
