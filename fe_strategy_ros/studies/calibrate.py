"""PSO calibration of the A-ECMS tables (paper section 4.2) with checkpoint and resume.

The study computes and returns; it neither prints nor writes files. The CLI
(``fe-strategy calibrate``) passes ``save_checkpoint`` (an atomic writer) and progress callbacks,
and writes the params YAML, ``PATH.history.json`` and ``PATH.png``. A checkpoint carries a
fingerprint of what it was made for (track data, scenario set, hyperparameters and options);
:func:`load_checkpoint` refuses one made for anything else, naming the difference.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import numpy as np

from fe_strategy_ros.core.regulations import PRESETS
from fe_strategy_ros.core.scenarios import paper_scenarios
from fe_strategy_ros.core.track import Track, track_fingerprint
from fe_strategy_ros.core.validation import ConfigError, check_keys, load_yaml_text
from fe_strategy_ros.solvers.pso import PsoConfig, PsoState, run_pso
from fe_strategy_ros.strategies.aecms.params import (
    NODE_KEY,
    PARAM_KEYS,
    options_from_parameters,
    params_yaml,
    tables_from_parameters,
)
from fe_strategy_ros.strategies.aecms.tables import EquivalenceTables
from fe_strategy_ros.studies.aecms_cost import (
    INFEASIBLE_COST_S,
    LAP_DOWN_S,
    SwarmCost,
    default_bounds,
    swarm_evaluator,
)

#: Hyperparameters a resumed run may change: more iterations, another batch size.
RESUMABLE_CHANGES = ("iters", "chunk")


def _digest(data) -> str:
    text = json.dumps(data, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def fingerprint(track: Track, config: PsoConfig, options: dict) -> dict:
    """What a checkpoint is valid for: track data, scenario set, hyperparameters, options."""
    scen = [[s.t0_c, [list(p) for p in s.sc_periods]] for s in paper_scenarios()]
    hyper = {k: v for k, v in asdict(config).items() if k not in RESUMABLE_CHANGES}
    return {"track": f"{track.name} (data sha256 {track_fingerprint(track)})",
            "scenarios": f"{len(scen)} paper scenarios (sha256 {_digest(scen)})",
            **{f"pso.{k}": v for k, v in hyper.items()},
            **{f"option.{k}": v for k, v in sorted(options.items())}}


def load_checkpoint(path: Path, expected: dict) -> tuple[PsoState, np.ndarray, np.ndarray]:
    """Load a checkpoint and refuse it unless it was made for ``expected`` (a fingerprint)."""
    if not path.is_file():
        raise ConfigError(f"--checkpoint = {str(path)!r}: does not exist, expected the "
                          f"checkpoint file of the run to resume")
    try:
        state, _cfg, lo, hi, meta = PsoState.load(path)
    except Exception as exc:  # noqa: BLE001 (any damage: truncated zip, missing array, bad JSON)
        raise ConfigError(f"--checkpoint = {str(path)!r}: not a readable calibrate checkpoint "
                          f"({type(exc).__name__}: {exc})") from None
    saved = meta.get("fingerprint")
    if not isinstance(saved, dict):
        raise ConfigError(f"--checkpoint = {str(path)!r}: has no fingerprint (made by an "
                          f"older version), expected a checkpoint of this version")
    for key in sorted(set(saved) | set(expected)):
        if saved.get(key) != expected.get(key):
            raise ConfigError(f"--resume: {key} = {expected.get(key)!r} here, but the "
                              f"checkpoint {path} was made with {saved.get(key)!r}; expected "
                              f"the same as the checkpoint")
    return state, lo, hi


def _evaluator(cost_fn: SwarmCost, chunk: int, on_particles: Callable[[int], None] | None,
               backend=None):
    """The swarm cost, calling ``on_particles(n)`` after every batch of n particles; the
    batches run on ``backend`` (:mod:`.backend`; None = this process), same costs either way."""
    if on_particles is None and backend is None:
        return cost_fn
    evaluate = swarm_evaluator(cost_fn, chunk, backend, on_particles)
    evaluate.feasible_fraction = cost_fn.feasible_fraction
    return evaluate


def calibrate(track: Track, config: PsoConfig, options: dict, state: PsoState | None = None,
              bounds: tuple | None = None, save_checkpoint: Callable | None = None,
              on_particles: Callable[[int], None] | None = None,
              on_iteration: Callable[[PsoState], None] | None = None, backend=None) -> dict:
    """Run the PSO from scratch (or on from ``state``, with its ``bounds``).

    ``options``: seed, safety_layer, weighted, graded, n_be, n_tm, s_t_max, track_file and
    regulations (:class:`~..core.regulations.Regulations`; default the track's: the races of
    the cost run under them).
    ``save_checkpoint(state, lo, hi, meta)`` is called after every iteration. Returns the
    tables, the params-file text (already checked by the project's own loader) and the
    history; KeyboardInterrupt propagates (the last saved iteration is the caller's to report).
    ``backend`` spreads each swarm's particle batches over its workers.
    """
    o = {**options, "regulations": options.get("regulations") or track.regulations}
    cost_fn = SwarmCost(track, safety_layer=o["safety_layer"], weighted=o["weighted"],
                        chunk=config.chunk, n_be=o["n_be"], n_tm=o["n_tm"], graded=o["graded"],
                        regulations=o["regulations"])
    lo, hi = bounds if bounds is not None else default_bounds(cost_fn.plan,
                                                              s_t_max=o["s_t_max"])
    meta = {"fingerprint": fingerprint(track, config, _fp_options(o)), **_fp_options(o)}
    rng = np.random.default_rng(o["seed"])
    t_start = time.perf_counter()

    def after_iteration(st: PsoState) -> None:
        if save_checkpoint is not None:
            save_checkpoint(st, config, lo, hi, meta)
        if on_iteration is not None:
            on_iteration(st)

    state = run_pso(rng, config, lo, hi,
                    _evaluator(cost_fn, config.chunk, on_particles, backend), state,
                    after_iteration)
    wall = time.perf_counter() - t_start
    tables = EquivalenceTables.from_vectors(state.gbest_x, **cost_fn.breakpoints)
    race_costs = cost_fn.race_costs(state.gbest_x[None])[0]
    text = params_yaml(tables, safety_layer=True, track=track,
                       header=_header(track, config, o, state, wall), n_be=o["n_be"],
                       n_tm=o["n_tm"], regulations=o["regulations"])
    check_params_text(text, tables)
    history = {"config": asdict(config), "meta": meta, "best_cost_s": state.gbest_cost,
               "wall_s_this_run": wall, "race_costs_s": race_costs.tolist(),
               "bounds": {"s_soc": [float(lo[0]), float(hi[0])],
                          "s_t": [float(lo[-1]), float(hi[-1])]},
               "iterations": state.history}
    return {"best_cost_s": state.gbest_cost, "wall_s": wall, "race_costs_s": race_costs,
            "tables": tables, "params_text": text, "history_data": history,
            "iterations": state.iteration}


def _fp_options(o: dict) -> dict:
    out = {k: o[k] for k in ("seed", "safety_layer", "weighted", "graded", "n_be", "n_tm",
                             "s_t_max")}
    regs = o.get("regulations")
    if regs is not None and regs.name != "paper":  # the paper's checkpoints keep theirs
        out["regulations"] = regs.name
    return out


def check_params_text(text: str, tables: EquivalenceTables) -> None:
    """The params file must load back through the project's own loader into these tables."""
    try:
        node = load_yaml_text(text, "calibrated params")[NODE_KEY]["ros__parameters"]
        check_keys(node, PARAM_KEYS, "ros__parameters")
        back = tables_from_parameters(node)
        options_from_parameters(node)
    except ConfigError as exc:
        raise RuntimeError(f"the calibrated tables fail the params loader, not written: "
                           f"{exc}") from None
    if not (np.array_equal(back.s_soc, tables.s_soc) and np.array_equal(back.s_t, tables.s_t)):
        raise RuntimeError("the calibrated params file does not load back into the same tables")


def _header(track: Track, config: PsoConfig, o: dict, state: PsoState, wall: float) -> str:
    date = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    flags = (("" if o["safety_layer"] else " --no-safety-layer")
             + (" --weighted" if o["weighted"] else "")
             + ("" if o["graded"] else " --flat-penalty"))
    what = "weighted cost" if o["weighted"] else "race time"
    regs = o["regulations"]
    if regs.fingerprint() != PRESETS["paper"].fingerprint():  # e.g. the paper's on valencia
        flags = f" --track {o['track_file']} --regulations {regs.preset}" + flags
    if not regs.is_paper:
        what += f" under {regs.name} (+{LAP_DOWN_S:g} s per lap down on the DP)"
    graded = " x (1 + violation)" if o["graded"] else ""
    return "\n".join([
        "A-ECMS equivalence-factor tables (Anselma 2022, section 4), calibrated by PSO",
        f"fe-strategy calibrate --swarm {config.swarm} --iters {config.iters} --seed "
        f"{o['seed']}{flags}",
        f"seed: {o['seed']}",
        f"cost J_PSO: {state.gbest_cost:.3f} s (mean {what} over the 12 paper scenarios; "
        f"infeasible = {INFEASIBLE_COST_S:g} s{graded})",
        f"swarm: {config.swarm}, iters: {config.iters}, inertia {config.inertia:g}, cognitive "
        f"{config.cognitive:g}, social {config.social:g}, vmax {config.vmax_frac:g} x range",
        f"calibrated with safety layer: {'on' if o['safety_layer'] else 'off'}",
        f"date: {date}; wall time this run {wall:.1f} s",
        f"track: {track.name} ({o['track_file']}, data sha256 {track_fingerprint(track)})",
    ])
