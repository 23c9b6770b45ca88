"""A-ECMS strategist (paper section 4.1) as a :class:`~fe_strategy_ros.strategies.Strategy`.

Per lap and per race: interpolate (s_SOC, s_T) at (SOC, T, lap) from the tables, minimise
eq. 6 over the candidate grid in normal and attack mode, then apply the attack-mode state
machine:

* free car: AM = 1 (activation; the lap itself is driven with the normal-mode optimum) when the
  attack-mode minimum is lower than the normal-mode one and activation is allowed
  (``attack.allowed_am``; we also never activate on the last lap, when no attack lap follows);
  otherwise AM = 0 with the normal-mode optimum.
* activated car (AM = 1 on the previous lap): AM = 2 with the attack-mode optimum.
* car in attack with attack laps left: AM = 2 if the attack-mode minimum is still lower (or
  AM = 0 is not allowed yet), otherwise AM = 0.

With the safety layer on (default) candidates violating :func:`.safety.caps` are masked; if no
candidate is left the safest command (BE_min, TM_max) is used. On an SC lap the plant ignores the
command; we send AM = 0 with the safest command.
"""

from __future__ import annotations

import copy

import numpy as np

from fe_strategy_ros.core import attack
from fe_strategy_ros.core.plant import Command
from fe_strategy_ros.core.race import Observation
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.strategies.aecms import safety
from fe_strategy_ros.strategies.aecms.controller import (
    N_BE_DEFAULT,
    N_TM_DEFAULT,
    CandidateGrid,
)
from fe_strategy_ros.strategies.aecms.explain import explain
from fe_strategy_ros.strategies.aecms.tables import S_MAX, EquivalenceTables, interpolate
from fe_strategy_ros.strategies.interface import Strategist

_GRID_CACHE: dict[tuple, CandidateGrid] = {}


def candidate_grid(track: Track, n_be: int = N_BE_DEFAULT,
                   n_tm: int = N_TM_DEFAULT) -> CandidateGrid:
    """The candidate grid of a track, built once per (track values, grid size)."""
    lt = track.lap_time
    key = (track.name, track.battery_kwh, track.temp_rise_c_per_lap, track.thermal_base,
           track.be_lap_min_kwh, track.be_lap_max_kwh, track.thermal_mode_min,
           track.thermal_mode_max, track.attack, lt.be_lap_kwh.tobytes(),
           lt.thermal_mode.tobytes(), np.asarray(lt.lap_time_s).tobytes(), n_be, n_tm)
    if key not in _GRID_CACHE:
        if len(_GRID_CACHE) > 8:
            _GRID_CACHE.clear()
        _GRID_CACHE[key] = CandidateGrid.build(track, n_be, n_tm)
    return _GRID_CACHE[key]


class AecmsStrategy(Strategist):
    """Eq. 6 controller; ``tables`` may hold P table pairs for a batch of P * k races."""

    name = "aecms"

    def __init__(self, track: Track, tables: EquivalenceTables,
                 safety_layer: bool = True,
                 n_be: int = N_BE_DEFAULT, n_tm: int = N_TM_DEFAULT, table_index=None,
                 sc_reserve_laps: int = 0):
        self.tables = tables
        self.safety_layer = bool(safety_layer)
        self.sc_reserve_laps = int(sc_reserve_laps)
        self.grid = candidate_grid(track, n_be, n_tm)
        self.table_index = None if table_index is None else np.asarray(table_index)
        self.name = "aecms" if self.safety_layer else "aecms-raw"

    def _index(self, batch: int) -> np.ndarray:
        if self.table_index is not None:
            return self.table_index
        p = self.tables.n_tables
        if batch % p:
            raise ValueError(f"{batch} races cannot be split evenly over {p} tables")
        return np.arange(batch) // (batch // p)

    def for_races(self, idx: np.ndarray, batch: int) -> AecmsStrategy:
        """This strategist for the races ``idx`` of a batch of ``batch`` races: each keeps its
        own table pair (what :class:`~..regulated.PlanningFrameStrategy` decides in groups)."""
        sub = copy.copy(self)
        sub.table_index = self._index(batch)[np.asarray(idx)]
        return sub

    def decide(self, track: Track, obs: Observation) -> Command:
        return self._choose(track, obs, self._score(track, obs))

    def _score(self, track: Track, obs: Observation) -> dict:
        """Equivalence factors at the state and the eq.-6 optimum of each mode (safety caps
        applied): idx/val ``[N, 2]`` (val = J / A, +inf where no candidate is left)."""
        st = obs.state
        n, lap = st.batch, obs.lap
        grid = self.grid
        sc_now = np.broadcast_to(np.asarray(obs.sc_now, dtype=bool), (n,))
        s_soc, s_t = interpolate(self.tables, st.soc, st.battery_temp_c, lap, self._index(n))
        s_soc = np.clip(s_soc, 0.0, S_MAX)
        s_t = np.clip(s_t, 0.0, S_MAX)
        a = (1.0 - s_soc) * (1.0 - s_t)
        span = np.maximum(track.battery_temp_max_c - st.battery_temp_start_c, 1e-6)
        lam = s_soc / a
        mu = s_t / (a * span)
        idx, val = grid.minimise(lam, mu)
        phase = np.asarray(st.am_phase)
        allowed = attack.allowed_am(track.attack, lap, phase, st.am_used, sc_now)
        mode_caps_s = mode_caps_t = None
        if self.safety_layer:
            cap_s, cap_t = safety.caps(track, lap, st.soc, st.battery_temp_c, phase, sc_now,
                                       self.sc_reserve_laps)
            mode_caps_s = cap_s[:, [0, 2]]
            mode_caps_t = cap_t[:, [0, 2]]
            bad = ((grid.dsoc[[0, 1], idx] > mode_caps_s) | (grid.dtemp_c[[0, 1], idx]
                                                              > mode_caps_t)).any(axis=1)
            bad &= ~sc_now
            if bad.any():
                sub = np.flatnonzero(bad)
                i2, v2 = grid.minimise(lam[sub], mu[sub], cap_dsoc=mode_caps_s[sub],
                                       cap_dtemp_c=mode_caps_t[sub])
                idx[sub], val[sub] = i2, v2
            # Activation makes the next lap(s) attack laps: the normal optimum must pass the
            # AM = 1 caps too, otherwise activation is refused.
            act_ok = ((grid.dsoc[0, idx[:, 0]] <= cap_s[:, 1])
                      & (grid.dtemp_c[0, idx[:, 0]] <= cap_t[:, 1]) & np.isfinite(val[:, 0]))
        else:
            act_ok = np.ones(n, dtype=bool)
        return {"s_soc": s_soc, "s_t": s_t, "a": a, "lam": lam, "mu": mu, "idx": idx,
                "val": val, "allowed": allowed, "act_ok": act_ok, "phase": phase,
                "sc_now": sc_now, "caps": (mode_caps_s, mode_caps_t)}

    def _choose(self, track: Track, obs: Observation, sc: dict) -> Command:
        """The attack-mode state machine on the scored optima (module docstring)."""
        n, grid = obs.state.batch, self.grid
        idx, val, allowed, phase, sc_now = (sc[k] for k in ("idx", "val", "allowed", "phase",
                                                            "sc_now"))
        attack_better = val[:, 1] < val[:, 0]
        activate = allowed[:, 1] & attack_better & sc["act_ok"] & (obs.lap < obs.total_laps)
        keep_attack = allowed[:, 2] & (attack_better | ~allowed[:, 0])
        am = np.where(phase == attack.PHASE_ACTIVATED, 2,
                      np.where(phase >= 2, np.where(keep_attack, 2, 0),
                               np.where(activate, 1, 0)))
        # An attack lap with no safe attack candidate: drop to normal when the rules allow.
        am = np.where((am == 2) & ~np.isfinite(val[:, 1]) & allowed[:, 0], 0, am)
        am = np.where(sc_now, 0, am).astype(np.int64)
        mode = (am == 2).astype(np.int64)
        chosen = idx[np.arange(n), mode]
        ok = np.isfinite(val[np.arange(n), mode]) & ~sc_now
        bi, tj = np.divmod(chosen, grid.n_tm)
        be_safe, tm_safe = safety.safest_command(track, n)
        be = np.where(ok, grid.be_lap_kwh[bi], be_safe)
        tm = np.where(ok, grid.thermal_mode[tj], tm_safe)
        return Command(be, tm, am)

    def explain(self, track: Track, obs: Observation, cmd: Command | None = None) -> dict:
        """Reasons (:mod:`..reasons`): s_SOC, s_T, the eq.-6 cost (in s_eq) of the choice and of the
        runner-up (the other attack-mode decision if the rules allow it, else the best
        candidate at another BE_lap), the margins and the SC reserve of the safety layer."""
        return explain(self, track, obs, self._score(track, obs), cmd)
