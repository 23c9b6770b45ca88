"""DP grids (paper section 3.2 / Fig. 3) and the per-lap state boxes they are laid on.

A grid is four point counts: BE_lap and TM controls over their ranges, SOC and battery
temperature states. SOC spacing is that of ``n_soc`` points over [0, 1] as in the paper's DPM
set-up; the ``n_temp`` temperature points span the thermal slack band. Each lap's nodes are
anchored on that lap's exact feasibility boundary (the least SOC and the highest temperature from
which the race can still be finished) and cover only the reachable band. The boundary therefore
lies on a node, so linear interpolation never mixes a feasible node with an infeasible one (DPM
loses up to one cell there), and no node is wasted on unreachable states. See docs/dp.md.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from fe_strategy_ros.core.car import CarRealisation
from fe_strategy_ros.core.scenarios import Scenario
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.core.validation import ConfigError


@dataclass(frozen=True)
class DPGrid:
    """Point counts of the four discretised variables."""

    n_be: int
    n_soc: int
    n_temp: int
    n_tm: int

    @classmethod
    def parse(cls, text: str | DPGrid) -> DPGrid:
        """A preset name (``paper``, ``fine``, ``coarse``) or four integers ``BE,SOC,T,TM``."""
        if isinstance(text, DPGrid):
            return text
        if text in GRID_PRESETS:
            return GRID_PRESETS[text]
        try:
            n = [int(x) for x in str(text).replace("x", ",").split(",")]
        except ValueError:
            n = []
        if len(n) != 4 or min(n) < 2:
            raise ConfigError(f"grid = {text!r}: expected a preset ({', '.join(GRID_PRESETS)}) "
                              f"or four integers >= 2 'BE,SOC,T,TM', e.g. 21,210,31,7")
        return cls(*n)

    def label(self) -> str:
        name = next((k for k, v in GRID_PRESETS.items() if v == self), "custom")
        return f"{name} (BE {self.n_be}, SOC {self.n_soc}, T {self.n_temp}, TM {self.n_tm})"

    def as_dict(self) -> dict:
        return {"n_be": self.n_be, "n_soc": self.n_soc, "n_temp": self.n_temp, "n_tm": self.n_tm}


GRID_PRESETS = {
    "paper": DPGrid(21, 210, 31, 7),  # the paper's chosen grid (21.2 min in MATLAB)
    "fine": DPGrid(31, 310, 101, 21),
    "coarse": DPGrid(11, 110, 21, 5),
}


@dataclass(frozen=True)
class LapPlan:
    """Clairvoyant neutralisation of one race under some regulations: which laps
    run neutralised, the energy each draws (a deduction at a restart included) and its time.
    ``None`` in the solver = the paper's SC laps from the scenario and the track."""

    neutral: np.ndarray  # [laps] bool
    energy_kwh: np.ndarray  # [laps] energy drawn on a neutralised lap
    time_s: np.ndarray  # [laps] its lap time
    weights: np.ndarray  # [laps] mu_SC(k) of eq. 3 (ones outside the paper)


@dataclass(frozen=True)
class StateBoxes:
    """Per-lap node layout. Index k = laps completed (0..N).

    SOC node i of lap k is ``soc_lo[k] + i * h_soc``; temperature node j is
    ``temp_top[k] - j * h_temp``.
    """

    soc_lo: np.ndarray
    h_soc: float
    n_soc: int
    temp_top: np.ndarray
    h_temp: float
    n_temp: int
    energy_min_kwh: np.ndarray  # least energy needed for laps k+1..N
    soc_floor: np.ndarray | None = None  # feasibility boundary when the box is extended
    temp_allow: np.ndarray | None = None

    def __post_init__(self):
        if self.soc_floor is None:
            object.__setattr__(self, "soc_floor", self.soc_lo)
        if self.temp_allow is None:
            object.__setattr__(self, "temp_allow", self.temp_top)

    def cannot_finish(self, battery_kwh: float, t0_c):
        """(energy, temperature): the race's least energy exceeds the battery / its least
        heating from ``t0_c`` (a number or an array) ends above T_max, so no control finishes."""
        return (self.energy_min_kwh[0] > battery_kwh + 1e-9,
                np.asarray(t0_c) > self.temp_top[0] + 1e-9)

    def extended(self, n_soc_below: int, n_temp_above: int) -> StateBoxes:
        """The same nodes plus ``n_soc_below`` SOC nodes under the feasibility floor and
        ``n_temp_above`` T nodes over the limit (states only a penalty can value)."""
        return replace(self, soc_lo=self.soc_lo - n_soc_below * self.h_soc,
                       n_soc=self.n_soc + n_soc_below,
                       temp_top=self.temp_top + n_temp_above * self.h_temp,
                       n_temp=self.n_temp + n_temp_above,
                       soc_floor=self.soc_floor, temp_allow=self.temp_allow)

    def soc_nodes(self, k: int) -> np.ndarray:
        return self.soc_lo[k] + self.h_soc * np.arange(self.n_soc)

    def temp_nodes(self, k: int) -> np.ndarray:
        return self.temp_top[k] - self.h_temp * np.arange(self.n_temp)


def state_boxes(track: Track, scenario: Scenario, grid: DPGrid,
                temp_floor_c: float | None = None, plan: LapPlan | None = None,
                soc_above_nodes: int = 0, car: CarRealisation | None = None) -> StateBoxes:
    """Lay the SOC/T nodes of every lap for one scenario (SC laps known: clairvoyant).

    SOC: the spacing of ``n_soc`` points over [0, 1], nodes from the lap's energy floor up to
    the highest reachable SOC. T: ``n_temp`` points across the thermal slack, from the lap's
    highest finishable T down to its coldest reachable T (the band has the same width on
    every lap, since both edges move by the least heating of each lap).
    ``soc_above_nodes`` adds nodes above the reachable band (a policy whose race can shorten,
    meets more SOC than the plan at a given number of laps to go).
    ``temp_floor_c`` instead lays a wide grid for closed-loop policies, which meet states the
    planned race never reaches: spacing of ``n_temp`` points over [T0 - SC cooling, T_max],
    nodes down to ``temp_floor_c``.
    ``car``: the real car of this one race (batch 1, :mod:`fe_strategy_ros.core.car`): each
    lap's least energy and heating are the car's (a neutralised lap's driving part scaled), so
    a neutralised lap still maps nodes onto nodes; ``None``: the model.
    """
    n = track.laps
    sc = scenario.sc_mask(n) if plan is None else plan.neutral
    scm = track.safety_car
    sc_energy = scm.energy_kwh_per_lap if plan is None else plan.energy_kwh
    if car is None:
        lap_energy_min = np.where(sc, sc_energy, track.be_lap_min_kwh)
        heat_min = np.where(sc, -scm.cooling_c_per_lap,
                            track.min_heating_c_per_lap)
        cooling_c = scm.cooling_c_per_lap * sc.sum()
    else:
        m = car_laps(car, n)
        # the plant's terms (core.plant.lap_step): racing laps x the car's multipliers, the
        # driving part of a neutralised lap scaled, the rules' deduction not
        lap_energy_min = np.where(sc, sc_energy + scm.drive_energy_kwh_per_lap
                                  * (m["sc_energy_mult"] - 1.0),
                                  track.be_lap_min_kwh * m["energy_mult"])
        heat_min = np.where(sc, -scm.cooling_c_per_lap * m["sc_cool_mult"],
                            track.min_heating_c_per_lap * m["heat_mult"])
        cooling_c = scm.cooling_c_per_lap * float(m["sc_cool_mult"][sc].sum())
    # energy still needed after k laps: laps k+1..N (index k..N-1)
    energy_to_go = np.concatenate([np.cumsum(lap_energy_min[::-1])[::-1], [0.0]])
    heat_to_go = np.concatenate([np.cumsum(heat_min[::-1])[::-1], [0.0]])
    soc_lo = energy_to_go / track.battery_kwh
    h_soc = 1.0 / (grid.n_soc - 1)
    span = 1.0 - soc_lo[0]  # reachable SOC band width, the same on every lap
    n_soc = max(int(np.floor(max(span, 0.0) / h_soc + 1e-9)) + 2, 2) + soc_above_nodes
    temp_top = track.battery_temp_max_c - heat_to_go
    if temp_floor_c is None:
        # thermal slack: T_allow(k) minus the coldest reachable T(k), the same on every lap
        slack_c = temp_top[0] - scenario.t0_c
        h_temp = max(slack_c, 1e-3) / (grid.n_temp - 1)
        n_temp = grid.n_temp
    else:
        temp_floor = scenario.t0_c - cooling_c
        h_temp = max((track.battery_temp_max_c - temp_floor) / (grid.n_temp - 1), 1e-3)
        bottom = min(temp_floor, temp_floor_c) - cooling_c
        n_temp = int(np.ceil((temp_top.max() - bottom) / h_temp - 1e-9)) + 1
    return StateBoxes(soc_lo, h_soc, n_soc, temp_top, h_temp, max(n_temp, 2), energy_to_go)


def car_laps(car: CarRealisation, laps: int) -> dict[str, np.ndarray]:
    """One race's per-lap multipliers ``[laps]`` (a car of batch 1, at least ``laps`` long)."""
    if car.batch != 1 or car.laps < laps:
        raise ValueError(f"the DP needs one race's car of at least {laps} laps, got batch "
                         f"{car.batch} x {car.laps} laps")
    return {k: getattr(car, k)[0, :laps] for k in
            ("energy_mult", "sc_energy_mult", "heat_mult", "sc_cool_mult", "lap_time_add_s")}
