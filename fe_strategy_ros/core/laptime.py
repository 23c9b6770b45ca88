"""Lap-time lookup table f(BE_lap, TM) with bilinear interpolation (paper Table 1, Fig. 2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LapTimeTable:
    """Lap time [s] on a grid of battery energy per lap [kWh] x thermal mode [-].

    ``lap_time_s[i, j]`` is the lap time at ``be_lap_kwh[i]`` and ``thermal_mode[j]``
    for AM = 0 or 1; attack mode multiplies it by ``aTime_AM`` (Table 1).
    """

    be_lap_kwh: np.ndarray
    thermal_mode: np.ndarray
    lap_time_s: np.ndarray

    def __call__(self, be_lap_kwh, thermal_mode) -> np.ndarray:
        """Bilinear interpolation; inputs broadcast together and are clipped to the grid."""
        be = np.asarray(be_lap_kwh, dtype=float)
        tm = np.asarray(thermal_mode, dtype=float)
        be, tm = np.broadcast_arrays(be, tm)
        i, wi = bracket(self.be_lap_kwh, be)
        j, wj = bracket(self.thermal_mode, tm)
        t = self.lap_time_s
        return ((1 - wi) * (1 - wj) * t[i, j] + wi * (1 - wj) * t[i + 1, j]
                + (1 - wi) * wj * t[i, j + 1] + wi * wj * t[i + 1, j + 1])

    @property
    def mean_s(self) -> float:
        """Mean lap time over the table's domain (trapezoidal, used by the SC lap-time anchor)."""
        wi = _trapezoid_weights(self.be_lap_kwh)
        wj = _trapezoid_weights(self.thermal_mode)
        return float(wi @ self.lap_time_s @ wj / (wi.sum() * wj.sum()))


def bracket(grid: np.ndarray, x) -> tuple[np.ndarray, np.ndarray]:
    """Index of the left breakpoint and the fractional weight towards the right one (x clipped
    to the grid): linear interpolation in the lap-time table and the A-ECMS tables."""
    xc = np.clip(np.asarray(x, dtype=float), grid[0], grid[-1])
    i = np.clip(np.searchsorted(grid, xc, side="right") - 1, 0, len(grid) - 2)
    w = (xc - grid[i]) / (grid[i + 1] - grid[i])
    return i, w


def _trapezoid_weights(grid: np.ndarray) -> np.ndarray:
    """Weights w such that ``w @ y`` is the trapezoidal integral of y over ``grid``."""
    d = np.diff(grid)
    w = np.zeros_like(grid, dtype=float)
    w[:-1] += d / 2
    w[1:] += d / 2
    return w
