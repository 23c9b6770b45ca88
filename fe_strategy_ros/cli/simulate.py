"""``fe-strategy simulate``: one race through the plant model with a named strategy."""

from __future__ import annotations

import sys

from fe_strategy_ros.cli.args import (
    DeprecatedAlias,
    HelpFormatter,
    add_force_arg,
    add_regulations_arg,
    add_scenario_args,
    add_track_arg,
    per_lap_table,
    policy_cost_guard,
    scenario_laps,
    summary_line,
    track_and_scenario,
)
from fe_strategy_ros.cli.car_args import add_car_args, car_from_args, car_lines
from fe_strategy_ros.core.race import simulate
from fe_strategy_ros.core.scenarios import ScenarioBatch
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.io.files import check_writable, write_json
from fe_strategy_ros.strategies import registry


def register(sub) -> None:
    p = sub.add_parser(
        "simulate", help="simulate one race with a strategy (no ROS), print it per lap",
        description="Simulate one race lap by lap through the reduced-order plant model "
                    "(Table 1, eq. 1-2) under a strategy that sees only the current state.",
        formatter_class=HelpFormatter)
    add_track_arg(p)
    add_regulations_arg(p)
    add_scenario_args(p)
    add_car_args(p)
    p.add_argument("--strategist", default="baseline",
                   help=f"strategist name ({', '.join(registry.names())})")
    p.add_argument("--strategy", action=DeprecatedAlias, dest="strategist", new="--strategist")
    p.add_argument("--params", default=None,
                   help="parameter file for strategies that need one (A-ECMS tables)")
    p.add_argument("--no-safety-layer", action="store_true",
                   help="A-ECMS only: run the paper-faithful controller without the safety layer")
    p.add_argument("--allow-track-mismatch", action="store_true",
                   help="A-ECMS only: use tables calibrated for another track (a warning is "
                        "printed and written to the JSON)")
    p.add_argument("--json", default=None, metavar="PATH", help="write the race as JSON here")
    p.add_argument("--quiet", action="store_true", help="print only the summary line")
    add_force_arg(p)
    p.set_defaults(func=run)


def check_strategy_name(name: str, field: str = "--strategist") -> str:
    names = registry.names()
    if name not in names:
        raise ConfigError(f"{field} = {name!r}: unknown strategist, expected one of "
                          f"{', '.join(names)}")
    return name


def run(args) -> int:
    track, scen = track_and_scenario(args)
    profile, car = car_from_args(args, track)
    opts = {"params": args.params} if args.params else {}
    if args.no_safety_layer:
        opts["safety_layer"] = False
    if args.allow_track_mismatch:
        opts["allow_track_mismatch"] = True
    check_strategy_name(args.strategist)
    registry.builder(args.strategist).validate(opts)
    policy_cost_guard(args.strategist, opts, track, args.force)
    if args.json:
        check_writable(args.json, "--json")
    strategy = registry.make_strategy(args.strategist, track, **opts)
    batch = ScenarioBatch.from_scenarios([scen], scenario_laps(track))
    log = simulate(track, batch, strategy, car=car)
    race = log.race(0)
    race.update(track=track.name, t0_c=scen.t0_c, sc_periods=[list(p) for p in scen.sc_periods],
                fcy_periods=[list(p) for p in scen.fcy_periods])
    warnings = list(strategy.warnings)
    if warnings:
        race["warnings"] = warnings
    for warning in warnings:
        print(f"warning: {warning}", file=sys.stderr)
    if not args.quiet:
        print(f"{track.name}: {scen.label()}, strategy {strategy.name}")
        extra = None
        if race["deductions"]:
            marks = {d["after_lap"] - 1: f"{d['kwh']:.2f}" for d in race["deductions"]}
            extra = {"rule kWh": [marks.get(k, "") for k in range(race["laps_run"])]}
        print(per_lap_table(race, extra))
        for d in race["deductions"]:
            print(f"  after lap {d['after_lap']}: {d['kwh']:.2f} kWh, {d['why']}")
    learnt = strategy.learnt() if car is not None else None
    for line in car_lines(race, learnt):
        print(line)
    print(summary_line(race))
    if args.json:
        write_json(args.json, race)
    return 0 if race["feasible"] else 1
