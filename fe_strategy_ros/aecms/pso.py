"""Particle swarm optimisation of the 250 equivalence-factor values (paper section 4.2, Table 2).

Global-best PSO as in the Yarpiz toolbox the paper used, vectorised over the swarm:

    v <- w v + c1 r1 (p_best - x) + c2 r2 (g_best - x),   x <- x + v

with r1, r2 ~ U(0, 1) per particle and dimension, drawn from the ``numpy.random.Generator`` passed
in. Paper defaults: swarm 5000, 25 iterations, w = 1, c1 = 5, c2 = 2. With w = 1 and c1 + c2 = 7
the plain update diverges, so (our choice, as in Yarpiz): every coordinate has position bounds
[lo, hi]; the velocity is clamped to +-``vmax_frac * (hi - lo)``; a particle leaving the box is
put back on the bound and that velocity component is mirrored. Iteration 1 evaluates the
uniform random initial swarm (zero velocity), each further iteration one update: 25 iterations
= 25 x 5000 = 125 000 particle evaluations.

Cost J_PSO (section 4.2): the mean over the 12 paper scenarios of the race time (``weighted``:
the mu_SC-weighted cost of eq. 3), a scenario ending with SOC <= 0 or T > T_max counting
``INFEASIBLE_COST_S`` = 1e5 s. Our addition (``graded``, default on): an infeasible race costs
1e5 s x (1 + violation), violation = max(0, -SOC(N)) + max(0, T(N) - T_max) / (T_max - T(0)),
so every infeasible race still costs more than any feasible one, but a swarm that starts
entirely infeasible (the paper-faithful run without the safety layer) gets a direction instead
of a flat 1e5 everywhere; ``graded=False`` is the paper's flat value. Particles are evaluated in
chunks to bound memory.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from ..scenarios import ScenarioBatch, paper_scenarios
from ..simulator import simulate
from ..track import Track
from .controller import CandidateGrid
from .strategy import AecmsStrategy, candidate_grid
from .tables import EquivalenceTables

INFEASIBLE_COST_S = 1e5


@dataclass
class PsoConfig:
    swarm: int = 5000
    iters: int = 25
    inertia: float = 1.0
    inertia_damp: float = 1.0
    cognitive: float = 5.0
    social: float = 2.0
    vmax_frac: float = 0.2
    chunk: int = 250  # particles per simulation batch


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
    """J_PSO for a swarm ``[P, 250]`` -> ``[P]`` seconds (12 paper races per particle)."""

    def __init__(self, track: Track, scenarios=None, safety_layer: bool = True,
                 weighted: bool = False, chunk: int = 250, n_be: int = 33, n_tm: int = 31,
                 breakpoints: dict | None = None, graded: bool = True):
        self.track = track
        self.scen = ScenarioBatch.from_scenarios(list(scenarios or paper_scenarios()),
                                                 track.laps)
        self.safety_layer = safety_layer
        self.weighted = weighted
        self.chunk = max(1, int(chunk))
        self.n_be, self.n_tm = n_be, n_tm
        self.breakpoints = breakpoints or {}
        self.graded = graded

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
            strat = AecmsStrategy(self.track, tabs, self.safety_layer, self.n_be, self.n_tm)
            log = simulate(self.track, self.scen.repeat(hi - lo), strat)
            cost = log.weighted_cost_s if self.weighted else log.race_time_s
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


@dataclass
class PsoState:
    """Everything needed to resume: swarm, velocities, bests, iteration, RNG state."""

    x: np.ndarray
    v: np.ndarray
    pbest_x: np.ndarray
    pbest_cost: np.ndarray
    gbest_x: np.ndarray
    gbest_cost: float
    iteration: int  # completed iterations
    history: list = field(default_factory=list)  # dicts: iteration, best_cost_s, elapsed_s
    rng_state: dict = field(default_factory=dict)
    w: float = 1.0

    def save(self, path, config: PsoConfig, lo, hi, meta: dict | None = None) -> None:
        np.savez(path, x=self.x, v=self.v, pbest_x=self.pbest_x, pbest_cost=self.pbest_cost,
                 gbest_x=self.gbest_x, gbest_cost=self.gbest_cost, iteration=self.iteration,
                 w=self.w, lo=lo, hi=hi,
                 history=json.dumps(self.history), rng_state=json.dumps(self.rng_state),
                 config=json.dumps(asdict(config)), meta=json.dumps(meta or {}))

    @classmethod
    def load(cls, path) -> tuple[PsoState, PsoConfig, np.ndarray, np.ndarray, dict]:
        with np.load(path, allow_pickle=False) as z:
            st = cls(z["x"], z["v"], z["pbest_x"], z["pbest_cost"], z["gbest_x"],
                     float(z["gbest_cost"]), int(z["iteration"]),
                     json.loads(str(z["history"])), json.loads(str(z["rng_state"])),
                     float(z["w"]))
            cfg = PsoConfig(**json.loads(str(z["config"])))
            return st, cfg, z["lo"], z["hi"], json.loads(str(z["meta"]))


def _feasible_fraction(cost: np.ndarray, cost_fn) -> float:
    """Fraction of particles feasible in every scenario (one infeasible race adds 1e5 / n)."""
    n = getattr(cost_fn, "n_scenarios", 12)
    return float(np.mean(cost < INFEASIBLE_COST_S / n))


def init_state(rng: np.random.Generator, config: PsoConfig, lo, hi,
               cost_fn: Callable[[np.ndarray], np.ndarray]) -> PsoState:
    """Iteration 1: uniform random swarm in the bounds, zero velocity, evaluated."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    x = lo + (hi - lo) * rng.random((config.swarm, lo.size))
    t0 = time.perf_counter()
    cost = np.asarray(cost_fn(x), dtype=float)
    g = int(np.argmin(cost))
    st = PsoState(x, np.zeros_like(x), x.copy(), cost.copy(), x[g].copy(), float(cost[g]), 1,
                  w=config.inertia)
    st.history.append({"iteration": 1, "best_cost_s": st.gbest_cost,
                       "mean_cost_s": float(cost.mean()),
                       "feasible_fraction": _feasible_fraction(cost, cost_fn),
                       "elapsed_s": time.perf_counter() - t0})
    st.rng_state = rng.bit_generator.state
    return st


def step(rng: np.random.Generator, st: PsoState, config: PsoConfig, lo, hi,
         cost_fn: Callable[[np.ndarray], np.ndarray]) -> PsoState:
    """One PSO iteration (update + evaluation); returns a new state, ``st`` is left intact."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    t0 = time.perf_counter()
    r1 = rng.random(st.x.shape)
    r2 = rng.random(st.x.shape)
    vmax = config.vmax_frac * (hi - lo)
    v = (st.w * st.v + config.cognitive * r1 * (st.pbest_x - st.x)
         + config.social * r2 * (st.gbest_x[None, :] - st.x))
    v = np.clip(v, -vmax, vmax)
    x = st.x + v
    out = (x < lo) | (x > hi)
    v = np.where(out, -v, v)
    x = np.clip(x, lo, hi)
    cost = np.asarray(cost_fn(x), dtype=float)
    better = cost < st.pbest_cost
    pbest_x = np.where(better[:, None], x, st.pbest_x)
    pbest_cost = np.where(better, cost, st.pbest_cost)
    g = int(np.argmin(pbest_cost))
    new = PsoState(x, v, pbest_x, pbest_cost, pbest_x[g].copy(), float(pbest_cost[g]),
                   st.iteration + 1, list(st.history), rng.bit_generator.state,
                   st.w * config.inertia_damp)
    new.history.append({"iteration": new.iteration, "best_cost_s": new.gbest_cost,
                        "mean_cost_s": float(cost.mean()),
                        "feasible_fraction": _feasible_fraction(cost, cost_fn),
                        "elapsed_s": time.perf_counter() - t0})
    return new


def run_pso(rng: np.random.Generator, config: PsoConfig, lo, hi,
            cost_fn: Callable[[np.ndarray], np.ndarray], state: PsoState | None = None,
            on_iteration: Callable[[PsoState], None] | None = None) -> PsoState:
    """Run (or resume from ``state``) until ``config.iters`` iterations are done.

    On resume the generator is restored from ``state.rng_state``, so an interrupted and resumed
    run gives the same result as an uninterrupted one.
    """
    if state is None:
        state = init_state(rng, config, lo, hi, cost_fn)
        if on_iteration:
            on_iteration(state)
    else:
        rng.bit_generator.state = state.rng_state
    while state.iteration < config.iters:
        state = step(rng, state, config, lo, hi, cost_fn)
        if on_iteration:
            on_iteration(state)
    return state
