"""Argument helpers shared by the CLI subcommands."""

from __future__ import annotations

import argparse

from fe_strategy_ros.core import race_rules
from fe_strategy_ros.core.regulations import PRESETS, for_track
from fe_strategy_ros.core.scenarios import Scenario
from fe_strategy_ros.core.track import Track, load_track
from fe_strategy_ros.core.validation import ConfigError

DEFAULT_TRACK = "marrakesh"


def parse_sc(text: str) -> tuple[int, int]:
    """``START:LAPS`` -> (start_lap, laps), e.g. ``15:3`` = SC on laps 15-17."""
    try:
        start, laps = (int(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--sc {text!r}: expected START:LAPS with two integers, e.g. 15:3") from None
    if start < 1 or laps < 1:
        raise argparse.ArgumentTypeError(f"--sc {text!r}: START and LAPS must be >= 1")
    return start, laps


def add_track_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--track", default=DEFAULT_TRACK,
                   help="track YAML, or a name in config/tracks/ (default: marrakesh)")


def add_regulations_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--regulations", default=None, metavar="PRESET",
                   help=f"race format ({', '.join(PRESETS)}; default: the track file's "
                        f"regulations section, else paper); see docs/regulations.md")


def track_with_regulations(args) -> Track:
    """The track of ``--track``, with ``--regulations`` (when given) replacing its own."""
    track = load_track(args.track)
    name = getattr(args, "regulations", None)
    if name is None:
        return track
    return track.with_changes(regulations=for_track(name, track.regulations))


def scenario_laps(track: Track) -> int:
    """Laps a scenario's periods may lie on: the longest race the regulations allow."""
    return race_rules.horizon_laps(track, track.regulations)


def add_scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--t0", type=float, default=30.0, metavar="C",
                   help="initial battery temperature T0 [C] (default 30, the paper's DP case)")
    p.add_argument("--sc", type=parse_sc, action="append", default=[], metavar="START:LAPS",
                   help="safety-car period, repeatable: e.g. --sc 15:3 = SC on laps 15-17")
    p.add_argument("--fcy", type=parse_sc, action="append", default=[], metavar="START:LAPS",
                   help="full-course-yellow period, repeatable (like --sc)")


def track_and_scenario(args) -> tuple[Track, Scenario]:
    track = track_with_regulations(args)
    scen = Scenario(float(args.t0), tuple(sorted(args.sc)),
                    fcy_periods=tuple(sorted(getattr(args, "fcy", []) or [])))
    return track, scen.validate(scenario_laps(track))


def per_lap_table(race: dict, extra: dict[str, list] | None = None) -> str:
    """Human-readable per-lap table of a race dict (the ``simulate`` JSON)."""
    head = f"{'lap':>3} {'SC':>2} {'BE kWh':>7} {'TM':>5} {'AM':>2} {'lap s':>8} " \
           f"{'SOC':>6} {'T C':>6}"
    extra = extra or {}
    head += "".join(f" {k:>10}" for k in extra)
    lines = [head]
    for k in range(len(race["lap_time_s"])):
        sc = "SC" if race["safety_car"][k] else ""
        line = (f"{k + 1:>3} {sc:>2} {race['be_lap_kwh'][k]:7.3f} {race['thermal_mode'][k]:5.2f} "
                f"{race['attack_mode'][k]:>2d} {race['lap_time_s'][k]:8.3f} "
                f"{race['soc'][k + 1]:6.3f} {race['battery_temp_c'][k + 1]:6.2f}")
        line += "".join(f" {v[k]:>10}" for v in extra.values())
        lines.append(line)
    return "\n".join(lines)


def summary_line(race: dict) -> str:
    status = "feasible" if race["feasible"] else f"INFEASIBLE ({race['infeasible_reason']})"
    regs = ""
    if "laps_run" in race:
        regs = (f"{race['laps_run']} laps ({race.get('regulations', 'paper')}), energy deducted "
                f"{race.get('energy_deducted_kwh', 0.0):.2f} kWh, ")
    return (f"{regs}race time {race['race_time_s']:.2f} s, final SOC {race['soc'][-1]:.4f}, "
            f"final T {race['battery_temp_c'][-1]:.2f} C, {status}")


def require_positive(value: str) -> int:
    n = int(value)
    if n < 1:
        raise ConfigError(f"expected a positive integer, got {value}")
    return n
