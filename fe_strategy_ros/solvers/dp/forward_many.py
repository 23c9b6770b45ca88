"""The fast forward pass of many races at once, each on its own value tables and real car.

:func:`.batch.forward_batch` runs one set of tables for a batch of T0s; the ex-post bounds have
one set of tables per race (each race its own car). :func:`forward_races` steps such races lap
by lap together: per race the same candidates, safety mask and tie rule as
:func:`.lookahead.best_command_fast` and the same plant step, on arrays stacked over the races
(each race's next-lap values padded to the largest SOC box with :data:`.lookahead.BIG`, never
read), so every race gets the controls of its own ``forward_batch``, bit for bit.
"""

from __future__ import annotations

import numpy as np

from fe_strategy_ros.core import attack
from fe_strategy_ros.core.car import CarRealisation
from fe_strategy_ros.core.plant import Command, initial_state, lap_step
from fe_strategy_ros.solvers.dp.lookahead import (
    BIG,
    _cell,
    _lerp,
    _snap,
    candidate_terms,
    keep_best,
)
from fe_strategy_ros.solvers.dp.solver import ValueTables


def forward_races(tables: list[ValueTables], car: CarRealisation, refine: int = 4
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Controls ``[B, laps]`` (BE, TM, AM) of race i from its T0 on ``tables[i]`` (one track
    and grid, each made for row i of ``car``), as ``forward_batch(tables[i], [T0_i])``."""
    first = tables[0]
    track, nb, n = first.track, len(tables), first.track.laps
    if car.batch != nb or any(t.track is not track or t.value[0].shape[::2]
                              != first.value[0].shape[::2] for t in tables):
        raise ValueError("forward_races: one track and grid, one car row per set of tables")
    be, tm, terms = candidate_terms(first, refine)  # car-free: the same for every race
    state = initial_state(track, np.array([t.scenario.t0_c for t in tables]))
    out_be, out_tm = np.zeros((nb, n)), np.zeros((nb, n))
    out_am = np.zeros((nb, n), dtype=np.int64)
    for k in range(n):
        lap = lap_arrays(tables, k)
        cmd = _best_commands(tables[0], k, state, lap, be, tm, terms, car)
        res = lap_step(track, state, cmd, lap["sc"], lap["weight"], car=car.lap(k))
        state = res.state
        out_be[:, k], out_tm[:, k] = cmd.be_lap_kwh, cmd.thermal_mode
        out_am[:, k] = res.applied.attack_mode
    return out_be, out_tm, out_am


def lap_arrays(tables: list[ValueTables], k: int) -> dict[str, np.ndarray]:
    """Lap ``k`` of every race: V_{k+1} stacked ``[B, d, nS max, nT]`` (+inf and the padding
    as BIG, :func:`.lookahead.finite_values`), its SOC node counts, box edges and spacings,
    SOC floor and T limit, SC flag and weight, ``[B]`` each."""
    v = [t.value[k + 1] for t in tables]
    ns = np.array([x.shape[1] for x in v])
    stacked = np.full((len(v), v[0].shape[0], ns.max(), v[0].shape[2]), BIG)
    for i, x in enumerate(v):
        stacked[i, :, :x.shape[1]] = np.where(np.isfinite(x), x, BIG)
    col = lambda f: np.array([f(t) for t in tables])  # noqa: E731
    return {"v": stacked, "ns": ns,
            "soc_lo": col(lambda t: t.boxes.soc_lo[k + 1]),
            "temp_top": col(lambda t: t.boxes.temp_top[k + 1]),
            "h_temp": col(lambda t: t.boxes.h_temp), "h_soc": tables[0].boxes.h_soc,
            "floor": col(lambda t: t.boxes.soc_floor[k + 1] + t.soc_reserve[k + 1]),
            "t_allow": col(lambda t: t.boxes.temp_allow[k + 1]),
            "sc": col(lambda t: bool(t.sc[k])), "weight": col(lambda t: t.weights[k])}


def _best_commands(first: ValueTables, k: int, state, lap: dict, be, tm, terms,
                   car: CarRealisation) -> Command:
    """:func:`.lookahead.best_command_fast` of every race on its own tables, stacked."""
    rules = first.track.attack
    nb = state.batch
    ok = attack.allowed_am(rules, k + 1, state.am_phase, state.am_used, lap["sc"])
    best = np.full(nb, np.inf)
    choice = np.zeros((nb, 3))
    choice[:, 0], choice[:, 1] = be[0], tm[-1]
    e_mult, h_mult = car.energy_mult[:, k], car.heat_mult[:, k]
    t_add = car.lap_time_add_s[:, k]
    for am in (0, 1, 2):
        rows = np.flatnonzero(ok[:, am])
        if rows.size == 0:
            continue
        d_soc, d_temp, t_lap = terms[am]  # the car's terms (solver.car_terms), per race
        d_soc = d_soc[None, :] * e_mult[rows, None]
        d_temp = d_temp[None, :] * h_mult[rows, None]
        t_lap = t_lap[None] + t_add[rows, None, None]
        ph, us = attack.transition(rules, state.am_phase[rows], state.am_used[rows],
                                   np.full(rows.size, am), np.zeros(rows.size, bool))
        soc1 = state.soc[rows, None] + d_soc
        t1 = state.battery_temp_c[rows, None] + d_temp
        v = successor_values_many(lap, rows, first.d_index(ph, us), soc1, t1)
        safe = (soc1 >= lap["floor"][rows, None] - 1e-12)[:, :, None] & \
            (t1 <= lap["t_allow"][rows, None] + 1e-9)[:, None, :]
        total = np.where(safe, lap["weight"][rows, None, None] * t_lap + v, np.inf)
        keep_best(total, rows, am, be, tm, best, choice)
    return Command(choice[:, 0], choice[:, 1], choice[:, 2].astype(np.int64))


def successor_values_many(lap: dict, rows: np.ndarray, d_next: np.ndarray, soc1: np.ndarray,
                          t1: np.ndarray) -> np.ndarray:
    """:func:`.lookahead.successor_values` of races ``rows`` (one state row each) on their
    own tables (``lap``: :func:`lap_arrays`): [rows, BE, TM]."""
    v, ns = lap["v"], lap["ns"][rows]
    nt = v.shape[3]
    ps = _snap((soc1 - lap["soc_lo"][rows, None]) / lap["h_soc"])
    pt = np.minimum(_snap((lap["temp_top"][rows, None] - t1) / lap["h_temp"][rows, None]),
                    nt - 1)
    i0, ws = _cell(ps, ns[:, None])
    j0, wt = _cell(pt, nt)
    at = (rows[:, None, None], d_next[:, None, None], np.arange(v.shape[2])[None, :, None],
          j0[:, None, :])
    along_t = _lerp(v[at], v[at[:3] + (j0[:, None, :] + 1,)], wt[:, None, :])  # [r, nS, TM]
    bi = np.arange(ps.shape[0])[:, None]
    out = _lerp(along_t[bi, i0], along_t[bi, i0 + 1], ws[:, :, None])  # [races, BE, TM]
    ok = ((ps >= 0) & (ps <= ns[:, None] - 1))[:, :, None] & (pt >= 0)[:, None, :] \
        & (out < BIG * 1e-10)
    return np.where(ok, out, np.inf)
