"""Argument helpers shared by the CLI subcommands."""

from __future__ import annotations

import argparse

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


def add_scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--t0", type=float, default=30.0, metavar="C",
                   help="initial battery temperature T0 [C] (default 30, the paper's DP case)")
    p.add_argument("--sc", type=parse_sc, action="append", default=[], metavar="START:LAPS",
                   help="safety-car period, repeatable: e.g. --sc 15:3 = SC on laps 15-17")


def track_and_scenario(args) -> tuple[Track, Scenario]:
    track = load_track(args.track)
    scen = Scenario(float(args.t0), tuple(sorted(args.sc))).validate(track.laps)
    return track, scen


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
    return (f"race time {race['race_time_s']:.2f} s, final SOC {race['soc'][-1]:.4f}, "
            f"final T {race['battery_temp_c'][-1]:.2f} C, {status}")


def require_positive(value: str) -> int:
    n = int(value)
    if n < 1:
        raise ConfigError(f"expected a positive integer, got {value}")
    return n


def add_backend_args(p: argparse.ArgumentParser, workers: int = 2) -> None:
    """``--workers`` (local processes) and ``--cluster`` (a Dask scheduler address)."""
    p.add_argument("--workers", type=require_positive, default=workers,
                   help="local worker processes (ignored with --cluster)")
    p.add_argument("--cluster", default=None, metavar="tcp://HOST:8786",
                   help="run the tasks on this Dask distributed scheduler instead of local "
                        "processes (docs/scale.md); results are identical")


def tqdm_bar(total: int, desc: str = ""):
    """Progress-bar factory for the studies' backends (``progress(total=, desc=)``)."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="race", smoothing=0.1)
