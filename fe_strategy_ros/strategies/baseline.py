"""Baseline strategy: spread the remaining energy evenly, TM just enough for the thermal limit."""

from __future__ import annotations

import numpy as np

from fe_strategy_ros.core.plant import Command
from fe_strategy_ros.core.race import Observation
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.strategies import reasons
from fe_strategy_ros.strategies.interface import Strategist
from fe_strategy_ros.strategies.options import Builder, Option

#: the SC reserve the car learner keeps for the baseline under the paper rules
#: (:mod:`.sc_reserve`; what it costs and saves: docs/robustness.md)
SC_RESERVE_QUANTILE = 0.99


class EvenSpreadStrategy(Strategist):
    """Honest heuristic with no foresight and no attack mode.

    BE_lap = (remaining energy - reserve) / laps left, clipped to the BE range; TM is the lowest
    value whose eq.-2 heating over the remaining laps keeps T(N) <= T_max.
    """

    name = "baseline"

    def __init__(self, reserve_kwh: float = 0.0):
        self.reserve_kwh = reserve_kwh

    def decide(self, track: Track, obs: Observation) -> Command:
        st = obs.state
        laps_left = np.maximum(obs.laps_left, 1)  # an array under a timed race
        energy_kwh = st.soc * track.battery_kwh - self.reserve_kwh
        be = np.clip(energy_kwh / laps_left, track.be_lap_min_kwh, track.be_lap_max_kwh)
        headroom_c = track.battery_temp_max_c - st.battery_temp_c
        ratio = headroom_c / (laps_left * track.temp_rise_c_per_lap)
        with np.errstate(divide="ignore", invalid="ignore"):
            tm = np.log(np.clip(ratio, 1e-12, None)) / np.log(track.thermal_base)
        tm = np.clip(np.nan_to_num(tm, nan=track.thermal_mode_max), track.thermal_mode_min,
                     track.thermal_mode_max)
        return Command(be, tm, np.zeros(st.batch, dtype=np.int64))

    def explain(self, track: Track, obs: Observation, cmd: Command | None = None) -> dict:
        """Reasons (``strategies.reasons``): margins and the reserve; a heuristic scores no
        alternatives, so costs and runner-up are empty."""
        cmd = self.decide(track, obs) if cmd is None else cmd
        out = reasons.with_margins(track, obs, cmd, reasons.empty(obs.state.batch))
        out["sc_reserve_kwh"] = np.full(obs.state.batch, float(self.reserve_kwh))
        return reasons.finish(out, obs, cmd, ["even spread of the energy left"] * obs.state.batch)


BUILDER = Builder("baseline", (
    Option("reserve_kwh", "float", 0.0, "energy held back to the flag [kWh]", 0.0, 1000.0),
), lambda track, reserve_kwh: EvenSpreadStrategy(reserve_kwh),
    "even energy spread, TM just enough for T_max, no attack mode", studies=("regulations",),
    sc_reserve_quantile=SC_RESERVE_QUANTILE)
