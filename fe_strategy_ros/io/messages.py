"""The race graph's messages: topic names, QoS by role, and conversion between the core's
states / commands / race dicts and ``fe_strategy_msgs`` messages (no node, no process).

Topic names are relative (``car_state``, not ``/car_state``) so namespaces and remapping work;
``/clock`` is absolute by ROS convention.
"""

from __future__ import annotations

import math

import numpy as np
from fe_strategy_msgs.msg import CarState, RaceResult, StrategyCommand, StrategyReason
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Bool

from fe_strategy_ros.core import race_rules, record
from fe_strategy_ros.core.plant import Command, CommandFlag, PlantState
from fe_strategy_ros.core.race import Observation
from fe_strategy_ros.core.track import Track

CAR_STATE = "car_state"
STRATEGY_COMMAND = "strategy_command"
SAFETY_CAR = "safety_car"
RACE_RESULT = "race_result"
#: the simulator's truth of a real car (what the plant keeps; car_state is what the car reports).
#: Strategists never subscribe to it; the recorder and the live view do.
GROUND_TRUTH = "car_truth"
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
#: /clock by ROS convention (rclcpp::ClockQoS, what rclpy's TimeSource subscribes with):
#: keep last 1, best effort, volatile.
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.VOLATILE)

#: topic -> (message type, QoS its publisher offers). The recorder records these.
GRAPH_TOPICS = {
    CAR_STATE: (CarState, LATCHED_QOS),
    STRATEGY_COMMAND: (StrategyCommand, COMMAND_QOS),
    SAFETY_CAR: (Bool, LATCHED_QOS),
    RACE_RESULT: (RaceResult, LATCHED_QOS),
    GROUND_TRUTH: (CarState, LATCHED_QOS),
    CLOCK: (Clock, CLOCK_QOS),
}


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
                 lap: dict | None = None, note: str = "", total_laps: int | None = None,
                 energy_deducted_kwh: float = 0.0) -> CarState:
    """CarState for a batch-of-one plant state after ``state.lap`` laps.

    ``lap``: the lap just completed, ``{series name: value}`` of the record's lap series
    (:func:`record.lap_row`, or lap k of a race dict; None or a missing series: 0, as on the
    grid). ``total_laps``: the race distance as known so far (default: the track's fixed laps);
    ``energy_deducted_kwh``: what the regulations' SC/FCY energy rule has taken so far.
    """
    msg = CarState()
    msg.header.stamp = stamp_from_ns(stamp_ns)
    msg.header.frame_id = "race"
    msg.lap_completed = int(state.lap)
    total = int(track.laps if total_laps is None else total_laps)
    msg.total_laps = total
    msg.laps_remaining = max(total - int(state.lap), 0)
    msg.energy_deducted_kwh = float(energy_deducted_kwh)
    msg.regulations = track.regulations.name
    for field, (attr, dtype) in record.state_msg_fields().items():  # soc, race_time_s, ...
        setattr(msg, field, record.CAST[dtype](getattr(state, attr)[0]))
    for s in record.lap_msg_series():  # last_lap_time_s, command_flags, ... (record)
        setattr(msg, s.msg, s.cast((lap or {}).get(s.name, 0)))
    msg.safety_car_next_lap = bool(sc_next)
    msg.am_attack_laps_left = int(state.attack_laps_left(track)[0])
    msg.command_note = note
    msg.race_finished = state.lap >= total
    return msg


def state_mismatch(track: Track, msg: CarState) -> str:
    """Why a CarState cannot be from a race on ``track`` ("" if it can): another race format,
    or, under a fixed distance, another number of laps."""
    regs = track.regulations
    if msg.regulations and msg.regulations != regs.name:
        return (f"CarState is from a race under {msg.regulations!r} but track {track.name} runs "
                f"under {regs.name!r}")
    if regs.length.fixed and msg.total_laps != race_rules.base_laps(track, regs):
        return (f"CarState has {msg.total_laps} laps but track {track.name} has "
                f"{race_rules.base_laps(track, regs)}")
    return ""


def msg_to_observation(track: Track, msg: CarState) -> Observation:
    """The strategist's whole view of the race, rebuilt from one CarState (no hidden history).

    ``weighted_cost_s`` is not in the message and is set to the race time (no strategy reads it).
    """
    f = np.array
    declared = {attr: f([getattr(msg, field)], dtype=record.NP_DTYPE[dtype])
                for field, (attr, dtype) in record.state_msg_fields().items()}  # (record)
    converted = dict(
        am_phase=f([am_phase_from_msg(track, msg.am_attack_laps_left)], dtype=np.int64),
        weighted_cost_s=f([msg.race_time_s]))
    state = PlantState(lap=int(msg.lap_completed), **{**converted, **declared})
    return Observation(lap=int(msg.lap_completed) + 1, total_laps=int(msg.total_laps),
                       state=state, sc_now=f([bool(msg.safety_car_next_lap)]))


#: StrategyReason fields (the keys of a strategy's ``explain`` dict, strategies.reasons)
REASON_FIELDS = tuple(StrategyReason.get_fields_and_field_types())


def reason_to_msg(reason: dict | None, i: int = 0) -> StrategyReason:
    """StrategyReason of race ``i`` of an ``explain`` dict (None: every number NaN)."""
    msg = StrategyReason()
    for name, ftype in StrategyReason.get_fields_and_field_types().items():
        value = None if reason is None else reason.get(name)
        if value is not None and not isinstance(value, (str, int, float)):
            value = np.asarray(value, dtype=object).reshape(-1)[i]  # batched explain output
        if ftype == "string":
            setattr(msg, name, "" if value is None else str(value))
        elif ftype == "uint8":
            v = float(value) if value is not None else float(StrategyReason.NO_RUNNER_UP)
            setattr(msg, name, int(v) if math.isfinite(v) and 0 <= v <= 255 else 255)
        else:
            setattr(msg, name, float("nan") if value is None else float(value))
    return msg


def reason_from_msg(msg) -> dict:
    """Plain dict of a StrategyReason (rclpy or mcap-ros2 decoded); NaN ("does not apply")
    becomes None, as in ``RaceLog.race``."""
    out = {}
    for name, ftype in StrategyReason.get_fields_and_field_types().items():
        value = getattr(msg, name)
        if ftype == "string":
            out[name] = str(value)
        elif ftype == "uint8":
            out[name] = int(value)
        else:
            out[name] = float(value) if math.isfinite(value) else None
    return out


def command_to_msg(cmd: Command, lap: int, strategist: str, decision_time_s: float,
                   stamp_ns: int, reason: dict | None = None) -> StrategyCommand:
    """StrategyCommand for lap ``lap``; ``reason`` = the strategy's ``explain`` dict."""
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
    msg.reason = reason_to_msg(reason)
    return msg


def msg_to_command(msg: StrategyCommand) -> Command:
    """Batch-of-one Command; NaN, range and rule checks are the plant core's job."""
    return Command(np.array([msg.be_lap_kwh], dtype=float),
                   np.array([msg.thermal_mode], dtype=float),
                   np.array([msg.attack_mode], dtype=np.int64))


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
