"""Strategies selectable by name from the CLI (``--strategy``)."""

from __future__ import annotations

from collections.abc import Callable

from fe_strategy_ros.core import race_rules
from fe_strategy_ros.core.race import Strategy
from fe_strategy_ros.core.regulations import Regulations
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.strategies.baseline import EvenSpreadStrategy

#: name -> factory(track, **options) -> Strategy
FACTORIES: dict[str, Callable[..., Strategy]] = {
    "baseline": lambda track, **kw: EvenSpreadStrategy(),
}


def register(name: str, factory: Callable[..., Strategy]) -> None:
    FACTORIES[name] = factory


def make_strategy(name: str, track: Track, regulations: Regulations | None = None,
                  **options) -> Strategy:
    """Build ``name`` for ``track``; under regulations other than the paper's (default: the
    track's) the strategist plans on :func:`~.race_rules.planning_track` and is wrapped in
    :class:`~.regulated.PlanningFrameStrategy`."""
    _load_optional()
    if name not in FACTORIES:
        raise KeyError(f"unknown strategy {name!r}; choose from {sorted(FACTORIES)}")
    regs = regulations or track.regulations
    if regs.is_paper:
        return FACTORIES[name](track, **options)
    from fe_strategy_ros.strategies.regulated import PlanningFrameStrategy

    plan = race_rules.planning_track(track, regs)
    opts = {"regulations": regs,
            "sc_energy_kwh": race_rules.planning_sc_energy_kwh(track, regs), **options}
    return PlanningFrameStrategy(FACTORIES[name](plan, **opts), plan)


def names() -> list[str]:
    _load_optional()
    return sorted(FACTORIES)


def _load_optional() -> None:
    """Strategies living in other modules register themselves on import (lazy: they import
    this module, and the DP policies build tables only when made)."""
    from fe_strategy_ros.strategies import dp_policy as _dp  # noqa: F401
    from fe_strategy_ros.strategies.aecms import strategy as _aecms  # noqa: F401
