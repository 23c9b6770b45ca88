"""A whole race as the graph's messages and back: ``race_to_messages`` (what the live graph
would publish for a race dict: the offline bag writer) and ``race_from_messages`` (the race
dict of a recording). Both follow the race record (:mod:`fe_strategy_ros.core.record`): every
recorded series, the car's report on ``car_state`` and its truth on ``car_truth``."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from fe_strategy_msgs.msg import RaceResult
from std_msgs.msg import Bool

from fe_strategy_ros.core import attack, plant, record
from fe_strategy_ros.core.regulations import RuleEvent
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.io.messages import (
    CAR_STATE,
    GROUND_TRUTH,
    RACE_RESULT,
    SAFETY_CAR,
    STRATEGY_COMMAND,
    command_to_msg,
    reason_from_msg,
    stamp_from_ns,
    state_to_msg,
)


def _disturbed(race: dict) -> bool:
    """Did the car of ``race`` report anything else than the truth (a real car)?"""
    if (race.get("car") or {}).get("profile", "exact") != "exact":
        return True
    return (race.get("soc_reported", race["soc"]) != race["soc"]
            or race.get("battery_temp_reported_c", race["battery_temp_c"])
            != race["battery_temp_c"])


def truth_series(race: dict, k: int) -> dict:
    """State ``k`` of every true state series of the record the race dict has, as PlantState
    fields (a declared series whose source is a PlantState field needs no other edit here)."""
    return {s.source[1]: np.asarray(race[s.name][k:k + 1], dtype=s.np_dtype)
            for s in record.STATE_SERIES if s.source[0] == "truth" and s.name in race}


def lap_of(race: dict, k: int) -> dict | None:
    """Lap ``k`` (1-based) of every recorded lap series the race dict has (None: the grid), as
    :func:`~fe_strategy_ros.io.messages.state_to_msg` sends it."""
    if not k:
        return None
    return {s.name: race[s.name][k - 1] for s in record.RECORDED
            if s.per == record.LAP and race.get(s.name)}


def race_to_messages(track: Track, race: dict, strategist: str, t0_ns: int):
    """The messages the live graph would publish for ``race``: [(topic, msg, stamp_ns)].

    ``car_state`` carries what the car reported; a race of a real car (reports that differ
    from the truth) also has the truth on :data:`GROUND_TRUTH`."""
    n = len(race["lap_time_s"])
    soc, temp = np.asarray(race["soc"], float), np.asarray(race["battery_temp_c"], float)
    soc_rep = np.asarray(race.get("soc_reported", soc), float)
    temp_rep = np.asarray(race.get("battery_temp_reported_c", temp), float)
    truth = _disturbed(race)
    am = np.asarray(race["attack_mode"], dtype=np.int64)
    sc = np.asarray(race["safety_car"], dtype=bool)
    dec = race.get("decision_time_s") or [0.0] * n
    times = np.concatenate([[0.0], np.cumsum(race["lap_time_s"])])
    deducted = _deducted_so_far(race, n)
    state = plant.initial_state(track, temp[0], soc_start=soc[0])
    out = []
    for k in range(n + 1):
        if k:
            phase, used = attack.transition(track.attack, state.am_phase, state.am_used,
                                            am[k - 1:k], sc[k - 1:k])
            fixed = dict(soc=soc[k:k + 1], battery_temp_c=temp[k:k + 1],
                         battery_temp_start_c=temp[:1], am_phase=phase, am_used=used,
                         am_last=am[k - 1:k], race_time_s=times[k:k + 1],
                         weighted_cost_s=times[k:k + 1],
                         energy_used_kwh=(soc[:1] - soc[k:k + 1]) * track.battery_kwh)
            state = plant.PlantState(lap=k, **{**truth_series(race, k), **fixed})
        seen = replace(state, soc=soc_rep[k:k + 1], battery_temp_c=temp_rep[k:k + 1],
                       energy_used_kwh=state.energy_used_kwh
                       - (soc_rep[k:k + 1] - soc[k:k + 1]) * track.battery_kwh)
        stamp = t0_ns + int(round(times[k] * 1e9))
        applied = None
        if k:
            applied = plant.Command(np.array([race["be_lap_kwh"][k - 1]]),
                                    np.array([race["thermal_mode"][k - 1]]), am[k - 1:k])
            cmd_stamp = t0_ns + int(round(times[k - 1] * 1e9))
            why = race["reasons"][k - 1] if race.get("reasons") else None
            out.append((STRATEGY_COMMAND, command_to_msg(
                applied, k, strategist, float(dec[k - 1] or 0.0), cmd_stamp, why), cmd_stamp))
        sc_next = bool(sc[k]) if k < n else False
        out.append((SAFETY_CAR, Bool(data=sc_next), stamp))
        common = dict(stamp_ns=stamp, sc_next=sc_next, lap=lap_of(race, k), total_laps=n,
                      energy_deducted_kwh=float(deducted[k]))
        out.append((CAR_STATE, state_to_msg(track, seen, **common), stamp))
        if truth:
            out.append((GROUND_TRUTH, state_to_msg(track, state, **common), stamp))
    end_ns = t0_ns + int(round(times[-1] * 1e9))
    out.append((RACE_RESULT, _result_msg(race, end_ns), end_ns))
    return out


def _deducted_so_far(race: dict, n: int) -> np.ndarray:
    """Energy the rules took after each lap, cumulated per state (not the paper's SC lap)."""
    applied_rule = np.zeros(n)
    for d in race.get("deductions") or []:
        if d.get("at_restart"):
            applied_rule[d["after_lap"] - 1] += d["kwh"]
    return np.concatenate([[0.0], np.cumsum(applied_rule)])


def _result_msg(race: dict, stamp_ns: int) -> RaceResult:
    res = RaceResult(total_laps=len(race["lap_time_s"]), race_time_s=float(race["race_time_s"]),
                     weighted_cost_s=float(race.get("weighted_cost_s", race["race_time_s"])),
                     feasible=bool(race["feasible"]),
                     infeasible_reason=race.get("infeasible_reason", ""),
                     final_soc=float(race["soc"][-1]),
                     final_battery_temp_c=float(race["battery_temp_c"][-1]),
                     fallback_laps=[int(x) for x in race.get("fallback_laps", [])],
                     lap_time_s=[float(x) for x in race["lap_time_s"]])
    res.header.stamp = stamp_from_ns(stamp_ns)
    return res


def race_from_messages(messages, require_result: bool = True) -> dict:
    """Rebuild the ``simulate --json`` dict (+ fallback_laps, decision_time_s, command_note,
    reasons) from ``read_mcap_messages`` output. Raises ValueError if the recording is
    incomplete. ``require_result=False`` also takes a recording of car_state alone (e.g.
    telemetry from elsewhere): race time from the last state, ``feasible`` None (unknown here),
    no commands."""
    states, truths, commands, result = _by_topic(messages)
    if result is None and (require_result or not states):
        raise ValueError("no race_result recorded" if states or require_result
                         else "no car_state recorded")
    n = int(result.total_laps) if result is not None else int(next(iter(states.values()))
                                                                   .total_laps)
    missing = [k for k in range(n + 1) if k not in states]
    if missing:
        raise ValueError(f"car_state missing for laps {missing}")
    seen = [states[k] for k in range(n + 1)]
    real = [truths.get(k, states[k]) for k in range(n + 1)]  # no truth recorded: the reports
    fallback = [int(x) for x in result.fallback_laps] if result is not None else []
    names = [str(cmd.strategist) for cmd in commands.values()]
    return {
        "strategy": max(set(names), key=names.count) if names else "",
        **_totals(result, seen[n]),
        **_recorded_series(seen, real),
        "fallback_laps": fallback,
        "decision_time_s": [None if k in fallback or k not in commands
                            else float(commands[k].decision_time_s) for k in range(1, n + 1)],
        "command_note": [str(s.command_note) for s in seen[1:]],
        "reasons": [reason_from_msg(commands[k].reason) if k in commands
                    and hasattr(commands[k], "reason") else None for k in range(1, n + 1)],
        "t0_c": float(real[0].battery_temp_c),
        **_rules_of(seen),
    }


def _by_topic(messages):
    """car_state, car_truth and strategy_command per lap, and the race_result."""
    states, truths, commands, result = {}, {}, {}, None
    for topic, msg, _t in messages:
        name = topic.rsplit("/", 1)[-1]
        if name == GROUND_TRUTH:
            truths[int(msg.lap_completed)] = msg
        elif name == CAR_STATE:
            states[int(msg.lap_completed)] = msg
        elif name == STRATEGY_COMMAND:
            commands[int(msg.lap)] = msg  # the last one for a lap is the one that counted
        elif name == RACE_RESULT:
            result = msg
    return states, truths, commands, result


def _totals(result, last_state) -> dict:
    if result is None:
        return {"race_time_s": float(last_state.race_time_s), "weighted_cost_s": float("nan"),
                "feasible": None, "infeasible_reason": ""}
    return {"race_time_s": float(result.race_time_s),
            "weighted_cost_s": float(result.weighted_cost_s), "feasible": bool(result.feasible),
            "infeasible_reason": str(result.infeasible_reason)}


def _recorded_series(seen: list, real: list) -> dict:
    """Every recorded series of the race record: the reports from car_state, the truth from
    car_truth; and the energy each lap drew (the truth's energy used, less the rules' part)."""
    series = {}
    for s in record.RECORDED:
        src = real if s.truth else seen
        series[s.name] = s.to_json(getattr(m, s.msg) for m in (src[1:] if s.per == record.LAP
                                                                else src))
    used = np.array([float(m.energy_used_kwh) for m in real])
    ded = np.array([float(m.energy_deducted_kwh) for m in seen])
    series["energy_drawn_kwh"] = [float(x) for x in np.diff(used) - np.diff(ded)]
    return series


def _rules_of(states) -> dict:
    """The regulations keys of the ``simulate --json`` dict, as far as CarState carries them
    (laps, preset, restart deductions; no FCY laps in the live graph)."""
    n = len(states) - 1
    deductions = _deductions_of(states)
    events = [0] * n
    for d in deductions:
        events[d["after_lap"] - 1] = int(RuleEvent.DEDUCTED)
    return {"laps_run": n, "regulations": str(states[n].regulations) or "paper",
            "energy_deducted_kwh": float(states[n].energy_deducted_kwh),
            "deductions": deductions, "rule_events": events,
            "rule_log": [{"after_lap": d["after_lap"], "events": int(RuleEvent.DEDUCTED),
                          "why": d["why"]} for d in deductions],
            "full_course_yellow": [False] * n, "fcy_periods": []}


def _deductions_of(states) -> list[dict]:
    """Restart deductions from CarState.energy_deducted_kwh (the paper's SC lap energy is in
    the lap itself and is not listed here)."""
    out = []
    for k in range(1, len(states)):
        kwh = float(states[k].energy_deducted_kwh) - float(states[k - 1].energy_deducted_kwh)
        if kwh > 1e-12:
            out.append({"after_lap": k, "kwh": kwh, "at_restart": True,
                        "why": "energy deducted at the restart (CarState.energy_deducted_kwh)"})
    return out
