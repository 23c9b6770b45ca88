"""The plant's end of race: its RaceResult message and the race JSON it writes, which names
the foreign publishers its guard saw (:mod:`fe_strategy_ros.nodes.trust`)."""

from __future__ import annotations

from fe_strategy_msgs.msg import RaceResult

from fe_strategy_ros.core import plant
from fe_strategy_ros.io.messages import (
    CAR_STATE,
    GROUND_TRUTH,
    RACE_RESULT,
    STRATEGY_COMMAND,
)
from fe_strategy_ros.io.race_messages import race_from_messages


def result_msg(track, state, stamp, fallback_laps, lap_times) -> RaceResult:
    """RaceResult of the finished race ``state`` (batch of one)."""
    ok, reasons = plant.end_of_race_check(track, state.soc, state.battery_temp_c)
    msg = RaceResult()
    msg.header.stamp = stamp
    msg.header.frame_id = "race"
    msg.total_laps = state.lap
    msg.race_time_s = float(state.race_time_s[0])
    msg.weighted_cost_s = float(state.weighted_cost_s[0])
    msg.feasible = bool(ok[0])
    msg.infeasible_reason = reasons[0]
    msg.final_soc = float(state.soc[0])
    msg.final_battery_temp_c = float(state.battery_temp_c[0])
    msg.fallback_laps = [int(x) for x in fallback_laps]
    msg.lap_time_s = [float(x) for x in lap_times]
    return msg


def race_dict(published: dict, applied: dict, result, guard, truths: dict | None = None,
              car: dict | None = None) -> dict:
    """The race as published (the recording's form: io.race_messages.race_from_messages;
    ``truths``: the real car's truth, lap by lap), plus ``foreign_publishers``: ``NODE on
    TOPIC`` of every foreign publisher the plant saw, and ``car``: the car it raced
    (:func:`~fe_strategy_ros.core.car.car_record`)."""
    msgs = [(CAR_STATE, m, 0) for m in published.values()]
    msgs += [(GROUND_TRUTH, m, 0) for m in (truths or {}).values()]
    msgs += [(STRATEGY_COMMAND, m, 0) for m in applied.values() if m]
    race = race_from_messages([*msgs, (RACE_RESULT, result, 0)])
    return {**race, "foreign_publishers": guard.report(), **({"car": car} if car else {})}
