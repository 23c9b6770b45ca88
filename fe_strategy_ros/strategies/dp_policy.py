"""DP value tables used live: the DP-policy and stochastic-DP strategists.

The paper rules DP out at run time (21 min, and it must know the SC laps). Ours solves in well
under a second, and its value tables cover the whole state box, so a one-lap lookahead on them is
a closed-loop policy: after an SC the car is simply in another state.
- ``dp_policy``: tables of the deterministic DP for a no-SC future.
- ``sdp``: tables of the stochastic DP with the SC as a Markov event (:mod:`.stochastic`).
"""

from __future__ import annotations

import numpy as np

from fe_strategy_ros.core.plant import Command, lap_step, sc_reserve_kwh
from fe_strategy_ros.core.race import Observation, simulate
from fe_strategy_ros.core.scenarios import (
    T0_RANGE_C,
    Scenario,
    ScenarioBatch,
    ScenarioDistribution,
)
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.solvers.dp.forward import rank_commands
from fe_strategy_ros.solvers.dp.grid import DPGrid
from fe_strategy_ros.solvers.dp.lookahead import best_command_fast
from fe_strategy_ros.solvers.dp.solver import ValueTables, backward
from fe_strategy_ros.solvers.dp.stochastic import SCHazard, backward_stochastic
from fe_strategy_ros.strategies import reasons
from fe_strategy_ros.strategies.interface import Strategist
from fe_strategy_ros.strategies.options import Builder, Option

#: Default policy grid: the paper grid with twice the T resolution (closed-loop states wander).
POLICY_GRID = DPGrid(21, 210, 61, 7)


class TablePolicyStrategy(Strategist):
    """One-lap lookahead on precomputed value tables (lookup speed, batched)."""

    name = "table_policy"

    def __init__(self, tables: ValueTables, refine: int = 4, name: str | None = None):
        self.tables, self.refine = tables, refine
        if name:
            self.name = name

    def decide(self, track: Track, obs: Observation) -> Command:
        return best_command_fast(self.tables, obs.lap - 1, obs.state, obs.sc_now, self.refine)

    def explain(self, track: Track, obs: Observation, cmd: Command | None = None) -> dict:
        """Reasons (``strategies.reasons``): the (expected) weighted race time to the flag of
        the chosen command and of the runner-up, the margins and the SC reserve kept."""
        rank = rank_commands(self.tables, obs.lap - 1, obs.state, obs.sc_now, self.refine)
        cmd = rank.command if cmd is None else cmd
        b = obs.state.batch
        out = reasons.with_margins(track, obs, cmd, reasons.empty(b, "s"))
        out["sc_reserve_kwh"] = np.full(b, float(self.tables.soc_reserve[obs.lap])
                                        * track.battery_kwh)
        cost = self._sc_lap_value(track, obs, cmd, rank.value_s)
        out["cost_to_go_s"] = out["cost"] = cost
        ok = rank.runner_up_ok
        out["runner_up_be_lap_kwh"] = np.where(ok, rank.runner_up.be_lap_kwh, np.nan)
        out["runner_up_thermal_mode"] = np.where(ok, rank.runner_up.thermal_mode, np.nan)
        out["runner_up_attack_mode"] = np.where(ok, rank.runner_up.attack_mode,
                                                reasons.NO_RUNNER_UP)
        out["runner_up_cost"] = np.where(ok, rank.runner_up_value_s, np.nan)
        head = [f"{self.name}: {c:.2f} weighted s to the flag" for c in cost]
        return reasons.finish(out, obs, cmd, head)

    def _sc_lap_value(self, track: Track, obs: Observation, cmd: Command, value_s) -> np.ndarray:
        """Cost to the flag; on an SC lap the SC lap's own (weighted) time plus the tables'
        value of the state it leaves (the lookahead scores racing laps only). NaN if unsafe."""
        sc = np.broadcast_to(np.asarray(obs.sc_now, dtype=bool), value_s.shape)
        if sc.any():
            k, t = obs.lap - 1, self.tables
            nxt = lap_step(track, obs.state, cmd, sc).state
            v = t.lookup(k + 1, t.d_index(nxt.am_phase, nxt.am_used), nxt.soc,
                         nxt.battery_temp_c)
            value_s = np.where(sc, t.weights[k] * track.safety_car.lap_time_s + v, value_s)
        return np.where(np.isfinite(value_s), value_s, np.nan)


def sc_reserve(track: Track, reserve_sc_laps: float) -> np.ndarray:
    """SOC to hold back after k laps (k = 0..N) for ``reserve_sc_laps`` SC laps; it shrinks to
    zero as the laps that could still run under SC run out."""
    laps_left = np.arange(track.laps, -1, -1)  # after k laps: N - k
    return sc_reserve_kwh(track, laps_left, reserve_sc_laps) / track.battery_kwh


#: Under a race that can shorten the policy is looked up at the laps still to run,
#: where the car can hold the energy of this many more laps than the plan's reachable band.
HEADROOM_LAPS = 8


def soc_headroom_nodes(track: Track, grid: DPGrid, regulations=None) -> int:
    """SOC nodes above the reachable band: none under the paper's fixed distance."""
    if regulations is None or regulations.is_paper:
        return 0
    return int(np.ceil(HEADROOM_LAPS * track.be_lap_min_kwh / track.battery_kwh
                       * (grid.n_soc - 1)))


def dp_policy(track: Track, grid: str | DPGrid = POLICY_GRID, t_ref_c: float = 26.0,
              temp_floor_c: float | None = 5.0, refine: int = 4, reserve_sc_laps: float = 0.0,
              regulations=None) -> TablePolicyStrategy:
    """Deterministic DP for a no-SC future as a closed-loop policy.

    ``reserve_sc_laps`` keeps enough energy for that many SC laps above the no-SC floor.
    ``regulations``: the race format the policy will run under (:func:`soc_headroom_nodes`).
    """
    grid = DPGrid.parse(grid)
    tables = backward(track, Scenario(t_ref_c), grid, temp_floor_c,
                      soc_above_nodes=soc_headroom_nodes(track, grid, regulations))
    tables.soc_reserve = sc_reserve(track, reserve_sc_laps)
    return TablePolicyStrategy(tables, refine, "dp_policy")


#: the SC reserve the car learner keeps for the DP policy under the paper rules
#: (:mod:`.sc_reserve`; what it costs and saves: docs/robustness.md)
DP_POLICY_SC_RESERVE_QUANTILE = 0.99


#: SDP defaults (docs/beyond_paper.md, docs/results/sdp_frontier/): the SC
#: statistics the Monte Carlo generator draws from (F1 2014-2019, periods of at most 6 laps),
#: as a hazard conditional on a green lap; a DNF priced at 3000 s. On N = 1,000 (seed 2026)
#: this left 1 of 985 finishable races unfinished at a 0.355 % mean gap; the former default
#: (unconditional hazard of the untruncated statistics, 100 s) left 12 at 0.191 %.
SDP_SC_DISTRIBUTION = ScenarioDistribution(max_duration_laps=6)
SDP_PENALTY_S = 3000.0
HAZARD_MODELS = ("conditional", "expected_starts")


def sdp_hazard(track: Track, model: str = "conditional",
               dist: ScenarioDistribution | None = None) -> SCHazard:
    """The SDP's SC model: ``conditional`` (P(start | green lap), :meth:`SCHazard.conditional`)
    or ``expected_starts`` (expected starts per lap, the former default)."""
    dist = dist or SDP_SC_DISTRIBUTION
    if model == "conditional":
        return SCHazard.conditional(dist, track.laps)
    if model == "expected_starts":
        return SCHazard.from_distribution(dist, track.laps)
    raise ConfigError(f"hazard_model = {model!r}: expected one of {', '.join(HAZARD_MODELS)}")


def sdp_policy(track: Track, grid: str | DPGrid = POLICY_GRID, t_ref_c: float = 26.0,
               temp_floor_c: float | None = 5.0, refine: int = 4,
               penalty_s: float = SDP_PENALTY_S, hazard: SCHazard | None = None,
               hazard_model: str = "conditional", max_sc_laps: int = 6,
               reserve_sc_laps: float = 0.0, regulations=None, sc_energy_kwh=None
               ) -> TablePolicyStrategy:
    """Stochastic-DP policy (expected race time, a DNF costing ``penalty_s``).

    SC model: ``hazard``, else ``hazard_model`` on the generator's statistics with periods of
    at most ``max_sc_laps`` laps (10: the untruncated F1 statistics, up to 8 laps).
    ``reserve_sc_laps``: a chance constraint on finishing: every command also keeps the extra
    energy of an SC of min(laps left, ``reserve_sc_laps``) laps starting on the next lap (the
    worst plausible single SC from here) above the no-SC floor; 0 = off.
    Under other regulations than the paper's ``track`` is the planning track (its SC lap costs
    what a neutralised lap costs under the rules,
    :func:`~fe_strategy_ros.core.race_rules.planning_track`; ``sc_energy_kwh`` per lap, s7's
    cut-off included).
    """
    if hazard is None:
        dist = ScenarioDistribution(max_duration_laps=max_sc_laps)
        hazard = sdp_hazard(track, hazard_model, dist)
    grid = DPGrid.parse(grid)
    tables = backward_stochastic(track, hazard, grid, t_ref_c, temp_floor_c, penalty_s,
                                 soc_above_nodes=soc_headroom_nodes(track, grid, regulations),
                                 sc_energy_kwh=sc_energy_kwh)
    tables.soc_reserve = sc_reserve(track, reserve_sc_laps)
    return TablePolicyStrategy(tables, refine, "sdp")


def clairvoyant_race(track: Track, scenario: Scenario, tables: ValueTables, refine: int = 4):
    """The clairvoyant DP's race (``solvers.dp.solve`` with ``keep_tables``) re-run as the
    one-lap lookahead on its own tables, with its reasons per lap: the same controls as the
    DP's forward pass (``best_command_fast`` picks the same commands as its ``best_command``)."""
    batch = ScenarioBatch.from_scenarios([scenario], track.laps)
    return simulate(track, batch, TablePolicyStrategy(tables, refine, "dp"), explain=True)


_COMMON = (
    Option("grid", "str", "21,210,61,7", "DP grid of the value tables: a preset (paper, fine, "
           "coarse) or BE,SOC,T,TM point counts"),
    Option("t_ref_c", "float", 26.0, "T0 the value tables are solved for [C]", *T0_RANGE_C),
    Option("temp_floor_c", "float", 5.0, "coldest battery temperature the tables cover [C]",
           *T0_RANGE_C),
    Option("refine", "int", 4, "the lookahead searches a control set this many times finer",
           1, 16),
)
def table_cost(track: Track, values: dict):
    """The value tables a DP policy builds at start-up, estimated before building:
    ``(Cost, option)`` for the cost guard (``--set dp_policy.grid=...``)."""
    from fe_strategy_ros.solvers.dp import cost

    est = cost.estimate(track, Scenario(values["t_ref_c"]), DPGrid.parse(values["grid"]),
                        values["temp_floor_c"])
    return est, "grid"


DP_POLICY = Builder("dp_policy", _COMMON + (
    Option("reserve_sc_laps", "float", 0.0, "energy held back for this many SC laps", 0.0,
           100.0),
), dp_policy, "one-lap lookahead on the deterministic DP's value tables for a no-SC future",
    context=("regulations",), build_cost=table_cost, node="dp_policy_strategist",
    sc_reserve_quantile=DP_POLICY_SC_RESERVE_QUANTILE)
SDP = Builder("sdp", _COMMON + (
    Option("penalty_s", "float", SDP_PENALTY_S, "price of not finishing [s] (plus 50 s per "
           "kWh or C of violation)", 0.0, 1e6),
    Option("hazard_model", "str", "conditional", "SC model: P(SC start | green lap) "
           "(conditional) or expected SC starts per lap (expected_starts, the former default)",
           choices=HAZARD_MODELS),
    Option("max_sc_laps", "int", 6, "longest SC period of the statistics the SDP plans for "
           "(the Monte Carlo draws at most 6; 10 = untruncated F1 statistics)", 1, 10),
    Option("reserve_sc_laps", "float", 0.0, "chance constraint: energy held back for an SC "
           "of this many laps from the next lap on (fewer as laps run out)", 0.0, 100.0),
), sdp_policy, "one-lap lookahead on the stochastic DP's tables (SC as a Markov event)",
    context=("regulations", "sc_energy_kwh"), build_cost=table_cost, node="dp_policy_strategist")
