"""Strategies: anything mapping an :class:`Observation` to a :class:`Command`."""

from fe_strategy_ros.core.race import Observation, Strategy
from fe_strategy_ros.strategies.baseline import EvenSpreadStrategy

__all__ = ["Observation", "Strategy", "EvenSpreadStrategy"]
