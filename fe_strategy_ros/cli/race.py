"""``fe-strategy race`` (and ``fe-race``): a race through the ROS 2 graph, one or more cars.

Defaults: Marrakesh, T0 = 30 C, no safety car, the SDP strategist (``DEFAULT_STRATEGIST``; its
tables solved when its node starts), lockstep pacing, recording to out/race.mcap, JSON to
out/race.json. This is what ``bash tools/dev.sh race`` runs. ``--strategist aecms`` runs the
A-ECMS node with the shipped tables as ROS parameters (config/aecms_marrakesh.yaml).

A team: ``--cars 2`` (cars ``car1``, ``car2`` with the common options) or one ``--car`` per
car, e.g. ``--car name=car23,strategist=sdp,t0=26,sc=15:3 --car name=car24,t0=30``; each car
runs its own plant and strategist under its own namespace, one recorder writes them all.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from fe_strategy_ros.cli.args import (
    DEFAULT_TRACK,
    HelpFormatter,
    add_regulations_arg,
    parse_sc,
    per_lap_table,
    summary_line,
    track_with_regulations,
)
from fe_strategy_ros.cli.race_cars import add_team_args, car_profile, cars_from_args
from fe_strategy_ros.core import resources
from fe_strategy_ros.core.plant import CommandFlag
from fe_strategy_ros.core.regulations import RuleEvent
from fe_strategy_ros.core.scenarios import SC_LAWS, periods_of
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.io.bag import check_bag_target, is_bag_dir
from fe_strategy_ros.io.files import check_writable, staged_pair, write_json
from fe_strategy_ros.nodes.launch_config import DEFAULT_STRATEGIST, FALLBACKS
from fe_strategy_ros.nodes.launcher import RaceConfig, run_race
from fe_strategy_ros.nodes.live_server import check_live
from fe_strategy_ros.nodes.race_layout import layout_for, layout_path
from fe_strategy_ros.strategies import registry


def _strategist_help() -> str:
    return ("registered strategist (" + ", ".join(registry.names()) + "); default "
            f"{DEFAULT_STRATEGIST}, the stochastic DP: fewest unfinished races and smallest gap "
            "to the bound on a car that is not the model (docs/robustness.md); aecms: the "
            "A-ECMS node, its tables as ROS parameters")


def register(sub) -> None:
    plant = resources.node_defaults("plant_simulator")  # the package's params file
    p = sub.add_parser(
        "race", help="run a race through the ROS 2 graph (plant, strategist, recorder)",
        description="Start plant_simulator and a strategist per car and one mcap_recorder as "
                    "separate ROS 2 processes, run the race, print it per lap, write the MCAP "
                    "recording and a JSON summary. ROS_DOMAIN_ID, "
                    "ROS_AUTOMATIC_DISCOVERY_RANGE and ROS_STATIC_PEERS are used as set; "
                    "unset, a free domain and loopback discovery are used.",
        formatter_class=HelpFormatter)
    p.add_argument("--track", default=DEFAULT_TRACK,
                   help="track YAML, or a name in config/tracks/")
    add_regulations_arg(p)
    add_scenario_args(p, plant)
    p.add_argument("--pacing", choices=("lockstep", "timed"), default="lockstep",
                   help="lockstep: next lap as soon as the command arrives; timed: laps take "
                        "lap_time / time_scale wall seconds and /clock is published")
    p.add_argument("--time-scale", type=float, default=None,
                   help="timed pacing: sim seconds per wall second (default: params file, "
                        f"{plant['time_scale']:g})")
    p.add_argument("--strategist", default=DEFAULT_STRATEGIST, help=_strategist_help())
    p.add_argument("--params", default=None, metavar="YAML",
                   help="strategist parameter file (default for aecms: the track's shipped "
                        "tables, config/aecms_<track>.yaml)")
    p.add_argument("--race-params", default=None, metavar="YAML",
                   help="params file of the nodes (default: the package's "
                        "config/race_params.yaml)")
    p.add_argument("--command-timeout", type=float, default=None, metavar="S",
                   help="plant: wait this long for a command, then fallback")
    p.add_argument("--fallback", choices=FALLBACKS, default=None,
                   help="plant's fallback policy when no command came in time")
    add_team_args(p)
    p.add_argument("--record", default="out/race.mcap", metavar="PATH",
                   help="recording of the race: PATH.mcap = one MCAP file; any other PATH = a "
                        "rosbag2 bag directory (PATH/<name>_0.mcap + metadata.yaml); topics "
                        "relative to the root namespace")
    p.add_argument("--json", default="out/race.json", metavar="PATH",
                   help="race summary JSON (the simulate --json keys + fallback_laps, "
                        "decision_time_s; with several cars: {'cars': {name: race}})")
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="give up after this many seconds (default: 120 + race duration)")
    p.add_argument("--logs", default=None, metavar="DIR",
                   help="keep the nodes' logs and the generated params file here")
    add_live_args(p)
    p.add_argument("--explain", action="store_true",
                   help="print, per lap, what the strategist was trading (the reason it "
                        "published with the command: margins, SC reserve, equivalence "
                        "factors or cost-to-go, runner-up)")
    p.add_argument("--quiet", action="store_true", help="print only the summary")
    p.set_defaults(func=run)


def add_scenario_args(p, plant: dict) -> None:
    """--t0, --sc, --random-sc, --sc-law, --seed (``plant``: the params file's defaults)."""
    p.add_argument("--t0", type=float, default=None, metavar="C",
                   help="initial battery temperature T0 [C] (default: params file, "
                        f"{plant['t0_c']:g})")
    p.add_argument("--sc", type=parse_sc, action="append", default=[], metavar="START:LAPS",
                   help="safety-car period, repeatable: e.g. --sc 15:3 = SC on laps 15-17")
    p.add_argument("--random-sc", action="store_true",
                   help="draw the SC periods from the random scenario model (--seed, "
                        "--sc-law)")
    p.add_argument("--sc-law", default=None, metavar="LAW",
                   help="the SC law --random-sc draws from (and implies): "
                        + ", ".join(SC_LAWS) + f" (default: params file, {plant['sc_law']}; "
                        "mc: the Monte Carlo's, the SDP's model of the SC; long_late: "
                        "longer periods, mostly late, docs/robustness.md)")
    p.add_argument("--seed", type=int, default=None,
                   help="seed of --random-sc and of the real car's draws (--car PROFILE)")


def add_live_args(p) -> None:
    """--live and its server options (foxglove_bridge)."""
    p.add_argument("--live", action="store_true",
                   help="also start foxglove_bridge: the graph's topics live on a Foxglove "
                        "WebSocket server (open the URL in Foxglove with "
                        "config/foxglove_race_layout.json); best with --pacing timed")
    p.add_argument("--live-host", default="127.0.0.1",
                   help="address the live server binds to (loopback unless told otherwise; "
                        "another address needs --live-allow-remote)")
    p.add_argument("--live-allow-remote", action="store_true",
                   help="let --live-host be a non-loopback address: anyone who can reach the "
                        "port sees the telemetry (an SSH tunnel is the safe way, README)")
    p.add_argument("--live-port", type=int, default=8765,
                   help="port of the live server (0: any free port, printed)")
    p.add_argument("--live-wait", type=float, default=0.0, metavar="S",
                   help="hold the race until a Foxglove client subscribes (at most S seconds)")


def config_from_args(args) -> RaceConfig:
    profile = car_profile(args)
    return RaceConfig(
        car_profile=profile, car_set=list(args.car_set) or None,
        track=args.track, regulations=args.regulations, strategist=args.strategist, t0_c=args.t0,
        sc_periods=sorted(args.sc) or None, random_sc=args.random_sc, sc_law=args.sc_law,
        seed=args.seed, pacing=args.pacing, time_scale=args.time_scale,
        command_timeout_s=args.command_timeout, fallback_policy=args.fallback,
        race_params=args.race_params, strategist_params=args.params, record=args.record,
        timeout_s=args.timeout, logs_dir=args.logs, namespace=args.namespace,
        cars=cars_from_args(args), root=args.root,
        live={"host": args.live_host, "port": args.live_port,
              "allow_remote": bool(args.live_allow_remote),
              "wait_for_client_s": float(args.live_wait)} if args.live else None)


#: Longest --record name: ``.<name>.<race id>.part`` and ``<name>_0.mcap.part`` must fit NAME_MAX.
RECORD_NAME_MAX = 200


def table_warnings(args) -> list[str]:
    """The console warning for A-ECMS tables (--params) of another race format than the race's
    (the strategist node says it too, but only in its log)."""
    if not getattr(args, "params", None):
        return []
    from fe_strategy_ros.strategies.aecms.builder import check_regulations
    from fe_strategy_ros.strategies.aecms.params import load_params

    try:
        _tables, opts = load_params(args.params)
        return check_regulations(track_with_regulations(args).regulations, opts)
    except ConfigError:  # not A-ECMS tables, or bad ones: the launcher refuses those
        return []


def run(args) -> int:
    check_writable(args.record, "--record", folder=is_bag_dir(args.record))  # name, device
    name = Path(args.record).name
    if len(os.fsencode(name)) > RECORD_NAME_MAX:  # the recorder's temporary names add to it
        raise ConfigError(f"--record = {name[:40]!r}...: a name of {len(os.fsencode(name))} "
                          f"bytes, expected at most {RECORD_NAME_MAX} (the recorder's "
                          f"temporary files add to it)")
    check_bag_target(args.record)  # refuse a bad bag folder before starting any node
    cfg = config_from_args(args)
    if args.json:
        check_writable(args.json, "json")
    warnings = table_warnings(args)
    for warning in warnings:
        print(f"fe-strategy race: warning: {warning}", file=sys.stderr, flush=True)
    if cfg.live is not None:  # bind-tested now: a bad host or port stops before any node
        cfg.live, live_warnings = check_live(cfg.live)
        warnings += live_warnings
        for warning in live_warnings:
            print(f"fe-strategy race: warning: {warning}", file=sys.stderr, flush=True)
        print(f"live: open ws://{cfg.live['host']}:{cfg.live['port']} in Foxglove (layout "
              f"config/foxglove_race_layout.json)", flush=True)
    with staged_pair(args.record, args.json) as outputs:  # the set: both or neither
        cfg.record = outputs["record"]
        rc = _race(args, cfg, warnings, outputs["commit"])
    if outputs["kept"] is not None:
        print(f"fe-strategy race: the run failed, its outputs were not written ({args.record}"
              f"{', ' + str(args.json) if args.json else ''} left as they were); its "
              f"recording is kept as {outputs['kept']}", file=sys.stderr)
    return rc


def _race(args, cfg, warnings, commit) -> int:
    out = run_race(cfg)
    for note in (n for n in out.notes if n not in warnings):  # those printed at the start
        note = note.replace(str(cfg.record), str(args.record))  # the staged name: the real one
        print(f"fe-strategy race: {note}", file=sys.stderr)
    for err in out.errors:
        print(f"fe-strategy race: error: {err}", file=sys.stderr)
    for name, log in out.logs.items():
        if out.exit_codes.get(name) not in (0, None) or (out.errors and not out.race):
            tail = open(log, errors="replace").read().splitlines()[-15:]
            print(f"--- last lines of {name} ({log}):", file=sys.stderr)
            print("\n".join(tail), file=sys.stderr)
    if out.race is None:
        return 2 if out.rejected else 1
    print(f"race {out.race_id} on ROS domain {out.domain_id}, root namespace {out.root}")
    track = track_with_regulations(args)
    for name, race in out.races.items():
        with_sc_lap_deductions(race, track)
        race.update(sc_periods=[list(p) for p in periods_of(race["safety_car"])],
                    mcap=str(args.record), wall_time_s=out.wall_s,
                    exit_codes=out.exit_codes, race_id=out.race_id,
                    namespace=name)
        _print_car(args, name, race)
    print(f"graph wall time {out.wall_s:.2f} s; recording {args.record}")
    if any(out.races):  # namespaced cars: the Foxglove layout with their topics
        layout = write_json(layout_path(args.record), layout_for(list(out.races)))
        print(f"Foxglove layout for these cars: {layout}")
    if not out.ok:
        return 1
    doc = out.race if len(out.races) == 1 and cfg.cars is None else \
        {"race_id": out.race_id, "track": args.track, "cars": out.races}
    try:
        commit(doc)
    except OSError as exc:
        print(f"fe-strategy race: error: cannot write the outputs ({exc.strerror}): neither "
              f"{args.record} nor {args.json or 'the JSON'} was replaced", file=sys.stderr)
        return 1
    return 0 if all(r["feasible"] for r in out.races.values()) else 1


def _print_car(args, name: str, race: dict) -> None:
    who = f"{name}: " if name else ""
    if not args.quiet:
        dec = [("-" if d is None else f"{d * 1e3:.3f}") for d in race["decision_time_s"]]
        flags = [f"{f:d}" if f else "" for f in race["command_flags"]]
        drawn = race.get("random_sc")
        how = f" (drawn from the {drawn['sc_law']} SC law, seed {drawn['seed']})" if drawn \
            else ""
        print(f"{who}{race['strategy'] or args.strategist} through the ROS graph "
              f"({args.pacing}), T0={race['t0_c']:g}C SC={race['sc_periods'] or 'none'}{how}")
        print(per_lap_table(race, {"flags": flags, "dec ms": dec}, reasons=args.explain))
        for line in flag_legend(race["command_flags"]):
            print(line)
        if race["fallback_laps"]:
            print(f"{who}fallback laps: {race['fallback_laps']}")
        for line in learnt_lines(race):
            print(f"{who}{line}")
    print(f"{who}{summary_line(race)}")


def learnt_lines(race: dict) -> list[str]:
    """What the strategist learnt of the car, from its last recorded reason (beside the truth
    where the race dict has the car's)."""
    last = next((r for r in reversed(race.get("reasons") or []) if r), None)
    if not last or last.get("energy_bias_est") is None:
        return []
    car = race.get("car") or {}
    true_m, true_h = ((f" (true {100 * car['energy_bias']:+.2f} %)",
                       f" (true {100 * car['heat_bias']:+.2f} %)") if "energy_bias" in car
                      else ("", ""))
    soc_gap = max(abs(a - b) for a, b in zip(race["soc"], race.get("soc_reported", race["soc"]),
                                                strict=True))
    truth = " (the car's true SOC is in the recording's car_truth)" if soc_gap > 0 else ""
    return [f"learnt of the car: energy bias m = {100 * last['energy_bias_est']:+.2f} +- "
            f"{100 * last['energy_bias_sd']:.2f} %{true_m}, heating bias h = "
            f"{100 * last['heat_bias_est']:+.2f} +- {100 * last['heat_bias_sd']:.2f} %{true_h}, "
            f"margin kept {last['car_energy_margin_kwh']:.3f} kWh / "
            f"{last['car_thermal_margin_c']:.2f} C{truth}"]


#: What the plant did to a command, per CarState.FLAG_* bit (msg_defs/msg/CarState.msg).
FLAG_TEXT = {
    CommandFlag.BE_CLAMPED: "BE_lap clamped to its feasible range",
    CommandFlag.TM_CLAMPED: "thermal mode clamped to 0..3",
    CommandFlag.AM_CORRECTED: "attack-mode request not allowed by the rules, corrected",
    CommandFlag.NAN_REPLACED: "a NaN/inf field of the command replaced by a default",
    CommandFlag.WRONG_LAP: "the command was for another lap than the one driven",
    CommandFlag.FALLBACK: "no valid command in time: the fallback policy drove the lap",
    CommandFlag.SAFETY_CAR: "the lap ran behind the safety car: its energy, TM and AM are the "
                            "SC lap's, not the command's",
}


def flag_legend(flags: list[int]) -> list[str]:
    """One line per flag bit that occurs in the race: ``flags 64 = ...``."""
    seen = 0
    for f in flags:
        seen |= int(f)
    return [f"flags {int(bit)} = {text}" for bit, text in FLAG_TEXT.items() if seen & bit]


def with_sc_lap_deductions(race: dict, track) -> dict:
    """Under the paper's rules the SC deduction is part of each SC lap's energy: the graph's
    CarState counts only the deductions taken at a restart, the offline race log lists both.
    Adds the SC laps' entries so that ``energy_deducted_kwh`` and ``deductions`` mean what
    they mean in ``simulate`` and ``dp``."""
    if race.get("regulations", "paper") != "paper" or not track.regulations.is_paper:
        return race
    per_lap = track.safety_car.deduction_kwh_per_lap
    bit = int(RuleEvent.SC_LAP_ENERGY)
    events = list(race.get("rule_events") or [0] * len(race["safety_car"]))
    added = []
    for k, on in enumerate(race["safety_car"]):
        if on and not events[k] & bit:
            events[k] |= bit
            added.append({"after_lap": k + 1, "kwh": per_lap, "at_restart": False,
                          "why": RuleEvent.describe(RuleEvent.SC_LAP_ENERGY)})
    if added:
        race["deductions"] = sorted([*(race.get("deductions") or []), *added],
                                    key=lambda d: d["after_lap"])
        race["energy_deducted_kwh"] = float(race.get("energy_deducted_kwh", 0.0)
                                            + per_lap * len(added))
        race["rule_events"] = events
        race["rule_log"] = [{"after_lap": k + 1, "events": int(e),
                             "why": RuleEvent.describe(RuleEvent(e))}
                            for k, e in enumerate(events) if e]
    return race
