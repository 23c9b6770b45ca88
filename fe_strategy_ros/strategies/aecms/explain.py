"""Why the A-ECMS strategist chose its command, vectorised over races.

Costs are eq. 6 divided by its time weight, J / ((1 - s_SOC)(1 - s_T)) = lap time + lam * dSOC +
mu * dT: the lap time with the energy and the heat priced in seconds by the equivalence factors
(unit ``s_eq``; the controller minimises the same thing). The decision compared, per race:

* AM 0 (normal) against AM 1 (activate) or AM 2 (attack) by the normal- and attack-mode
  minima of J (an activation is chosen for the attack laps it opens, so its cost is the
  attack-mode minimum);
* where the rules leave no other attack-mode choice (or its minimum is not finite), the
  runner-up is the best candidate in the chosen mode at another BE_lap.
"""

from __future__ import annotations

import numpy as np

from fe_strategy_ros.core import attack
from fe_strategy_ros.core.plant import Command, sc_reserve_kwh
from fe_strategy_ros.core.race import Observation
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.strategies import reasons


def _alternative(scored: dict, am: np.ndarray, obs: Observation):
    """Per race: (runner-up AM, its mode 0/1, ok) among the other attack-mode decisions."""
    allowed, phase, val = scored["allowed"], scored["phase"], scored["val"]
    can_activate = allowed[:, 1] & scored["act_ok"] & (obs.lap < obs.total_laps)
    # chose normal: the attack-side option (activate when free, keep attacking when in attack)
    alt_from_0 = np.where(phase == attack.PHASE_FREE, 1, 2)
    ok_from_0 = np.where(phase == attack.PHASE_FREE, can_activate, allowed[:, 2])
    alt = np.where(am == 0, alt_from_0, 0)
    ok = np.where(am == 0, ok_from_0, allowed[:, 0])
    mode = (alt != 0).astype(np.int64)
    ok &= np.isfinite(val[np.arange(am.size), mode])
    return alt, mode, ok


def _other_be(strategy, scored: dict, mode: np.ndarray, chosen: np.ndarray):
    """Best candidate of ``mode`` (per race) at another BE_lap than ``chosen``: (index, J/A)."""
    grid = strategy.grid
    lam, mu = scored["lam"][:, None], scored["mu"][:, None]
    score = grid.f_s[mode] + lam * grid.dsoc[mode] + mu * grid.dtemp_c[mode]
    cap_s, cap_t = scored["caps"]
    rows = np.arange(mode.size)
    if cap_s is not None:
        score = np.where(grid.dsoc[mode] > cap_s[rows, mode][:, None], np.inf, score)
        score = np.where(grid.dtemp_c[mode] > cap_t[rows, mode][:, None], np.inf, score)
    be_of = np.arange(grid.n_candidates) // grid.n_tm
    score = np.where(be_of[None, :] == (chosen // grid.n_tm)[:, None], np.inf, score)
    best = np.argmin(score, axis=1)
    return best, score[rows, best]


def explain(strategy, track: Track, obs: Observation, scored: dict,
            cmd: Command | None = None) -> dict:
    """The ``strategies.reasons`` dict of one A-ECMS decision (``scored`` = ``_score``)."""
    cmd = strategy._choose(track, obs, scored) if cmd is None else cmd
    n, grid = obs.state.batch, strategy.grid
    rows = np.arange(n)
    am = np.asarray(cmd.attack_mode, dtype=np.int64).reshape(-1)
    val, idx = scored["val"], scored["idx"]
    mode = (am != 0).astype(np.int64)  # AM 1 is judged by the attack laps it opens
    out = reasons.with_margins(track, obs, cmd, reasons.empty(n, "s_eq"))
    out["s_soc"], out["s_t"] = scored["s_soc"].copy(), scored["s_t"].copy()
    laps_after = obs.total_laps - obs.lap
    out["sc_reserve_kwh"] = np.full(n, float(sc_reserve_kwh(track, laps_after,
                                                             strategy.sc_reserve_laps)))
    cost = val[rows, mode]
    out["cost"] = np.where(np.isfinite(cost), cost, np.nan)
    alt, alt_mode, ok = _alternative(scored, am, obs)
    alt_idx = idx[rows, alt_mode]
    alt_cost = val[rows, alt_mode]
    chosen = idx[rows, (am == 2).astype(np.int64)]
    i_be, v_be = _other_be(strategy, scored, (am == 2).astype(np.int64), chosen)
    use_be = ~ok
    alt = np.where(use_be, am, alt)
    alt_idx = np.where(use_be, i_be, alt_idx)
    alt_cost = np.where(use_be, v_be, alt_cost)
    found = np.isfinite(alt_cost)
    bi, tj = np.divmod(alt_idx, grid.n_tm)
    out["runner_up_be_lap_kwh"] = np.where(found, grid.be_lap_kwh[bi], np.nan)
    out["runner_up_thermal_mode"] = np.where(found, grid.thermal_mode[tj], np.nan)
    out["runner_up_attack_mode"] = np.where(found, alt, reasons.NO_RUNNER_UP).astype(np.int64)
    out["runner_up_cost"] = np.where(found, alt_cost, np.nan)
    head = [f"s_SOC {x:.3f}, s_T {y:.3f}" for x, y in zip(out["s_soc"], out["s_t"],
                                                         strict=True)]
    return reasons.finish(out, obs, cmd, head)
