"""What a strategy sees each lap, and the interface every strategist implements."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..plant import Command, PlantState
from ..track import Track


@dataclass(frozen=True)
class Observation:
    """Everything known before lap ``lap`` (1-based): the car state and the SC flag for it.

    No future SC knowledge: ``sc_now`` is only whether the SC is on track for the coming lap.
    """

    lap: int
    total_laps: int
    state: PlantState
    sc_now: np.ndarray

    @property
    def laps_left(self) -> int:
        """Laps still to drive, the coming one included."""
        return self.total_laps - self.lap + 1


class Strategy(Protocol):
    """Maps the (batched) observation to a command for the coming lap."""

    name: str

    def decide(self, track: Track, obs: Observation) -> Command: ...
