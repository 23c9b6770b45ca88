"""Start the race graph (plant_simulator, a strategist, mcap_recorder) as three processes.

There is no ``ros2 launch`` in the PyPI wheels, so this module does its job: one generated
params file for all nodes (``--ros-args --params-file``), one fresh ``ROS_DOMAIN_ID`` per run
(loopback discovery, :func:`rosenv.ros_env`), wait for the race to finish, stop the rest
(SIGINT, then SIGTERM, then SIGKILL + ``fastdds shm clean``), and rebuild the race from the MCAP
recording. """

from __future__ import annotations

import importlib.util
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from fe_strategy_ros.core import resources
from fe_strategy_ros.core.track import load_track, resolve_track_path
from fe_strategy_ros.core.validation import ConfigError, read_yaml
from fe_strategy_ros.io.bag import race_from_mcap
from fe_strategy_ros.nodes.rosenv import fresh_domain_id, ros_env

#: strategist name -> (node name, console script, module); other names use the generic node.
STRATEGIST_NODES = {
    "aecms": ("aecms_strategist", "aecms_strategist", "fe_strategy_ros.nodes.aecms_strategist"),
    "dp_policy": ("dp_policy_strategist", "dp_policy_strategist",
                  "fe_strategy_ros.nodes.dp_strategist"),
    "sdp": ("dp_policy_strategist", "dp_policy_strategist", "fe_strategy_ros.nodes.dp_strategist"),
}
#: nodes whose ``strategy`` parameter selects the registered strategy by name
BY_NAME_NODES = ("strategist", "dp_policy_strategist")
GENERIC_STRATEGIST = ("strategist", "strategist", "fe_strategy_ros.nodes.strategist")


@dataclass
class RaceConfig:
    """One run of the graph; ``None`` fields keep the params file's value."""

    track: str = "marrakesh"
    strategist: str = "aecms"
    t0_c: float | None = None
    sc_periods: list[tuple[int, int]] | None = None
    random_sc: bool = False
    seed: int | None = None
    pacing: str = "lockstep"
    time_scale: float | None = None
    command_timeout_s: float | None = None
    fallback_policy: str | None = None
    race_params: str | Path | None = None  # None: the package's config/race_params.yaml
    strategist_params: str | Path | None = None
    record: str | Path = "out/race.mcap"
    timeout_s: float | None = None
    logs_dir: str | Path | None = None
    domain_id: int | None = None
    extra: dict = field(default_factory=dict)  # node name -> {param: value}


@dataclass
class RaceOutcome:
    race: dict | None
    exit_codes: dict
    wall_s: float
    logs: dict
    errors: list
    start_ns: int = 0  # wall clock when the first node process was started

    @property
    def ok(self) -> bool:
        return not self.errors and self.race is not None


# -- params ---------------------------------------------------------------------------------
def _section(doc: dict, node: str) -> dict:
    for key in ("/**/" + node, node, "/" + node, "/**"):
        if isinstance(doc.get(key), dict) and "ros__parameters" in doc[key]:
            return dict(doc[key]["ros__parameters"])
    return {}


def _read_yaml(path: str | Path, what: str) -> dict:
    doc = read_yaml(path, what) or {}
    if not isinstance(doc, dict):
        raise ConfigError(f"{what} {path}: expected a mapping of node names")
    return doc


def strategist_node(name: str) -> tuple[str, str, str]:
    node = STRATEGIST_NODES.get(name)
    if node and importlib.util.find_spec(node[2]) is not None:
        return node
    return GENERIC_STRATEGIST


def build_params(cfg: RaceConfig, track_file: str) -> dict:
    """The merged params document for the three nodes of one run."""
    base = _read_yaml(cfg.race_params or resources.race_params(), "race params file")
    s_node = strategist_node(cfg.strategist)[0]
    plant_p = _section(base, "plant_simulator")
    strat_p = _section(base, "aecms_strategist" if cfg.strategist == "aecms" else s_node)
    rec_p = _section(base, "mcap_recorder")
    tables = cfg.strategist_params
    if tables is None and cfg.strategist == "aecms":
        tables = resources.default_aecms_params()
    if tables is not None:
        if s_node == GENERIC_STRATEGIST[0]:
            strat_p["strategy_params"] = str(Path(tables).resolve())
        else:
            section = _section(_read_yaml(tables, "strategist params file"), s_node)
            if not section:
                raise ConfigError(f"strategist params file {tables}: {s_node}.ros__parameters: "
                                  f"missing (required mapping)")
            strat_p = {**section, **strat_p}
    if s_node in BY_NAME_NODES:
        strat_p["strategy"] = cfg.strategist
    plant_p.update(track_file=track_file, pacing=cfg.pacing, random_sc=bool(cfg.random_sc),
                   min_subscribers=2, min_safety_car_subscribers=1)
    for key, value in (("t0_c", cfg.t0_c), ("seed", cfg.seed), ("time_scale", cfg.time_scale),
                       ("command_timeout_s", cfg.command_timeout_s),
                       ("fallback_policy", cfg.fallback_policy)):
        if value is not None:
            plant_p[key] = float(value) if isinstance(value, float) else value
    if cfg.sc_periods is not None:
        plant_p["sc_periods"] = [int(x) for p in sorted(cfg.sc_periods) for x in p]
    timed = cfg.pacing == "timed"
    strat_p.update(track_file=track_file, min_command_subscribers=2, use_sim_time=timed)
    rec_p.update(output=str(Path(cfg.record).resolve()), record_clock=timed,
                 stop_on_race_result=True)
    doc = {"plant_simulator": plant_p, s_node: strat_p, "mcap_recorder": rec_p}
    for node, values in cfg.extra.items():
        doc.setdefault(node, {}).update(values)
    return {node: {"ros__parameters": p} for node, p in doc.items()}


# -- processes ------------------------------------------------------------------------------
def node_command(script: str, module: str) -> list[str]:
    exe = resources.executable(script)  # lib/fe_strategy_ros/ (colcon) or the venv's bin/
    return [str(exe)] if exe is not None else [sys.executable, "-m", module]


def stop_process(proc: subprocess.Popen, grace_s: float = 3.0) -> int:
    """SIGINT, then SIGTERM, then SIGKILL (+ fastdds shm clean). Returns the exit code."""
    for sig, wait in ((signal.SIGINT, grace_s), (signal.SIGTERM, 2.0)):
        if proc.poll() is not None:
            return proc.returncode
        proc.send_signal(sig)
        try:
            return proc.wait(wait)
        except subprocess.TimeoutExpired:
            pass
    proc.kill()
    proc.wait()
    shm_clean()
    return proc.returncode


def shm_clean() -> None:
    """Remove Fast DDS shared-memory segments left by killed processes."""
    exe = Path(sys.prefix) / "bin" / "fastdds"
    cmd = [str(exe)] if exe.is_file() else [shutil.which("fastdds") or "fastdds"]
    try:
        subprocess.run([*cmd, "shm", "clean"], capture_output=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired):
        pass


def run_race(cfg: RaceConfig) -> RaceOutcome:
    """Run the graph once; the race dict is rebuilt from the recording."""
    track = load_track(cfg.track)
    track_file = str(resolve_track_path(cfg.track).resolve())
    if cfg.pacing not in ("lockstep", "timed"):
        raise ConfigError(f"pacing = {cfg.pacing!r}: expected lockstep or timed")
    params = build_params(cfg, track_file)
    logs_dir = Path(cfg.logs_dir or tempfile.mkdtemp(prefix="fe_race_"))
    logs_dir.mkdir(parents=True, exist_ok=True)
    params_file = logs_dir / "race_params.yaml"
    params_file.write_text(yaml.safe_dump(params, sort_keys=False))
    Path(cfg.record).parent.mkdir(parents=True, exist_ok=True)
    env = ros_env(cfg.domain_id if cfg.domain_id is not None else fresh_domain_id())
    timeout = cfg.timeout_s
    if timeout is None:
        scale = float(params["plant_simulator"]["ros__parameters"].get("time_scale", 50.0))
        timeout = 120.0 + (track.laps * 120.0 / scale if cfg.pacing == "timed" else 0.0)
    s_node, s_script, s_module = strategist_node(cfg.strategist)
    specs = {"mcap_recorder": ("mcap_recorder", "fe_strategy_ros.nodes.mcap_recorder"),
             s_node: (s_script, s_module),
             "plant_simulator": ("plant_simulator", "fe_strategy_ros.nodes.plant_simulator")}
    procs, logs, errors, codes = {}, {}, [], {}
    t_start, start_ns = time.monotonic(), time.time_ns()
    old_term = _on_sigterm_raise()
    try:
        for name, (script, module) in specs.items():
            logs[name] = logs_dir / f"{name}.log"
            with open(logs[name], "wb") as log:
                procs[name] = subprocess.Popen(
                    [*node_command(script, module), "--ros-args", "--params-file",
                     str(params_file)], env=env, stdout=log, stderr=subprocess.STDOUT,
                    stdin=subprocess.DEVNULL, start_new_session=True)
        _wait(procs, s_node, timeout, errors)
    finally:
        for name, proc in procs.items():
            codes[name] = stop_process(proc) if proc.poll() is None else proc.returncode
        wall = time.monotonic() - t_start
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
    for name, code in codes.items():
        if code not in (0, None):
            errors.append(f"{name} exited with {code} (log: {logs[name]})")
    race = None
    try:
        race = race_from_mcap(cfg.record)
    except Exception as exc:  # incomplete recording: report, don't hide the node errors
        errors.append(f"cannot rebuild the race from {cfg.record}: {exc}")
    return RaceOutcome(race, codes, wall, {k: str(v) for k, v in logs.items()}, errors,
                       start_ns)


def _on_sigterm_raise():
    """SIGTERM -> KeyboardInterrupt, so the nodes are stopped too. Returns the old handler."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        return None

    def handler(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        # a shell starts background jobs with SIGINT ignored; Ctrl-C / kill -INT must still stop
        # the race and close the recording
        signal.signal(signal.SIGINT, signal.default_int_handler)
    return signal.signal(signal.SIGTERM, handler)


def _wait(procs: dict, strategist: str, timeout: float, errors: list) -> None:
    """Until the plant and the recorder are done. A strategist that dies mid-race is covered by
    the plant's fallback (reported at the end); one rejecting its configuration (exit 2)
    stops the run at once."""
    plant_p, rec = procs["plant_simulator"], procs["mcap_recorder"]
    deadline = time.monotonic() + timeout
    plant_done_at = None
    while time.monotonic() < deadline:
        time.sleep(0.02)
        if procs[strategist].poll() == 2:
            errors.append(f"{strategist} rejected its configuration (exit 2)")
            return
        if plant_p.poll() not in (None, 0) or rec.poll() not in (None, 0):
            bad = "plant_simulator" if plant_p.poll() not in (None, 0) else "mcap_recorder"
            errors.append(f"{bad} failed before the race finished")
            return
        if plant_p.poll() == 0:
            plant_done_at = plant_done_at or time.monotonic()
            if rec.poll() == 0 or time.monotonic() - plant_done_at > 10.0:
                return
    errors.append(f"race did not finish within {timeout:g} s")
