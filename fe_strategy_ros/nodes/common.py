"""What the race graph's nodes share: parameter declaration, the fallback policy, /diagnostics,
main().

Topic names, QoS and message conversion are :mod:`fe_strategy_ros.io.messages` (re-exported
here for the nodes). Signals and parent death: :mod:`fe_strategy_ros.nodes.lifecycle`.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from fe_strategy_ros.core import resources
from fe_strategy_ros.core.plant import Command
from fe_strategy_ros.core.race import Observation
from fe_strategy_ros.core.scenarios import Scenario, sc_law
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.io.messages import (  # noqa: F401  (the nodes' names for them)
    CAR_STATE,
    CLOCK,
    CLOCK_QOS,
    COMMAND_QOS,
    COMMAND_SUB_QOS,
    GRAPH_TOPICS,
    GROUND_TRUTH,
    LATCHED_QOS,
    RACE_RESULT,
    SAFETY_CAR,
    STRATEGY_COMMAND,
    am_phase_from_msg,
    command_to_msg,
    flag_note,
    msg_to_command,
    msg_to_observation,
    stamp_from_ns,
    stamp_to_ns,
    state_mismatch,
    state_to_msg,
)
from fe_strategy_ros.nodes.launch_config import FALLBACKS
from fe_strategy_ros.nodes.lifecycle import StopFlag
from fe_strategy_ros.nodes.rosenv import check_user_env, default_loopback
from fe_strategy_ros.strategies.baseline import EvenSpreadStrategy

FALLBACK_POLICIES = FALLBACKS

#: ROS convention: one absolute /diagnostics topic, status names say which node (the launcher
#: remaps it to ``<run root>/diagnostics`` so runs sharing a domain stay apart).
DIAGNOSTICS = "/diagnostics"
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
#: what the recorder can record: the graph's topics and /diagnostics
def plant_scenario(p: dict, laps: int) -> tuple[Scenario, dict | None]:
    """The plant's race from its parameters ``p``: T0 and the SC periods (``sc_periods``
    pairs, or drawn from the ``sc_law`` with ``seed`` when ``random_sc``), and how they were
    drawn (the race JSON's ``random_sc``: law and seed; None: given)."""
    law = sc_law(p["sc_law"], "sc_law")
    if p["random_sc"]:
        periods = law.sample(np.random.default_rng(p["seed"]), 1, laps)[0].sc_periods
    else:
        flat = list(p["sc_periods"] or [])
        if len(flat) % 2:
            raise ConfigError(f"sc_periods = {flat}: expected pairs [start_lap, laps, ...], "
                              f"got an odd number of values")
        periods = tuple(sorted(zip(flat[0::2], flat[1::2], strict=True)))
    drawn = {"sc_law": p["sc_law"], "seed": int(p["seed"])} if p["random_sc"] else None
    return Scenario(float(p["t0_c"]), tuple(periods)).validate(laps), drawn


def race_car(track: Track, profile: str, overrides, seed: int) -> tuple:
    """The real car a plant node races (``None``: the model itself), drawn as offline: race 0
    of ``seed`` (``fe-strategy simulate --car PROFILE --car-seed SEED`` is the same car), and
    its record for the race's JSON (:func:`~fe_strategy_ros.core.car.car_record`, with the
    car's true biases)."""
    from fe_strategy_ros.core import car as car_model
    from fe_strategy_ros.core import race_rules

    prof = car_model.load_profile(profile or "exact", list(overrides or []), track=track.name,
                                  field="car_profile", set_field="car_set")
    car = None if prof.is_exact else car_model.draw(
        prof, [0], race_rules.horizon_laps(track, track.regulations), seed)
    return car, car_model.car_record(prof, seed, overrides, car)


def declare_car(node) -> dict:
    """The plant's real-car parameters (its ``seed`` seeds the car's draws too)."""
    return {"car_profile": declare(node, "car_profile", "exact", "the real car: a profile of "
                                   "config/cars/ or a YAML path (exact = the model)",
                                   read_only=True),
            "car_set": declare(node, "car_set", Parameter.Type.STRING_ARRAY,
                               "KEY=VALUE overrides of the car profile", read_only=True)}


def publish_truth(pub, track: Track, state, common: dict, done: bool):
    """The plant's truth of the car on :data:`GROUND_TRUTH` (what the recorder keeps beside
    what the car reported); returns the message."""
    msg = state_to_msg(track, state, **common)
    msg.race_finished = done
    pub.publish(msg)
    return msg


RECORDABLE = {**GRAPH_TOPICS, DIAGNOSTICS: (DiagnosticArray, DIAGNOSTICS_QOS)}
LEVELS = {"ok": DiagnosticStatus.OK, "warn": DiagnosticStatus.WARN,
          "error": DiagnosticStatus.ERROR, "stale": DiagnosticStatus.STALE}


class Shipped(dict):
    """A node's section of ``config/race_params.yaml``: the one home of the defaults it lists
    (the node declares them from here; the launcher and ``--help`` read the same file). A key
    the file lacks is a ConfigError naming it."""

    def __init__(self, section: str):
        super().__init__(resources.node_defaults(section))
        self.section = section

    def __missing__(self, key: str):
        raise ConfigError(f"{resources.race_params()}: /**/{self.section}.ros__parameters."
                          f"{key}: missing (the node's default is kept there)")


def declare(node: Node, name: str, default, description: str, lo=None, hi=None,
            read_only: bool = False):
    """Declare a parameter with a descriptor (and a range for numbers); return its value.

    ``default`` may be a ``rclpy.Parameter.Type`` to declare a typed parameter with no value
    (used for lists that may be empty: an empty YAML list leaves such a parameter unset).
    """
    desc = ParameterDescriptor(description=description, read_only=read_only)
    if lo is not None and isinstance(default, float):
        desc.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi))]
    elif lo is not None and isinstance(default, int) and not isinstance(default, bool):
        desc.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
    return node.declare_parameter(name, default, desc).value


def fallback_command(track: Track, obs: Observation, policy: str) -> Command:
    """What the plant drives when no valid command came in time.

    ``baseline``: :class:`EvenSpreadStrategy` (remaining energy spread evenly, TM for T_max);
    ``safe``: least energy, most cooling, no attack (BE min, TM max, AM 0).
    """
    if policy == "baseline":
        return EvenSpreadStrategy().decide(track, obs)
    if policy == "safe":
        return Command.constant(obs.state.batch, track.be_lap_min_kwh, track.thermal_mode_max, 0)
    raise ValueError(f"fallback_policy = {policy!r}: expected one of {FALLBACK_POLICIES}")


def diagnostics_msg(node: Node, task: str, level: str, message: str, values: dict,
                    stamp_ns: int | None = None) -> DiagnosticArray:
    """One DiagnosticStatus ``<node fqn>: <task>`` (hardware_id = the node's namespace)."""
    status = DiagnosticStatus(level=LEVELS[level], name=f"{node.get_fully_qualified_name()}: "
                              f"{task}", message=message, hardware_id=node.get_namespace())
    status.values = [KeyValue(key=str(k), value=_kv(v)) for k, v in values.items()]
    msg = DiagnosticArray(status=[status])
    msg.header.stamp = stamp_from_ns(node.get_clock().now().nanoseconds if stamp_ns is None
                                     else stamp_ns)
    return msg


def _kv(value) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, (list, tuple)):
        return ",".join(str(v) for v in value)
    return str(value)


def run_node(prog: str, make_node: Callable[[], Node], args=None) -> int:
    """The main() shared by the graph's executables; returns the exit code.

    Spins until the node's ``finished`` future (if it has one) completes or a stop signal
    (SIGINT/SIGTERM/SIGHUP, or the launcher's death) comes; then the node's ``drain(executor)``
    (if any) takes what is still queued. A bad parameter or config file prints
    ``<prog>: error: <field ...>`` to stderr and returns 2. After a stop the node's
    ``interrupted_exit_code`` (default 0) is returned; a stop while starting returns 130.
    """
    flag = StopFlag().install()
    try:
        return _run(prog, make_node, args, flag)
    finally:
        flag.hold()


def _run(prog: str, make_node: Callable[[], Node], args, flag: StopFlag) -> int:
    try:  # a garbage discovery setting: one line naming it, not rcl's traceback
        check_user_env()
    except ValueError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    note = default_loopback()
    if flag.stop:
        return 130
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # malformed --params-file / --ros-args: rcl names the file
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    node, code = None, 130
    try:
        flag.interruptible = True
        node = make_node()
        flag.interruptible = False
        if note:
            node.get_logger().info(note)
        code = _spin(node, flag)
    except (ConfigError, ParameterException) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 130
    finally:
        flag.interruptible = False
        try:
            if node is not None:
                node.destroy_node()
        finally:
            rclpy.try_shutdown()
    return code


def _spin(node: Node, flag: StopFlag) -> int:
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    finished = getattr(node, "finished", None)
    while not flag.stop and not (finished is not None and finished.done()):
        executor.spin_once(timeout_sec=0.05)
    drain = getattr(node, "drain", None)
    if drain is not None:
        drain(executor)
    if finished is not None and finished.done():
        return 0
    return int(getattr(node, "interrupted_exit_code", 0))
