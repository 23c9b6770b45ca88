"""Safety layer: keep the race finishable whatever the equivalence tables say (our addition).

A candidate (BE_lap, TM, AM) is allowed only if, after this lap, the car can still finish:

* energy: the energy left after this lap covers every remaining lap at the minimum BE_lap
  (attack laps that the chosen AM makes compulsory at the attack multiplier). The coming lap's
  energy is the SC energy (``track.safety_car.energy_kwh_per_lap``) when the SC is on track for
  it, the only SC knowledge a real-time strategist has; future SC laps are unknown.
* temperature: the headroom T_max - T after this lap covers the heating of every remaining lap at
  the maximum thermal mode (compulsory attack laps at the attack multiplier); cooling behind a
  future SC is not counted.

Optional (``sc_reserve_laps`` = R > 0, default 0 = the rule above): the energy rule also keeps
back, for min(R, laps left) of the remaining laps, the difference between an SC lap's energy and
a BE_min lap's, so that an SC of up to R laps arriving at any time can still be absorbed.

The constraints are expressed as caps on this lap's depletion dSOC and heating dT per mode,
which the controller uses to mask its candidate grid (a rectangle of the (BE, TM) grid).
"""

from __future__ import annotations

import numpy as np

from fe_strategy_ros.core.plant import sc_reserve_kwh
from fe_strategy_ros.core.track import Track


def forced_attack_laps(track: Track, lap: int, phase: np.ndarray, am: int) -> np.ndarray:
    """Attack laps after this one that choosing ``am`` on ``lap`` makes compulsory."""
    rules = track.attack
    laps_after = track.laps - lap
    phase = np.asarray(phase)
    if am == 1:
        n = np.full(phase.shape, rules.min_laps)
    elif am == 2:
        done_after = np.maximum(phase - 1, 0) + 1
        n = np.maximum(rules.min_laps - done_after, 0)
    else:
        n = np.zeros(phase.shape, dtype=np.int64)
    return np.minimum(n, laps_after)


def caps(track: Track, lap: int, soc, battery_temp_c, phase, sc_now,
         sc_reserve_laps: int = 0):
    """Per-race caps ``(cap_dsoc [N, 3], cap_dtemp_c [N, 3])`` for AM = 0, 1, 2 on ``lap``.

    A command with AM = a is safe iff its depletion <= cap_dsoc[:, a] and its heating
    <= cap_dtemp_c[:, a]. On an SC lap the command is ignored by the plant; the caps then
    describe the SC lap itself (a negative cap means the race is already lost).
    """
    soc = np.asarray(soc, dtype=float)
    temp = np.asarray(battery_temp_c, dtype=float)
    sc_now = np.broadcast_to(np.asarray(sc_now, dtype=bool), soc.shape)
    am_rules = track.attack
    laps_after = track.laps - lap
    e_min = track.be_lap_min_kwh
    h_min = track.min_heating_c_per_lap
    cap_s = np.empty(soc.shape + (3,))
    cap_t = np.empty(soc.shape + (3,))
    sc_e = track.safety_car.energy_kwh_per_lap
    reserve = float(sc_reserve_kwh(track, laps_after, int(sc_reserve_laps)))
    for a in (0, 1, 2):
        forced = forced_attack_laps(track, lap, phase, a)
        need_e = laps_after * e_min + forced * (am_rules.soc_mult - 1.0) * e_min + reserve
        need_h = laps_after * h_min + forced * (am_rules.temp_mult - 1.0) * h_min
        cap_s[:, a] = (soc * track.battery_kwh - need_e) / track.battery_kwh
        cap_t[:, a] = track.battery_temp_max_c - temp - need_h
        # The SC lap's own energy is known: subtract it; its depletion is then "free".
        sc_left = (soc * track.battery_kwh - sc_e - need_e) / track.battery_kwh
        cap_s[:, a] = np.where(sc_now, np.where(sc_left >= 0, np.inf, -np.inf), cap_s[:, a])
        cap_t[:, a] = np.where(sc_now, np.inf, cap_t[:, a])
    return cap_s, cap_t


def safest_command(track: Track, n: int):
    """Least energy, most cooling: the fallback when no candidate passes the caps."""
    return (np.full(n, track.be_lap_min_kwh), np.full(n, track.thermal_mode_max))
