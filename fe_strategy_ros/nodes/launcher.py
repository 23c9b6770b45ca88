"""Start the race graph (per car a plant_simulator and a strategist; one mcap_recorder) as
processes, wait for the race, stop them, and report each car's race.

There is no ``ros2 launch`` in the PyPI wheels, so this module does its job:

- everything is validated first (:func:`launch_config.validate`), nothing starts on bad input;
- the user's ROS environment is used as given; only unset variables get defaults (a free
  domain, loopback discovery: :func:`rosenv.race_env`), and the notes say which;
- the run lives under its own root namespace (``/fe_<race id>``) so runs sharing a domain never
  cross-talk; ``/clock`` and ``/diagnostics`` are remapped under it;
- children are born with a parent-death signal (:mod:`lifecycle`): they never outlive the
  launcher, whatever kills it; stopping is SIGINT, then SIGTERM, then SIGKILL;
- the recording goes to a temporary file renamed into place only for a finished race; a dead
  or frozen recorder is detected, its file recovered (:func:`io.bag.recover`) and reported;
- each car's race comes from its plant (the JSON it writes from what it published) and is
  cross-checked against the recording;
- every node takes its race topics only from the nodes started here (:mod:`trust`); a foreign
  publisher any of them names makes the run fail with "race compromised: ..." (no race is
  reported, the recording stays in the logs folder as evidence); a second run on the same
  root namespace and domain is refused before any node starts (:func:`rosenv.claim_root`;
  with discovery beyond this machine also one seen in the graph: :mod:`graph_probe`).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from fe_strategy_ros.core import resources
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.nodes import recording
from fe_strategy_ros.nodes.graph_probe import check_graph
from fe_strategy_ros.nodes.launch_config import (  # noqa: F401  (public names of the launcher)
    BRIDGE,
    BY_NAME_NODES,
    DEFAULT_STRATEGIST,
    GENERIC_STRATEGIST,
    PLANT,
    RECORDER,
    STRATEGIST_NODES,
    CarConfig,
    RaceConfig,
    params_document,
    strategist_node,
    validate,
)
from fe_strategy_ros.nodes.lifecycle import child_preexec
from fe_strategy_ros.nodes.live_server import check_live
from fe_strategy_ros.nodes.rosenv import claim_root, race_env, released
from fe_strategy_ros.nodes.trust_log import compromises, scan_log


@dataclass
class RaceOutcome:
    race: dict | None  # the first car's race (the only one for a single car)
    exit_codes: dict
    wall_s: float
    logs: dict
    errors: list
    start_ns: int = 0  # wall clock when the first node process was started
    races: dict = field(default_factory=dict)  # car name ("" = single unnamed car) -> race
    notes: list = field(default_factory=list)
    race_id: str = ""
    root: str = ""
    domain_id: int | None = None
    recorder_trouble: str = ""  # the recorder died or froze during the race
    rejected: bool = False  # a node refused its parameters (exit 2): a user error

    @property
    def ok(self) -> bool:
        return not self.errors and self.race is not None


class _NoAliases(yaml.SafeDumper):
    """rcl's params parser refuses YAML aliases (cars sharing one tables section)."""

    def ignore_aliases(self, data):
        return True


# -- processes ------------------------------------------------------------------------------
def node_command(script: str, module: str) -> list[str]:
    exe = resources.executable(script)  # lib/fe_strategy_ros/ (colcon) or the venv's bin/
    return [str(exe)] if exe is not None else [sys.executable, "-m", module]


def spawn(cmd: list[str], env: dict, log_path: Path, **kwargs) -> subprocess.Popen:
    """A node process that never outlives this one (parent-death signal, stop signals held
    until the node's handlers are in: see :mod:`lifecycle`)."""
    env = {**env, "FE_STRATEGY_PARENT_PID": str(os.getpid())}
    with open(log_path, "wb") as log:
        return subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True,
                                preexec_fn=child_preexec(os.getpid()), **kwargs)


def process_state(proc: subprocess.Popen) -> str:
    """``R``, ``S``, ``T`` (stopped), ... from /proc; ``""`` if gone or unknown."""
    try:
        stat = Path(f"/proc/{proc.pid}/stat").read_text()
        return stat.rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return ""


def stop_process(proc: subprocess.Popen, grace_s: float = 3.0) -> int:
    """SIGINT, then SIGTERM, then SIGKILL (+ fastdds shm clean). Returns the exit code."""
    for sig, wait in ((signal.SIGINT, grace_s), (signal.SIGTERM, 2.0)):
        if proc.poll() is not None:
            return proc.returncode
        proc.send_signal(sig)
        proc.send_signal(signal.SIGCONT)  # a stopped (SIGSTOP) node takes the signal too
        try:
            return proc.wait(wait)
        except subprocess.TimeoutExpired:
            pass
    return kill_process(proc)


def kill_process(proc: subprocess.Popen) -> int:
    if proc.poll() is None:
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


def _ros_args(ns: str, root: str, params_file: Path) -> list[str]:
    args = ["--ros-args", "--params-file", str(params_file), "-r", "/clock:=clock",
            "-r", f"/diagnostics:={root}/diagnostics"]
    return args + (["-r", f"__ns:={ns}"] if ns else [])


def trust_everyone_started(doc: dict) -> dict:
    """Every node of the run takes its race topics only from the nodes started here
    (``trusted_nodes``, see :mod:`trust`)."""
    started = sorted(doc)
    for section in doc.values():
        section["ros__parameters"]["trusted_nodes"] = started
    return doc


def compromised(logs: dict, reported_only: bool = False) -> list[str]:
    """``NODE on TOPIC (seen by WHO)`` for every foreign publisher a node of the run named on
    a topic that compromises the race (``reported_only``: on one that does not, /diagnostics;
    :func:`trust_log.compromises`)."""
    return [f"{node} published on {topic} (seen by {', '.join(who)})"
            for (node, topic), who in _foreign(logs, reported_only).items()]


def _foreign(logs: dict, reported_only: bool) -> dict[tuple[str, str], list[str]]:
    seen: dict[tuple[str, str], list[str]] = {}
    for who, log in logs.items():
        for key in scan_log(log):
            if compromises(key[1]) != reported_only:
                seen.setdefault(key, []).append(who)
    return seen


# -- the run --------------------------------------------------------------------------------
def run_race(cfg: RaceConfig) -> RaceOutcome:
    """Run the graph once (validated first: ConfigError before anything starts)."""
    track, track_file, plans = validate(cfg)
    live_notes = []
    if cfg.live is not None:  # bind-tested before any node starts; port 0 -> a free port
        cfg.live, live_notes = check_live(cfg.live)
    try:
        env, claim, notes = race_env(cfg.domain_id)
    except (ValueError, RuntimeError) as exc:  # e.g. ROS_DOMAIN_ID=car23
        raise ConfigError(str(exc)) from None
    notes = [*live_notes, *notes]
    with released(claim):
        with claim_root(int(env["ROS_DOMAIN_ID"]), cfg.root_ns):
            # discovery beyond this machine: the lock cannot see the others, the graph can
            notes += check_graph(env, cfg.root_ns, [cfg.root_ns, *(p.ns for p in plans)])
            return _run(cfg, track, track_file, plans, env, notes)


def _run(cfg, track, track_file, plans, env, notes) -> RaceOutcome:
    logs_dir = Path(cfg.logs_dir or tempfile.mkdtemp(prefix="fe_race_"))
    logs_dir.mkdir(parents=True, exist_ok=True)
    try:
        out = _run_in(cfg, track, track_file, plans, env, notes, logs_dir)
    except BaseException:  # interrupted: nothing failed, nothing to keep
        _drop_logs(cfg, logs_dir)
        raise
    if out.errors or any(code not in (0, None) for code in out.exit_codes.values()):
        if cfg.logs_dir is None:
            out.notes.append(f"the nodes' logs of this failed run are kept in {logs_dir}")
    else:
        _drop_logs(cfg, logs_dir)
    return out


def _drop_logs(cfg, logs_dir: Path) -> None:
    """The temporary log folder of a run that went well (a folder given by --logs stays)."""
    if cfg.logs_dir is None:
        shutil.rmtree(logs_dir, ignore_errors=True)


def _regulated_track_file(cfg, track, track_file: str, plans, logs_dir: Path) -> str:
    """With ``cfg.regulations``: the track under those rules written for the nodes (the
    recorder embeds its text in the bag, so replays see the rules the race ran under)."""
    if cfg.regulations is None:
        return track_file
    from fe_strategy_ros.io.files import save_track

    path = save_track(track, logs_dir / f"{track.name}_{cfg.regulations}.yaml",
                      f"{track_file} under --regulations {cfg.regulations}")
    for plan in plans:
        plan.plant_params["track_file"] = str(path)
    return str(path)


def _run_in(cfg, track, track_file, plans, env, notes, logs_dir: Path) -> RaceOutcome:
    track_file = _regulated_track_file(cfg, track, track_file, plans, logs_dir)
    record_tmp = recording.temp_path(cfg.record, cfg.race_id)
    results = {p.car.name: logs_dir / f"result_{p.car.name or 'car'}.json" for p in plans}
    for path in results.values():
        path.unlink(missing_ok=True)
    params_file = logs_dir / "race_params.yaml"
    doc = trust_everyone_started(params_document(cfg, plans, track_file, record_tmp, results))
    params_file.write_text(yaml.dump(doc, Dumper=_NoAliases, sort_keys=False))
    timeout = cfg.timeout_s
    if timeout is None:
        scale = float(plans[0].plant_params.get("time_scale", 50.0))
        timeout = 120.0 + (track.laps * 120.0 / scale if cfg.pacing == "timed" else 0.0)
    out = RaceOutcome(None, {}, 0.0, {}, [], notes=notes, race_id=cfg.race_id,
                      root=cfg.root_ns or "/", domain_id=int(env["ROS_DOMAIN_ID"]))
    try:
        procs = _start_and_wait(cfg, plans, env, params_file, logs_dir, timeout, out)
    except BaseException:  # interrupted: the outputs stay as they were
        recording.discard(record_tmp)
        raise
    _collect(cfg, plans, procs, results, record_tmp, logs_dir, out)
    return out


def _start_and_wait(cfg, plans, env, params_file, logs_dir, timeout, out) -> dict:
    root = cfg.root_ns
    specs = [("foxglove_bridge", BRIDGE, root)] if cfg.live is not None else []
    specs.append(("mcap_recorder", RECORDER, root))
    for plan in plans:
        tag = f"{plan.car.name}." if plan.car.name else ""
        specs.append((f"{tag}{plan.strategist_node[0]}", plan.strategist_node, plan.ns))
        specs.append((f"{tag}plant_simulator", PLANT, plan.ns))
    procs: dict[str, subprocess.Popen] = {}
    t_start, out.start_ns = time.monotonic(), time.time_ns()
    restore = _signals_raise()
    try:
        for name, (_node, script, module), ns in specs:
            log = logs_dir / f"{name}.log"
            out.logs[name] = str(log)
            procs[name] = spawn([*node_command(script, module),
                                 *_ros_args(ns, root, params_file)], env, log)
        _wait(procs, timeout, out)
    finally:
        for name in reversed(list(procs)):
            proc = procs[name]
            if proc.poll() is None:
                frozen = name == "mcap_recorder" and process_state(proc) == "T"
                out.exit_codes[name] = kill_process(proc) if frozen else stop_process(proc)
            else:
                out.exit_codes[name] = proc.returncode
        out.wall_s = time.monotonic() - t_start
        restore()
    return procs


def _signals_raise():
    """SIGTERM / SIGHUP -> KeyboardInterrupt while the graph runs, so the nodes are stopped and
    the outputs are left as they were. Returns a function restoring the old handlers."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def handler(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    old = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    if old[signal.SIGINT] is signal.SIG_IGN:
        # a shell starts background jobs with SIGINT ignored; kill -INT must still stop us
        signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGHUP, handler)

    def restore():
        for sig, h in old.items():
            signal.signal(sig, h)

    return restore


def _wait(procs: dict, timeout: float, out: RaceOutcome) -> None:
    """Until every plant and the recorder are done. A strategist that dies mid-race is covered
    by its plant's fallback; a node rejecting its configuration (exit 2) stops the run at once; a
    dead or frozen recorder does not stop the race (its file is recovered afterwards)."""
    plants = {n: p for n, p in procs.items() if n.endswith("plant_simulator")}
    rec = procs["mcap_recorder"]
    deadline = time.monotonic() + timeout
    done_at, rec_note = None, ""
    while time.monotonic() < deadline:
        time.sleep(0.02)
        for name, proc in procs.items():
            if proc.poll() == 2:
                out.errors.append(f"{name} rejected its configuration (exit 2)")
                out.rejected = True
                return
        bad = [n for n, p in plants.items() if p.poll() not in (None, 0)]
        if bad:
            out.errors.append(f"{bad[0]} failed before the race finished")
            return
        rec_note = out.recorder_trouble = rec_note or _recorder_trouble(rec, out)
        if all(p.poll() == 0 for p in plants.values()):
            done_at = done_at or time.monotonic()
            if rec.poll() is not None or rec_note or time.monotonic() - done_at > 10.0:
                return
            if compromised(out.logs):  # the recorder may wait for a result it dropped
                return
    out.errors.append(f"race did not finish within {timeout:g} s")


def _recorder_trouble(rec: subprocess.Popen, out: RaceOutcome) -> str:
    code = rec.poll()
    if code not in (None, 0):
        note = f"mcap_recorder died (exit {code}) during the race; the race goes on"
    elif code is None and process_state(rec) == "T":
        note = "mcap_recorder is frozen (stopped); the race goes on"
    else:
        return ""
    out.notes.append(note)
    return note


def _collect(cfg, plans, procs, results, record_tmp, logs_dir, out: RaceOutcome) -> None:
    """Each car's race from its plant; the recording checked, recovered, renamed into place."""
    for plan in plans:
        path = results[plan.car.name]
        if path.is_file():
            out.races[plan.car.name] = json.loads(path.read_text())
    foreign = compromised(out.logs)
    if foreign:  # never a race time presented as valid
        out.errors.append("race compromised: " + "; ".join(foreign))
    fakes = compromised(out.logs, reported_only=True)
    if fakes:  # the race stands; its diagnostics came from its own nodes only
        out.notes.append("untrusted publisher: " + "; ".join(fakes) + ": what came on the "
                         "topic meanwhile was kept off the race's /diagnostics (the "
                         "recording's /untrusted/diagnostics holds it)")
        named = [f"{node} on {topic}" for node, topic in _foreign(out.logs, True)]
        for race in out.races.values():  # the plant's own list names those it saw
            race["foreign_publishers"] = [*race.get("foreign_publishers", []), *named]
    # every plant finished its race: report it, even if a strategist died on the way (the
    # fallback drove on; the exit code says so)
    finished = len(out.races) == len(plans) and not out.errors
    stopped = (130, -signal.SIGINT, -signal.SIGTERM) if out.errors else ()  # by us, after a fault
    for name, code in out.exit_codes.items():
        if code in stopped:
            continue
        if code not in (0, None) and not (name == "mcap_recorder" and out.recorder_trouble):
            out.errors.append(f"{name} exited with {code} (log: {out.logs[name]})")
    prefixes = {p.car.name: p.ns[len(cfg.root_ns):] for p in plans}  # bag names: root stripped
    rec = recording.check(record_tmp, prefixes, out.races)
    out.notes += rec.notes
    if finished:
        out.errors += rec.errors
        out.race = out.races[plans[0].car.name]
    if finished and not out.errors:  # any node that died (the live bridge too): not published
        recording.publish(rec.path, cfg.record)
    else:
        kept = recording.keep_partial(rec.path, logs_dir)
        if kept is not None:
            out.notes.append(f"partial recording of this failed run kept in {kept}; "
                             f"{cfg.record} left as it was")
    recording.discard(record_tmp)
