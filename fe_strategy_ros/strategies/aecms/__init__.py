"""A-ECMS race strategist (Anselma 2022, section 4): eq. 6 controller, safety layer, PSO."""

from fe_strategy_ros.strategies.aecms.controller import CandidateGrid, eq6_cost
from fe_strategy_ros.strategies.aecms.tables import EquivalenceTables, interpolate

__all__ = ["CandidateGrid", "EquivalenceTables", "eq6_cost", "interpolate"]
