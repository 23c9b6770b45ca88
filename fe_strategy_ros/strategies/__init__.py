"""Strategies: anything mapping an :class:`Observation` to a :class:`Command`."""

from .base import Observation, Strategy
from .baseline import EvenSpreadStrategy

__all__ = ["Observation", "Strategy", "EvenSpreadStrategy"]
