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


def assert_equals_offline(race: dict, off: dict) -> None:
    """A graph race is its offline race: the race time, every series a recording carries
    (core.record), feasibility, and no fallback lap."""
    import numpy as np

    from fe_strategy_ros.core import record

    assert abs(race["race_time_s"] - off["race_time_s"]) <= 1e-9
    for s in record.RECORDED:
        if s.dtype == "float":
            np.testing.assert_allclose(race[s.name], off[s.name], rtol=0, atol=1e-12,
                                       err_msg=s.name)
        else:
            assert race[s.name] == off[s.name], s.name
    assert race["feasible"] == off["feasible"]
    assert race["fallback_laps"] == []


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


class Rogue:
    """In-process rclpy nodes that join a running race as foreign publishers.

    ``rows``: ``(node name, topic, QoS, make(lap) -> message)``. Once the race's car_state
    reports ``after_lap`` laps, each row's node publishes its forged message every 0.1 s for
    ``burst_s`` (so the recorder's reader that matches any writer gets it too), then its
    publisher leaves (the race goes on, compromised). ``after_lap`` None: from the start to
    the end."""

    def __init__(self, domain_id: int, root: str, rows, after_lap: int | None = 2,
                 burst_s: float = 1.5, early: bool = False):
        import threading

        import rclpy
        from fe_strategy_msgs.msg import CarState
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile

        from fe_strategy_ros.io.messages import CAR_STATE, LATCHED_QOS

        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.root, self.rows, self.after_lap, self.burst_s = root, rows, after_lap, burst_s
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.nodes = [rclpy.create_node(name, namespace=root, context=self.ctx)
                      for name, *_ in rows]
        self.lap, self.sent = -1, {name: 0 for name, *_ in rows}
        deep = QoSProfile(depth=100, reliability=LATCHED_QOS.reliability,
                          durability=LATCHED_QOS.durability)  # our own forged states too
        self.nodes[0].create_subscription(CarState, f"{root}/{CAR_STATE}", self._on_state, deep)
        for node in self.nodes:
            self.executor.add_node(node)
        # ``early``: the writers exist before the race starts, so every node can discover them
        # while the plant waits for its readers (a writer made at the grid state was not always
        # in the recorder's graph before a lockstep race had ended); not for rogues on a peer
        # topic (their mere presence compromises the race before the grid state)
        self._pubs = self._publishers() if early else None
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _on_state(self, msg) -> None:
        if msg.command_note != "rogue":  # the race's, not our own forged one
            self.lap = max(self.lap, int(msg.lap_completed))

    def _run(self) -> None:
        import time

        while not self._stop.is_set() and self.after_lap is not None and \
                self.lap < self.after_lap:
            self.executor.spin_once(timeout_sec=0.02)
        pubs = self._pubs or self._publishers()
        end = time.monotonic() + (self.burst_s if self.after_lap is not None else 1e9)
        while not self._stop.is_set() and time.monotonic() < end:
            for pub, name, make in pubs:
                pub.publish(make(self.lap + 1))
                self.sent[name] += 1
            self.executor.spin_once(timeout_sec=0.0)
            time.sleep(0.1)
        for (pub, _name, _make), node in zip(pubs, self.nodes, strict=True):
            node.destroy_publisher(pub)
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def _publishers(self) -> list:
        return [(node.create_publisher(type(make(1)), f"{self.root}/{topic}", qos), name, make)
                for node, (name, topic, qos, make) in zip(self.nodes, self.rows, strict=True)]

    def close(self, gone: tuple[str, ...] = ()) -> None:
        import rclpy
        from ros_helpers import settle

        self._stop.set()
        self.thread.join(10)
        if gone:
            settle(self.nodes[0], gone)
        for node in self.nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def udp_binds(pid: int) -> list[str]:
    """Local addresses of the UDP sockets of process ``pid`` (``ss -uapn``)."""
    out = subprocess.run(["ss", "-uapn"], capture_output=True, text=True).stdout
    return [line.split()[3] for line in out.splitlines() if f"pid={pid}," in line]
