"""DP value tables used live: the DP-policy and stochastic-DP strategists (issue 6).

The paper rules DP out at run time (21 min, and it must know the SC laps). Ours solves in well
under a second, and its value tables cover the whole state box, so a one-lap lookahead on them is
a closed-loop policy: after an SC the car is simply in another state.
- ``dp_policy``: tables of the deterministic DP for a no-SC future.
- ``sdp``: tables of the stochastic DP with the SC as a Markov event (:mod:`.stochastic`).
"""

from __future__ import annotations

import numpy as np

from fe_strategy_ros.core.plant import Command, sc_reserve_kwh
from fe_strategy_ros.core.race import Observation
from fe_strategy_ros.core.scenarios import Scenario, ScenarioDistribution
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.solvers.dp.grid import DPGrid
from fe_strategy_ros.solvers.dp.lookahead import best_command_fast
from fe_strategy_ros.solvers.dp.solver import ValueTables, backward
from fe_strategy_ros.solvers.dp.stochastic import SCHazard, backward_stochastic
from fe_strategy_ros.strategies.registry import register

#: Default policy grid: the paper grid with twice the T resolution (closed-loop states wander).
POLICY_GRID = DPGrid(21, 210, 61, 7)


class TablePolicyStrategy:
    """One-lap lookahead on precomputed value tables (lookup speed, batched)."""

    name = "table_policy"

    def __init__(self, tables: ValueTables, refine: int = 4, name: str | None = None):
        self.tables, self.refine = tables, refine
        if name:
            self.name = name

    def decide(self, track: Track, obs: Observation) -> Command:
        return best_command_fast(self.tables, obs.lap - 1, obs.state, obs.sc_now, self.refine)


def sc_reserve(track: Track, reserve_sc_laps: float) -> np.ndarray:
    """SOC to hold back after k laps (k = 0..N) for ``reserve_sc_laps`` SC laps; it shrinks to
    zero as the laps that could still run under SC run out."""
    laps_left = np.arange(track.laps, -1, -1)  # after k laps: N - k
    return sc_reserve_kwh(track, laps_left, reserve_sc_laps) / track.battery_kwh


def dp_policy(track: Track, grid: str | DPGrid = POLICY_GRID, t_ref_c: float = 26.0,
              temp_floor_c: float | None = 5.0, refine: int = 4, reserve_sc_laps: float = 0.0,
              **_) -> TablePolicyStrategy:
    """Deterministic DP for a no-SC future as a closed-loop policy.

    ``reserve_sc_laps`` keeps enough energy for that many SC laps above the no-SC floor.
    """
    tables = backward(track, Scenario(t_ref_c), DPGrid.parse(grid), temp_floor_c)
    tables.soc_reserve = sc_reserve(track, reserve_sc_laps)
    return TablePolicyStrategy(tables, refine, "dp_policy")


#: SDP default chance constraint: hold back the extra energy of this many SC laps (fewer as
#: the laps run out). 6 = the longest SC of the Monte Carlo statistics (issue 13 frontier:
#: docs/results/sdp_frontier.csv).
SDP_RESERVE_SC_LAPS = 6.0


def sdp_policy(track: Track, grid: str | DPGrid = POLICY_GRID, t_ref_c: float = 26.0,
               temp_floor_c: float | None = 5.0, refine: int = 4, penalty_s: float = 100.0,
               hazard: SCHazard | None = None, reserve_sc_laps: float = SDP_RESERVE_SC_LAPS,
               **_) -> TablePolicyStrategy:
    """Stochastic-DP policy; hazard defaults to the generator's SC statistics.

    ``reserve_sc_laps``: a chance constraint on finishing. Every command keeps enough energy
    for an SC of min(laps left, ``reserve_sc_laps``) laps starting on the next lap (the
    worst plausible SC from here), on top of the no-SC floor; 0 = expected cost only.
    """
    hazard = hazard or SCHazard.from_distribution(ScenarioDistribution(), track.laps)
    tables = backward_stochastic(track, hazard, DPGrid.parse(grid), t_ref_c, temp_floor_c,
                                 penalty_s)
    tables.soc_reserve = sc_reserve(track, reserve_sc_laps)
    return TablePolicyStrategy(tables, refine, "sdp")


register("dp_policy", dp_policy)
register("sdp", sdp_policy)
