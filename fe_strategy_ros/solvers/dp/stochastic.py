"""Stochastic DP: the safety car as a Markov event (beyond the paper).

SC status ``s`` before each lap: 0 = green lap coming, ``s >= 1`` = the coming lap runs behind the
SC with ``s`` SC laps left (this one included). After a green lap an SC period starts on the next
lap with probability ``start_p[lap]``, its length drawn from ``duration_p``; after an SC period
the next lap is green (periods are at least 1.5 laps apart in the statistics). The SDP minimises
the expected race time; a race that ends with SOC(N) < 0 or T(N) > T_max costs ``penalty_s``
plus 50 s per kWh or C of violation (some SC sequences make finishing impossible for anyone).
``penalty_s`` is the risk knob: the price of not finishing, in seconds. Default 100 s, from a
sweep on 56 random scenarios (seed 5; mean gap to clairvoyant DP / violations): 0 s 0.13 % / 2,
30 s 0.17 % / 0, 100 s 0.22 % / 0, 300 s 0.30 % / 0, 1000 s 0.35 % / 0 (on 58 other ones).

The value tables live on the deterministic DP's boxes for a no-SC future, widened in T, so a
hazard of zero reproduces the deterministic DP exactly (tested).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fe_strategy_ros.core.scenarios import Scenario, ScenarioDistribution
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.solvers.dp.grid import DPGrid, state_boxes
from fe_strategy_ros.solvers.dp.solver import SNAP, LapProblem, ValueTables, _pad_front, _shift


@dataclass(frozen=True)
class SCHazard:
    """Per-lap SC start probability ``start_p[k]`` for lap k+1, and lengths 1..len(duration_p)."""

    start_p: np.ndarray
    duration_p: np.ndarray

    @classmethod
    def zero(cls, laps: int) -> SCHazard:
        return cls(np.zeros(laps), np.array([1.0]))

    @classmethod
    def from_distribution(cls, dist: ScenarioDistribution, laps: int,
                          samples_per_bin: int = 2000) -> SCHazard:
        """Expected SC starts per lap implied by the generator's statistics.

        Lap 1 gets ``p_start_lap1``; each race-progress bin spreads its share over its laps as
        the generator does (uniform position, laps 2..N-1). Used as an independent per-lap
        hazard: an approximation that ignores the cap on the number of periods.
        """
        n_p = np.asarray(dist.n_periods_p) / np.sum(dist.n_periods_p)
        mean_n = float(np.dot(np.arange(n_p.size), n_p))
        bins = np.concatenate([[dist.p_start_lap1], dist.start_bins_p])
        bins = bins / bins.sum()
        per_lap = np.zeros(laps)
        per_lap[0] = bins[0]
        nb = bins.size - 1
        for b in range(1, nb + 1):
            u = np.linspace((b - 1) / nb * laps, b / nb * laps, samples_per_bin, endpoint=False)
            start = np.clip(np.floor(u) + 1, 2, laps - 1).astype(int)
            per_lap += bins[b] * np.bincount(start - 1, minlength=laps)[:laps] / u.size
        dur = np.asarray(dist.duration_p, dtype=float)
        if dist.max_duration_laps is not None:
            dur = dur[:dist.max_duration_laps]
        dur = dur[:np.flatnonzero(dur)[-1] + 1]  # drop impossible longest lengths
        return cls(np.minimum(mean_n * per_lap, 0.95), dur / dur.sum())

    @classmethod
    def conditional(cls, dist: ScenarioDistribution, laps: int) -> SCHazard:
        """The generator's SC starts as the SDP uses them: P(start on lap j | lap j-1 green).

        :meth:`from_distribution` uses the expected number of starts per lap as the hazard.
        But an SC can only start after a green lap, and late in a race a fair share of races
        are already behind an earlier SC, so the hazard that matches the generator is the
        expected starts divided by P(lap j-1 green) = 1 - sum over earlier starts s of
        E[starts at s] P(length > j-1-s). Late laps get a higher hazard (up to ~10 % more).
        """
        base = cls.from_distribution(dist, laps)
        starts = base.start_p  # expected starts per lap (capped at 0.95)
        surv = 1.0 - np.concatenate([[0.0], np.cumsum(base.duration_p)])  # P(length > m)
        on_sc = np.zeros(laps)  # P(lap i runs behind the SC)
        for s_lap in range(laps):
            m = np.arange(laps - s_lap)
            on_sc[s_lap:] += starts[s_lap] * surv[np.minimum(m, surv.size - 1)]
        green_before = np.concatenate([[1.0], 1.0 - np.minimum(on_sc[:-1], 0.95)])
        return cls(np.minimum(starts / green_before, 0.95), base.duration_p)


@dataclass
class StochasticTables(ValueTables):
    """Value tables by SC status; ``value`` holds the expected value after a green lap."""

    by_status: list[np.ndarray] | None = None
    hazard: SCHazard | None = None
    penalty_s: float = 0.0


def backward_stochastic(track: Track, hazard: SCHazard, grid: DPGrid, t_ref_c: float = 26.0,
                        temp_floor_c: float = 5.0, penalty_s: float = 100.0,
                        extend_soc_kwh: float = 8.0, extend_temp_c: float = 6.0,
                        soc_above_nodes: int = 0,
                        sc_energy_kwh: np.ndarray | None = None) -> StochasticTables:
    """Expected-cost value tables V_k(SOC, T, d, s) for every lap.

    The no-SC boxes are extended below the SOC floor by ``extend_soc_kwh`` and above the
    T limit by ``extend_temp_c``: states that an SC can push a car into, valued through the
    terminal penalty (``penalty_s`` plus 50 s per kWh or C of violation). ``value[k]`` (what a
    one-lap lookahead needs before lap k, a green lap) is the expectation of V_k over the SC
    status of lap k+1, so :func:`~.forward.best_command` serves as the policy.
    ``sc_energy_kwh`` [laps]: an SC lap's energy per lap (default: the track's, every lap).
    """
    n = track.laps
    base = state_boxes(track, Scenario(t_ref_c), grid, temp_floor_c,
                       soc_above_nodes=soc_above_nodes)
    boxes = base.extended(int(np.ceil(extend_soc_kwh / track.battery_kwh / base.h_soc)),
                          int(np.ceil(extend_temp_c / base.h_temp)))
    prob = LapProblem(track, grid, boxes, pad_value=None)
    n_status = hazard.duration_p.size + 1
    scm = track.safety_car
    # SC lap on the no-SC boxes: a constant shift of every node, interpolated
    sc_e = scm.energy_kwh_per_lap if sc_energy_kwh is None else np.asarray(sc_energy_kwh)
    s_sc = (boxes.soc_lo[:-1] - sc_e / track.battery_kwh - boxes.soc_lo[1:]) / boxes.h_soc
    r_sc = (boxes.temp_top[1:] - boxes.temp_top[:-1] + scm.cooling_c_per_lap) / boxes.h_temp
    soc_end, temp_end = boxes.soc_nodes(n), boxes.temp_nodes(n)
    short_kwh = np.maximum(0.0, -soc_end)[:, None] * track.battery_kwh
    hot_c = np.maximum(0.0, temp_end - track.battery_temp_max_c)[None, :]
    violated = (short_kwh > 1e-9) | (hot_c > 1e-9)
    terminal = np.where(violated, penalty_s + 50.0 * (short_kwh + hot_c), 0.0)
    v = np.broadcast_to(terminal, (n_status, prob.n_d) + terminal.shape).copy()
    by_status: list = [None] * (n + 1)
    expected: list = [None] * (n + 1)
    by_status[n] = v
    expected[n] = v[0]
    for k in range(n - 1, -1, -1):
        nxt = by_status[k + 1]
        h = hazard.start_p[k + 1] if k + 1 < n else 0.0
        green_next = (1 - h) * nxt[0] + h * np.tensordot(hazard.duration_p, nxt[1:], axes=1)
        cur = np.empty_like(nxt)
        cur[0] = prob.racing_lap(k, green_next, 1.0)
        # an SC lap with s laps left leads to status s - 1 (0: green, no new SC at once)
        cur[1:] = scm.lap_time_s + _sc_shift(nxt[:-1][:, prob.sc_target], s_sc[k], r_sc[k])
        by_status[k] = cur
        expected[k + 1] = green_next
    expected[0] = by_status[0][0]
    sc = np.zeros(n, bool)
    return StochasticTables(track, Scenario(t_ref_c), grid, boxes, expected, prob.be, prob.tm,
                            sc, np.ones(n), prob.n_ph, track.attack.max_activations,
                            by_status=by_status, hazard=hazard, penalty_s=penalty_s)


def _sc_shift(v: np.ndarray, s: float, r: float) -> np.ndarray:
    """Interpolate [..., nS, nT] at node shifts (s, r): SOC lower (s < 0), T colder (r > 0);
    beyond the grid the edge value holds."""
    ns, nt = v.shape[-2:]
    pad_s = int(np.ceil(max(0.0, -s))) + 1
    vp = _pad_front(v, pad_s, axis=v.ndim - 2, value=None)
    out = _shift(vp, pad_s + s, ns, axis=vp.ndim - 2)
    r = 0.0 if abs(r) < SNAP else r
    return _shift(out, r, nt, axis=out.ndim - 1)
