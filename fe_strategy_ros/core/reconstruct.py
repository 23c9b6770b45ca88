"""Reconstruction of the lap-time table f(BE_lap, TM) that the paper shows only as Fig. 2.

RECONSTRUCTED, not published data. Parametric form (docs/model.md):

    f(BE, TM) = a + b / BE + c_tm * TM ** p_tm                                  [s]

``a + b/BE`` honours the paper's anchors (docs/model.md): the TM = 0 curve extrapolated to the
0.23 kWh of an SC lap gives ~112.91 s, and ~1.486 kWh/lap (52 kWh / 35 laps) gives ~80.3 s. The TM
term and T_rise, mu_SC are fitted against the DP column of the paper's Table 3 by
``fe-strategy fit`` (see :mod:`fe_strategy_ros.fit`). The table is then sampled on a grid and
stored in the track YAML, so the plant only ever reads a lookup table, as in the paper.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fe_strategy_ros.core.laptime import LapTimeTable

BE_GRID_KWH = np.round(np.arange(1.2, 2.0 + 1e-9, 0.05), 6)
TM_GRID = np.round(np.arange(0.0, 3.0 + 1e-9, 0.25), 6)


@dataclass(frozen=True)
class LapTimeModel:
    """Parameters of the reconstructed lap-time surface."""

    a_s: float = 74.3
    b_s_kwh: float = 8.87
    c_tm_s: float = 0.07
    p_tm: float = 1.0

    def __call__(self, be_lap_kwh, thermal_mode) -> np.ndarray:
        be = np.asarray(be_lap_kwh, dtype=float)
        tm = np.asarray(thermal_mode, dtype=float)
        return self.a_s + self.b_s_kwh / be + self.c_tm_s * np.power(tm, self.p_tm)

    def table(self, be_grid=BE_GRID_KWH, tm_grid=TM_GRID) -> LapTimeTable:
        be_grid = np.asarray(be_grid, dtype=float)
        tm_grid = np.asarray(tm_grid, dtype=float)
        return LapTimeTable(be_grid, tm_grid,
                            np.round(self(be_grid[:, None], tm_grid[None, :]), 4))

    def sc_anchor_s(self, sc_drive_kwh: float = 0.23) -> float:
        """Anchor 2: the TM = 0 curve extrapolated to the SC lap's driving energy."""
        return float(self(sc_drive_kwh, 0.0))
