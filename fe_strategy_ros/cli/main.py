"""``fe-strategy``: one CLI for the offline tools, one module per group of subcommands.

Each module of ``fe_strategy_ros.cli`` exposes ``register(subparsers)`` that adds its
subcommands, each with ``set_defaults(func=...)`` taking the parsed args and returning an exit
code.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from fe_strategy_ros.core.validation import ConfigError

#: Order of the commands in --help; a module not listed here comes after them.
HELP_ORDER = ("simulate", "dp", "aecms", "race", "montecarlo", "bench")


def command_modules() -> list[str]:
    """Every module of this package with a ``register(subparsers)`` function, found by name:
    adding a command is adding a module, never editing a list."""
    import pkgutil

    import fe_strategy_ros.cli as pkg

    names = [m.name for m in pkgutil.iter_modules(pkg.__path__)
             if m.name not in ("main", "args", "__main__")]
    rank = {n: i for i, n in enumerate(HELP_ORDER)}
    return [f"{pkg.__name__}.{n}" for n in sorted(names, key=lambda n: (rank.get(n, 99), n))]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fe-strategy",
        description="Formula E race strategy (Anselma 2022): plant model, dynamic-programming "
                    "optimum, A-ECMS strategist with PSO calibration, and the ROS 2 race graph.",
        epilog="Run 'fe-strategy <command> --help' for each command's options.",
    )
    sub = parser.add_subparsers(dest="command", metavar="<command>", required=True)
    for name in command_modules():
        module = importlib.import_module(name)
        if hasattr(module, "register"):
            module.register(sub)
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
