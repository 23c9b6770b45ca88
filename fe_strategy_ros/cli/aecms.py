"""``fe-strategy calibrate | table3 | figures | generalise``: A-ECMS tools (paper sections 4-5)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from fe_strategy_ros.cli.args import add_backend_args, add_track_arg, require_positive
from fe_strategy_ros.core import resources
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.io.files import write_json, write_text

DEFAULT_PARAMS = None  # the shipped tables: resources.default_aecms_params()


def _params_arg(p) -> None:
    p.add_argument("--params", default=DEFAULT_PARAMS,
                   help="A-ECMS parameter file (ROS 2 params YAML written by calibrate)")
    p.add_argument("--grid", default="paper", help="DP grid preset or BE,SOC,T,TM")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_track_arg(p)


def register(sub) -> None:
    fmt = argparse.ArgumentDefaultsHelpFormatter
    p = sub.add_parser(
        "calibrate", formatter_class=fmt,
        help="PSO calibration of the A-ECMS equivalence-factor tables (section 4.2)",
        description="Calibrate the 250 values of the s_SOC / s_T tables by particle swarm "
                    "optimisation over the 12 paper scenarios (Table 2 parameters by default). "
                    "Ctrl-C saves a checkpoint; --resume continues from it.")
    add_track_arg(p)
    p.add_argument("--swarm", type=require_positive, default=5000, help="swarm size")
    p.add_argument("--iters", type=require_positive, default=25,
                   help="iterations (iteration 1 = the random initial swarm)")
    p.add_argument("--seed", type=int, default=0, help="seed of the numpy Generator")
    p.add_argument("--inertia", type=float, default=1.0)
    p.add_argument("--inertia-damp", type=float, default=1.0, help="inertia *= this per iter")
    p.add_argument("--cognitive", type=float, default=5.0)
    p.add_argument("--social", type=float, default=2.0)
    p.add_argument("--vmax-frac", type=float, default=0.2,
                   help="velocity clamp as a fraction of each coordinate's range")
    p.add_argument("--s-t-max", type=float, default=0.5, help="upper bound of s_T")
    p.add_argument("--chunk", type=require_positive, default=250,
                   help="particles simulated per batch (memory bound)")
    p.add_argument("--no-safety-layer", action="store_true",
                   help="calibrate without the safety layer (paper-faithful)")
    p.add_argument("--weighted", action="store_true",
                   help="cost = mu_SC-weighted race cost (eq. 3) instead of race time")
    p.add_argument("--flat-penalty", action="store_true",
                   help="infeasible race = flat 1e5 s (paper) instead of 1e5 x (1 + violation)")
    p.add_argument("--tracks", default=None, metavar="A,B,...",
                   help="calibrate several tracks in one call (names or YAMLs); --out is "
                        "then a folder receiving aecms_<track>.yaml (+ history, png, "
                        "checkpoint) per track")
    add_backend_args(p, workers=1)
    p.add_argument("--out", required=True, help="parameter file to write (.yaml); a folder "
                                                "with --tracks")
    p.add_argument("--checkpoint", default=None, help="checkpoint .npz (default OUT.ckpt.npz)")
    p.add_argument("--resume", action="store_true", help="resume from the checkpoint")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run_calibrate)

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
    p.add_argument("--no-safety-layer", action="store_true")
    p.add_argument("--t0", type=float, default=26.0, help="initial battery temperature [C]")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=run_figures)

    p = sub.add_parser("generalise", formatter_class=fmt,
                       help="A-ECMS tables on N seeded random scenarios vs the DP optimum")
    _params_arg(p)
    p.add_argument("--n", type=require_positive, default=200, help="number of scenarios")
    p.add_argument("--sc-reserve-laps", type=int, action="append", default=[], metavar="R",
                   help="also evaluate the safety layer with an R-lap SC energy reserve "
                        "(repeatable)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=run_generalise)


def _calibrate_targets(args) -> list[tuple[str, str]]:
    """(track, params path) per track: ``--track`` -> ``--out``; ``--tracks`` -> a folder."""
    if not args.tracks:
        return [(args.track, args.out)]
    names = [t.strip() for t in args.tracks.split(",") if t.strip()]
    if not names or len(set(names)) != len(names):
        raise ConfigError(f"tracks = {args.tracks!r}: expected distinct comma-separated track "
                          f"names or YAML files")
    if args.checkpoint:
        raise ConfigError(f"checkpoint = {args.checkpoint!r}: one file cannot hold several "
                          f"tracks; with --tracks each track's checkpoint sits in --out")
    return [(t, str(Path(args.out) / f"aecms_{Path(t).stem}.yaml")) for t in names]


def run_calibrate(args) -> int:
    from fe_strategy_ros.io.files import save_params
    from fe_strategy_ros.io.plots import plot_history
    from fe_strategy_ros.solvers.pso import PsoConfig
    from fe_strategy_ros.studies.backend import make_backend
    from fe_strategy_ros.studies.calibrate import calibrate

    cfg = PsoConfig(swarm=args.swarm, iters=args.iters, inertia=args.inertia,
                    inertia_damp=args.inertia_damp, cognitive=args.cognitive,
                    social=args.social, vmax_frac=args.vmax_frac, chunk=args.chunk)
    targets = [(load_track(t), t, out) for t, out in _calibrate_targets(args)]  # all first
    with make_backend(args.cluster, args.workers) as backend:
        for track, track_file, out in targets:
            res = calibrate(track, track_file, out, cfg, args.seed,
                            safety_layer=not args.no_safety_layer, weighted=args.weighted,
                            resume=args.resume, checkpoint=args.checkpoint,
                            progress=not args.no_progress, s_t_max=args.s_t_max,
                            graded=not args.flat_penalty,
                            backend=backend if backend.workers > 1 or args.cluster else None)
            save_params(res["out"], res["tables"], safety_layer=True,
                        track_file=res["track_file"], header=res["header"], n_be=res["n_be"],
                        n_tm=res["n_tm"])
            write_json(res["history"], res["history_data"])
            plot_history(res["history_data"]["iterations"], res["png"])
            print(f"{track.name}: best J_PSO {res['best_cost_s']:.3f} s in {res['wall_s']:.1f} "
                  f"s; wrote {res['out']}, {res['history']}, {res['png']}")
    return 0


def _load(args):
    from fe_strategy_ros.strategies.aecms.params import load_params

    tables, opts = load_params(args.params or resources.default_aecms_params())
    return load_track(args.track), tables, opts


def run_table3(args) -> int:
    from fe_strategy_ros.io.plots import plot_table3
    from fe_strategy_ros.studies.paper import table3, table3_markdown

    track, tables, opts = _load(args)
    res = table3(track, tables, args.grid, safety_layer=not args.no_safety_layer,
                 progress=not args.no_progress, n_be=opts["n_be"], n_tm=opts["n_tm"],
                 sc_reserve_laps=opts["sc_reserve_laps"])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    keys = ("t0_c", "sc_start_lap", "sc_laps", "dp_race_time_s", "aecms_race_time_s", "gap_pct",
            "feasible")
    rows = [{k: r[k] for k in keys} | {k: v for k, v in r.items() if k not in keys}
            for r in res["rows"]]
    write_json(out / "table3.json", rows)
    md = table3_markdown(res)
    write_text(out / "table3.md", md)
    sel = "on" if not args.no_safety_layer else "off"
    plot_table3(res["rows"], [r["paper_gap_pct"] for r in res["rows"]], out / "table3.png",
                f"A-ECMS vs DP, safety layer {sel}")
    sys.stdout.write(md)
    return 0


def run_figures(args) -> int:
    from fe_strategy_ros.io.plots import plot_race_comparison
    from fe_strategy_ros.studies.paper import figure_races

    track, tables, opts = _load(args)
    cases = figure_races(track, tables, args.grid, not args.no_safety_layer, args.t0,
                         progress=not args.no_progress, n_be=opts["n_be"], n_tm=opts["n_tm"],
                         sc_reserve_laps=opts["sc_reserve_laps"])
    out = Path(args.out)
    for c in cases:
        s = c["sc_start_lap"]
        name = "no_sc" if s is None else f"sc_{s}_{s + 2}"
        times = ", ".join(f"{k} {v['race_time_s']:.1f} s" for k, v in c["races"].items())
        plot_race_comparison(c["races"], out / f"fig_{name}.png",
                             f"{c['paper_figure']} style: {c['scenario'].label()} ({times})")
        write_json(out / f"fig_{name}.json", c["races"])
        print(f"{out / f'fig_{name}.png'}: {times}")
    return 0


def run_generalise(args) -> int:
    from fe_strategy_ros.studies.paper import generalise, generalise_markdown

    track, tables, opts = _load(args)
    res = generalise(track, tables, args.n, args.seed, args.grid,
                     progress=not args.no_progress, n_be=opts["n_be"], n_tm=opts["n_tm"],
                     sc_reserve_laps=tuple(args.sc_reserve_laps))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "generalise.json", res)
    md = generalise_markdown(res)
    write_text(out / "generalise.md", md)
    sys.stdout.write(md)
    return 0
