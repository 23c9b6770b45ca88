"""Particle swarm optimisation (paper section 4.2, Table 2): generic, vectorised over the swarm.

Global-best PSO as in the Yarpiz toolbox the paper used:

    v <- w v + c1 r1 (p_best - x) + c2 r2 (g_best - x),   x <- x + v

with r1, r2 ~ U(0, 1) per particle and dimension, drawn from the ``numpy.random.Generator`` passed
in. Paper defaults: swarm 5000, 25 iterations, w = 1, c1 = 5, c2 = 2. With w = 1 and c1 + c2 = 7
the plain update diverges, so (our choice, as in Yarpiz): every coordinate has position bounds
[lo, hi]; the velocity is clamped to +-``vmax_frac * (hi - lo)``; a particle leaving the box is
put back on the bound and that velocity component is mirrored. Iteration 1 evaluates the
uniform random initial swarm (zero velocity), each further iteration one update: 25 iterations
= 25 x 5000 = 125 000 particle evaluations.

The cost is any function ``[P, D] -> [P]``; the A-ECMS cost J_PSO of the paper is
:class:`fe_strategy_ros.studies.aecms_cost.SwarmCost`.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from fe_strategy_ros.core.validation import ConfigError, number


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

    def validate(self) -> PsoConfig:
        """Refuse, before any evaluation, hyperparameters the update cannot use."""
        for name, lo, hi, integer in (("swarm", 1, None, True), ("iters", 1, None, True),
                                      ("chunk", 1, None, True), ("inertia", 0.0, None, False),
                                      ("inertia_damp", 0.0, None, False),
                                      ("cognitive", 0.0, None, False),
                                      ("social", 0.0, None, False),
                                      ("vmax_frac", 0.0, 1.0, False)):
            number(getattr(self, name), name, lo, hi, integer)
        if self.vmax_frac <= 0.0:
            raise ConfigError(f"vmax_frac = {self.vmax_frac!r}: out of range, expected a number "
                              f"in (0, 1]")
        return self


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

    def save(self, file, config: PsoConfig, lo, hi, meta: dict | None = None) -> None:
        """Write to ``file``: an open binary file (the caller makes it atomic) or a path used
        exactly as given (numpy would append ``.npz`` to a bare path name; we never do)."""
        if isinstance(file, (str, Path)):
            with open(file, "wb") as fh:
                return self.save(fh, config, lo, hi, meta)
        np.savez(file, x=self.x, v=self.v, pbest_x=self.pbest_x, pbest_cost=self.pbest_cost,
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


def _feasible_fraction(cost: np.ndarray, cost_fn) -> float | None:
    """The cost function's own feasibility count, if it has one (``cost_fn.feasible_fraction``)."""
    fn = getattr(cost_fn, "feasible_fraction", None)
    return None if fn is None else float(fn(cost))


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
