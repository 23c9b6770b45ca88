"""Every strategist, reachable from one place by name.

The registry names each strategist's :class:`~.options.Builder` as a ``"module:attribute"``
string and imports it on demand: nothing registers itself on import (no import cycles), and a
DP policy builds its tables only when it is made. The CLI (``--strategy``, ``--set``), the studies
and the ROS strategist nodes all make strategists through :func:`make_strategy`.
"""

from __future__ import annotations

import importlib
import inspect
from typing import Any

from fe_strategy_ros.core import race_rules
from fe_strategy_ros.core.regulations import Regulations
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.core.validation import ConfigError

#: strategist name -> "module:Builder attribute"
BUILDERS: dict[str, str] = {
    "baseline": "fe_strategy_ros.strategies.baseline:BUILDER",
    "aecms": "fe_strategy_ros.strategies.aecms.builder:BUILDER",
    "dp_policy": "fe_strategy_ros.strategies.dp_policy:DP_POLICY",
    "sdp": "fe_strategy_ros.strategies.dp_policy:SDP",
}


def names() -> list[str]:
    return sorted(BUILDERS)


def builder(name: str):
    """The :class:`~.options.Builder` of ``name`` (ConfigError listing the names if unknown)."""
    if name not in BUILDERS:
        raise ConfigError(f"strategy = {name!r}: unknown strategist, expected one of "
                          f"{', '.join(names())}")
    module, attr = BUILDERS[name].split(":")
    return getattr(importlib.import_module(module), attr)


def make_strategy(name: str, track: Track, regulations: Regulations | None = None,
                  **options: Any):
    """Build strategist ``name`` for ``track``; every option is validated first.

    Under regulations other than the paper's (default: the track's) the strategist plans on
    :func:`~fe_strategy_ros.core.race_rules.planning_track` and is wrapped in
    :class:`~.regulated.PlanningFrameStrategy`. A builder whose function takes them also gets
    the rules (``regulations``), the per-lap price of a neutralised lap (``sc_energy_kwh``)
    and the real track (``binding_track``: A-ECMS checks its tables' binding against it).
    """
    b = builder(name)
    regs = regulations or track.regulations
    own, car = b.split(options)
    return with_car_learning(_build(b, track, regs, own), **car)


def with_car_learning(strategy, learn_car: bool = True, finish_risk: float = 1e-3):
    """``strategy`` as it copes with a real car: learning it, with a margin (the default), or
    trusting the model (``learn_car=False``)."""
    if not learn_car:
        return strategy
    from fe_strategy_ros.strategies.car_learner import CarLearner

    return CarLearner(strategy, finish_risk)


def _build(b, track: Track, regs: Regulations, options: dict[str, Any]):
    accepted = inspect.signature(b.build).parameters
    if regs.is_paper:
        extra = {"regulations": regs} if "regulations" in accepted else {}
        return b.build(track, **options, **extra)
    from fe_strategy_ros.strategies.regulated import PlanningFrameStrategy

    plan = race_rules.planning_track(track, regs)
    context = {"regulations": regs, "binding_track": track,
               "sc_energy_kwh": race_rules.planning_sc_energy_kwh(track, regs)}
    extra = {k: v for k, v in context.items() if k in accepted}
    inner = b.build(plan, **options, **extra)
    wrapped = PlanningFrameStrategy(inner, plan)
    wrapped.warnings = list(getattr(inner, "warnings", []))
    return wrapped
