"""Argument helpers shared by the CLI subcommands."""

from __future__ import annotations

import argparse
import math

from fe_strategy_ros.core import race_rules, resources
from fe_strategy_ros.core.regulations import PRESETS, for_track
from fe_strategy_ros.core.scenarios import T0_RANGE_C, Scenario
from fe_strategy_ros.core.track import Track, load_track
from fe_strategy_ros.core.validation import ConfigError

DEFAULT_TRACK = resources.DEFAULT_TRACK


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``--help`` with each option's default said once: appended only where the help text does
    not give it already, and not at all for an empty default (None, False, [])."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text or action.default in (None, False, [], argparse.SUPPRESS):
            return text
        return super()._get_help_string(action)


class DeprecatedAlias(argparse.Action):
    """An old spelling of an option: still works, warns on stderr, stores into the new option's
    ``dest``: ``p.add_argument("--old", action=DeprecatedAlias, dest=..., new="--new")``."""

    def __init__(self, option_strings, dest, new: str, **kwargs):
        kwargs.setdefault("help", argparse.SUPPRESS)
        super().__init__(option_strings, dest, **kwargs)
        self.new = new

    def __call__(self, parser, namespace, values, option_string=None):
        import sys

        print(f"{parser.prog}: warning: {option_string} is deprecated, use {self.new}",
              file=sys.stderr)
        setattr(namespace, self.dest, values)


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


def track_list(text: str, field: str = "--tracks") -> list[str]:
    """``a,b`` -> distinct track names or YAML paths (ConfigError naming ``field``)."""
    names = [x.strip() for x in text.split(",") if x.strip()]
    if not names or len(set(names)) != len(names):
        raise ConfigError(f"{field} = {text!r}: expected distinct comma-separated track names "
                          f"or YAML files")
    return names


def add_regulations_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--regulations", default=None, metavar="PRESET",
                   help=f"race format ({', '.join(PRESETS)}; default: the track file's "
                        f"regulations section, else paper); see docs/regulations.md")


def track_with_regulations(args) -> Track:
    """The track of ``--track``, with ``--regulations`` (when given) replacing its own."""
    return with_regulations(load_track(args.track), args)


def with_regulations(track: Track, args) -> Track:
    """``track`` with ``--regulations`` (when given) replacing its own."""
    name = getattr(args, "regulations", None)
    if name is None:
        return track
    return track.with_changes(regulations=for_track(name, track.regulations))


def scenario_laps(track: Track) -> int:
    """Laps a scenario's periods may lie on: the longest race the regulations allow."""
    return race_rules.horizon_laps(track, track.regulations)


def add_scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--t0", type=float_arg(*T0_RANGE_C), default=30.0, metavar="C",
                   help="initial battery temperature T0 [C] (default 30, the paper's DP case)")
    p.add_argument("--sc", type=parse_sc, action="append", default=[], metavar="START:LAPS",
                   help="safety-car period, repeatable: e.g. --sc 15:3 = SC on laps 15-17")
    p.add_argument("--fcy", type=parse_sc, action="append", default=[], metavar="START:LAPS",
                   help="full-course-yellow period, repeatable (like --sc)")


def track_and_scenario(args) -> tuple[Track, Scenario]:
    track = track_with_regulations(args)
    try:
        scen = Scenario(float(args.t0), tuple(sorted(args.sc)),
                        fcy_periods=tuple(sorted(getattr(args, "fcy", []) or [])))
        scen = scen.validate(scenario_laps(track))
    except ConfigError as exc:
        raise ConfigError(f"--sc/--fcy/--t0: {exc}") from None
    return track, scen


def per_lap_table(race: dict, extra: dict[str, list] | None = None,
                  reasons: bool = False) -> str:
    """Human-readable per-lap table of a race dict (the ``simulate`` JSON); ``reasons``: the
    strategist's one-line reason as the last column of each lap."""
    head = f"{'lap':>3} {'SC':>2} {'BE kWh':>7} {'TM':>5} {'AM':>2} {'lap s':>8} " \
           f"{'SOC':>6} {'T C':>6}"
    extra = extra or {}
    head += "".join(f" {k:>10}" for k in extra)
    notes = [reason_note(w) for w in race.get("reasons") or []] if reasons else []
    lines = [head + ("  reason (what the strategist was trading)" if reasons else "")]
    for k in range(len(race["lap_time_s"])):
        sc = "SC" if race["safety_car"][k] else ""
        line = (f"{k + 1:>3} {sc:>2} {race['be_lap_kwh'][k]:7.3f} {race['thermal_mode'][k]:5.2f} "
                f"{race['attack_mode'][k]:>2d} {race['lap_time_s'][k]:8.3f} "
                f"{race['soc'][k + 1]:6.3f} {race['battery_temp_c'][k + 1]:6.2f}")
        line += "".join(f" {v[k]:>10}" for v in extra.values())
        if reasons:
            line += "  " + (notes[k] if k < len(notes) else "(no reason recorded)")
        lines.append(line)
    return "\n".join(lines)


def reason_note(why: dict | None) -> str:
    return why["note"] if why and why.get("note") else "(no reason recorded)"


def reasons_table(race: dict) -> str:
    """Per lap, the strategist's reason for its command (``race["reasons"]``)."""
    lines = ["lap  reason (what the strategist was trading)"]
    for k, why in enumerate(race.get("reasons") or [], start=1):
        lines.append(f"{k:>3}  " + reason_note(why))
    return "\n".join(lines)


def summary_line(race: dict) -> str:
    status = "feasible" if race["feasible"] else f"INFEASIBLE ({race['infeasible_reason']})"
    regs = ""
    if "laps_run" in race:
        regs = (f"{race['laps_run']} laps ({race.get('regulations', 'paper')}), energy deducted "
                f"{race.get('energy_deducted_kwh', 0.0):.2f} kWh, ")
    return (f"{regs}race time {race['race_time_s']:.3f} s, final SOC {race['soc'][-1]:.4f}, "
            f"final T {race['battery_temp_c'][-1]:.2f} C, {status}")


def int_arg(lo: int | None = None, hi: int | None = None):
    """An argparse ``type`` for an integer in ``[lo, hi]`` (argparse names the option)."""
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            n = None
        if n is None or (lo is not None and n < lo) or (hi is not None and n > hi):
            raise argparse.ArgumentTypeError(f"{text!r}: expected an integer in "
                                              f"[{'-inf' if lo is None else lo}, "
                                              f"{'inf' if hi is None else hi}]")
        return n
    parse.__name__ = "integer"
    return parse


def float_arg(lo: float | None = None, hi: float | None = None, lo_open: bool = False,
              hi_open: bool = False):
    """An argparse ``type`` for a finite number in a range (open ends where asked)."""
    def parse(text: str) -> float:
        try:
            x = float(text)
        except ValueError:
            x = math.nan
        bad = (not math.isfinite(x) or (lo is not None and (x < lo or (lo_open and x == lo)))
               or (hi is not None and (x > hi or (hi_open and x == hi))))
        if bad:
            left = "(" if lo_open else "["
            right = ")" if hi_open else "]"
            raise argparse.ArgumentTypeError(
                f"{text!r}: expected a number in {left}{'-inf' if lo is None else f'{lo:g}'}, "
                f"{'inf' if hi is None else f'{hi:g}'}{right}")
        return x
    parse.__name__ = "number"
    return parse


require_positive = int_arg(1)


def int_list(text: str, field: str, lo: int = 1, hi: int | None = None) -> list[int]:
    """``"6,11,16"`` -> [6, 11, 16]; ConfigError naming ``field`` otherwise."""
    allowed = f"comma-separated integers in [{lo}, {'inf' if hi is None else hi}]"
    try:
        values = [int(x) for x in str(text).split(",")]
    except ValueError:
        raise ConfigError(f"{field} = {text!r}: expected {allowed}") from None
    if not values or any(v < lo or (hi is not None and v > hi) for v in values):
        raise ConfigError(f"{field} = {text!r}: out of range, expected {allowed}")
    return values


def add_overwrite_shipped_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--overwrite-shipped", action="store_true",
                   help="allow an output inside the package's own config/ or share folder "
                        "(replacing a shipped track or table file)")


def refuse_shipped(path, field: str, allowed: bool) -> None:
    """ConfigError when ``path`` lies in a folder the package ships (a shipped track, table or
    params file), unless ``allowed`` (--overwrite-shipped)."""
    from pathlib import Path

    from fe_strategy_ros.core.resources import shipped_dirs

    if allowed:
        return
    target = Path(path).expanduser().resolve()
    for folder in shipped_dirs():
        if target == folder or folder in target.parents:
            raise ConfigError(f"{field} = {str(path)!r}: inside the package's shipped files "
                              f"({folder}); write elsewhere (e.g. under out/), or give "
                              f"--overwrite-shipped to replace a shipped file")


def add_force_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--force", action="store_true",
                   help="run even when the memory/time estimate is past the limit")


def dp_cost_guard(track: Track, scenarios: list[Scenario], grid, force: bool, runs: int = 0,
                  parallel: int = 1, field: str = "--grid", value: str | None = None):
    """Estimate the DP solves a command will make and refuse past the limit (before any work).

    ``runs`` solves (default: one per scenario) at the costliest scenario's size, ``parallel``
    at a time. Returns the estimate.
    """
    from fe_strategy_ros.solvers.dp import cost

    per = max((cost.estimate(track, s, grid) for s in scenarios), key=lambda c: c.memory_bytes)
    total = cost.combine(per, runs or len(scenarios), parallel)
    return cost.check(total, force, field, str(grid) if value is None else value)


def parse_grid(text: str, field: str = "--grid"):
    from fe_strategy_ros.solvers.dp import DPGrid

    try:
        return DPGrid.parse(text)
    except ConfigError as exc:
        raise ConfigError(str(exc).replace("grid = ", f"{field} = ", 1)) from None


def policy_cost_guard(name: str, options: dict, track: Track, force: bool) -> None:
    """The tables a DP-sized strategist builds at start-up (its builder's ``build_cost``),
    estimated before building (``--set dp_policy.grid=...``)."""
    from fe_strategy_ros.solvers.dp import cost
    from fe_strategy_ros.strategies import registry

    found = registry.builder(name).estimate(track, options)
    if found is not None:
        est, field, value = found
        cost.check(est, force, field, value)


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


def print_table_warnings(command: str, names, options: dict, track: Track,
                         regulations=None) -> None:
    """Build each strategist that reads tables (a builder with shipped params) once, before
    the work: tables of another track are refused there (ConfigError), and tables of another
    race format than the one run are warned about on the console."""
    import sys

    from fe_strategy_ros.strategies import registry

    for name in names:
        if registry.builder(name).default_params is None:
            continue
        extra = {"regulations": regulations} if regulations is not None else {}
        strategy = registry.make_strategy(name, track, **extra, **options.get(name, {}))
        for warning in strategy.warnings:
            print(f"fe-strategy {command}: warning: {warning}", file=sys.stderr, flush=True)
