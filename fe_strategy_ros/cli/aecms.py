"""``fe-strategy calibrate | table3 | figures | generalise``: A-ECMS tools (paper sections 4-5)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from fe_strategy_ros.cli.args import (
    HelpFormatter,
    add_backend_args,
    add_force_arg,
    add_overwrite_shipped_arg,
    add_regulations_arg,
    add_track_arg,
    float_arg,
    int_arg,
    refuse_shipped,
    track_list,
    with_regulations,
)
from fe_strategy_ros.core import resources
from fe_strategy_ros.core.scenarios import T0_RANGE_C
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.io.files import (
    atomic_path,
    check_writable,
    output_set,
    write_json,
    write_text,
)

DEFAULT_PARAMS = None  # the shipped tables: resources.default_aecms_params()


def _params_arg(p) -> None:
    p.add_argument("--params", default=DEFAULT_PARAMS,
                   help="A-ECMS parameter file (ROS 2 params YAML written by calibrate)")
    p.add_argument("--grid", default="paper", help="DP grid preset or BE,SOC,T,TM")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_track_arg(p)
    add_force_arg(p)


def register(sub) -> None:
    fmt = HelpFormatter
    _register_calibrate(sub, fmt)
    _register_paper(sub, fmt)


def _register_calibrate(sub, fmt) -> None:
    p = sub.add_parser(
        "calibrate", formatter_class=fmt,
        help="PSO calibration of the A-ECMS equivalence-factor tables (section 4.2)",
        description="Calibrate the 250 values of the s_SOC / s_T tables by particle swarm "
                    "optimisation over the 12 paper scenarios (Table 2 parameters by default). "
                    "With --regulations (or a track file's regulations section) the races run "
                    "under that race format and the tables are calibrated for it "
                    "(docs/regulations.md). A checkpoint is saved atomically after every "
                    "iteration; --resume continues from it.")
    add_track_arg(p)
    add_regulations_arg(p)
    p.add_argument("--swarm", type=int_arg(1), default=5000, help="swarm size")
    p.add_argument("--iters", type=int_arg(1), default=25,
                   help="iterations (iteration 1 = the random initial swarm)")
    p.add_argument("--seed", type=int_arg(0), default=0, help="seed of the numpy Generator")
    p.add_argument("--inertia", type=float_arg(0.0), default=1.0,
                   help="PSO inertia weight w of the velocity update")
    p.add_argument("--inertia-damp", type=float_arg(0.0), default=1.0,
                   help="inertia *= this per iter")
    p.add_argument("--cognitive", type=float_arg(0.0), default=5.0,
                   help="PSO cognitive weight c1 (pull to each particle's own best)")
    p.add_argument("--social", type=float_arg(0.0), default=2.0,
                   help="PSO social weight c2 (pull to the swarm's best)")
    p.add_argument("--vmax-frac", type=float_arg(0.0, 1.0, lo_open=True), default=0.2,
                   help="velocity clamp as a fraction of each coordinate's range, in (0, 1]")
    p.add_argument("--s-t-max", type=float_arg(0.0, 1.0, lo_open=True, hi_open=True),
                   default=0.5, help="upper bound of s_T, in (0, 1)")
    p.add_argument("--chunk", type=int_arg(1), default=250,
                   help="particles simulated per batch (memory bound)")
    p.add_argument("--no-safety-layer", action="store_true",
                   help="calibrate without the safety layer (paper-faithful)")
    p.add_argument("--weighted", action="store_true",
                   help="cost = mu_SC-weighted race cost (eq. 3) instead of race time")
    p.add_argument("--flat-penalty", action="store_true",
                   help="infeasible race = flat 1e5 s (paper) instead of 1e5 x (1 + violation)")
    p.add_argument("--tracks", default=None, metavar="A,B,...",
                   help="calibrate several tracks in one call (names or YAMLs), one after "
                        "another, each swarm spread over the backend; --out is then a folder "
                        "receiving aecms_<track>.yaml (aecms_<track>_<preset>.yaml under "
                        "other regulations than the paper's; + history, png, checkpoint) per "
                        "track, the names the strategist looks for in config/")
    add_backend_args(p, workers=1)
    p.add_argument("--out", required=True, help="parameter file to write (.yaml); a folder "
                                                "with --tracks")
    p.add_argument("--checkpoint", default=None,
                   help="checkpoint file, used exactly as given (default OUT.ckpt.npz)")
    p.add_argument("--resume", action="store_true",
                   help="resume from the checkpoint (refused if made for another track, "
                        "scenario set, hyperparameters or options)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_overwrite_shipped_arg(p)
    add_force_arg(p)
    p.set_defaults(func=run_calibrate)


def _register_paper(sub, fmt) -> None:
    p = sub.add_parser("table3", formatter_class=fmt,
                       help="DP vs A-ECMS race time on the 12 paper scenarios (Table 3)")
    _params_arg(p)
    p.add_argument("--no-safety-layer", action="store_true",
                   help="headline numbers without the safety layer (both are reported)")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=run_table3)

    p = sub.add_parser("figures", formatter_class=fmt,
                       help="Figs. 8-11: per-lap DP vs A-ECMS at T0 = 26 C, each SC case")
    _params_arg(p)
    p.add_argument("--no-safety-layer", action="store_true",
                   help="run the paper-faithful A-ECMS without the safety layer")
    p.add_argument("--t0", type=float_arg(*T0_RANGE_C), default=26.0,
                   help="initial battery temperature [C]")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=run_figures)

    p = sub.add_parser("generalise", formatter_class=fmt,
                       help="A-ECMS tables on N seeded random scenarios vs the DP optimum")
    _params_arg(p)
    p.add_argument("--n", type=int_arg(1, 100000), default=200, help="number of scenarios")
    p.add_argument("--sc-reserve-laps", type=int_arg(0, 1000), action="append", default=[],
                   metavar="R",
                   help="also evaluate the safety layer with an R-lap SC energy reserve "
                        "(repeatable)")
    p.add_argument("--seed", type=int_arg(0), default=0, help="seed of the scenario draw")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=run_generalise)


TABLE3_OUTPUTS = ("table3.json", "table3.md", "table3.png")
GENERALISE_OUTPUTS = ("generalise.json", "generalise.md")
PSO_S_PER_PARTICLE = 1.2e-3  # 12 races of one particle in a swarm batch (bench, 33 x 31)


def _calibrate_paths(out: str | Path, checkpoint: str | None,
                     overwrite_shipped: bool = False) -> dict[str, Path]:
    out = Path(out)
    stem = out.with_suffix("")
    paths = {"--out": out, "history": Path(f"{stem}.history.json"), "png": Path(f"{stem}.png"),
             "--checkpoint": Path(checkpoint or f"{stem}.ckpt.npz")}
    for field, path in paths.items():
        refuse_shipped(path, field, overwrite_shipped)
        check_writable(path, field)
    if paths["--checkpoint"].resolve() in {p.resolve() for k, p in paths.items()
                                           if k != "--checkpoint"}:
        raise ConfigError(f"--checkpoint = {str(paths['--checkpoint'])!r}: is one of the "
                          f"outputs, expected another file")
    return paths


def _calibrate_cost(cfg, force: bool, n_be: int = 33, n_tm: int = 31):
    from fe_strategy_ros.solvers.dp.cost import Cost, check

    per = PSO_S_PER_PARTICLE * n_be * n_tm / (33 * 31)
    # swarm arrays (x, v, pbest, r1, r2, clipped x) + one batch's candidate costs (one double
    # per race and candidate: 24 MiB for chunk 250 against 13 MiB measured by tracemalloc)
    memory = 8.0 * (cfg.swarm * 250 * 6 + min(cfg.chunk, cfg.swarm) * 12 * n_be * n_tm)
    return check(Cost(memory, cfg.swarm * cfg.iters * per), force, "--swarm x --iters",
                 f"{cfg.swarm} x {cfg.iters} (chunk {cfg.chunk})")


def _calibrate_targets(args) -> list[tuple]:
    """(track, track file, params path) per track: ``--track`` -> ``--out``; ``--tracks`` -> a
    folder, one file per track named as :func:`~..core.resources.default_aecms_params` looks
    for it."""
    if not args.tracks:
        return [(with_regulations(load_track(args.track), args), args.track, args.out)]
    names = track_list(args.tracks)
    if args.checkpoint:
        raise ConfigError(f"--checkpoint = {args.checkpoint!r}: one file cannot hold several "
                          f"tracks; with --tracks each track's checkpoint sits in --out")
    out = []
    for t in names:
        track = with_regulations(load_track(t), args)
        preset = track.regulations.preset
        suffix = "" if preset == "paper" else f"_{preset}"
        out.append((track, t, str(Path(args.out) / f"aecms_{track.name}{suffix}.yaml")))
    return out


def run_calibrate(args) -> int:
    from fe_strategy_ros.solvers.pso import PsoConfig
    from fe_strategy_ros.strategies.aecms.controller import N_BE_DEFAULT, N_TM_DEFAULT
    from fe_strategy_ros.studies.backend import make_backend

    cfg = PsoConfig(swarm=args.swarm, iters=args.iters, inertia=args.inertia,
                    inertia_damp=args.inertia_damp, cognitive=args.cognitive,
                    social=args.social, vmax_frac=args.vmax_frac, chunk=args.chunk).validate()
    targets = [(track, t, _calibrate_paths(out, args.checkpoint, args.overwrite_shipped))
               for track, t, out in _calibrate_targets(args)]  # all checked first
    for track, _t, _p in targets:
        if args.weighted and not track.regulations.is_paper:
            raise ConfigError(f"--weighted: the mu_SC-weighted cost is defined for the paper's "
                              f"rules only, but {track.name} runs under "
                              f"{track.regulations.name}; expected no --weighted or "
                              f"--regulations paper")
    est = _calibrate_cost(cfg, args.force, N_BE_DEFAULT, N_TM_DEFAULT)
    with make_backend(args.cluster, args.workers) as backend:
        pool = backend if (args.cluster or backend.workers > 1) else None
        for track, track_file, paths in targets:
            rc = _calibrate_one(args, cfg, est, track, track_file, paths, pool)
            if rc:
                return rc
    return 0


def _calibrate_one(args, cfg, est, track, track_file: str, paths: dict, backend) -> int:
    from fe_strategy_ros.strategies.aecms.controller import N_BE_DEFAULT, N_TM_DEFAULT
    from fe_strategy_ros.studies import calibrate as study

    options = {"seed": args.seed, "safety_layer": not args.no_safety_layer,
               "weighted": args.weighted, "graded": not args.flat_penalty,
               "n_be": N_BE_DEFAULT, "n_tm": N_TM_DEFAULT, "s_t_max": args.s_t_max,
               "track_file": track_file, "regulations": track.regulations}
    ckpt = paths["--checkpoint"]
    state, bounds = None, None
    if args.resume:
        state, *bounds = study.load_checkpoint(
            ckpt, study.fingerprint(track, cfg, study._fp_options(options)))
        if state.iteration > cfg.iters:
            raise ConfigError(f"--iters = {cfg.iters}: the checkpoint already has "
                              f"{state.iteration} iterations, expected >= {state.iteration}")
    print(f"{track.name} ({track.regulations.name}): PSO swarm {cfg.swarm} x {cfg.iters} "
          f"iterations: {est.label()}")
    saved = {"iteration": None}
    bar = _pso_bar(cfg, state, args.no_progress)

    def save_checkpoint(st, config, lo, hi, meta) -> None:
        with atomic_path(ckpt) as tmp, open(tmp, "wb") as fh:
            st.save(fh, config, lo, hi, meta)
            fh.flush()
            os.fsync(fh.fileno())
        saved["iteration"] = st.iteration
        if bar is not None:
            bar.set_postfix(iter=st.iteration, best=f"{st.gbest_cost:.2f}s")

    try:
        res = study.calibrate(track, cfg, options, state, bounds, save_checkpoint,
                              on_particles=bar.update if bar is not None else None,
                              backend=backend)
    except KeyboardInterrupt:
        if bar is not None:
            bar.close()
        _report_interrupt(ckpt, saved["iteration"], cfg.iters, args.resume)
        return 130
    if bar is not None:
        bar.close()
    _write_calibration(paths, res)
    print(f"{track.name}: best J_PSO {res['best_cost_s']:.3f} s in {res['wall_s']:.1f} s; "
          f"wrote {paths['--out']}, {paths['history']}, {paths['png']} (checkpoint {ckpt})")
    return 0


def _pso_bar(cfg, state, disabled: bool):
    if disabled:
        return None
    from tqdm import tqdm

    return tqdm(total=cfg.iters * cfg.swarm, unit="particle", desc="PSO", smoothing=0.1,
                initial=(state.iteration if state else 0) * cfg.swarm)


def _report_interrupt(ckpt: Path, iteration: int | None, iters: int, resumed: bool) -> None:
    """Say exactly what is on disk after Ctrl-C."""
    if iteration is not None:
        print(f"interrupted: {ckpt} holds iteration {iteration} of {iters} (saved by this run); "
              f"continue with the same options plus --resume --checkpoint {ckpt}",
              file=sys.stderr)
    elif resumed:
        print(f"interrupted before an iteration completed: {ckpt} is unchanged (the checkpoint "
              f"this run resumed from)", file=sys.stderr)
    else:
        earlier = f"; {ckpt} is from an earlier run, untouched" if ckpt.exists() else ""
        print(f"interrupted before the first iteration completed: nothing saved{earlier}",
              file=sys.stderr)


def _write_calibration(paths: dict[str, Path], res: dict) -> None:
    """Params YAML, history JSON and PNG of one run, renamed into place together."""
    from fe_strategy_ros.io.plots import plot_history

    files = {k: paths[k] for k in ("--out", "history", "png")}  # siblings: one stem, one folder
    with output_set(paths["--out"].parent, [p.name for p in files.values()]) as tmp:
        write_json(tmp[files["history"].name], res["history_data"])
        plot_history(res["history_data"]["iterations"], tmp[files["png"].name])
        write_text(tmp[files["--out"].name], res["params_text"])


def _load(args, folder_field: str = "--out", runs: int = 12, members: tuple[str, ...] = ()):
    """Inputs of table3/figures/generalise, checked before any work: the params file, the
    track, the grid, the output folder, and the cost of ``runs`` DP solves."""
    from fe_strategy_ros.cli.args import dp_cost_guard, parse_grid
    from fe_strategy_ros.core.scenarios import Scenario
    from fe_strategy_ros.strategies.aecms.params import load_params

    tables, opts = load_params(args.params or resources.default_aecms_params())
    track = load_track(args.track)
    for warning in table_checks(track, opts):
        print(f"fe-strategy {args.command}: warning: {warning}", file=sys.stderr, flush=True)
    grid = parse_grid(args.grid)
    out = check_writable(args.out, folder_field, folder=True, members=members)
    scen = Scenario(getattr(args, "t0", 30.0), ((min(15, track.laps), 1),))
    dp_cost_guard(track, [scen], grid, args.force, runs=runs, value=args.grid)
    return track, tables, opts, grid, out


def table_checks(track, opts: dict) -> list[str]:
    """Tables of another track (or of none recorded) refused, as the strategist refuses them;
    tables of another race format than the one run: the warnings to print."""
    from fe_strategy_ros.strategies.aecms.builder import check_binding, check_regulations

    return check_binding(track, opts, False) + check_regulations(track.regulations, opts)


def run_table3(args) -> int:
    from fe_strategy_ros.io.plots import plot_table3
    from fe_strategy_ros.studies.paper import table3, table3_markdown

    track, tables, opts, _grid, out = _load(args, members=TABLE3_OUTPUTS)
    res = table3(track, tables, args.grid, safety_layer=not args.no_safety_layer,
                 progress=not args.no_progress, n_be=opts["n_be"], n_tm=opts["n_tm"],
                 sc_reserve_laps=opts["sc_reserve_laps"])
    keys = ("t0_c", "sc_start_lap", "sc_laps", "dp_race_time_s", "aecms_race_time_s", "gap_pct",
            "feasible")
    rows = [{k: r[k] for k in keys} | {k: v for k, v in r.items() if k not in keys}
            for r in res["rows"]]
    md = table3_markdown(res)
    sel = "on" if not args.no_safety_layer else "off"
    with output_set(out, TABLE3_OUTPUTS) as tmp:
        write_json(tmp["table3.json"], rows)
        write_text(tmp["table3.md"], md)
        plot_table3(res["rows"], [r["paper_gap_pct"] for r in res["rows"]], tmp["table3.png"],
                    f"A-ECMS vs DP, safety layer {sel}")
    sys.stdout.write(md)
    return 0


def run_figures(args) -> int:
    from fe_strategy_ros.io.plots import plot_race_comparison
    from fe_strategy_ros.studies.paper import figure_races

    track, tables, opts, _grid, out = _load(args, runs=4)
    cases = figure_races(track, tables, args.grid, not args.no_safety_layer, args.t0,
                         progress=not args.no_progress, n_be=opts["n_be"], n_tm=opts["n_tm"],
                         sc_reserve_laps=opts["sc_reserve_laps"])
    names = ["no_sc" if c["sc_start_lap"] is None
             else f"sc_{c['sc_start_lap']}_{c['sc_start_lap'] + 2}" for c in cases]
    lines = []
    with output_set(out, [f"fig_{n}.{e}" for n in names for e in ("png", "json")]) as tmp:
        for c, name in zip(cases, names, strict=True):
            times = ", ".join(f"{k} {v['race_time_s']:.1f} s" for k, v in c["races"].items())
            plot_race_comparison(c["races"], tmp[f"fig_{name}.png"],
                                 f"{c['paper_figure']} style: {c['scenario'].label()} ({times})")
            write_json(tmp[f"fig_{name}.json"], c["races"])
            lines.append(f"{out / f'fig_{name}.png'}: {times}")
    print("\n".join(lines))
    return 0


def run_generalise(args) -> int:
    from fe_strategy_ros.studies.paper import generalise, generalise_markdown

    track, tables, opts, _grid, out = _load(args, runs=args.n, members=GENERALISE_OUTPUTS)
    res = generalise(track, tables, args.n, args.seed, args.grid,
                     progress=not args.no_progress, n_be=opts["n_be"], n_tm=opts["n_tm"],
                     sc_reserve_laps=tuple(args.sc_reserve_laps))
    md = generalise_markdown(res)
    with output_set(out, GENERALISE_OUTPUTS) as tmp:
        write_json(tmp["generalise.json"], res)
        write_text(tmp["generalise.md"], md)
    sys.stdout.write(md)
    return 0
