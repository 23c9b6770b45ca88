"""Helpers for the multi-process ROS tests: private domains, node processes, clean stops.

Every test gets its own ROS_DOMAIN_ID (loopback discovery), its own ROS_LOG_DIR, and stops
every process it started (SIGINT, then SIGKILL + ``fastdds shm clean``).
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import time
from pathlib import Path

import yaml

from fe_strategy_ros.nodes.launcher import node_command, shm_clean
from fe_strategy_ros.nodes.lifecycle import child_preexec
from fe_strategy_ros.nodes.rosenv import fresh_domain_id, ros_env

PLANT = ("plant_simulator", "fe_strategy_ros.nodes.plant_simulator")
AECMS = ("aecms_strategist", "fe_strategy_ros.nodes.aecms_strategist")
GENERIC = ("strategist", "fe_strategy_ros.nodes.strategist")
RECORDER = ("mcap_recorder", "fe_strategy_ros.nodes.mcap_recorder")


class Graph:
    """Processes of one test on one private domain; ``close()`` stops them all."""

    def __init__(self, tmp_path: Path):
        self.tmp = Path(tmp_path)
        self.domain_id = fresh_domain_id()
        (self.tmp / "ros_log").mkdir(exist_ok=True)
        self.env = ros_env(self.domain_id, base={**os.environ,
                                                 "ROS_LOG_DIR": str(self.tmp / "ros_log")})
        self.procs: list[tuple[str, subprocess.Popen]] = []
        self.killed = False

    def params(self, name: str, doc: dict) -> Path:
        """Write a params file ``{node: {param: value}}`` and return its path."""
        path = self.tmp / name
        path.write_text(yaml.safe_dump({n: {"ros__parameters": p} for n, p in doc.items()}))
        return path

    def start(self, node: tuple[str, str], *params_files: Path, name: str | None = None,
              capture: bool = False) -> subprocess.Popen:
        args = [*node_command(*node), "--ros-args"]
        for pf in params_files:
            args += ["--params-file", str(pf)]
        label = name or node[0]
        log = open(self.tmp / f"{label}.{len(self.procs)}.log", "wb")  # noqa: SIM115
        # like the launcher: the node dies with this process and takes early signals cleanly
        proc = subprocess.Popen(args, env={**self.env, "FE_STRATEGY_PARENT_PID": str(os.getpid())},
                                stdout=log, preexec_fn=child_preexec(os.getpid()),
                                stderr=subprocess.PIPE if capture else subprocess.STDOUT,
                                stdin=subprocess.DEVNULL)
        proc.log_path = log.name  # type: ignore[attr-defined]
        self.procs.append((label, proc))
        return proc

    def kill(self, proc: subprocess.Popen) -> None:
        proc.kill()
        proc.wait()
        self.killed = True
        shm_clean()

    def close(self) -> None:
        for _label, proc in self.procs:
            if proc.poll() is None:
                proc.send_signal(2)
                try:
                    proc.wait(3)
                except subprocess.TimeoutExpired:
                    self.kill(proc)
        if self.killed:
            shm_clean()

    def log(self, proc: subprocess.Popen) -> str:
        return Path(proc.log_path).read_text(errors="replace")


def wait_for(predicate, timeout: float, what: str, period: float = 0.02):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(period)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


def aecms_params_file(path: Path, s_soc: float = 0.5, s_t: float = 0.2) -> Path:
    """A valid A-ECMS params file with constant tables (save_params, the real writer)."""
    from fe_strategy_ros.core.track import load_track
    from fe_strategy_ros.io.files import save_params
    from fe_strategy_ros.strategies.aecms.tables import EquivalenceTables

    save_params(path, EquivalenceTables.constant(s_soc, s_t), track=load_track("marrakesh"))
    return path


@contextlib.contextmanager
def private_rclpy(domain_id: int):
    """An rclpy Context of its own on ``domain_id`` (in-process node tests)."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


def settle(node, gone: tuple[str, ...], timeout: float = 25.0) -> None:
    """Before an in-process node is destroyed: wait until the nodes ``gone`` (of processes that
    have exited) have left this node's graph (at once as a rule; up to Fast DDS's 20 s lease
    where a departure announcement was lost: a CI run on a loaded machine waited past 10 s
    after a race whose nodes had all exited). Destroying a participant while Fast DDS is still
    removing a departed peer's endpoints can deadlock in C (CI hung 8 min in
    ``rcl_node_fini`` -> ``DomainParticipant::set_listener`` while a discovery thread, in
    ``removeReaderProxyData``, waited on the participant's mutex), out of pytest-timeout's reach."""
    wait_for(lambda: not {n for n, _ns in node.get_node_names_and_namespaces()} & set(gone),
             timeout, f"{', '.join(gone)} to leave the graph", period=0.05)


def spin_until(executor, predicate, timeout: float, what: str):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.01)
        value = predicate()
        if value:
            return value
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")

