"""Clairvoyant dynamic-programming optimum of the race problem (paper section 3.2)."""

from .forward import DPResult, best_command, solve
from .grid import GRID_PRESETS, DPGrid
from .solver import ValueTables, backward

__all__ = ["DPGrid", "DPResult", "GRID_PRESETS", "ValueTables", "backward", "best_command",
           "solve"]
