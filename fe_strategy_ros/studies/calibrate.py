"""``fe-strategy calibrate``: PSO calibration of the A-ECMS tables with checkpoint and resume.

Outputs, next to ``--out PATH.yaml``: the ROS 2 parameter file, ``PATH.history.json`` (best
cost per iteration, times) and ``PATH.png`` (best J_PSO per iteration, as the paper's Fig. 6).
The checkpoint (default ``PATH.ckpt.npz``) is written after every iteration and on Ctrl-C.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from fe_strategy_ros.core.track import Track, resolve_track_path
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.solvers.pso import PsoConfig, PsoState, run_pso
from fe_strategy_ros.strategies.aecms.tables import EquivalenceTables
from fe_strategy_ros.studies.aecms_cost import (
    INFEASIBLE_COST_S,
    SwarmCost,
    default_bounds,
    swarm_evaluator,
)


def _sha(path: str) -> str:
    p = resolve_track_path(path)
    return hashlib.sha256(p.read_bytes()).hexdigest()[:12] if p.is_file() else "n/a"


def _paths(out: str | Path, checkpoint: str | Path | None):
    out = Path(out)
    stem = out.with_suffix("")
    ckpt = Path(checkpoint) if checkpoint else Path(f"{stem}.ckpt.npz")
    return out, Path(f"{stem}.history.json"), Path(f"{stem}.png"), ckpt


def calibrate(track: Track, track_file: str, out: str | Path, config: PsoConfig, seed: int,
              safety_layer: bool = True, weighted: bool = False, resume: bool = False,
              checkpoint: str | Path | None = None, progress: bool = True,
              n_be: int = 33, n_tm: int = 31, s_t_max: float = 0.5,
              graded: bool = True, backend=None) -> dict:
    """Run the PSO (or resume it); returns the tables, the params-file header and the history
    (the CLI writes them: params YAML, ``.history.json``, ``.png``). ``backend`` spreads each
    swarm's particle chunks (:mod:`.backend`; None = this process); same costs either way."""
    out, hist_path, png_path, ckpt = _paths(out, checkpoint)
    cost_fn = SwarmCost(track, safety_layer=safety_layer, weighted=weighted,
                        chunk=config.chunk, n_be=n_be, n_tm=n_tm, graded=graded)
    rng = np.random.default_rng(seed)
    state = None
    meta = {"seed": seed, "safety_layer": safety_layer, "weighted": weighted, "graded": graded,
            "track_file": track_file, "n_be": n_be, "n_tm": n_tm}
    if resume:
        if not ckpt.exists():
            raise ConfigError(f"--resume: checkpoint {ckpt} does not exist")
        state, saved_cfg, lo, hi, saved_meta = PsoState.load(ckpt)
        if saved_cfg.swarm != config.swarm:
            raise ConfigError(f"--swarm {config.swarm}: the checkpoint {ckpt} has swarm "
                              f"{saved_cfg.swarm}")
        meta.update({k: saved_meta[k] for k in ("seed", "safety_layer", "weighted", "graded")
                     if k in saved_meta})
        cost_fn.safety_layer, cost_fn.weighted = meta["safety_layer"], meta["weighted"]
        cost_fn.graded = meta["graded"]
    else:
        lo, hi = default_bounds(track, s_t_max=s_t_max)
    t_start = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=config.iters * config.swarm, unit="particle", desc="PSO",
                   initial=(state.iteration if state else 0) * config.swarm, smoothing=0.1)

        class _Shared:  # one bar across all iterations: each swarm advances it
            def __init__(self, total=0, desc=""):
                pass

            def update(self, n=1):
                bar.update(n)

            def close(self):
                pass
        evaluate = swarm_evaluator(cost_fn, config.chunk, backend, _Shared)
    else:
        evaluate = swarm_evaluator(cost_fn, config.chunk, backend)

    def on_iteration(st: PsoState) -> None:
        st.save(ckpt, config, lo, hi, meta)
        if bar is not None:
            bar.set_postfix(iter=st.iteration, best=f"{st.gbest_cost:.2f}s")

    ckpt.parent.mkdir(parents=True, exist_ok=True)
    try:
        state = run_pso(rng, config, lo, hi, evaluate, state, on_iteration)
    except KeyboardInterrupt:
        if bar is not None:
            bar.close()
        if ckpt.exists():
            print(f"interrupted: checkpoint {ckpt} holds the last completed iteration; "
                  f"resume with --resume --checkpoint {ckpt}")
        else:
            print("interrupted before the first iteration completed: nothing to resume")
        raise
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - t_start
    tables = EquivalenceTables.from_vectors(state.gbest_x)
    race_costs = cost_fn.race_costs(state.gbest_x[None])[0]
    date = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    header = "\n".join([
        "A-ECMS equivalence-factor tables (Anselma 2022, section 4), calibrated by PSO",
        f"fe-strategy calibrate --swarm {config.swarm} --iters {config.iters} --seed "
        f"{meta['seed']}" + ("" if meta["safety_layer"] else " --no-safety-layer")
        + (" --weighted" if meta["weighted"] else "")
        + ("" if meta["graded"] else " --flat-penalty"),
        f"seed: {meta['seed']}",
        f"cost J_PSO: {state.gbest_cost:.3f} s (mean "
        f"{'weighted cost' if meta['weighted'] else 'race time'} over the 12 paper scenarios; "
        f"infeasible = {INFEASIBLE_COST_S:g} s" + (" x (1 + violation)" if meta["graded"]
                                                   else "") + ")",
        f"swarm: {config.swarm}, iters: {config.iters}, inertia {config.inertia:g}, cognitive "
        f"{config.cognitive:g}, social {config.social:g}, vmax {config.vmax_frac:g} x range",
        f"calibrated with safety layer: {'on' if meta['safety_layer'] else 'off'}",
        f"date: {date}; wall time this run {wall:.1f} s",
        f"track: {track.name} ({track_file}, sha256 {_sha(track_file)})",
    ])
    history = {"config": asdict(config), "meta": meta, "best_cost_s": state.gbest_cost,
               "wall_s_this_run": wall, "race_costs_s": race_costs.tolist(),
               "bounds": {"s_soc": [float(lo[0]), float(hi[0])],
                          "s_t": [float(lo[-1]), float(hi[-1])]},
               "iterations": state.history}
    return {"out": str(out), "history": str(hist_path), "png": str(png_path),
            "checkpoint": str(ckpt), "best_cost_s": state.gbest_cost, "wall_s": wall,
            "race_costs_s": race_costs, "tables": tables, "header": header,
            "history_data": history, "track_file": track_file, "n_be": n_be, "n_tm": n_tm}
