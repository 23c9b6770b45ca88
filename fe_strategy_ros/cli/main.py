"""``fe-strategy``: one CLI for the offline tools, one module per group of subcommands.

Each module of ``fe_strategy_ros.cli`` exposes ``register(subparsers)`` that adds its
subcommands, each with ``set_defaults(func=...)`` taking the parsed args and returning an exit
code.
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib
import os
import signal
import sys
import tempfile
import traceback
from pathlib import Path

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
    parser.add_argument("--debug", action="store_true",
                        help="show the full traceback of an unexpected error (anywhere on the "
                             "command line; also FE_STRATEGY_DEBUG=1)")
    sub = parser.add_subparsers(dest="command", metavar="<command>", required=True)
    for name in command_modules():
        module = importlib.import_module(name)
        if hasattr(module, "register"):
            module.register(sub)
    return parser


def crash_log_dir() -> Path:
    """Where full tracebacks go: ``$XDG_CACHE_HOME`` or ``~/.cache``, else the temp dir."""
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "fe_strategy_ros"
    try:
        cache.mkdir(parents=True, exist_ok=True)
        if os.access(cache, os.W_OK):
            return cache
    except OSError:
        pass
    return Path(tempfile.gettempdir())


def log_traceback(argv: list[str]) -> Path | None:
    """Write the current exception's traceback to a new file; its path (None if impossible)."""
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    try:
        fd, name = tempfile.mkstemp(prefix=f"crash-{stamp}-", suffix=".log",
                                    dir=crash_log_dir())
        with os.fdopen(fd, "w") as fh:
            fh.write("fe-strategy " + " ".join(argv) + "\n\n" + traceback.format_exc())
        return Path(name)
    except OSError:
        return None


def parse(parser: argparse.ArgumentParser, argv: list[str]) -> argparse.Namespace:
    """``parser.parse_args``, but an argument the command does not know is reported with that
    subcommand's usage, not the top-level one."""
    args, extra = parser.parse_known_args(argv)
    if extra:
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        sub.choices[args.command].error(f"unrecognized arguments: {' '.join(extra)}")
    return args


def stdout_closed() -> bool:
    """Is stdout a pipe whose reader has gone (``... | head -1``)?"""
    import select

    try:
        poll = select.poll()
        poll.register(sys.stdout.fileno(), 0)
        return any(ev & select.POLLERR for _fd, ev in poll.poll(0))
    except (AttributeError, OSError, ValueError):
        return False


def quiet_closed_stdout() -> int:
    """End as Unix tools do when their reader goes: no message, exit 141 (128 + SIGPIPE). Any
    later flush of stdout (at interpreter exit) goes to /dev/null instead of raising again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (AttributeError, OSError, ValueError):
        pass
    return 128 + signal.SIGPIPE


def _flushed(code: int) -> int:
    """``code``, once stdout's buffer is out: a closed pipe shows here, not in the
    interpreter's exit ("Exception ignored ... BrokenPipeError", exit 120)."""
    try:
        sys.stdout.flush()
    except BrokenPipeError:
        return quiet_closed_stdout()
    except (AttributeError, OSError, ValueError):
        pass
    return code


def main(argv: list[str] | None = None) -> int:
    """Run one command. Exit 0 ok, 1 failed (infeasible, or an unexpected error: one line and
    the log file of its traceback), 2 bad input (``field = value: what is allowed``), 130
    interrupted, 141 stdout closed by its reader (as a process killed by SIGPIPE)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv or os.environ.get("FE_STRATEGY_DEBUG") == "1"
    try:
        args = parse(build_parser(), [a for a in argv if a != "--debug"])
    except SystemExit as exc:  # argparse's own errors (exit 2) and --help (exit 0)
        return _flushed(int(exc.code or 0) if not isinstance(exc.code, str) else 2)
    except BrokenPipeError:  # --help into a closed pipe
        return quiet_closed_stdout()
    name = f"fe-strategy {args.command}"
    try:
        from fe_strategy_ros.io.files import check_outputs_of

        check_outputs_of(args)  # an output that is one of the inputs: refused before any work
        return _flushed(int(args.func(args) or 0))
    except ConfigError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        done = "" if args.command == "race" else ": no output of this run was written"
        print(f"{name}: interrupted{done}", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 (the one place that turns a bug into one line)
        if isinstance(exc, BrokenPipeError) and stdout_closed():
            return quiet_closed_stdout()
        if debug:
            traceback.print_exc()
            return 1
        log = log_traceback(argv)
        where = f"full traceback in {log}" if log else "no traceback log could be written"
        what = " ".join(f"{type(exc).__name__}: {exc}".split())[:300]
        print(f"{name}: unexpected error: {what} ({where}; --debug shows it)", file=sys.stderr)
        return 1


def race_main(argv: list[str] | None = None) -> int:
    """``fe-race``: shorthand for ``fe-strategy race``."""
    return main(["race", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
