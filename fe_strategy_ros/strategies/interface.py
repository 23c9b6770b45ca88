"""What every registered strategist offers, beyond ``decide``: one base class, no probing.

:class:`~fe_strategy_ros.core.race.Strategy` (core) asks ``name``, ``decide`` and ``explain``
(None: no reasons); the strategists the registry makes derive from :class:`Strategist`, so the
CLI, the studies and the nodes call ``explain``, read ``warnings`` and split a batch with
``for_races`` on any of them without ``getattr``/``hasattr``.
"""

from __future__ import annotations

import numpy as np

from fe_strategy_ros.core.plant import Command
from fe_strategy_ros.core.race import Observation, Strategy
from fe_strategy_ros.core.track import Track


class Strategist(Strategy):
    """Base of every registered strategist (a :class:`~fe_strategy_ros.core.race.Strategy`);
    subclasses override what they offer."""

    name = "strategist"
    #: what the build found worth telling the user (tables of another track, ...)
    warnings: list[str] = []  # noqa: RUF012 - read-only default, instances assign their own

    def decide(self, track: Track, obs: Observation) -> Command:
        raise NotImplementedError

    def explain(self, track: Track, obs: Observation, cmd: Command | None = None) -> dict | None:
        """Reasons for the command (``strategies.reasons``); None: this strategist gives none."""
        return None

    def learnt(self) -> dict | None:
        """What it learnt of the real car, per race (``strategies.car_learner``); None: it
        trusts the model."""
        return None

    def learnt_history(self) -> list | None:
        """Its energy-bias estimate after each lap of the last race, ``[laps][batch]``."""
        return None

    def for_races(self, idx: np.ndarray, batch: int) -> Strategist:
        """This strategist for the races ``idx`` of a batch of ``batch`` (default: itself; a
        strategist whose decisions depend on the race's index returns its view of them)."""
        return self
