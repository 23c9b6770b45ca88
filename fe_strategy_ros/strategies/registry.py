"""Strategies selectable by name from the CLI (``--strategy``)."""

from __future__ import annotations

from collections.abc import Callable

from ..track import Track
from .base import Strategy
from .baseline import EvenSpreadStrategy

#: name -> factory(track, **options) -> Strategy
FACTORIES: dict[str, Callable[..., Strategy]] = {
    "baseline": lambda track, **kw: EvenSpreadStrategy(),
}


def register(name: str, factory: Callable[..., Strategy]) -> None:
    FACTORIES[name] = factory


def make_strategy(name: str, track: Track, **options) -> Strategy:
    _load_optional()
    if name not in FACTORIES:
        raise KeyError(f"unknown strategy {name!r}; choose from {sorted(FACTORIES)}")
    return FACTORIES[name](track, **options)


def names() -> list[str]:
    _load_optional()
    return sorted(FACTORIES)


def _load_optional() -> None:
    """Strategies living in other modules register themselves on import."""
    import importlib

    for mod in ("fe_strategy_ros.aecms.strategy", "fe_strategy_ros.dp.policy"):
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if not (exc.name and mod.startswith(exc.name)):
                raise
