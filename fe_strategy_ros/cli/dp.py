"""``fe-strategy dp``, ``dp-sweep`` and ``fit``: the offline clairvoyant optimum (section 3)."""

from __future__ import annotations

import argparse
import datetime as dt
import sys
from pathlib import Path

from fe_strategy_ros.cli.args import (
    HelpFormatter,
    add_force_arg,
    add_overwrite_shipped_arg,
    add_regulations_arg,
    add_scenario_args,
    add_track_arg,
    dp_cost_guard,
    float_arg,
    int_arg,
    int_list,
    parse_grid,
    parse_sc,
    per_lap_table,
    refuse_shipped,
    summary_line,
    track_and_scenario,
)
from fe_strategy_ros.core.scenarios import T0_RANGE_C, Scenario, paper_scenarios
from fe_strategy_ros.core.track import load_track, resolve_track_path, track_metadata
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.io.files import check_writable, output_set, save_track, write_json
from fe_strategy_ros.solvers.dp import GRID_PRESETS, solve
from fe_strategy_ros.strategies.dp_policy import clairvoyant_race

FMT = HelpFormatter
#: one run's output set; race.mcap is the single-file recording of older versions (removed)
DP_OUTPUTS = ["result.json", "race.png", "race", "race.mcap"]
DP_FOLDERS = ("race",)
SWEEP_OUTPUTS = ["sweep.csv", "sweep.png"]


def register(sub) -> None:
    p = sub.add_parser(
        "dp", formatter_class=FMT, help="clairvoyant DP optimum of one race",
        description="Solve eq. 3 by dynamic programming with the SC laps known in advance, "
                    "re-simulate the optimal controls through the plant, and write "
                    "DIR/result.json, DIR/race.png and DIR/race/ (a rosbag2 bag: race_0.mcap + "
                    "metadata.yaml) together. Exit code 1 when "
                    "the scenario is infeasible (the reason names the constraint; nothing is "
                    "written, earlier outputs stay). The memory and time are estimated first; "
                    "past 4 GiB or 10 min the run is refused unless --force.")
    add_track_arg(p)
    add_regulations_arg(p)
    add_scenario_args(p)
    p.add_argument("--grid", default="paper",
                   help=f"preset ({', '.join(GRID_PRESETS)}) or BE,SOC,T,TM point counts")
    p.add_argument("--out", default="out/dp", metavar="DIR", help="output folder")
    p.add_argument("--quiet", action="store_true", help="print only the summary")
    add_force_arg(p)
    p.set_defaults(func=run_dp)

    s = sub.add_parser(
        "dp-sweep", formatter_class=FMT, help="DP grid sensitivity (paper Fig. 3): CSV + PNG",
        description="Race time and compute time of the DP over the paper's grid sweep "
                    "(BE points x T points, SOC = 10 x BE, TM = ceil(T/5)).")
    add_track_arg(s)
    s.add_argument("--t0", type=float_arg(*T0_RANGE_C), default=30.0,
                   help="T0 [C] (paper's DP case: 30)")
    s.add_argument("--sc", default="15:3", help="SC period START:LAPS, or 'none'")
    s.add_argument("--be-points", default="6,11,16,21,26,31", help="BE point counts")
    s.add_argument("--temp-points", default="11,21,31,41,51,61,71,81,91,101",
                   help="T point counts")
    s.add_argument("--out", default="out/dp-sweep", metavar="DIR", help="output folder")
    add_force_arg(s)
    s.set_defaults(func=run_sweep)

    f = sub.add_parser(
        "fit", formatter_class=FMT,
        help="refit the reconstructed lap-time table, T_rise and mu_SC to Table 3",
        description="Nelder-Mead fit of f = a + b/BE + c_tm*TM, T_rise and mu_SC so that our "
                    "DP reproduces the DP column of the paper's Table 3 (12 cells), with the "
                    "paper's two anchors as soft penalties. Writes the fitted track YAML and "
                    "a JSON report.")
    add_track_arg(f)
    f.add_argument("--grid", default="paper", help="DP grid used inside the fit")
    f.add_argument("--max-evals", type=int_arg(1, 100000), default=150,
                   help="objective evaluations")
    f.add_argument("--out", default=None, metavar="YAML",
                   help="fitted track file (default: out/fit/<track name>.yaml; never a shipped "
                        "file unless --overwrite-shipped)")
    f.add_argument("--report", default="out/fit/fit_report.json", help="JSON report")
    add_overwrite_shipped_arg(f)
    add_force_arg(f)
    f.set_defaults(func=run_fit)


def _dp_progress(est, enabled: bool, laps: int, desc: str = "DP backward"):
    """A per-lap progress bar for solves estimated to take more than a few seconds."""
    if not enabled or est.time_s < 5.0:
        return None, None
    from tqdm import tqdm

    bar = tqdm(total=laps, desc=desc, unit="lap")
    return bar, lambda done: bar.update(done - bar.n)


def run_dp(args) -> int:
    track, scen = track_and_scenario(args)
    grid = parse_grid(args.grid)
    out = check_writable(args.out, "--out", folder=True,
                         members=[n for n in DP_OUTPUTS if n not in DP_FOLDERS])
    est = dp_cost_guard(track, [scen], grid, args.force, value=args.grid)
    bar, progress = _dp_progress(est, not args.quiet, track.laps)
    print(f"{track.name}: {scen.label()}, DP grid {grid.label()} ({est.label()})", flush=True)
    res = solve(track, scen, grid, progress=progress, keep_tables=True)
    if bar is not None:
        bar.close()
    if not res.feasible:
        print(f"infeasible: {res.reason}", file=sys.stderr)
        print(f"nothing written: the previous outputs in {out} (if any) are untouched",
              file=sys.stderr)
        return 1
    result = {"track": track.name, "t0_c": scen.t0_c,
              "sc_periods": [list(p) for p in scen.sc_periods], **res.summary()}
    race = res.log.race(0)
    if track.regulations.is_paper and not scen.fcy_periods:  # reasons: the fixed-lap loop's
        race["reasons"] = clairvoyant_race(track, scen, res.tables).race(0)["reasons"]
    result.update({k: v for k, v in race.items() if k not in result})
    if not args.quiet:
        print(per_lap_table(race))
    print(summary_line(race))
    print(f"DP value {res.value_s:.3f} s vs re-simulated weighted cost {res.weighted_cost_s:.3f} s "
          f"(gap {res.resim_gap_pct:.4f} %), compute {res.compute_time_s:.3f} s")
    written = _write_dp_set(out, track, scen, race, result, args.track)
    print(f"wrote {out}/" + ", ".join(written))
    return 0


def _write_dp_set(out: Path, track, scen, race: dict, result: dict,
                  track_file: str) -> list[str]:
    """result.json, race.png and the race/ bag of one run, renamed into place together."""
    from fe_strategy_ros.io.plots import plot_races

    with output_set(out, DP_OUTPUTS) as paths:
        write_json(paths["result.json"], result)
        plot_races({"DP": race}, paths["race.png"], f"DP optimum, {track.name}, {scen.label()}")
        try:
            from fe_strategy_ros.io.bag import write_race_mcap

            write_race_mcap(paths["race"], track, race, strategist="dp",  # rosbag2 bag dir
                            track_file=resolve_track_path(track_file))
        except ImportError as exc:  # no ROS message support in this environment
            print(f"note: race bag not written ({exc}); an older one is removed",
                  file=sys.stderr)
        return [n for n in DP_OUTPUTS if paths[n].exists()]


def run_sweep(args) -> int:
    from tqdm import tqdm

    from fe_strategy_ros.io.files import write_csv
    from fe_strategy_ros.io.plots import plot_sweep
    from fe_strategy_ros.solvers.dp import cost
    from fe_strategy_ros.studies.dp_sweep import paper_sweep_grids
    from fe_strategy_ros.studies.dp_sweep import run_sweep as sweep

    track = load_track(args.track)
    try:
        periods = () if args.sc == "none" else (parse_sc(args.sc),)
        scen = Scenario(args.t0, periods).validate(track.laps)
    except (argparse.ArgumentTypeError, ConfigError) as exc:
        raise ConfigError(f"--sc/--t0: {exc} (or 'none')") from None
    grids = paper_sweep_grids(int_list(args.be_points, "--be-points", 2),
                              int_list(args.temp_points, "--temp-points", 2))
    out = check_writable(args.out, "--out", folder=True, members=SWEEP_OUTPUTS)
    ests = [cost.estimate(track, scen, g) for g in grids]
    cost.check(cost.Cost(max(e.memory_bytes for e in ests), sum(e.time_s for e in ests),
                         len(ests)), args.force, "--be-points/--temp-points",
               f"{args.be_points} x {args.temp_points}")
    rows = sweep(track, scen, grids, progress=lambda g: tqdm(g, desc="dp-sweep", unit="grid"))
    with output_set(out, SWEEP_OUTPUTS) as paths:
        write_csv(paths["sweep.csv"], rows)
        plot_sweep(rows, paths["sweep.png"],
                   f"DP grid sensitivity, {track.name}, {scen.label()}")
    print(f"{'BE':>3} {'SOC':>4} {'T':>4} {'TM':>3} {'race s':>9} {'CT s':>7}")
    for r in rows:
        print(f"{r['n_be']:>3} {r['n_soc']:>4} {r['n_temp']:>4} {r['n_tm']:>3} "
              f"{r['race_time_s']:9.2f} {r['compute_time_s']:7.3f}")
    print(f"wrote {out}/sweep.csv, sweep.png")
    return 0


def run_fit(args) -> int:
    from tqdm import tqdm

    from fe_strategy_ros.core.reconstruct import LapTimeModel
    from fe_strategy_ros.studies.fit import PAPER_DP_S, FitParams, fit

    track = load_track(args.track)
    grid = parse_grid(args.grid)
    out = args.out or Path("out/fit") / f"{track.name}.yaml"
    refuse_shipped(out, "--out", args.overwrite_shipped)
    refuse_shipped(args.report, "--report", args.overwrite_shipped)
    out = check_writable(out, "--out")
    check_writable(args.report, "--report")
    est = dp_cost_guard(track, paper_scenarios(), grid, args.force,
                        runs=args.max_evals * len(paper_scenarios()), value=args.grid)
    print(f"fit {track.name} to Table 3's DP column, grid {grid.label()}, {args.max_evals} "
          f"evaluations: {est.label()}; writes {out}", flush=True)
    meta = track_metadata(args.track, "reconstruction") or {}
    model = _reconstruction_model(LapTimeModel, meta)
    start = FitParams.from_track(track, model)
    bar = tqdm(total=args.max_evals, desc="fit", unit="eval")

    def progress(n, val):
        bar.update(1)
        bar.set_postfix(loss=f"{val:.4f}")

    best, terms = fit(track, start, grid, args.max_evals, progress)
    bar.close()
    fitted = best.apply(track)
    cells = [{"scenario": s, "paper_dp_s": p, "ours_dp_s": o, "err_pct": e * 100}
             for s, p, o, e in zip(_labels(), PAPER_DP_S, terms["dp_s"], terms["rel_err"],
                                   strict=True)]
    report = {"params": best.__dict__, "loss": terms["loss"], "grid": args.grid,
              "evaluations": terms["evaluations"], "sc_anchor_s": terms["sc_anchor_s"],
              "table_mean_s": terms["table_mean_s"], "cells": cells}
    write_json(args.report, report)
    header = (f"Track {track.name}. lap_time_table, temp_rise_c_per_lap and "
              f"safety_car.weight_before are RECONSTRUCTED:\n"
              f"fitted {dt.date.today()} by 'fe-strategy fit --grid {args.grid}' so that our DP "
              f"reproduces the DP column of Table 3\n(Anselma 2022); max cell error "
              f"{max(abs(c['err_pct']) for c in cells):.2f} %. See docs/model.md.")
    extra = {"reconstruction": {
        "form": "lap_time_s = a_s + b_s_kwh / be_lap_kwh + c_tm_s * thermal_mode",
        "a_s": round(best.a_s, 6), "b_s_kwh": round(best.b_s_kwh, 6),
        "c_tm_s": round(best.c_tm_s, 6), "fitted_to": "Anselma 2022 Table 3, DP column",
        "loss": round(float(terms["loss"]), 6), "grid": args.grid}}
    save_track(fitted, out, header, extra)
    for c in cells:
        print(f"{c['scenario']:<18} paper {c['paper_dp_s']:8.1f}  ours {c['ours_dp_s']:8.1f}  "
              f"{c['err_pct']:+.2f} %")
    print(f"params {best}\nwrote {out} and {args.report}")
    return 0


def _labels() -> list[str]:
    return [s.label() for s in paper_scenarios()]


def _reconstruction_model(model_cls, meta):
    """The lap-time model of a track file's ``reconstruction`` block, validated."""
    from fe_strategy_ros.core.validation import number

    if not isinstance(meta, dict):
        raise ConfigError(f"reconstruction = {meta!r}: expected a mapping")
    return model_cls(**{k: number(meta[k], f"reconstruction.{k}", -1e4, 1e4)
                        for k in ("a_s", "b_s_kwh", "c_tm_s") if k in meta})
