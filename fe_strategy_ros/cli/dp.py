"""``fe-strategy dp``, ``dp-sweep`` and ``fit``: the offline clairvoyant optimum (section 3)."""

from __future__ import annotations

import argparse
import datetime as dt
import sys
from pathlib import Path

from fe_strategy_ros.cli.args import (
    add_regulations_arg,
    add_scenario_args,
    add_track_arg,
    per_lap_table,
    summary_line,
    track_and_scenario,
)
from fe_strategy_ros.core.scenarios import Scenario
from fe_strategy_ros.core.track import load_track, track_metadata
from fe_strategy_ros.io.files import save_track, write_json
from fe_strategy_ros.solvers.dp import GRID_PRESETS, DPGrid, solve

FMT = argparse.ArgumentDefaultsHelpFormatter


def register(sub) -> None:
    p = sub.add_parser(
        "dp", formatter_class=FMT, help="clairvoyant DP optimum of one race",
        description="Solve eq. 3 by dynamic programming with the SC laps known in advance, "
                    "re-simulate the optimal controls through the plant, and write "
                    "DIR/result.json, DIR/race.mcap and DIR/race.png. Exit code 1 when the "
                    "scenario is infeasible (the reason names the constraint).")
    add_track_arg(p)
    add_regulations_arg(p)
    add_scenario_args(p)
    p.add_argument("--grid", default="paper",
                   help=f"preset ({', '.join(GRID_PRESETS)}) or BE,SOC,T,TM point counts")
    p.add_argument("--out", default="out/dp", metavar="DIR", help="output folder")
    p.add_argument("--quiet", action="store_true", help="print only the summary")
    p.set_defaults(func=run_dp)

    s = sub.add_parser(
        "dp-sweep", formatter_class=FMT, help="DP grid sensitivity (paper Fig. 3): CSV + PNG",
        description="Race time and compute time of the DP over the paper's grid sweep "
                    "(BE points x T points, SOC = 10 x BE, TM = ceil(T/5)).")
    add_track_arg(s)
    s.add_argument("--t0", type=float, default=30.0, help="T0 [C] (paper's DP case: 30)")
    s.add_argument("--sc", default="15:3", help="SC period START:LAPS, or 'none'")
    s.add_argument("--be-points", default="6,11,16,21,26,31", help="BE point counts")
    s.add_argument("--temp-points", default="11,21,31,41,51,61,71,81,91,101",
                   help="T point counts")
    s.add_argument("--out", default="out/dp-sweep", metavar="DIR", help="output folder")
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
    f.add_argument("--max-evals", type=int, default=150, help="objective evaluations")
    f.add_argument("--out", default=None, metavar="YAML",
                   help="fitted track file (default: overwrite --track)")
    f.add_argument("--report", default="out/fit/fit_report.json", help="JSON report")
    f.set_defaults(func=run_fit)


def run_dp(args) -> int:
    track, scen = track_and_scenario(args)
    grid = DPGrid.parse(args.grid)
    res = solve(track, scen, grid)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = {"track": track.name, "t0_c": scen.t0_c,
              "sc_periods": [list(p) for p in scen.sc_periods], **res.summary()}
    print(f"{track.name}: {scen.label()}, DP grid {grid.label()}")
    if not res.feasible:
        write_json(out / "result.json", result)
        print(f"infeasible: {res.reason}", file=sys.stderr)
        return 1
    race = res.log.race(0)
    result.update({k: v for k, v in race.items() if k not in result})
    write_json(out / "result.json", result)
    if not args.quiet:
        print(per_lap_table(race))
    print(summary_line(race))
    print(f"DP value {res.value_s:.3f} s vs re-simulated weighted cost {res.weighted_cost_s:.3f} s "
          f"(gap {res.resim_gap_pct:.4f} %), compute {res.compute_time_s:.3f} s")
    from fe_strategy_ros.io.plots import plot_races

    plot_races({"DP": race}, out / "race.png", f"DP optimum, {track.name}, {scen.label()}")
    try:
        from fe_strategy_ros.io.bag import write_race_mcap
    except ImportError as exc:  # recorder module not installed
        print(f"note: race.mcap not written ({exc})", file=sys.stderr)
    else:
        write_race_mcap(out / "race.mcap", track, race, strategist="dp")
    print(f"wrote {out}/result.json, race.png" +
          (", race.mcap" if (out / "race.mcap").exists() else ""))
    return 0


def run_sweep(args) -> int:
    from tqdm import tqdm

    from fe_strategy_ros.cli.args import parse_sc
    from fe_strategy_ros.io.files import write_csv
    from fe_strategy_ros.io.plots import plot_sweep
    from fe_strategy_ros.studies.dp_sweep import paper_sweep_grids
    from fe_strategy_ros.studies.dp_sweep import run_sweep as sweep

    track = load_track(args.track)
    periods = () if args.sc == "none" else (parse_sc(args.sc),)
    scen = Scenario(args.t0, periods).validate(track.laps)
    grids = paper_sweep_grids([int(x) for x in args.be_points.split(",")],
                              [int(x) for x in args.temp_points.split(",")])
    rows = sweep(track, scen, grids, progress=lambda g: tqdm(g, desc="dp-sweep", unit="grid"))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "sweep.csv", rows)
    plot_sweep(rows, out / "sweep.png", f"DP grid sensitivity, {track.name}, {scen.label()}")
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
    meta = track_metadata(args.track, "reconstruction") or {}
    model = LapTimeModel(**{k: meta[k] for k in ("a_s", "b_s_kwh", "c_tm_s") if k in meta})
    start = FitParams.from_track(track, model)
    bar = tqdm(total=args.max_evals, desc="fit", unit="eval")

    def progress(n, val):
        bar.update(1)
        bar.set_postfix(loss=f"{val:.4f}")

    best, terms = fit(track, start, args.grid, args.max_evals, progress)
    bar.close()
    fitted = best.apply(track)
    out = Path(args.out or args.track)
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
    from fe_strategy_ros.core.scenarios import paper_scenarios

    return [s.label() for s in paper_scenarios()]
