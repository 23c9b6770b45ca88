"""fe_strategy_msgs: field names, constants and a CDR round trip of every field."""

import array
import os
import re
import sys

import pytest
from builtin_interfaces.msg import Time
from fe_strategy_msgs.msg import CarState, RaceResult, StrategyCommand, StrategyReason
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Header

CAR_STATE_FIELDS = [
    "header", "lap_completed", "total_laps", "laps_remaining", "energy_deducted_kwh",
    "regulations", "soc", "battery_temp_c", "battery_temp_start_c", "safety_car_next_lap",
    "safety_car_last_lap", "am_state", "am_attack_laps_left", "am_activations_used",
    "last_lap_time_s", "race_time_s", "energy_used_kwh", "last_be_lap_kwh", "last_thermal_mode",
    "command_flags", "command_note", "race_finished",
]  # fmt: skip
STRATEGY_COMMAND_FIELDS = [
    "header", "lap", "be_lap_kwh", "thermal_mode", "attack_mode", "strategist", "decision_time_s",
    "reason",
]  # fmt: skip
RACE_RESULT_FIELDS = [
    "header", "total_laps", "race_time_s", "weighted_cost_s", "feasible", "infeasible_reason",
    "final_soc", "final_battery_temp_c", "fallback_laps", "lap_time_s",
]  # fmt: skip


def header(sec: int, frame: str) -> Header:
    return Header(stamp=Time(sec=sec, nanosec=123_456_789), frame_id=frame)


def car_state() -> CarState:
    return CarState(
        header=header(1700, "car"),
        lap_completed=12,
        total_laps=45,
        laps_remaining=33,
        energy_deducted_kwh=5.0,
        regulations="s6",
        soc=0.4375,
        battery_temp_c=48.25,
        battery_temp_start_c=27.5,
        safety_car_next_lap=True,
        safety_car_last_lap=True,
        am_state=2,
        am_attack_laps_left=3,
        am_activations_used=1,
        last_lap_time_s=91.125,
        race_time_s=1105.5,
        energy_used_kwh=22.75,
        last_be_lap_kwh=1.625,
        last_thermal_mode=2.5,
        command_flags=CarState.FLAG_BE_CLAMPED | CarState.FLAG_SAFETY_CAR,
        command_note="be_lap_kwh clamped; lap under safety car",
        race_finished=True,
    )


def strategy_command() -> StrategyCommand:
    return StrategyCommand(
        header=header(1701, "strategist"),
        lap=13,
        be_lap_kwh=1.875,
        thermal_mode=1.5,
        attack_mode=StrategyCommand.AM_ATTACK,
        strategist="aecms",
        decision_time_s=0.0125,
        reason=StrategyReason(energy_margin_kwh=3.5, thermal_margin_c=4.25, sc_reserve_kwh=0.5,
                              s_soc=0.99, s_t=0.3, cost_to_go_s=1234.5, cost_unit="s",
                              cost=1234.5, runner_up_be_lap_kwh=1.5, runner_up_thermal_mode=2.0,
                              runner_up_attack_mode=1, runner_up_cost=1235.0, note="why"),
    )


def race_result() -> RaceResult:
    return RaceResult(
        header=header(1702, "race"),
        total_laps=45,
        race_time_s=4123.25,
        weighted_cost_s=4130.5,
        feasible=True,
        infeasible_reason="none (test value)",
        final_soc=0.015625,
        final_battery_temp_c=55.5,
        fallback_laps=[3, 17, 44],
        lap_time_s=[90.5, 91.25, 89.75],
    )


def plain(value):
    """Comparable form of a field value (message arrays arrive as array.array)."""
    if isinstance(value, array.array):
        return value.tolist()
    if isinstance(value, Header):
        return (value.stamp.sec, value.stamp.nanosec, value.frame_id)
    return value


CASES = [
    pytest.param(CarState, car_state, CAR_STATE_FIELDS, id="CarState"),
    pytest.param(StrategyCommand, strategy_command, STRATEGY_COMMAND_FIELDS, id="StrategyCommand"),
    pytest.param(RaceResult, race_result, RACE_RESULT_FIELDS, id="RaceResult"),
]


@pytest.mark.parametrize(("msg_type", "make", "fields"), CASES)
def test_field_names_are_the_contract(msg_type, make, fields):
    assert list(msg_type.get_fields_and_field_types()) == fields


@pytest.mark.parametrize(("msg_type", "make", "fields"), CASES)
def test_round_trip_every_field(msg_type, make, fields):
    msg = make()
    default = msg_type()
    for name in fields:
        assert plain(getattr(msg, name)) != plain(getattr(default, name)), f"{name} left at default"
    data = serialize_message(msg)
    assert isinstance(data, bytes) and len(data) > 0
    back = deserialize_message(data, msg_type)
    for name in fields:
        assert plain(getattr(back, name)) == plain(getattr(msg, name)), name
    assert back == msg


def test_command_flags_are_the_car_state_constants():
    """core.plant.CommandFlag and CarState's FLAG_* constants (the .msg source and the generated
    class) name the same bits: a flag added on one side only fails here."""
    from pathlib import Path

    from fe_strategy_ros.core.plant import CommandFlag

    text = (Path(__file__).resolve().parents[1] / "msg_defs/msg/CarState.msg").read_text()
    in_msg = {m[1]: int(m[2]) for m in re.finditer(r"^uint32 FLAG_(\w+)=(\d+)", text, re.M)}
    assert in_msg == {f.name: int(f.value) for f in CommandFlag}
    assert {n: getattr(CarState, f"FLAG_{n}") for n in in_msg} == in_msg
    assert len(in_msg) == 7 and in_msg["FALLBACK"] == 32
    assert CarState.get_fields_and_field_types()["command_flags"] == "uint32"


def test_strategy_command_constants():
    assert StrategyCommand.AM_NORMAL == 0
    assert StrategyCommand.AM_ACTIVATE == 1
    assert StrategyCommand.AM_ATTACK == 2


def test_field_types():
    assert RaceResult.get_fields_and_field_types()["fallback_laps"] == "sequence<uint16>"
    assert RaceResult.get_fields_and_field_types()["lap_time_s"] == "sequence<double>"
    assert CarState.get_fields_and_field_types()["header"] == "std_msgs/Header"


def test_packages_in_ament_index(monkeypatch):
    """fe_strategy_msgs (cmake install) and fe_strategy_ros (pip -e) are in the venv's index."""
    from ament_index_python.packages import get_package_share_directory

    monkeypatch.setenv("AMENT_PREFIX_PATH", sys.prefix)
    for pkg in ("fe_strategy_msgs", "fe_strategy_ros"):
        share = get_package_share_directory(pkg)
        assert os.path.isfile(os.path.join(share, "package.xml")), pkg
