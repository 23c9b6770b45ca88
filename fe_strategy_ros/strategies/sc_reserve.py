"""How much safety car a strategist that plans none should still be able to pay for.

A strategist that plans for no safety car (A-ECMS, the DP policy, the baseline) runs the battery
flat when SC laps come after it has spent what a green race allows: an SC lap costs the rules'
energy (2.11 kWh under the paper rule) instead of at least BE_min (1.2 kWh). The reserve kept
after a lap is the extra energy of the SC laps that the rest of the race holds with probability
``quantile`` under the SC model the SDP plans with (:func:`~.dp_policy.sdp_hazard`: P(SC
start | green lap) and the period lengths of the Monte Carlo's statistics): the quantile of the
number of SC laps among the last n laps, given a green lap before them, for every n. Exact, by
a forward pass over (laps left in the current period, SC laps so far); no draws.
"""

from __future__ import annotations

import numpy as np

from fe_strategy_ros.core.plant import sc_reserve_kwh
from fe_strategy_ros.core.track import Track


def window_sc_laps(start_p: np.ndarray, duration_p: np.ndarray, quantile: float) -> np.ndarray:
    """``[N + 1]``: the ``quantile`` of the SC laps among the last n laps (n = 0..N) of a race
    whose lap N - n was green; ``start_p[j]``: P(an SC starts on lap j + 1 | lap j green)."""
    n_laps, d_max = len(start_p), len(duration_p)
    out = np.zeros(n_laps + 1, dtype=np.int64)
    for n in range(1, n_laps + 1):
        # p[s, c]: s laps of the current period still to come, c SC laps so far
        p = np.zeros((d_max, n + 1))
        p[0, 0] = 1.0
        for j in range(n_laps - n, n_laps):
            q = np.zeros_like(p)
            h = start_p[j]
            q[0] += (1.0 - h) * p[0]  # green stays green
            for d, pd in enumerate(duration_p, start=1):  # a period of d laps starts
                q[d - 1, 1:] += h * pd * p[0, :-1]
            q[:-1, 1:] += p[1:, :-1]  # a period runs on
            p = q
        cdf = np.cumsum(p.sum(axis=0))
        out[n] = int(np.searchsorted(cdf, quantile - 1e-12))
    return out


def reserve_laps_table(track: Track, quantile: float) -> np.ndarray:
    """``[N + 1]``: the SC laps to be able to pay for with n laps after this one (n = 0..N)."""
    from fe_strategy_ros.strategies.dp_policy import sdp_hazard

    if quantile <= 0.0:
        return np.zeros(track.laps + 1, dtype=np.int64)
    hazard = sdp_hazard(track)
    return window_sc_laps(np.asarray(hazard.start_p), np.asarray(hazard.duration_p), quantile)


def reserve_kwh_table(track: Track, quantile: float) -> np.ndarray:
    """``[N + 1]``: the reserve to keep with n laps after this one (n = 0..N) [kWh]."""
    laps = reserve_laps_table(track, quantile)
    return sc_reserve_kwh(track, laps, float(track.laps))  # every one of those laps
