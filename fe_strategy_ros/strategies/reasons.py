"""What a strategist was trading on a lap: the fields of ``StrategyReason``.

Every strategy with an ``explain(track, obs, cmd=None) -> dict`` returns, per race of the batch,
the keys of :data:`KEYS` (arrays ``[batch]``; ``note`` a list of str). This module holds what
they share: the margins to the flag that a command leaves, and the empty (NaN) reason.

Margins after the commanded lap (SC lap: the SC's own energy and cooling), against the least
the remaining laps need:

* ``energy_margin_kwh`` = energy left - (laps after this one) * BE_min, compulsory attack laps
  at the attack multiplier;
* ``thermal_margin_c`` = T_max - T after this lap - (laps after) * heating at TM max (same rule).

The ``sc_reserve_kwh`` a strategist keeps is part of the energy margin (it is not free to spend).
"""

from __future__ import annotations

import numpy as np

from fe_strategy_ros.core import attack
from fe_strategy_ros.core.plant import Command, lap_step
from fe_strategy_ros.core.race import Observation
from fe_strategy_ros.core.track import Track

NO_RUNNER_UP = 255  # StrategyReason.NO_RUNNER_UP
#: what a strategist learnt of the real car (strategies.car_learner; NaN when it trusts the model)
CAR_KEYS = ("energy_bias_est", "energy_bias_sd", "heat_bias_est", "heat_bias_sd",
            "car_energy_margin_kwh", "car_thermal_margin_c")
FLOAT_KEYS = ("energy_margin_kwh", "thermal_margin_c", "sc_reserve_kwh", "s_soc", "s_t",
              "cost_to_go_s", "cost", "runner_up_be_lap_kwh", "runner_up_thermal_mode",
              "runner_up_cost", *CAR_KEYS)
KEYS = FLOAT_KEYS + ("runner_up_attack_mode", "cost_unit", "note")


def empty(batch: int, cost_unit: str = "") -> dict:
    """A reason with every number NaN, no runner-up and an empty note."""
    out = {k: np.full(batch, np.nan) for k in FLOAT_KEYS}
    out["runner_up_attack_mode"] = np.full(batch, NO_RUNNER_UP, dtype=np.int64)
    out["cost_unit"] = [cost_unit] * batch
    out["note"] = [""] * batch
    return out


def forced_attack_laps(track: Track, phase, laps_after) -> np.ndarray:
    """Attack laps the rules make compulsory after a lap that ends in attack ``phase``."""
    rules = track.attack
    phase = np.asarray(phase)
    done = np.maximum(phase - 1, 0)
    n = np.where(phase == attack.PHASE_ACTIVATED, rules.min_laps,
                 np.where(phase >= 2, np.maximum(rules.min_laps - done, 0), 0))
    return np.minimum(n, laps_after)


def margins(track: Track, obs: Observation, cmd: Command) -> tuple[np.ndarray, np.ndarray]:
    """``(energy_margin_kwh, thermal_margin_c)`` after driving the coming lap with ``cmd``."""
    nxt = lap_step(track, obs.state, cmd, obs.sc_now).state
    laps_after = obs.total_laps - obs.lap
    forced = forced_attack_laps(track, nxt.am_phase, laps_after)
    rules = track.attack
    e_min = track.be_lap_min_kwh
    h_min = track.min_heating_c_per_lap
    need_e = laps_after * e_min + forced * (rules.soc_mult - 1.0) * e_min
    need_h = laps_after * h_min + forced * (rules.temp_mult - 1.0) * h_min
    return (nxt.soc * track.battery_kwh - need_e,
            track.battery_temp_max_c - nxt.battery_temp_c - need_h)


def with_margins(track: Track, obs: Observation, cmd: Command, reason: dict) -> dict:
    """Fill the margins of ``reason`` for ``cmd`` (in place) and return it."""
    reason["energy_margin_kwh"], reason["thermal_margin_c"] = margins(track, obs, cmd)
    return reason


def runner_up_label(am) -> str:
    return {0: "normal", 1: "activate", 2: "attack"}.get(int(am), "none")


def describe(reason: dict, i: int, chosen_am: int, sc_now: bool) -> str:
    """One line: the margins, the reserve, and the runner-up with what it would have cost."""
    r = {k: reason[k][i] for k in KEYS}
    parts = [f"margin {r['energy_margin_kwh']:.2f} kWh / {r['thermal_margin_c']:.1f} C"]
    if np.isfinite(r["sc_reserve_kwh"]) and r["sc_reserve_kwh"] > 0:
        parts.append(f"SC reserve {r['sc_reserve_kwh']:.2f} kWh")
    if sc_now:
        parts.append("SC lap: command not used")
    elif int(r["runner_up_attack_mode"]) != NO_RUNNER_UP and np.isfinite(r["runner_up_cost"]):
        d = r["runner_up_cost"] - r["cost"]
        alt = int(r["runner_up_attack_mode"])
        what = (f"{runner_up_label(alt)} instead" if alt != int(chosen_am)
                else "next-best BE_lap")
        parts.append(f"{runner_up_label(chosen_am)}; runner-up {what} (BE "
                     f"{r['runner_up_be_lap_kwh']:.3f}, TM {r['runner_up_thermal_mode']:.2f}) "
                     f"costs {d:+.3g} {r['cost_unit']}")
    return "; ".join(parts)


def finish(reason: dict, obs: Observation, cmd: Command, prefix: list[str] | None = None) -> dict:
    """Write the ``note`` of every race; on SC laps there is no runner-up (command unused)."""
    sc = np.broadcast_to(np.asarray(obs.sc_now, dtype=bool), reason["cost"].shape)
    for k in ("runner_up_be_lap_kwh", "runner_up_thermal_mode", "runner_up_cost"):
        reason[k] = np.where(sc, np.nan, reason[k])
    reason["runner_up_attack_mode"] = np.where(sc, NO_RUNNER_UP, reason["runner_up_attack_mode"])
    am = np.asarray(cmd.attack_mode).reshape(-1)
    notes = []
    for i in range(sc.size):
        head = [prefix[i]] if prefix and prefix[i] else []
        notes.append("; ".join(head + [describe(reason, i, int(am[i]), bool(sc[i]))]))
    reason["note"] = notes
    return reason
