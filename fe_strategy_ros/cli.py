"""``fe-strategy``: one CLI for the offline tools, one module per group of subcommands.

Each ``cli_*`` module exposes ``register(subparsers)`` that adds its subcommands, each with
``set_defaults(func=...)`` taking the parsed args and returning an exit code.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from .validation import ConfigError

#: Modules contributing subcommands, in --help order.
SUBCOMMAND_MODULES = (
    "fe_strategy_ros.cli_sim",  # simulate
    "fe_strategy_ros.cli_dp",  # dp, dp-sweep, fit
    "fe_strategy_ros.cli_aecms",  # calibrate, table3, figures, generalise
    "fe_strategy_ros.cli_race",  # race (the ROS graph)
    "fe_strategy_ros.cli_montecarlo",  # montecarlo
    "fe_strategy_ros.bench",  # bench
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fe-strategy",
        description="Formula E race strategy (Anselma 2022): plant model, dynamic-programming "
                    "optimum, A-ECMS strategist with PSO calibration, and the ROS 2 race graph.",
        epilog="Run 'fe-strategy <command> --help' for each command's options.",
    )
    sub = parser.add_subparsers(dest="command", metavar="<command>", required=True)
    for name in SUBCOMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ConfigError as exc:
        print(f"fe-strategy {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"fe-strategy {args.command}: interrupted", file=sys.stderr)
        return 130


def race_main(argv: list[str] | None = None) -> int:
    """``fe-race``: shorthand for ``fe-strategy race``."""
    return main(["race", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
