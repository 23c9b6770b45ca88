"""Backward dynamic programming for the race problem of eq. 3 (states of eq. 5, controls eq. 4).

Discrete states d = (attack phase, activations used), see :mod:`fe_strategy_ros.attack`.
Continuous states SOC and T live on the per-lap boxes of :mod:`.grid`. Because eq. 1 shifts SOC
by an amount that depends on the control only, and eq. 2 shifts T likewise, interpolating the
next lap's value function at the successors of *all* nodes is one uniform shift per control
value: the recursion is a loop over the BE and TM points with whole-grid numpy slices, and the
control-only terms (lap time, SOC and T increments) are computed once per lap.
Infeasible successors (outside the box) have value +inf, exactly as DynaProg flags them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from fe_strategy_ros.core import attack
from fe_strategy_ros.core.car import CarRealisation
from fe_strategy_ros.core.plant import lap_dynamics
from fe_strategy_ros.core.scenarios import Scenario, sc_weights
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.solvers.dp import kernel
from fe_strategy_ros.solvers.dp.grid import DPGrid, LapPlan, StateBoxes, car_laps, state_boxes

SNAP = 1e-9  # shifts within this of an integer are treated as integers


@dataclass
class ValueTables:
    """Cost-to-go ``value[k][d, i, j]`` after k laps, with everything needed to look it up."""

    track: Track
    scenario: Scenario
    grid: DPGrid
    boxes: StateBoxes
    value: list[np.ndarray]
    be_lap_kwh: np.ndarray
    thermal_mode: np.ndarray
    sc: np.ndarray
    weights: np.ndarray
    phases: int
    activations: int
    soc_reserve: np.ndarray | None = None  # extra SOC kept above the floor by the policy
    plan: LapPlan | None = None  # neutralised laps under the regulations (None: the paper's)
    car: CarRealisation | None = None  # the real car of this race (batch 1; None: the model)

    def __post_init__(self):
        if self.soc_reserve is None:
            self.soc_reserve = np.zeros(len(self.value))

    def d_index(self, phase, used):
        """Flat discrete-state index; out-of-range pairs (disallowed AM) are clipped."""
        phase = np.clip(phase, 0, self.phases - 1)
        return phase * (self.activations + 1) + np.clip(used, 0, self.activations)

    def lookup(self, k: int, d, soc, temp_c) -> np.ndarray:
        """Bilinear interpolation of the lap-k value at arbitrary states (inf outside the box)."""
        b = self.boxes
        v = self.value[k]
        d, soc, temp_c = np.broadcast_arrays(np.asarray(d), np.asarray(soc, dtype=float),
                                             np.asarray(temp_c, dtype=float))
        ps = (soc - b.soc_lo[k]) / b.h_soc
        pt = (b.temp_top[k] - temp_c) / b.h_temp
        ps = np.where(np.abs(ps - np.round(ps)) < SNAP, np.round(ps), ps)
        pt = np.where(np.abs(pt - np.round(pt)) < SNAP, np.round(pt), pt)
        pt = np.minimum(pt, v.shape[2] - 1)  # colder than the grid: conservative clamp
        ok = (ps >= 0) & (pt >= 0) & (ps <= v.shape[1] - 1)
        i0 = np.clip(np.floor(ps).astype(int), 0, v.shape[1] - 2)
        j0 = np.clip(np.floor(pt).astype(int), 0, v.shape[2] - 2)
        ws = np.clip(ps - i0, 0.0, 1.0)
        wt = np.clip(pt - j0, 0.0, 1.0)
        out = np.zeros(ps.shape)
        for di, dj, w in ((0, 0, (1 - ws) * (1 - wt)), (1, 0, ws * (1 - wt)),
                          (0, 1, (1 - ws) * wt), (1, 1, ws * wt)):
            vv = v[d, i0 + di, j0 + dj]
            out += np.where(w > 0, w * np.where(w > 0, vv, 0.0), 0.0)
            out = np.where((w > 0) & ~np.isfinite(vv), np.inf, out)
        return np.where(ok, out, np.inf)


def _shift(a: np.ndarray, pos: float, n: int, axis: int) -> np.ndarray:
    """Linear interpolation of ``a`` along ``axis`` at positions ``pos + arange(n)``.

    ``pos`` already includes any front padding; positions past the end are clamped to the last
    cell (only the stochastic DP's SC laps reach there: colder than the grid, conservative).
    """
    f = int(np.floor(pos + SNAP))
    w = pos - f
    size = a.shape[axis]
    if f + n + 1 > size:  # rare: clamp by padding the end with the last cell
        last = np.take(a, [size - 1], axis=axis)
        a = np.concatenate([a, np.repeat(last, f + n + 1 - size, axis=axis)], axis=axis)
    idx = [slice(None)] * a.ndim
    idx[axis] = slice(f, f + n)
    lo = a[tuple(idx)]
    if abs(w) < SNAP:
        return lo.copy()
    idx[axis] = slice(f + 1, f + 1 + n)
    out = lo * (1.0 - w)
    out += w * a[tuple(idx)]
    return out


def _pad_front(a: np.ndarray, pad: int, axis: int, value: float | None = np.inf) -> np.ndarray:
    """Prepend ``pad`` cells of ``value`` along ``axis`` (``None``: repeat the edge cell)."""
    if value is None:
        edge = np.take(a, [0], axis=axis)
        return np.concatenate([np.repeat(edge, pad, axis=axis), a], axis=axis)
    shape = list(a.shape)
    shape[axis] = pad
    return np.concatenate([np.full(shape, value), a], axis=axis)


class LapProblem:
    """Control-only terms and discrete-state bookkeeping shared by the DP and stochastic DP."""

    def __init__(self, track: Track, grid: DPGrid, boxes: StateBoxes,
                 pad_value: float | None = np.inf, car: CarRealisation | None = None,
                 like: LapProblem | None = None):
        """``like``: a problem of the same track and grid (another race's) whose car-free
        terms and per-lap bookkeeping are reused instead of recomputed."""
        self.track, self.grid, self.boxes, self.pad_value = track, grid, boxes, pad_value
        self.car = None if car is None else car_laps(car, track.laps)
        rules = self.rules = track.attack
        if like is not None:
            if like.track is not track or like.grid != grid:
                raise ValueError("like: a LapProblem of another track or grid")
            for name in ("be", "tm", "n_ph", "n_used", "n_d", "phase_of", "used_of", "modes",
                         "sc_target", "_lap_plans"):
                setattr(self, name, getattr(like, name))
            return
        self.be = np.linspace(track.be_lap_min_kwh, track.be_lap_max_kwh, grid.n_be)
        self.tm = np.linspace(track.thermal_mode_min, track.thermal_mode_max, grid.n_tm)
        self.n_ph, self.n_used = attack.n_phases(rules), rules.max_activations + 1
        self.n_d = self.n_ph * self.n_used
        self.phase_of = np.repeat(np.arange(self.n_ph), self.n_used)
        self.used_of = np.tile(np.arange(self.n_used), self.n_ph)
        # control-only terms, once: lap times [BE, TM] and the SOC/T increments per mode
        self.modes = {}
        for mode, on in (("normal", False), ("attack", True)):
            d_soc, _, t_lap = lap_dynamics(track, self.be[:, None], self.tm[None, :], on)
            _, d_temp, _ = lap_dynamics(track, self.be[:1], self.tm, on)
            self.modes[mode] = (d_soc[:, 0], d_temp, t_lap)
        nxt = attack.transition(rules, self.phase_of, self.used_of, np.zeros(self.n_d, int), True)
        self.sc_target = nxt[0] * self.n_used + nxt[1]  # SC lap: attack forfeited
        self._lap_plans: dict[int, list] = {}  # lap -> racing_lap's bookkeeping

    def terms(self, k: int, mode: str) -> tuple:
        """(SOC drop by BE, heating by TM, lap time [BE, TM]) of lap k: the model's, or the
        real car's on this lap (:func:`car_terms`)."""
        if self.car is None:
            return self.modes[mode]
        return car_terms(self.modes[mode], self.car, k)

    def lap_plan(self, lap: int) -> list[tuple]:
        """Racing lap ``lap`` (1-based): per mode, the distinct targets of its allowed
        (discrete state, AM) pairs and, per pair, ``(d, am, index of its target)`` (it depends
        on the rules and the lap only: computed once per lap)."""
        plan = self._lap_plans.get(lap)
        if plan is not None:
            return plan
        ok = attack.allowed_am(self.rules, lap, self.phase_of, self.used_of,
                               np.zeros(self.n_d, bool))
        plan = []
        for mode, am_values in (("normal", (0, 1)), ("attack", (2,))):
            sources, targets = [], []
            for am in am_values:
                src = np.flatnonzero(ok[:, am])
                ph, us = attack.transition(self.rules, self.phase_of[src], self.used_of[src],
                                           np.full(src.size, am), np.zeros(src.size, bool))
                sources += [(d, am) for d in src]
                targets += list(ph * self.n_used + us)
            if not sources:
                continue
            uniq, inv = np.unique(targets, return_inverse=True)
            plan.append((mode, uniq, [(d, am, t) for (d, am), t in
                                      zip(sources, inv, strict=True)]))
        self._lap_plans[lap] = plan
        return plan

    def racing_lap(self, k: int, v_next: np.ndarray, weight: float,
                   corner: tuple[int, int] = (0, 0)) -> np.ndarray:
        """V_k = min over (AM, BE, TM) of weight * lap time + V_{k+1}(successor); only SOC
        nodes >= ``corner[0]`` and T nodes >= ``corner[1]`` (the others +inf)."""
        q = np.full((self.n_d, 3) + v_next.shape[1:], np.inf)
        for mode, uniq, pairs in self.lap_plan(k + 1):
            qm = _q_mode(v_next[uniq], self.boxes, k, self.terms(k, mode), weight,
                         self.pad_value, corner)
            for d, am, t in pairs:
                q[d, am] = qm[t]
        return q.min(axis=1)


    def start_region(self, t0_c: float, sc: np.ndarray) -> np.ndarray:
        """Per lap k, ``(i, j)``: every SOC node >= i and T node >= j (colder) holds all a race
        from SOC 1 and ``t0_c`` can reach after k laps and every node its DP step or its
        forward pass reads, with a node to spare: the lowest node read, stepped lap by lap
        with the most energy and heat any control draws (an SC lap: no cooling at all, as the
        plant's cooling floor may hold it)."""
        b, n = self.boxes, self.track.laps
        out = np.zeros((n + 1, 2), dtype=np.int64)
        out[0] = (min(max(int(np.floor((1.0 - b.soc_lo[0]) / b.h_soc)) - 1, 0), b.n_soc - 2),
                  min(max(int(np.floor((b.temp_top[0] - t0_c) / b.h_temp)) - 1, 0),
                      b.n_temp - 2))
        for k in range(n):
            if sc[k]:  # nodes onto nodes; the cooling floor may keep the state hotter
                cool_nodes = int(np.ceil((b.temp_top[k] - b.temp_top[k + 1]) / b.h_temp))
                out[k + 1] = (max(out[k, 0] - 1, 0), max(out[k, 1] - cool_nodes - 1, 0))
                continue
            s_min = r_min = np.inf
            for mode in ("normal", "attack"):
                d_soc, d_temp, _ = self.terms(k, mode)
                s_min = min(s_min, ((b.soc_lo[k] + d_soc - b.soc_lo[k + 1]) / b.h_soc).min())
                r_min = min(r_min, ((b.temp_top[k + 1] - b.temp_top[k] - d_temp)
                                    / b.h_temp).min())
            out[k + 1] = (max(int(np.floor(out[k, 0] + s_min)) - 1, 0),
                          max(int(np.floor(out[k, 1] + r_min)) - 1, 0))
        return out


def car_terms(terms: tuple, car: dict[str, np.ndarray], k: int) -> tuple:
    """The model's (SOC drop, heating, lap time) on lap ``k`` of a real car (``car``:
    :func:`.grid.car_laps`): x its energy and heating multipliers, + its added lap time, as
    the plant applies them (the heating bit for bit, the SOC drop to one rounding)."""
    d_soc, d_temp, t_lap = terms
    return (d_soc * car["energy_mult"][k], d_temp * car["heat_mult"][k],
            t_lap + car["lap_time_add_s"][k])


def backward(track: Track, scenario: Scenario, grid: DPGrid,
             temp_floor_c: float | None = None, plan: LapPlan | None = None,
             soc_above_nodes: int = 0, progress=None,
             car: CarRealisation | None = None, like: LapProblem | None = None,
             from_start: bool = False) -> ValueTables:
    """Value tables for every lap, from the flag (V_N = 0 on the feasible box) back to the grid.

    The SC laps of ``scenario`` are known (clairvoyant); on the boxes of :mod:`.grid` an SC lap
    maps nodes onto nodes, so it needs no interpolation. ``plan`` replaces the paper's SC laps
    by the regulations' neutralised laps (:class:`.grid.LapPlan`). ``progress(laps_done)``, if
    given, is called after each lap. ``car``: the real car of this race (a
    :class:`~fe_strategy_ros.core.car.CarRealisation` of batch 1), known lap by lap
    (clairvoyant: the ex-post optimum); ``None``: the model. ``like``: a :class:`LapProblem`
    of the same track and grid (another race's) whose car-free work is reused.
    ``from_start``: tables for the race from SOC 1 and the scenario's T0 only (the ex-post
    bound): a lap's nodes no such race reaches or reads (:meth:`LapProblem.start_region`) are
    +inf, not computed; every other value is the same, bit for bit.
    """
    if from_start and (plan is not None or temp_floor_c is not None or soc_above_nodes):
        raise ValueError("from_start: the paper's boxes only (no plan, floor or extra nodes)")
    n = track.laps
    boxes = state_boxes(track, scenario, grid, temp_floor_c, plan, soc_above_nodes, car)
    sc = scenario.sc_mask(n) if plan is None else plan.neutral
    weights = sc_weights(sc, track.safety_car.weight_before)[0] if plan is None else plan.weights
    sc_time = np.full(n, track.safety_car.lap_time_s) if plan is None else plan.time_s
    prob = LapProblem(track, grid, boxes, car=car, like=like)
    value = [None] * (n + 1)
    value[n] = np.zeros((prob.n_d, boxes.n_soc, boxes.n_temp))
    corner = prob.start_region(scenario.t0_c, sc) if from_start else np.zeros((n + 1, 2), int)
    for k in range(n - 1, -1, -1):
        if sc[k]:
            value[k] = weights[k] * sc_time[k] + value[k + 1][prob.sc_target]
        else:
            value[k] = prob.racing_lap(k, value[k + 1], weights[k], tuple(corner[k]))
        if progress is not None:  # called once per lap: the CLI's progress bar
            progress(n - k)
    return ValueTables(track, scenario, grid, boxes, value, prob.be, prob.tm, sc, weights,
                       prob.n_ph, track.attack.max_activations, plan=plan, car=car)


def _q_mode(v_next: np.ndarray, boxes: StateBoxes, k: int, terms, weight: float,
            pad_value: float | None = np.inf, corner: tuple[int, int] = (0, 0),
            compiled: bool | None = None) -> np.ndarray:
    """min over (BE, TM) of weight * lap_time + V_{k+1}(successor), for stacked targets.

    ``v_next`` is [targets, nS, nT]; returns [targets, nS, nT], computed on SOC nodes >=
    ``corner[0]`` and T nodes >= ``corner[1]`` (+inf elsewhere). ``compiled``: the inner loop
    of :mod:`.kernel`, else :func:`_best_numpy`, its reference, the same numbers bit for bit
    (default: :func:`.kernel.wanted`, the compiled one once this process has solved enough).
    """
    d_soc, d_temp, t_lap = terms
    tg, ns, nt = v_next.shape
    i0, j0 = int(corner[0]), int(corner[1])
    if i0 >= ns or j0 >= nt:
        return np.full(v_next.shape, np.inf)
    # successor position on lap k+1's nodes: SOC index i + s(BE), T index j + r(TM)
    s = (boxes.soc_lo[k] + d_soc - boxes.soc_lo[k + 1]) / boxes.h_soc
    r = (boxes.temp_top[k + 1] - boxes.temp_top[k] - d_temp) / boxes.h_temp
    pad_s = int(np.ceil(max(0.0, -s.min()))) + 1
    pad_t = int(np.ceil(max(0.0, -r.min()))) + 1
    f_max = int(np.floor(pad_s + s.max() + SNAP))
    cost = weight * t_lap  # [BE, TM]
    use_kernel = kernel.wanted() if compiled is None else compiled
    if use_kernel:
        by_tm = kernel.t_shift(np.ascontiguousarray(v_next, dtype=float), np.asarray(r, float),
                               pad_t, pad_s, max(f_max + 1 - pad_s, 0),
                               0.0 if pad_value is None else float(pad_value),
                               pad_value is None, j0, SNAP)
        best = kernel.be_min(by_tm, np.asarray(s, float), np.ascontiguousarray(cost, float),
                             pad_s, i0, ns, SNAP).reshape(ns - i0, tg, nt - j0)
    else:
        t = time.perf_counter()
        best = _best_numpy(_by_tm(v_next, r, pad_t, pad_s, f_max, pad_value, j0), s, cost,
                           pad_s, i0, ns)
        kernel.numpy_time(time.perf_counter() - t)
    if i0 == 0 and j0 == 0:
        return np.ascontiguousarray(best.transpose(1, 0, 2))
    out = np.full(v_next.shape, np.inf)
    out[:, i0:, j0:] = best.transpose(1, 0, 2)
    return out


def _best_numpy(by_tm: np.ndarray, s: np.ndarray, cost: np.ndarray, pad_s: int, i0: int,
                ns: int) -> np.ndarray:
    """The min over (BE, TM) in numpy, [nS - i0, targets, T]: each BE point's candidates are
    :func:`_shift`'s two products and sum, then the lap cost, written into two buffers reused
    across the BE points (the same operations on every value: the same numbers, bit for bit);
    ``by_tm`` (:func:`_by_tm`) is laid [TM, SOC, targets, T], so each BE point reads one block
    per TM."""
    cand = np.empty((by_tm.shape[0], ns - i0) + by_tm.shape[2:])  # [TM, nS, tg, nT]
    upper = np.empty_like(cand)
    best_tm = np.empty(cand.shape[1:])
    best = np.full(cand.shape[1:], np.inf)
    for b, sb in enumerate(s):
        pos = pad_s + sb
        f = int(np.floor(pos + SNAP)) + i0
        w = pos - (f - i0)
        if abs(w) < SNAP:
            np.copyto(cand, by_tm[:, f:f + ns - i0])
        else:
            np.multiply(by_tm[:, f:f + ns - i0], 1.0 - w, out=cand)
            np.multiply(by_tm[:, f + 1:f + 1 + ns - i0], w, out=upper)
            cand += upper
        cand += cost[b][:, None, None, None]
        np.minimum.reduce(cand, axis=0, out=best_tm)
        np.minimum(best, best_tm, out=best)
    return best


def _by_tm(v_next: np.ndarray, r: np.ndarray, pad_t: int, pad_s: int, f_max: int,
           pad_value: float | None, j0: int = 0) -> np.ndarray:
    """``_shift(v_next front-padded by pad_t, pad_t + r[m], nT, axis=2)`` for every TM point m
    (the same products and sum, on T-major copies so that each reads whole blocks), laid [TM,
    SOC, targets, T] with ``pad_s`` SOC cells in front (``pad_value``, None: the edge) and the
    end cells :func:`_shift`'s clamp reads up to SOC position ``f_max + nS``; T nodes >= ``j0``
    only."""
    tg, ns, nt = v_next.shape
    vp = _pad_front(v_next, pad_t, axis=2, value=pad_value)
    f_all = np.floor(pad_t + r + SNAP).astype(np.int64)
    vp = _pad_end(vp, int(f_all.max()) + nt + 1 - vp.shape[2], axis=2)
    v_t = np.ascontiguousarray(vp.transpose(2, 0, 1))  # [T + pads, tg, nS]
    end = max(f_max + 1 - pad_s, 0)
    out = np.empty((len(r), pad_s + ns + end, tg, nt - j0))
    lo_part, hi_part = np.empty((nt - j0, tg, ns)), np.empty((nt - j0, tg, ns))
    for m, rm in enumerate(r):
        pos = pad_t + rm
        f = int(np.floor(pos + SNAP))
        w = pos - f
        if abs(w) < SNAP:
            np.copyto(lo_part, v_t[f + j0:f + nt])
        else:
            np.multiply(v_t[f + j0:f + nt], 1.0 - w, out=lo_part)
            np.multiply(v_t[f + 1 + j0:f + 1 + nt], w, out=hi_part)
            lo_part += hi_part
        out[m, pad_s:pad_s + ns] = lo_part.transpose(2, 1, 0)
    out[:, :pad_s] = out[:, pad_s:pad_s + 1] if pad_value is None else pad_value
    out[:, pad_s + ns:] = out[:, pad_s + ns - 1:pad_s + ns]
    return out


def _pad_end(a: np.ndarray, pad: int, axis: int) -> np.ndarray:
    """Append ``pad`` copies of the last cell along ``axis`` (as :func:`_shift` clamps)."""
    if pad <= 0:
        return a
    last = np.take(a, [a.shape[axis] - 1], axis=axis)
    return np.concatenate([a, np.repeat(last, pad, axis=axis)], axis=axis)
