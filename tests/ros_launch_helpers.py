"""Helpers for the launcher tests: the CLI as a process, its children, the offline race."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

from ros_helpers import wait_for

from fe_strategy_ros.core.race import simulate
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.strategies import registry

TRACK = load_track("marrakesh")


def race_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "fe_strategy_ros.cli.main", "race", *args]


def start_race(*args: str, env: dict | None = None) -> subprocess.Popen:
    return subprocess.Popen(race_cmd(*args), env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)


def offline(strategy: str, t0: float, sc=(), car: str | None = None, seed: int = 0) -> dict:
    """The race offline; ``car``: on that profile's car, drawn as the plant node draws it."""
    from fe_strategy_ros.core import car as car_model

    scen = Scenario(float(t0), tuple(sc))
    batch = ScenarioBatch.from_scenarios([scen], TRACK.laps)
    real = None if car is None else car_model.draw(car_model.load_profile(car), [0], TRACK.laps,
                                                   seed)
    return simulate(TRACK, batch, registry.make_strategy(strategy, TRACK), car=real).race(0)


def children(pid: int) -> dict[int, str]:
    """pid -> command line of every live process whose parent is ``pid``."""
    out = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            if int(fields[1]) == pid and fields[0] != "Z":
                cmd = (stat.parent / "cmdline").read_bytes().replace(b"\0", b" ").decode()
                out[int(stat.parent.name)] = cmd
        except (OSError, IndexError, ValueError):
            continue
    return out


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


wait_until = wait_for  # one polling helper for all the ROS tests (ros_helpers)


def node_pid(launcher: subprocess.Popen, name: str, timeout: float = 60.0) -> int:
    """The pid of the launcher's child that runs the executable (or module) ``name``.

    Only the program part of the command line is matched: a child forked but not yet exec'd
    still shows the launcher's own command line (``race --strategist ...``), which named
    "strategist" and once made a test freeze the recorder instead of the strategist."""
    def runs(cmd: str) -> bool:
        return any(Path(a).name == name or a.endswith("." + name) for a in cmd.split()[:3])

    def find():
        for pid, cmd in children(launcher.pid).items():
            if runs(cmd):
                return pid
        return None
    return wait_until(find, timeout, f"{name} to start")


def reap(pids) -> None:
    """SIGKILL whatever of ``pids`` is still alive (a failed test must not leave orphans)."""
    for pid in pids:
        if alive(pid):
            try:
                os.kill(pid, signal.SIGCONT)
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass


def recorded_laps(folder: Path, record_name: str) -> int:
    """CarStates on disk so far in the run's temporary recording (0 while there is none)."""
    from fe_strategy_ros.io.bag import read_mcap_messages, recover

    peek = folder / "peek.mcap"
    for part in folder.glob(f"**/.{record_name}.*.part/{record_name}*"):  # in a staging folder
        if part.name.endswith(".recovered.mcap"):
            continue
        try:
            recover(part, peek)
            return sum(t.endswith("/car_state") for t, _, _ in read_mcap_messages(peek))
        except Exception:
            return 0
    return 0
