"""A-ECMS race strategist (Anselma 2022, section 4): eq. 6 controller, safety layer, PSO."""

from .controller import CandidateGrid, eq6_cost
from .tables import EquivalenceTables, interpolate

__all__ = ["CandidateGrid", "EquivalenceTables", "eq6_cost", "interpolate"]
