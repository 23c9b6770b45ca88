"""Fast one-lap lookahead on value tables: the same policy as :func:`.forward.best_command`.

Eq. 1 moves SOC by an amount that depends on BE only and eq. 2 moves T by one that depends on
TM only, so the bilinear interpolation of V_{k+1} at the successors of every (BE, TM) candidate
is separable: interpolate along T once per TM ([batch, SOC nodes, TM]), then along SOC once per
BE ([batch, BE, TM]). That is ~5x fewer operations than four corner gathers per candidate, with
the same +inf rules (a zero-weight corner never counts, any used infinite corner is +inf). The
numbers differ from the corner form only by rounding.
"""

from __future__ import annotations

import numpy as np

from fe_strategy_ros.core import attack
from fe_strategy_ros.core.plant import Command, PlantState, lap_dynamics
from fe_strategy_ros.solvers.dp.forward import refined_controls
from fe_strategy_ros.solvers.dp.grid import car_laps
from fe_strategy_ros.solvers.dp.solver import SNAP, ValueTables, car_terms


def _snap(p: np.ndarray) -> np.ndarray:
    r = np.round(p)
    return np.where(np.abs(p - r) < SNAP, r, p)


#: Stand-in for +inf inside the interpolation: a zero-weight corner then adds exactly 0; a used
#: one (weights are 0, 1 or in [1e-9, 1 - 1e-9] after snapping) keeps the sum above
#: ``BIG * 1e-10`` (far above any race time), read back as +inf.
BIG = 1e30


def _lerp(lo: np.ndarray, hi: np.ndarray, w: np.ndarray) -> np.ndarray:
    """lo + w (hi - lo); exactly ``hi`` at w = 1 (BIG - BIG would cancel)."""
    return np.where(w >= 1.0, hi, lo + w * (hi - lo))


def finite_values(tables: ValueTables) -> list[np.ndarray]:
    """The tables with +inf replaced by :data:`BIG` (cached on the tables object)."""
    cached = getattr(tables, "_finite_value", None)
    if cached is None or len(cached) != len(tables.value):
        cached = [np.where(np.isfinite(v), v, BIG) for v in tables.value]
        tables._finite_value = cached
    return cached


def _cell(p: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    i0 = np.clip(np.floor(p).astype(np.int64), 0, n - 2)
    return i0, np.clip(p - i0, 0.0, 1.0)


def successor_values(tables: ValueTables, k: int, d_next: np.ndarray, soc1: np.ndarray,
                     t1: np.ndarray) -> np.ndarray:
    """V_{k+1}(d_next[b], soc1[b, BE], t1[b, TM]) as [batch, BE, TM] (inf outside the box)."""
    b, v = tables.boxes, finite_values(tables)[k + 1]
    ns, nt = v.shape[1], v.shape[2]
    ps = _snap((soc1 - b.soc_lo[k + 1]) / b.h_soc)
    pt = np.minimum(_snap((b.temp_top[k + 1] - t1) / b.h_temp), nt - 1)  # colder: clamp
    i0, ws = _cell(ps, ns)
    j0, wt = _cell(pt, nt)
    rows = (d_next[:, None, None], np.arange(ns)[None, :, None], j0[:, None, :])
    along_t = _lerp(v[rows], v[rows[:2] + (j0[:, None, :] + 1,)], wt[:, None, :])  # [b, nS, TM]
    bi = np.arange(ps.shape[0])[:, None]
    out = _lerp(along_t[bi, i0], along_t[bi, i0 + 1], ws[:, :, None])  # [batch, BE, TM]
    ok = ((ps >= 0) & (ps <= ns - 1))[:, :, None] & (pt >= 0)[:, None, :] & (out < BIG * 1e-10)
    return np.where(ok, out, np.inf)


def candidate_terms(tables: ValueTables, refine: int) -> tuple:
    """Controls and control-only terms per AM (SOC drop by BE, heating by TM, lap time by
    both), computed once per tables object and ``refine``."""
    cache = getattr(tables, "_candidate_terms", None)
    if cache is None:
        cache = tables._candidate_terms = {}
    if refine not in cache:
        be, tm = refined_controls(tables, refine)
        terms = []
        for am in (0, 1, 2):
            d_soc, d_temp, t_lap = lap_dynamics(tables.track, be[:, None], tm[None, :], am == 2)
            terms.append((np.broadcast_to(d_soc, t_lap.shape)[:, 0].copy(),  # eq. 1: BE only
                          np.broadcast_to(d_temp, t_lap.shape)[0, :].copy(),  # eq. 2: TM only
                          t_lap))
        cache[refine] = (be, tm, terms)
    return cache[refine]


def lap_terms(tables: ValueTables, k: int, refine: int) -> tuple:
    """:func:`candidate_terms` on lap ``k`` of the tables' real car (:func:`.solver.car_terms`);
    the model's terms when the tables have no car."""
    be, tm, terms = candidate_terms(tables, refine)
    car = getattr(tables, "car", None)  # tables stored before the car was a field: the model
    if car is None:
        return be, tm, terms
    laps = car_laps(car, k + 1)
    return be, tm, [car_terms(t, laps, k) for t in terms]


def best_command_fast(tables: ValueTables, k: int, state: PlantState, sc_now: np.ndarray,
                      refine: int = 1) -> Command:
    """:func:`.forward.best_command` (same candidates, safety mask and tie rule), separable."""
    rules = tables.track.attack
    nb = state.batch
    be, tm, terms = lap_terms(tables, k, refine)
    ok = attack.allowed_am(rules, k + 1, state.am_phase, state.am_used, sc_now)
    best = np.full(nb, np.inf)
    choice = np.zeros((nb, 3))
    choice[:, 0], choice[:, 1] = be[0], tm[-1]
    floor = tables.boxes.soc_floor[k + 1] + tables.soc_reserve[k + 1]
    t_allow = tables.boxes.temp_allow[k + 1]
    for am in (0, 1, 2):
        rows = np.flatnonzero(ok[:, am])  # only races where this AM is allowed
        if rows.size == 0:
            continue
        d_soc, d_temp, t_lap = terms[am]
        ph, us = attack.transition(rules, state.am_phase[rows], state.am_used[rows],
                                   np.full(rows.size, am), np.zeros(rows.size, bool))
        soc1 = state.soc[rows, None] + d_soc[None, :]
        t1 = state.battery_temp_c[rows, None] + d_temp[None, :]
        v = successor_values(tables, k, tables.d_index(ph, us), soc1, t1)
        safe = (soc1 >= floor - 1e-12)[:, :, None] & (t1 <= t_allow + 1e-9)[:, None, :]
        total = np.where(safe, tables.weights[k] * t_lap[None] + v, np.inf)
        keep_best(total, rows, am, be, tm, best, choice)
    return Command(choice[:, 0], choice[:, 1], choice[:, 2].astype(np.int64))


def keep_best(total: np.ndarray, rows: np.ndarray, am: int, be: np.ndarray, tm: np.ndarray,
              best: np.ndarray, choice: np.ndarray) -> None:
    """Fold one attack mode's candidates ``total`` [rows, BE, TM] into the running ``best``
    value and ``choice`` (BE, TM, AM) of each race in ``rows`` (in place; ties keep the
    earlier mode)."""
    flat = total.reshape(rows.size, -1)
    idx = np.argmin(flat, axis=1)
    val = flat[np.arange(rows.size), idx]
    better = val < best[rows] - 1e-12
    sel = rows[better]
    best[sel] = val[better]
    ib, it = np.unravel_index(idx[better], total.shape[1:])
    choice[sel] = np.stack([be[ib], tm[it], np.full(sel.size, am)], axis=1)
