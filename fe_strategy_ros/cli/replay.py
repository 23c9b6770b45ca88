"""``fe-strategy replay BAG``: what another strategist would have done with a recorded race.

Reads the race's conditions from the MCAP (track, T0, the SC laps as they happened), re-runs it
with ``--strategist`` offline (and with ``--graph`` through the ROS 2 graph too), and writes
DIR/replay.json (per-lap table, time won or lost, the clairvoyant DP bound), DIR/replay.md and
DIR/replay.png. Works on bags of ``fe-strategy race``, ``fe-strategy dp``, and on a recording of
``car_state`` alone (telemetry from elsewhere: pass ``--track`` if the bag names none).
"""

from __future__ import annotations

import sys
from pathlib import Path

from fe_strategy_ros.cli.args import HelpFormatter, print_table_warnings, reasons_table
from fe_strategy_ros.core.track import load_track, resolve_track_path
from fe_strategy_ros.core.validation import ConfigError, load_yaml_text
from fe_strategy_ros.io.bag import track_from_bag
from fe_strategy_ros.io.bag_reader import read_recording
from fe_strategy_ros.io.files import check_writable, output_set, write_json, write_text
from fe_strategy_ros.strategies import registry
from fe_strategy_ros.studies import replay as study

REPLAY_OUTPUTS = ("replay.json", "replay.md", "replay.png")


def register(sub) -> None:
    p = sub.add_parser(
        "replay", formatter_class=HelpFormatter,
        help="re-run a recorded race's conditions with another strategist, side by side",
        description=__doc__.split("\n\n", 1)[1])
    p.add_argument("bag", metavar="BAG", help="recording of the race: an MCAP file or a rosbag2 "
                                              "bag directory")
    p.add_argument("--strategist", default="sdp",
                   help=f"strategist of the replay ({', '.join(registry.names())})")
    p.add_argument("--params", default=None, metavar="YAML",
                   help="strategist parameter file (A-ECMS tables)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="strategist option, repeatable, e.g. penalty_s=300")
    p.add_argument("--track", default=None,
                   help="track YAML or name (default: the one recorded in the bag)")
    p.add_argument("--car", default=None, metavar="NAME",
                   help="the car to replay when the bag records a team (its namespace, e.g. "
                        "car2); refused with the list of cars when there are several and none "
                        "is named")
    p.add_argument("--graph", action="store_true",
                   help="also run the replay through the ROS 2 graph (plant, strategist, "
                        "recorder processes) and compare it with the offline replay")
    p.add_argument("--grid", default="paper", help="grid of the clairvoyant DP bound")
    p.add_argument("--out", default="out/replay", metavar="DIR", help="output folder")
    p.add_argument("--explain", action="store_true",
                   help="print the replay strategist's reason per lap")
    p.add_argument("--quiet", action="store_true", help="print only the summary")
    p.set_defaults(func=run)


def options_of(args) -> dict:
    opts = {"params": args.params} if args.params else {}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE")
        opts[key.strip()] = load_yaml_text(value, f"--set {item!r}")
    return opts


def load_recording(path: str, track_arg: str | None, car: str | None = None):
    """(track, track file or None, recorded race dict, race metadata record); every damage
    of the bag a ConfigError naming it (:mod:`fe_strategy_ros.io.bag_reader`)."""
    race, meta = read_recording(path, car)
    if track_arg is not None:
        return load_track(track_arg), resolve_track_path(track_arg), race, meta
    track = track_from_bag(path, meta)
    if track is None:
        raise ConfigError(f"bag = {path}: records no track (metadata "
                          f"{'fe_strategy_race'!r}); pass --track")
    return track, None, race, meta


def run(args) -> int:
    out = check_writable(args.out, "--out", folder=True, members=REPLAY_OUTPUTS)
    opts = options_of(args)
    track, track_file, recorded, meta = load_recording(args.bag, args.track,
                                                       getattr(args, "car", None))
    regs = study.rules_of(track, recorded)
    scen = study.conditions(track, recorded, regs)
    registry.builder(args.strategist).validate(opts)  # bad options: exit 2 before any work
    print_table_warnings("replay", [args.strategist], {args.strategist: opts}, track, regs)
    if args.graph and regs != track.regulations:
        raise ConfigError(f"--graph: the recording ran under {regs.name}, the track file "
                          f"under {track.regulations.name}; the graph runs the track file's "
                          f"rules: pass a track file with the race's regulations (--track)")
    notes: list[str] = []
    real = study.recorded_profile(track, meta, notes)  # the recorded real car, raced again
    for note in notes:
        print(f"fe-strategy replay: note: {note}", file=sys.stderr)
    car = None if real is None else study.draw_recorded(track, *real, regs)
    replayed = study.replay_offline(track, scen, args.strategist, opts, regs, car)
    dp = study.bound(track, scen, args.grid, regs, car)
    out.mkdir(parents=True, exist_ok=True)
    report = study.compare(track, scen, recorded, replayed, dp)
    report["bag"] = str(args.bag)
    if args.graph:
        report["graph"] = graph_replay(args, track, track_file, scen, opts, out, replayed,
                                       meta, real if car is not None else None)
    write_outputs(out, report, recorded, replayed, dp, track, scen)
    if not args.quiet:
        print(lap_table(report))
        if args.explain:
            print(reasons_table(replayed))
    print_summary(report)
    print(f"wrote {out}/replay.json, replay.md, replay.png")
    return 0


def graph_replay(args, track, track_file, scen, opts, out: Path, offline: dict,
                 meta: dict, real_car=None) -> dict:
    """The replay through the ROS graph; compared with the offline replay lap by lap.
    ``real_car``: the bag's car ``(CarProfile, seed)``, checked by ``recorded_profile``,
    written as OUT/car.yaml for the plant, drives it as it drives the offline replay."""
    from fe_strategy_ros.nodes.launcher import RaceConfig, run_race, strategist_node

    if track_file is None:  # the bag's own track: hand the nodes a file of it
        track_file = out / "track.yaml"
        write_text(track_file, meta["track_yaml"])
    node = strategist_node(args.strategist)[0]
    typed = registry.builder(args.strategist).validate(opts)  # ROS parameters are typed
    given = {k: typed[k] for k in opts if k != "params"}
    extra = {node: given} if given else {}
    car = {}
    if real_car is not None:  # the resolved profile as a file of this run (never the bag's)
        import yaml

        write_text(out / "car.yaml", yaml.safe_dump(real_car[0].as_dict(), sort_keys=False))
        car = {"car_profile": str(out / "car.yaml"), "seed": int(real_car[1])}
    res = run_race(RaceConfig(track=str(track_file), strategist=args.strategist,
                              t0_c=scen.t0_c, sc_periods=list(scen.sc_periods) or None, **car,
                              strategist_params=opts.get("params"),
                              record=out / "replay_graph.mcap", extra=extra,
                              logs_dir=out / "graph_logs"))
    if res.race is None:
        for err in res.errors:
            print(f"fe-strategy replay: error: {err}", file=sys.stderr)
        return {"ok": False, "errors": res.errors}
    graph_laps, offline_laps = res.race["lap_time_s"], offline["lap_time_s"]
    diff = (max(abs(a - b) for a, b in zip(graph_laps, offline_laps, strict=True))
            if len(graph_laps) == len(offline_laps) else float("inf"))  # inf: not the same race
    return {"ok": res.ok, "errors": res.errors, "race_time_s": res.race["race_time_s"],
            "feasible": res.race["feasible"], "mcap": str(out / "replay_graph.mcap"),
            "max_lap_time_diff_vs_offline_s": diff}


def write_outputs(out: Path, report, recorded, replayed, dp, track, scen) -> None:
    from fe_strategy_ros.io.plots import plot_races

    races = {f"recorded ({recorded.get('strategy') or 'bag'})": recorded,
             f"replay ({replayed['strategy']})": replayed}
    if dp["feasible"]:
        races["clairvoyant DP bound"] = dp
    with output_set(out, REPLAY_OUTPUTS) as tmp:  # one set: all three or none
        write_json(tmp["replay.json"], report)
        write_text(tmp["replay.md"], markdown(report))
        plot_races(races, tmp["replay.png"], f"What-if replay, {track.name}, {scen.label()}")


def lap_table(report: dict) -> str:
    head = (f"{'lap':>3} {'SC':>2} | {'BE':>6} {'TM':>5} {'AM':>2} {'lap s':>8} {'SOC':>6} | "
            f"{'BE':>6} {'TM':>5} {'AM':>2} {'lap s':>8} {'SOC':>6} | {'gain s':>8}")
    lines = [f"{'':7}| {'recorded: ' + report['recorded']['strategy']:<33}| "
             f"{'replay: ' + report['replay']['strategy']:<33}|", head]
    for r in report["laps"]:
        cells = [f"{r['lap']:>3} {'SC' if r['safety_car'] else '':>2}"]
        for t in ("recorded", "replay"):
            cells.append(f"{'(not run)':<33}" if r[t + "_lap_time_s"] is None else
                         f"{r[t + '_be_lap_kwh']:6.3f} {r[t + '_thermal_mode']:5.2f} "
                         f"{r[t + '_attack_mode']:>2d} {r[t + '_lap_time_s']:8.3f} "
                         f"{r[t + '_soc']:6.3f}")
        cells.append("" if r["replay_gain_s"] is None else f"{r['replay_gain_s']:8.3f}")
        lines.append(" | ".join(cells))
    return "\n".join(lines)


def markdown(report: dict) -> str:
    lines = [f"# What-if replay: {report['track']}, T0 = {report['t0_c']:g} C, SC "
             f"{report['sc_periods'] or 'none'}", "", report["verdict"], "",
             f"Bound: {report['bound']}.", "",
             "| race | strategist | laps | race time s | finished | gap to bound s | gap % |",
             "|---|---|---|---|---|---|---|"]
    for tag in ("recorded", "replay"):
        r = report[tag]
        lines.append(f"| {tag} | {r['strategy']} | {r['laps_run']} | {r['race_time_s']:.3f} | "
                     f"{r['feasible']} | "
                     f"{r.get('gap_to_bound_s', float('nan')):.3f} | "
                     f"{r.get('gap_to_bound_pct', float('nan')):.3f} |")
    dp = report["dp"]
    lines.append(f"| bound | {dp['strategy']} | {dp['laps_run']} | "
                 f"{dp['race_time_s']:.3f} | {dp['feasible']} | 0 | 0 |")
    lines += ["", "```", lap_table(report), "```", ""]
    return "\n".join(lines)


def print_summary(report: dict) -> None:
    for tag in ("recorded", "replay"):
        r = report[tag]
        gap = (f", {r['gap_to_bound_s']:+.3f} s ({r['gap_to_bound_pct']:+.3f} %) vs bound"
               if "gap_to_bound_s" in r else
               f", {r['laps_vs_bound']:+d} laps vs bound" if "laps_vs_bound" in r else "")
        status = "finished" if r["feasible"] else f"DID NOT FINISH ({r['infeasible_reason']})"
        print(f"{tag:>8}: {r['strategy'] or '?'}: {r['laps_run']} laps, {r['race_time_s']:.3f} s, "
              f"{status}{gap}")
    dp = report["dp"]
    print("   bound: clairvoyant DP (mu_SC = 1): "
          + (f"{dp['race_time_s']:.3f} s" if dp["feasible"] else dp["infeasible_reason"]))
    print(report["verdict"])
    if "graph" in report:
        g = report["graph"]
        print("graph replay: " + (f"{g['race_time_s']:.3f} s, max lap-time difference vs "
                                  f"offline {g['max_lap_time_diff_vs_offline_s']:.2e} s"
                                  if g.get("race_time_s") is not None else
                                  f"failed: {g['errors']}"))
