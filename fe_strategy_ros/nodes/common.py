"""What the race graph's nodes share: parameter declaration, the fallback policy, main().

Topic names, QoS and message conversion are :mod:`fe_strategy_ros.io.messages` (re-exported
here for the nodes).
"""

from __future__ import annotations

import sys
from collections.abc import Callable

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from fe_strategy_ros.core.plant import Command
from fe_strategy_ros.core.race import Observation
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.io.messages import (  # noqa: F401  (the nodes' names for them)
    CAR_STATE,
    CLOCK,
    CLOCK_QOS,
    COMMAND_QOS,
    COMMAND_SUB_QOS,
    GRAPH_TOPICS,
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
    state_to_msg,
)
from fe_strategy_ros.nodes.rosenv import force_loopback
from fe_strategy_ros.strategies.baseline import EvenSpreadStrategy

FALLBACK_POLICIES = ("baseline", "safe")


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


def run_node(prog: str, make_node: Callable[[], Node], args=None) -> int:
    """The Jazzy main() pattern shared by the graph's executables; returns the exit code.

    Spins until the node's ``finished`` future (if it has one) completes or until SIGINT /
    SIGTERM. A bad parameter or config file prints ``<prog>: error: <field ...>`` to stderr and
    returns 2. After an interrupt the node's ``interrupted_exit_code`` (default 0) is returned.
    """
    force_loopback()
    try:
        rclpy.init(args=args)
    except Exception as exc:  # malformed --params-file / --ros-args: rcl names the file
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    node = None
    try:
        node = make_node()
        finished = getattr(node, "finished", None)
        if finished is None:
            rclpy.spin(node)
        else:
            rclpy.spin_until_future_complete(node, finished)
    except (ConfigError, ParameterException) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        return int(getattr(node, "interrupted_exit_code", 0)) if node is not None else 130
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
