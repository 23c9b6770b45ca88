"""Reduced-order per-lap Formula E plant (paper section 2: Table 1, eq. 1-2), batched.

Every array has shape ``[batch]``; a single race is a batch of one.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import IntFlag

import numpy as np

from fe_strategy_ros.core import attack
from fe_strategy_ros.core.track import Track

SOC_TOLERANCE = 1e-9  # SOC(N) > 0 is checked as SOC(N) >= -1e-9 (floating-point slack)
TEMP_TOLERANCE_C = 1e-9


class CommandFlag(IntFlag):
    """Why a command was changed before it was applied (mirrors fe_strategy_msgs/CarState)."""

    BE_CLAMPED = 1
    TM_CLAMPED = 2
    AM_CORRECTED = 4
    NAN_REPLACED = 8
    WRONG_LAP = 16
    FALLBACK = 32
    SAFETY_CAR = 64


@dataclass(frozen=True)
class Command:
    """Controls for one lap (eq. 4): battery energy [kWh], thermal mode, attack mode."""

    be_lap_kwh: np.ndarray
    thermal_mode: np.ndarray
    attack_mode: np.ndarray

    @classmethod
    def constant(cls, batch: int, be_lap_kwh: float, thermal_mode: float,
                 attack_mode: int = 0) -> Command:
        return cls(np.full(batch, float(be_lap_kwh)), np.full(batch, float(thermal_mode)),
                   np.full(batch, attack_mode, dtype=np.int64))


@dataclass(frozen=True)
class PlantState:
    """Car state after ``lap`` completed laps (lap 0 = on the grid)."""

    lap: int
    soc: np.ndarray
    battery_temp_c: np.ndarray
    battery_temp_start_c: np.ndarray
    am_phase: np.ndarray
    am_used: np.ndarray
    am_last: np.ndarray
    race_time_s: np.ndarray
    weighted_cost_s: np.ndarray
    energy_used_kwh: np.ndarray

    @property
    def batch(self) -> int:
        return self.soc.shape[0]

    def attack_laps_left(self, track: Track) -> np.ndarray:
        return attack.attack_laps_left(track.attack, self.am_phase)


@dataclass(frozen=True)
class LapResult:
    state: PlantState
    applied: Command
    lap_time_s: np.ndarray
    flags: np.ndarray


def initial_state(track: Track, battery_temp_start_c, soc_start: float = 1.0) -> PlantState:
    """State on the grid: full battery (SOC 1), battery at ``T0``, no attack used."""
    t0 = np.atleast_1d(np.asarray(battery_temp_start_c, dtype=float))
    zeros = np.zeros_like(t0)
    izeros = np.zeros(t0.shape, dtype=np.int64)
    return PlantState(0, np.full_like(t0, soc_start), t0.copy(), t0.copy(), izeros, izeros,
                      izeros, zeros, zeros, zeros)


def sanitize(track: Track, cmd: Command, batch: int) -> tuple[Command, np.ndarray]:
    """Replace NaN and clip out-of-range BE/TM; map invalid AM to 0. Returns flags too."""
    be = np.broadcast_to(np.asarray(cmd.be_lap_kwh, dtype=float), (batch,))
    tm = np.broadcast_to(np.asarray(cmd.thermal_mode, dtype=float), (batch,))
    am_f = np.broadcast_to(np.asarray(cmd.attack_mode, dtype=float), (batch,))
    flags = np.zeros(batch, dtype=np.int64)
    nan = ~np.isfinite(be) | ~np.isfinite(tm) | ~np.isfinite(am_f)
    flags |= np.where(nan, CommandFlag.NAN_REPLACED, 0)
    # A non-finite value is replaced by the safe end of its range (least energy, most cooling).
    be = np.where(np.isfinite(be), be, track.be_lap_min_kwh)
    tm = np.where(np.isfinite(tm), tm, track.thermal_mode_max)
    be_c = np.clip(be, track.be_lap_min_kwh, track.be_lap_max_kwh)
    tm_c = np.clip(tm, track.thermal_mode_min, track.thermal_mode_max)
    flags |= np.where(be_c != be, CommandFlag.BE_CLAMPED, 0)
    flags |= np.where(tm_c != tm, CommandFlag.TM_CLAMPED, 0)
    am_valid = np.isfinite(am_f) & np.isin(am_f, (0.0, 1.0, 2.0))
    flags |= np.where(np.isfinite(am_f) & ~am_valid, CommandFlag.AM_CORRECTED, 0)
    am = np.where(am_valid, am_f, 0.0).astype(np.int64)
    return Command(be_c, tm_c, am), flags


def lap_dynamics(track: Track, be_lap_kwh, thermal_mode, attack_on, energy_mult=1.0,
                 heat_mult=1.0):
    """Eq. 1-2 and the lap time of Table 1 for racing (non-SC) laps.

    Returns ``(d_soc, d_temp_c, lap_time_s)``; ``attack_on`` selects the AM = 2 multipliers.
    ``energy_mult`` / ``heat_mult``: the real car's energy and heating against the model's
    (:mod:`.car`; 1 = the model, bit for bit).
    """
    am = track.attack
    a_soc = np.where(attack_on, am.soc_mult, 1.0)
    a_t = np.where(attack_on, am.temp_mult, 1.0)
    a_time = np.where(attack_on, am.time_mult, 1.0)
    d_soc = -a_soc * np.asarray(be_lap_kwh) * energy_mult / track.battery_kwh
    d_temp = a_t * track.temp_rise_c_per_lap * track.thermal_base ** np.asarray(thermal_mode) \
        * heat_mult
    return d_soc, d_temp, a_time * track.lap_time(be_lap_kwh, thermal_mode)


def temp_floor_c(track: Track, state: PlantState) -> np.ndarray:
    """Lowest battery temperature the SC cooling can reach: ``T0 - max_cooling_below_t0_c``
    (our documented bound; the paper's model cools without limit). Never above the current
    temperature, so a lap can only be floored, not warmed."""
    floor = state.battery_temp_start_c - track.safety_car.max_cooling_below_t0_c
    return np.minimum(floor, state.battery_temp_c)


def lap_step(track: Track, state: PlantState, cmd: Command, sc_lap, weight=1.0,
             neutral: tuple | None = None, car=None) -> LapResult:
    """Drive lap ``state.lap + 1`` with ``cmd``; ``sc_lap`` marks races where the SC is out.

    ``weight`` is mu_SC(k) of eq. 3 for this lap (only the weighted cost uses it).
    ``neutral = (energy_kwh, lap_time_s)`` replaces the track's SC lap (the regulations' SC or
    FCY lap, :mod:`.race_rules`); ``None`` = the paper's SC lap.
    ``car``: the real car's :class:`~.car.LapDisturbance` for this lap (``None``: the model).
    """
    b = state.batch
    lap = state.lap + 1
    sc = np.broadcast_to(np.asarray(sc_lap, dtype=bool), (b,))
    clean, flags = sanitize(track, cmd, b)
    am, phase, used, corrected = attack.resolve_am(track.attack, lap, state.am_phase,
                                                   state.am_used, clean.attack_mode, sc)
    flags |= np.where(corrected & ~sc, CommandFlag.AM_CORRECTED, 0)
    flags |= np.where(sc, CommandFlag.SAFETY_CAR, 0)
    scm = track.safety_car
    sc_e, sc_t = (scm.energy_kwh_per_lap, scm.lap_time_s) if neutral is None else neutral
    cool = scm.cooling_c_per_lap
    if car is None:
        d_soc, d_temp, t_lap = lap_dynamics(track, clean.be_lap_kwh, clean.thermal_mode, am == 2)
    else:
        d_soc, d_temp, t_lap = lap_dynamics(track, clean.be_lap_kwh, clean.thermal_mode, am == 2,
                                            car.energy_mult, car.heat_mult)
        t_lap = t_lap + car.lap_time_add_s
        # the driving part of a neutralised lap differs; the rules' deduction does not
        sc_e = sc_e + scm.drive_energy_kwh_per_lap * (car.sc_energy_mult - 1.0)
        cool = cool * car.sc_cool_mult
    d_soc = np.where(sc, -np.asarray(sc_e) / track.battery_kwh, d_soc)
    d_temp = np.where(sc, -cool, d_temp)
    t_lap = np.where(sc, sc_t, t_lap)
    new = replace(
        state, lap=lap, soc=state.soc + d_soc,
        battery_temp_c=np.maximum(state.battery_temp_c + d_temp, temp_floor_c(track, state)),
        am_phase=phase, am_used=used, am_last=am, race_time_s=state.race_time_s + t_lap,
        weighted_cost_s=state.weighted_cost_s + t_lap * weight,
        energy_used_kwh=state.energy_used_kwh - d_soc * track.battery_kwh,
    )
    # On an SC lap the command is ignored: report what the lap actually did (energy drawn, TM 0).
    applied = Command(np.where(sc, sc_e, clean.be_lap_kwh),
                      np.where(sc, 0.0, clean.thermal_mode), am)
    return LapResult(new, applied, t_lap, flags)


def end_of_race_check(track: Track, soc, battery_temp_c) -> tuple[np.ndarray, list[str]]:
    """Eq. 3 terminal constraints SOC(N) > 0 and T(N) <= T_max; reasons per race."""
    soc = np.atleast_1d(soc)
    temp = np.atleast_1d(battery_temp_c)
    soc_ok = soc >= -SOC_TOLERANCE
    temp_ok = temp <= track.battery_temp_max_c + TEMP_TOLERANCE_C
    reasons = []
    for s, t, so, to in zip(soc, temp, soc_ok, temp_ok, strict=True):
        why = []
        if not so:
            why.append(f"SOC(N) = {s:.4f} <= 0 (battery empty before the flag)")
        if not to:
            why.append(f"T(N) = {t:.2f} C > T_max = {track.battery_temp_max_c:g} C")
        reasons.append("; ".join(why))
    return soc_ok & temp_ok, reasons


def sc_reserve_kwh(track: Track, laps_left, reserve_sc_laps: float):
    """Energy to hold back so that up to ``reserve_sc_laps`` SC laps among the ``laps_left``
    can still be paid for: each costs its SC energy instead of at least BE_min."""
    extra_kwh = max(track.safety_car.energy_kwh_per_lap - track.be_lap_min_kwh, 0.0)
    return np.minimum(max(reserve_sc_laps, 0), laps_left) * extra_kwh
