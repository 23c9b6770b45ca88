"""Clairvoyant dynamic-programming optimum of the race problem (paper section 3.2)."""

from fe_strategy_ros.solvers.dp.forward import DPResult, best_command
from fe_strategy_ros.solvers.dp.grid import GRID_PRESETS, DPGrid
from fe_strategy_ros.solvers.dp.regulated import solve
from fe_strategy_ros.solvers.dp.solver import ValueTables, backward

__all__ = ["DPGrid", "DPResult", "GRID_PRESETS", "ValueTables", "backward", "best_command",
           "solve"]
