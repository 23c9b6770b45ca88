"""J_PSO of the paper (section 4.2): the A-ECMS race cost of a swarm, and its search bounds.

Cost: the mean over the 12 paper scenarios of the race time (``weighted``: the mu_SC-weighted cost
of eq. 3), a scenario ending with SOC <= 0 or T > T_max counting ``INFEASIBLE_COST_S`` = 1e5 s.
Our addition (``graded``, default on): an infeasible race costs 1e5 s x (1 + violation),
violation = max(0, -SOC(N)) + max(0, T(N) - T_max) / (T_max - T(0)), so every infeasible race
still costs more than any feasible one, but a swarm that starts entirely infeasible (the
paper-faithful run without the safety layer) gets a direction instead of a flat 1e5 everywhere;
``graded=False`` is the paper's flat value. Particles are evaluated in chunks to bound memory.

Under other regulations than the paper's (docs/regulations.md) the races run under
those rules, with the strategist in its planning frame (:class:`~..strategies.regulated.
PlanningFrameStrategy`, the tables indexed by the planning track's laps). A timed race is won
on distance, so a race run with fewer laps than the clairvoyant DP's (its lexicographic optimum:
most laps, then least time) costs ``LAP_DOWN_S`` = 1000 s per lap down on top of its race time:
more than any time difference between two races of the same laps, less than an infeasible race.
"""

from __future__ import annotations

import numpy as np

from fe_strategy_ros.core import race_rules
from fe_strategy_ros.core.race import simulate
from fe_strategy_ros.core.regulations import Regulations
from fe_strategy_ros.core.scenarios import ScenarioBatch, paper_scenarios
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.strategies.aecms.controller import (
    N_BE_DEFAULT,
    N_TM_DEFAULT,
    CandidateGrid,
)
from fe_strategy_ros.strategies.aecms.strategy import AecmsStrategy, candidate_grid
from fe_strategy_ros.strategies.aecms.tables import LAP_BREAKPOINTS, EquivalenceTables
from fe_strategy_ros.strategies.regulated import PlanningFrameStrategy

INFEASIBLE_COST_S = 1e5
LAP_DOWN_S = 1000.0


def lap_breakpoints(laps: int) -> np.ndarray:
    """The tables' lap breakpoints for a race of ``laps`` laps: the paper's for 35 laps, else
    five spread evenly from lap 1 to the last."""
    if laps == int(LAP_BREAKPOINTS[-1]):
        return np.asarray(LAP_BREAKPOINTS, dtype=float)
    return np.linspace(1.0, float(laps), len(LAP_BREAKPOINTS))


def reference_laps(track: Track, scenarios, regs: Regulations) -> np.ndarray:
    """Laps of each scenario's clairvoyant DP race under ``regs`` (paper grid)."""
    from fe_strategy_ros.solvers.dp import solve

    return np.array([int(solve(track, s, "paper", regulations=regs).log.laps_run[0])
                     for s in scenarios], dtype=np.int64)


def default_bounds(track: Track, grid: CandidateGrid | None = None, n_per_table: int = 125,
                   s_t_max: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Position bounds that keep the equivalence factors meaningful for this track.

    With A = (1 - s_SOC)(1 - s_T), eq. 6 trades lap time against depletion at the price
    lam = s_SOC / A. The normal-mode BE choice moves across the whole BE range while lam goes from
    Lam_lo (BE_max optimal) to Lam_hi (BE_min optimal), the slopes of the lap-time table along
    BE. Bounds: s_SOC / (1 - s_SOC) in [Lam_lo (1 - s_T,max) / 2, 2 Lam_hi], s_T in [0, s_T,max]
    (s_T,max = 0.5 covers the whole TM range for every T0 of Table 2).
    """
    grid = grid or candidate_grid(track)
    g = grid.f_s[0].reshape(grid.n_be, grid.n_tm).mean(axis=1)
    slope = -np.diff(g) / np.diff(grid.be_axis_dsoc[0])
    lam_lo, lam_hi = float(max(slope.min(), 1e-6)), float(max(slope.max(), 1e-6))
    rho_lo = 0.5 * lam_lo * (1.0 - s_t_max)
    rho_hi = 2.0 * lam_hi
    lo = np.concatenate([np.full(n_per_table, rho_lo / (1 + rho_lo)), np.zeros(n_per_table)])
    hi = np.concatenate([np.full(n_per_table, rho_hi / (1 + rho_hi)),
                         np.full(n_per_table, s_t_max)])
    return lo, hi


class SwarmCost:
    """J_PSO for a swarm ``[P, 250]`` -> ``[P]`` seconds (12 paper races per particle), under
    ``regulations`` (default: the track's)."""

    def __init__(self, track: Track, scenarios=None, safety_layer: bool = True,
                 weighted: bool = False, chunk: int = 250, n_be: int = N_BE_DEFAULT,
                 n_tm: int = N_TM_DEFAULT, breakpoints: dict | None = None, graded: bool = True,
                 regulations: Regulations | None = None):
        self.track = track
        self.regs = regulations or track.regulations
        self.plan = race_rules.planning_track(track, self.regs)
        scen = list(scenarios or paper_scenarios())
        self.scen = ScenarioBatch.from_scenarios(scen, race_rules.horizon_laps(track, self.regs))
        if weighted and not self.regs.is_paper:
            raise ValueError("the mu_SC-weighted cost is the paper's rules' only")
        self.ref_laps = None if self.regs.is_paper else reference_laps(track, scen, self.regs)
        self.safety_layer = safety_layer
        self.weighted = weighted
        self.chunk = max(1, int(chunk))
        self.n_be, self.n_tm = n_be, n_tm
        self.breakpoints = breakpoints or {"lap_bp": lap_breakpoints(self.plan.laps)}
        self.graded = graded

    def strategy(self, tables: EquivalenceTables):
        """The A-ECMS strategist of these tables, in the planning frame under the rules."""
        inner = AecmsStrategy(self.plan, tables, self.safety_layer, self.n_be, self.n_tm)
        return inner if self.regs.is_paper else PlanningFrameStrategy(inner, self.plan)

    @property
    def n_scenarios(self) -> int:
        return self.scen.batch

    def race_costs(self, x: np.ndarray) -> np.ndarray:
        """Per-race J_race ``[P, n_scenarios]`` (infeasible -> INFEASIBLE_COST_S)."""
        x = np.atleast_2d(x)
        out = np.empty((x.shape[0], self.scen.batch))
        for lo in range(0, x.shape[0], self.chunk):
            hi = min(x.shape[0], lo + self.chunk)
            tabs = EquivalenceTables.from_vectors(x[lo:hi], **self.breakpoints)
            log = simulate(self.track, self.scen.repeat(hi - lo), self.strategy(tabs),
                           regulations=self.regs)
            cost = log.weighted_cost_s if self.weighted else log.race_time_s
            if self.ref_laps is not None:
                cost = cost + LAP_DOWN_S * (np.tile(self.ref_laps, hi - lo) - log.laps_run)
            penalty = np.full(cost.shape, INFEASIBLE_COST_S)
            if self.graded:
                t0 = np.tile(self.scen.t0_c, hi - lo)
                span = np.maximum(self.track.battery_temp_max_c - t0, 1e-6)
                viol = (np.maximum(-log.soc[:, -1], 0.0)
                        + np.maximum(log.battery_temp_c[:, -1] - self.track.battery_temp_max_c,
                                     0.0) / span)
                penalty *= 1.0 + viol
            cost = np.where(log.feasible, cost, penalty)
            out[lo:hi] = cost.reshape(hi - lo, self.scen.batch)
        return out

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.race_costs(x).mean(axis=1)

    def feasible_fraction(self, cost: np.ndarray) -> float:
        """Fraction of particles feasible in every scenario (one infeasible race adds 1e5 / n)."""
        return float(np.mean(np.asarray(cost) < INFEASIBLE_COST_S / self.n_scenarios))


def _chunk_costs(args) -> np.ndarray:
    cost_fn, x = args
    return cost_fn.race_costs(x)


def swarm_evaluator(cost_fn: SwarmCost, chunk: int, backend=None, on_particles=None):
    """J_PSO of a swarm, its chunks of ``chunk`` particles spread over ``backend`` (see
    :mod:`fe_strategy_ros.studies.backend`; None = this process). The chunks are the same
    whatever the backend, so the costs are bit-identical. ``on_particles(n)`` is called as
    chunks of n particles finish."""
    class _Bar:  # the backends' progress interface, forwarding to on_particles
        def __init__(self, total=0, desc=""):
            pass

        def update(self, n=1):
            on_particles(n)

        def close(self):
            pass

    def evaluate(x: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(x)
        parts = [x[i:i + chunk] for i in range(0, x.shape[0], chunk)]
        if backend is None:
            res = []
            for p in parts:
                res.append(cost_fn.race_costs(p))
                if on_particles is not None:
                    on_particles(p.shape[0])
        else:
            res = backend.map(_chunk_costs, [(cost_fn, p) for p in parts],
                              [p.shape[0] for p in parts], _Bar if on_particles else None,
                              "PSO")
        return np.concatenate(res).mean(axis=1)

    evaluate.n_scenarios = cost_fn.n_scenarios
    return evaluate
