"""Fit the reconstructed model (f, T_rise, mu_SC) so that our DP reproduces the paper's Table 3.

The paper publishes neither the lap-time table f (Fig. 2 is an image), nor T_rise, nor mu_SC. We
fit the parameters of :class:`~fe_strategy_ros.reconstruct.LapTimeModel` plus T_rise and mu_SC
by Nelder-Mead on the squared relative error of the 12 DP cells of Table 3, with soft penalties
holding the two anchors the paper does give (the TM = 0 curve reaches 112.91 s at the SC lap's
0.23 kWh; the mean of the table is 112.91 / 1.4 = 80.65 s). Re-run with ``fe-strategy fit``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import minimize

from fe_strategy_ros.core.reconstruct import LapTimeModel
from fe_strategy_ros.core.scenarios import paper_scenarios
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.solvers.dp import DPGrid, solve

#: Table 3, DP column [s], in paper_scenarios() order (T0 22/26/30 x none, SC 7, 15, 23).
PAPER_DP_S = np.array([2810.0, 2918.9, 2924.8, 2938.4,
                       2812.5, 2918.4, 2926.4, 2939.0,
                       2818.7, 2916.8, 2924.1, 2935.4])
#: Table 3, A-ECMS column [s], same order.
PAPER_AECMS_S = np.array([2856.7, 2943.7, 2943.7, 2952.8,
                          2850.3, 2939.6, 2939.1, 2949.6,
                          2857.7, 2941.4, 2941.4, 2953.6])
SC_ANCHOR_S = 112.91
MEAN_ANCHOR_S = 112.91 / 1.4
PARAM_NAMES = ("a_s", "b_s_kwh", "c_tm_s", "temp_rise_c_per_lap", "mu_sc")
BOUNDS = ((60.0, 95.0), (2.0, 20.0), (0.0, 3.0), (0.5, 1.2), (0.05, 1.0))


@dataclass(frozen=True)
class FitParams:
    a_s: float
    b_s_kwh: float
    c_tm_s: float
    temp_rise_c_per_lap: float
    mu_sc: float

    def vector(self) -> np.ndarray:
        return np.array([getattr(self, n) for n in PARAM_NAMES])

    @classmethod
    def from_vector(cls, x) -> FitParams:
        x = np.clip(np.asarray(x, dtype=float), [b[0] for b in BOUNDS], [b[1] for b in BOUNDS])
        return cls(*(float(v) for v in x))

    def model(self) -> LapTimeModel:
        return LapTimeModel(self.a_s, self.b_s_kwh, self.c_tm_s)

    def apply(self, track: Track) -> Track:
        return track.with_changes(
            lap_time=self.model().table(), temp_rise_c_per_lap=self.temp_rise_c_per_lap,
            safety_car=replace(track.safety_car, weight_before=self.mu_sc))

    @classmethod
    def from_track(cls, track: Track, model: LapTimeModel) -> FitParams:
        return cls(model.a_s, model.b_s_kwh, model.c_tm_s, track.temp_rise_c_per_lap,
                   track.safety_car.weight_before)


def dp_table3(track: Track, grid: str | DPGrid = "paper") -> np.ndarray:
    """Our DP race time for the 12 paper scenarios (nan where infeasible)."""
    out = []
    for scen in paper_scenarios():
        r = solve(track, scen, grid)
        out.append(r.race_time_s if r.feasible else np.nan)
    return np.array(out)


def objective_terms(track: Track, model: LapTimeModel, grid) -> dict:
    ours = dp_table3(track, grid)
    rel = (ours - PAPER_DP_S) / PAPER_DP_S
    table = track.lap_time
    return {
        "dp_s": ours, "rel_err": rel,
        "sc_anchor_s": model.sc_anchor_s(track.safety_car.drive_energy_kwh_per_lap),
        "table_mean_s": table.mean_s,
    }


def loss(terms: dict) -> float:
    """Sum of squared relative errors [% ^2] plus the two anchor penalties."""
    rel = terms["rel_err"]
    if not np.all(np.isfinite(rel)):
        return 1e6
    cells = float(np.sum((rel * 100) ** 2))
    anchors = ((terms["sc_anchor_s"] - SC_ANCHOR_S) / SC_ANCHOR_S * 100) ** 2 + \
              ((terms["table_mean_s"] - MEAN_ANCHOR_S) / MEAN_ANCHOR_S * 100) ** 2
    return cells + anchors


def fit(track: Track, start: FitParams, grid="paper", max_evals: int = 200,
        progress: Callable[[int, float], None] | None = None) -> tuple[FitParams, dict]:
    """Nelder-Mead from ``start``; returns the best parameters and their objective terms."""
    scale = np.array([5.0, 2.0, 0.2, 0.05, 0.2])
    x0 = start.vector()
    count = [0]

    def f(z):
        p = FitParams.from_vector(x0 + z * scale)
        t = p.apply(track)
        val = loss(objective_terms(t, p.model(), grid))
        count[0] += 1
        if progress:
            progress(count[0], val)
        return val

    res = minimize(f, np.zeros(5), method="Nelder-Mead",
                   options={"maxfev": max_evals, "xatol": 1e-3, "fatol": 1e-4,
                            "initial_simplex": np.vstack([np.zeros(5), np.eye(5) * 0.5])})
    best = FitParams.from_vector(x0 + res.x * scale)
    terms = objective_terms(best.apply(track), best.model(), grid)
    terms["loss"] = loss(terms)
    terms["evaluations"] = count[0]
    return best, terms
