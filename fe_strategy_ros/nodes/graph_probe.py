"""Is a race with this root namespace already in the ROS graph? (before any node starts)

The root lock (:func:`rosenv.claim_root`) sees the runs of this machine only. When the run's
discovery reaches other machines (the user's ``ROS_STATIC_PEERS``, a discovery range of
``SUBNET`` or ``SYSTEM_DEFAULT``, a Fast DDS profile of their own: :func:`open_discovery`),
the launcher also looks at the graph on its domain for :data:`PROBE_S` and refuses (exit 2)
when a node of ours already runs under the root (:func:`check_graph`). Under loopback-only
discovery the lock is complete and nothing is probed (no start-up wait).

The probe is this module run as a subprocess with the run's environment, as ``ros2 node list
--no-daemon`` does it: a hidden node (name prefix ``_``), no parameter services, the graph's
``get_node_names_and_namespaces`` read until a node of ours under the root appears or the
time is up; it prints the full names it saw as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time

from fe_strategy_ros.core.validation import ConfigError

#: how long the graph is looked at when nothing is seen (``FE_STRATEGY_GRAPH_PROBE_S``
#: overrides it). ros2cli's ``--spin-time`` default, 0.5 s, misses most nodes: a Fast DDS
#: participant older than its initial announcements (5 x 0.1 s) is seen at its next periodic
#: one, up to 3 s later (measured: 0.0-3.03 s on loopback)
PROBE_S = 3.5
PROBE_VARIABLE = "FE_STRATEGY_GRAPH_PROBE_S"
#: start-up allowance of the probe process (Python + rclpy on a loaded machine)
START_S = 20.0
_RANGES_OPEN = ("SUBNET", "SYSTEM_DEFAULT")


def open_discovery(env: dict) -> str:
    """The setting of the run's environment ``env`` (after :func:`rosenv.race_env`) that lets
    discovery leave this machine, ``""`` when it is loopback only."""
    from fe_strategy_ros.nodes.rosenv import PROFILE_VARIABLES, loopback_profile

    peers = env.get("ROS_STATIC_PEERS", "").strip()
    if peers:
        return f"ROS_STATIC_PEERS={peers}"
    shipped = str(loopback_profile())
    for name in PROFILE_VARIABLES:
        value = env.get(name, "").strip()
        if value and value != shipped:
            return f"{name}={value} (a DDS profile of yours)"
    if any(env.get(name, "").strip() == shipped for name in PROFILE_VARIABLES):
        return ""  # the shipped profile: transports and discovery on 127.0.0.1
    rng = env.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "").strip()
    if rng in _RANGES_OPEN:
        return f"ROS_AUTOMATIC_DISCOVERY_RANGE={rng}"
    return ""


def full_name(name: str, namespace: str) -> str:
    return namespace.rstrip("/") + "/" + name


def conflicts(graph, root: str, namespaces, names) -> list[str]:
    """Full names of the nodes in ``graph`` ((name, namespace) pairs) named one of ``names``
    (ours) under ``root`` (below it too; the global root ``""``: in one of ``namespaces``,
    the run's own), sorted; hidden nodes (``_...``) are skipped."""
    root = "/" + root.strip("/") if root.strip("/") else ""
    own = {"/" + ns.strip("/") for ns in namespaces}
    seen = set()
    for name, ns in graph:
        ns = "/" + ns.strip("/")
        if name.startswith("_") or name not in names:
            continue
        inside = ns in own if not root else (ns == root or ns.startswith(root + "/"))
        if inside:
            seen.add(full_name(name, ns))
    return sorted(seen)


def probe(env: dict, root: str, namespaces, names, wait_s: float = PROBE_S) -> list[str]:
    """Run the probe process with ``env``: the conflicting nodes it saw. RuntimeError when it
    failed or did not answer in time."""
    from fe_strategy_ros.nodes.lifecycle import child_preexec

    cmd = [sys.executable, "-m", __name__, "--root", root, "--wait-s", str(wait_s),
           "--namespaces", *namespaces, "--names", *names]
    # its stop signals are held (a Ctrl-C lands in the launcher), SIGKILL when we die
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            stdin=subprocess.DEVNULL, text=True, start_new_session=True,
                            preexec_fn=child_preexec(os.getpid(), signal.SIGKILL))
    try:
        out, err = proc.communicate(timeout=wait_s + START_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise RuntimeError(f"no answer within {wait_s + START_S:g} s") from None
    except BaseException:  # interrupted: never left behind
        proc.kill()
        proc.communicate()
        raise
    if proc.returncode != 0:
        tail = (err.strip().splitlines() or [f"exit {proc.returncode}"])[-1]
        raise RuntimeError(tail[:300])
    try:
        return [str(n) for n in json.loads(out)["seen"]]
    except (ValueError, KeyError, TypeError):
        raise RuntimeError(f"unreadable answer {out[:100]!r}") from None


def probe_window_s(env: dict) -> float:
    """:data:`PROBE_S`, or the user's ``FE_STRATEGY_GRAPH_PROBE_S`` (ConfigError if bad)."""
    raw = env.get(PROBE_VARIABLE, "").strip()
    if not raw:
        return PROBE_S
    try:
        value = float(raw)
    except ValueError:
        value = float("nan")
    if not 0.0 < value <= 60.0:
        raise ConfigError(f"{PROBE_VARIABLE} = {raw[:40]!r}: expected seconds in (0, 60]")
    return value


def check_graph(env: dict, root: str, namespaces, wait_s: float | None = None) -> list[str]:
    """Refuse (ConfigError) a run whose root namespace the graph already holds, when its
    discovery is not loopback only; looks ``wait_s`` (default :func:`probe_window_s`) unless
    one is seen earlier. Returns notes for the console."""
    from fe_strategy_ros.nodes.launch_config import BRIDGE, PLANT, RECORDER, STRATEGIST_NODES

    reach = open_discovery(env)
    if not reach:
        return []
    domain = env.get("ROS_DOMAIN_ID", "0")
    wait_s = probe_window_s(env) if wait_s is None else wait_s
    names = sorted({PLANT[0], RECORDER[0], BRIDGE[0], *STRATEGIST_NODES})
    try:
        seen = probe(env, root, namespaces, names, wait_s)
    except RuntimeError as exc:
        return [f"discovery reaches beyond this machine ({reach}) but the graph on ROS "
                f"domain {domain} could not be looked at ({exc}): only this machine's runs "
                f"are checked for the same root namespace"]
    if seen:
        shown = ", ".join(seen[:5]) + (f" (+{len(seen) - 5} more)" if len(seen) > 5 else "")
        raise ConfigError(f"--root/--namespace = {root or '/'!r}: a race with this root "
                          f"namespace already runs on ROS domain {domain}: seen {shown} "
                          f"(discovery: {reach}); give another --root, or wait for it to "
                          f"finish")
    return [f"discovery reaches beyond this machine ({reach}): no other race under "
            f"{root or '/'} in the graph on ROS domain {domain} ({wait_s:g} s look)"]


def main(argv=None) -> int:
    """The probe process: JSON ``{"seen": [...]}`` on stdout."""
    p = argparse.ArgumentParser(prog="graph_probe")
    p.add_argument("--root", default="")
    p.add_argument("--wait-s", type=float, default=PROBE_S)
    p.add_argument("--namespaces", nargs="*", default=[])
    p.add_argument("--names", nargs="*", default=[])
    args = p.parse_args(argv)
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f"_fe_strategy_graph_probe_{os.getpid()}",
                             start_parameter_services=False)
    try:
        end, seen = time.monotonic() + args.wait_s, []
        while time.monotonic() < end and not seen:
            time.sleep(0.02)
            seen = conflicts(node.get_node_names_and_namespaces(), args.root,
                             args.namespaces, set(args.names))
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    print(json.dumps({"seen": seen}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
