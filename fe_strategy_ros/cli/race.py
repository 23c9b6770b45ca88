"""``fe-strategy race`` (and ``fe-race``): one race through the ROS 2 graph, three processes.

Defaults: Marrakesh, T0 = 30 C, no safety car, the A-ECMS strategist with the shipped tables
(config/aecms_marrakesh.yaml), lockstep pacing, recording to out/race.mcap, JSON to
out/race.json. This is what ``bash tools/dev.sh race`` runs.
"""

from __future__ import annotations

import argparse
import sys

from fe_strategy_ros.cli.args import (
    DEFAULT_TRACK,
    parse_sc,
    per_lap_table,
    summary_line,
)
from fe_strategy_ros.io.bag import check_bag_target
from fe_strategy_ros.io.files import write_json
from fe_strategy_ros.io.messages import sc_periods_of
from fe_strategy_ros.nodes.launcher import RaceConfig, run_race


def register(sub) -> None:
    p = sub.add_parser(
        "race", help="run a race through the ROS 2 graph (plant, strategist, recorder)",
        description="Start plant_simulator, a strategist and mcap_recorder as separate ROS 2 "
                    "processes on a private domain (loopback only), run one race, print it "
                    "per lap, write the MCAP recording and a JSON summary.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--track", default=DEFAULT_TRACK,
                   help="track YAML, or a name in config/tracks/")
    p.add_argument("--t0", type=float, default=None, metavar="C",
                   help="initial battery temperature T0 [C] (default: params file, 30)")
    p.add_argument("--sc", type=parse_sc, action="append", default=[], metavar="START:LAPS",
                   help="safety-car period, repeatable: e.g. --sc 15:3 = SC on laps 15-17")
    p.add_argument("--random-sc", action="store_true",
                   help="draw the SC periods from the random scenario model (--seed)")
    p.add_argument("--seed", type=int, default=None, help="seed of --random-sc")
    p.add_argument("--pacing", choices=("lockstep", "timed"), default="lockstep",
                   help="lockstep: next lap as soon as the command arrives; timed: laps take "
                        "lap_time / time_scale wall seconds and /clock is published")
    p.add_argument("--time-scale", type=float, default=None,
                   help="timed pacing: sim seconds per wall second (default: params file, 50)")
    p.add_argument("--strategist", default="aecms",
                   help="aecms, or any registered strategy name (baseline, dp_policy, ...)")
    p.add_argument("--params", default=None, metavar="YAML",
                   help="strategist parameter file (default for aecms: "
                        "config/aecms_marrakesh.yaml)")
    p.add_argument("--race-params", default=None, metavar="YAML",
                   help="params file of the three nodes (default: the package's "
                        "config/race_params.yaml)")
    p.add_argument("--command-timeout", type=float, default=None, metavar="S",
                   help="plant: wait this long for a command, then fallback")
    p.add_argument("--fallback", choices=("baseline", "safe"), default=None,
                   help="plant's fallback policy when no command came in time")
    p.add_argument("--record", default="out/race.mcap", metavar="PATH",
                   help="recording of the race: PATH.mcap = one MCAP file; any other PATH = a "
                        "rosbag2 bag directory (PATH/<name>_0.mcap + metadata.yaml)")
    p.add_argument("--json", default="out/race.json", metavar="PATH",
                   help="race summary JSON (the simulate --json keys + fallback_laps, "
                        "decision_time_s)")
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="give up after this many seconds (default: 120 + race duration)")
    p.add_argument("--logs", default=None, metavar="DIR",
                   help="keep the nodes' logs and the generated params file here")
    p.add_argument("--quiet", action="store_true", help="print only the summary")
    p.set_defaults(func=run)


def config_from_args(args) -> RaceConfig:
    return RaceConfig(
        track=args.track, strategist=args.strategist, t0_c=args.t0,
        sc_periods=sorted(args.sc) or None, random_sc=args.random_sc, seed=args.seed,
        pacing=args.pacing, time_scale=args.time_scale,
        command_timeout_s=args.command_timeout, fallback_policy=args.fallback,
        race_params=args.race_params, strategist_params=args.params, record=args.record,
        timeout_s=args.timeout, logs_dir=args.logs)


def run(args) -> int:
    check_bag_target(args.record)  # refuse a bad bag folder before starting any node
    cfg = config_from_args(args)
    out = run_race(cfg)
    for err in out.errors:
        print(f"fe-strategy race: error: {err}", file=sys.stderr)
    for name, log in out.logs.items():
        if out.exit_codes.get(name) not in (0, None) or (out.errors and not out.race):
            tail = open(log, errors="replace").read().splitlines()[-15:]
            print(f"--- last lines of {name} ({log}):", file=sys.stderr)
            print("\n".join(tail), file=sys.stderr)
    race = out.race
    if race is None:
        return 1
    race.update(sc_periods=sc_periods_of(race["safety_car"]), mcap=str(args.record),
                wall_time_s=out.wall_s, exit_codes=out.exit_codes)
    if not args.quiet:
        dec = [("-" if d is None else f"{d * 1e3:.3f}") for d in race["decision_time_s"]]
        flags = [f"{f:d}" if f else "" for f in race["command_flags"]]
        print(f"{race['strategy'] or args.strategist} through the ROS graph "
              f"({args.pacing}), T0={race['t0_c']:g}C SC={race['sc_periods'] or 'none'}")
        print(per_lap_table(race, {"flags": flags, "dec ms": dec}))
        if race["fallback_laps"]:
            print(f"fallback laps: {race['fallback_laps']}")
    print(summary_line(race))
    print(f"race time {race['race_time_s']:.3f} s; graph wall time {out.wall_s:.2f} s; "
          f"recording {args.record}")
    if args.json:
        write_json(args.json, race)
    if not out.ok:
        return 1
    return 0 if race["feasible"] else 1
