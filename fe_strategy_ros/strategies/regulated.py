"""Strategists under any regulations: plan on a fixed-lap track, aligned on the laps
still to run.

Every strategist of the registry is built for a fixed number of laps (its value or equivalence
tables are indexed by lap). Under a timed or extended race the distance is only known so far
(:meth:`~fe_strategy_ros.core.race_rules.RuleState.laps_left_estimate`); the adapter hands the
strategist the lap of its planning track that leaves as many laps to go
(:func:`~fe_strategy_ros.core.race_rules.planning_track`: the nominal distance, and the SC lap
energy the rules cost on average). Races of a batch on different planning laps are decided in
groups; a strategist whose decisions depend on which race of the batch it is (A-ECMS with one
table pair per PSO particle) gives the group's view through ``for_races(idx, batch)``.
Attack-mode rules are still checked by the plant on the real lap.
"""

from __future__ import annotations

import numpy as np

from fe_strategy_ros.core.lap import take_state
from fe_strategy_ros.core.plant import Command
from fe_strategy_ros.core.race import Observation
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.strategies.interface import Strategist


class PlanningFrameStrategy(Strategist):
    """Wraps ``inner`` (built for ``plan_track``) for races whose distance is not fixed."""

    def __init__(self, inner: Strategist, plan_track: Track):
        self.inner, self.plan_track = inner, plan_track
        self.name = inner.name
        self.warnings = list(inner.warnings)

    def planning_lap(self, obs: Observation) -> np.ndarray:
        """Lap of the planning track with the same laps to go (1..its laps), per race."""
        n = self.plan_track.laps
        left = np.broadcast_to(np.asarray(obs.total_laps) - obs.lap + 1, (obs.state.batch,))
        return np.clip(n - left + 1, 1, n).astype(np.int64)

    def _groups(self, obs: Observation):
        """Per planning lap: the races on it, the strategist for them and their observation."""
        b = obs.state.batch
        mapped = self.planning_lap(obs)
        sc_now = np.broadcast_to(np.asarray(obs.sc_now, dtype=bool), (b,))
        for m in np.unique(mapped):
            idx = np.flatnonzero(mapped == m)
            sub = Observation(int(m), self.plan_track.laps, take_state(obs.state, idx, int(m) - 1),
                              sc_now[idx])
            yield idx, self.inner.for_races(idx, b), sub

    def decide(self, track: Track, obs: Observation) -> Command:
        b = obs.state.batch
        be, tm, am = np.zeros(b), np.zeros(b), np.zeros(b, dtype=np.int64)
        for idx, inner, sub in self._groups(obs):
            cmd = inner.decide(self.plan_track, sub)
            be[idx] = np.broadcast_to(np.asarray(cmd.be_lap_kwh, float), idx.shape)
            tm[idx] = np.broadcast_to(np.asarray(cmd.thermal_mode, float), idx.shape)
            am[idx] = np.broadcast_to(np.asarray(cmd.attack_mode), idx.shape)
        return Command(be, tm, am)

    def explain(self, track: Track, obs: Observation, cmd: Command | None = None) -> dict | None:
        """The inner strategist's reasons, given in its planning frame (its lap is the
        planning lap); races on one planning lap only, e.g. the one race of a strategist node."""
        groups = list(self._groups(obs))
        if len(groups) != 1:
            raise ValueError("explain: the races are on different planning laps; explain them "
                             "one planning lap at a time")
        _idx, inner, sub = groups[0]
        return inner.explain(self.plan_track, sub, cmd)
