"""What the race graph's nodes share: topic names, QoS by role, message <-> core conversion.

Topic names are relative (``car_state``, not ``/car_state``) so namespaces and remapping work;
``/clock`` is absolute by ROS convention.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable

import numpy as np
import rclpy
from fe_strategy_msgs.msg import CarState, RaceResult, StrategyCommand
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Bool

from fe_strategy_ros.core.plant import Command, CommandFlag, PlantState
from fe_strategy_ros.core.race import Observation
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.nodes.rosenv import force_loopback
from fe_strategy_ros.strategies.baseline import EvenSpreadStrategy

CAR_STATE = "car_state"
STRATEGY_COMMAND = "strategy_command"
SAFETY_CAR = "safety_car"
RACE_RESULT = "race_result"
CLOCK = "/clock"

#: Latched state: a late joiner gets the last value at once (nav2 style).
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Commands as offered by a strategist: reliable, and transient_local (depth 10) so that a
#: recorder whose side of the discovery completes a moment late still gets the first commands.
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Commands as the plant takes them: volatile, so old commands are never replayed to it.
COMMAND_SUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
#: /clock as rclpy's TimeSource expects it (it subscribes best effort, depth 1).
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)

#: topic -> (message type, QoS its publisher offers). The recorder records these.
GRAPH_TOPICS = {
    CAR_STATE: (CarState, LATCHED_QOS),
    STRATEGY_COMMAND: (StrategyCommand, COMMAND_QOS),
    SAFETY_CAR: (Bool, LATCHED_QOS),
    RACE_RESULT: (RaceResult, LATCHED_QOS),
    CLOCK: (Clock, CLOCK_QOS),
}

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


def stamp_from_ns(ns: int):
    """builtin_interfaces/Time from integer nanoseconds."""
    from builtin_interfaces.msg import Time

    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def stamp_to_ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def am_phase_from_msg(track: Track, attack_laps_left: int) -> int:
    """Invert :func:`attack.attack_laps_left`: 0 laps left = free, else the phase it came from."""
    left = int(attack_laps_left)
    return 0 if left == 0 else track.attack.max_laps - left + 1


def state_to_msg(track: Track, state: PlantState, *, stamp_ns: int, sc_next: bool,
                 sc_last: bool = False, lap_time_s: float = 0.0, applied: Command | None = None,
                 flags: int = 0, note: str = "") -> CarState:
    """CarState for a batch-of-one plant state after ``state.lap`` laps."""
    msg = CarState()
    msg.header.stamp = stamp_from_ns(stamp_ns)
    msg.header.frame_id = "race"
    msg.lap_completed = int(state.lap)
    msg.total_laps = int(track.laps)
    msg.soc = float(state.soc[0])
    msg.battery_temp_c = float(state.battery_temp_c[0])
    msg.battery_temp_start_c = float(state.battery_temp_start_c[0])
    msg.safety_car_next_lap = bool(sc_next)
    msg.safety_car_last_lap = bool(sc_last)
    msg.am_state = int(state.am_last[0])
    msg.am_attack_laps_left = int(state.attack_laps_left(track)[0])
    msg.am_activations_used = int(state.am_used[0])
    msg.last_lap_time_s = float(lap_time_s)
    msg.race_time_s = float(state.race_time_s[0])
    msg.energy_used_kwh = float(state.energy_used_kwh[0])
    if applied is not None:
        msg.last_be_lap_kwh = float(applied.be_lap_kwh[0])
        msg.last_thermal_mode = float(applied.thermal_mode[0])
    msg.command_flags = int(flags)
    msg.command_note = note
    msg.race_finished = state.lap >= track.laps
    return msg


def msg_to_observation(track: Track, msg: CarState) -> Observation:
    """The strategist's whole view of the race, rebuilt from one CarState (no hidden history).

    ``weighted_cost_s`` is not in the message and is set to the race time (no strategy reads it).
    """
    f = np.array
    state = PlantState(
        lap=int(msg.lap_completed), soc=f([msg.soc]), battery_temp_c=f([msg.battery_temp_c]),
        battery_temp_start_c=f([msg.battery_temp_start_c]),
        am_phase=f([am_phase_from_msg(track, msg.am_attack_laps_left)], dtype=np.int64),
        am_used=f([msg.am_activations_used], dtype=np.int64),
        am_last=f([msg.am_state], dtype=np.int64), race_time_s=f([msg.race_time_s]),
        weighted_cost_s=f([msg.race_time_s]), energy_used_kwh=f([msg.energy_used_kwh]))
    return Observation(lap=int(msg.lap_completed) + 1, total_laps=int(msg.total_laps),
                       state=state, sc_now=f([bool(msg.safety_car_next_lap)]))


def command_to_msg(cmd: Command, lap: int, strategist: str, decision_time_s: float,
                   stamp_ns: int) -> StrategyCommand:
    msg = StrategyCommand()
    msg.header.stamp = stamp_from_ns(stamp_ns)
    msg.header.frame_id = "race"
    msg.lap = int(lap)
    msg.be_lap_kwh = float(np.asarray(cmd.be_lap_kwh).reshape(-1)[0])
    msg.thermal_mode = float(np.asarray(cmd.thermal_mode).reshape(-1)[0])
    am = float(np.asarray(cmd.attack_mode).reshape(-1)[0])
    msg.attack_mode = int(am) if math.isfinite(am) and 0 <= am <= 255 else 255
    msg.strategist = strategist
    msg.decision_time_s = float(decision_time_s)
    return msg


def msg_to_command(msg: StrategyCommand) -> Command:
    """Batch-of-one Command; NaN, range and rule checks are the plant core's job."""
    return Command(np.array([msg.be_lap_kwh], dtype=float),
                   np.array([msg.thermal_mode], dtype=float),
                   np.array([msg.attack_mode], dtype=np.int64))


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


def flag_note(flags: int, lap: int, requested: Command | None, applied: Command,
              extra: list[str] | None = None) -> str:
    """Human-readable reason for each flag bit of one lap (CarState.command_note)."""
    parts = list(extra or [])
    f = CommandFlag(int(flags))

    def val(c, name):
        return float(np.asarray(getattr(c, name)).reshape(-1)[0])

    if requested is not None and CommandFlag.FALLBACK not in f:
        if CommandFlag.NAN_REPLACED in f:
            parts.append("non-finite command field replaced (be -> min, tm -> max, am -> 0)")
        if CommandFlag.BE_CLAMPED in f:
            parts.append(f"be_lap_kwh {val(requested, 'be_lap_kwh'):g} clamped to "
                         f"{val(applied, 'be_lap_kwh'):g}")
        if CommandFlag.TM_CLAMPED in f:
            parts.append(f"thermal_mode {val(requested, 'thermal_mode'):g} clamped to "
                         f"{val(applied, 'thermal_mode'):g}")
    if CommandFlag.AM_CORRECTED in f:
        req = "?" if requested is None else f"{val(requested, 'attack_mode'):g}"
        parts.append(f"attack_mode {req} breaks the rules on lap {lap}, drove "
                     f"{val(applied, 'attack_mode'):g}")
    if CommandFlag.SAFETY_CAR in f:
        parts.append("lap under safety car: command not used")
    return "; ".join(parts)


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
