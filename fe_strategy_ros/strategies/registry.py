"""Every strategist, reachable from one place by name.

The registry names each strategist's :class:`~.options.Builder` as a ``"module:attribute"``
string and imports it on demand: nothing registers itself on import (no import cycles), and a
DP policy builds its tables only when it is made. The CLI (``--strategy``, ``--set``), the studies
and the ROS strategist nodes all make strategists through :func:`make_strategy`, and ask the
builder what a strategist offers (its cost guard, default study sets, params file, node):
adding a strategist is its module and one line here.
"""

from __future__ import annotations

import importlib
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


def builders() -> list:
    """Every :class:`~.options.Builder`, in registry order."""
    return [builder(name) for name in BUILDERS]


def default_set(study: str) -> list[str]:
    """The strategists ``study`` (one of :data:`~.options.STUDIES`) runs by default, in
    registry order."""
    return [b.name for b in builders() if study in b.studies]


def on_node(node: str) -> list[str]:
    """The strategists that ROS node ``node`` runs (sorted)."""
    return sorted(b.name for b in builders() if b.node == node)


def make_strategy(name: str, track: Track, regulations: Regulations | None = None,
                  **options: Any):
    """Build strategist ``name`` for ``track``; every option is validated first.

    Under regulations other than the paper's (default: the track's) the strategist plans on
    :func:`~fe_strategy_ros.core.race_rules.planning_track` and is wrapped in
    :class:`~.regulated.PlanningFrameStrategy`. A builder gets what its ``context`` declares of
    the rules (``regulations``), the per-lap price of a neutralised lap (``sc_energy_kwh``)
    and the real track (``binding_track``: A-ECMS checks its tables' binding against it).
    """
    b = builder(name)
    regs = regulations or track.regulations
    own, car = b.split(options)
    if car["sc_reserve_quantile"] is None:  # the strategist's own, under the paper's SC rule
        car["sc_reserve_quantile"] = b.sc_reserve_quantile if regs.is_paper else 0.0
    return with_car_learning(_build(b, track, regs, own), **car,
                             fixed_distance=regs.length.fixed, paper_rules=regs.is_paper)


def with_car_learning(strategy, learn_car: bool = True, finish_risk: float = 1e-3,
                      energy_bias_prior: float = 0.0, heat_bias_prior: float = 0.0,
                      energy_bias_prior_sd: float = 0.03, heat_bias_prior_sd: float = 0.10,
                      sc_reserve_quantile: float = 0.0, fixed_distance: bool = True,
                      paper_rules: bool = False):
    """``strategy`` as it copes with a real car and a safety car it cannot foresee: learning
    the car, with a margin and the SC energy of ``sc_reserve_quantile`` held back (the
    default), or trusting the model (``learn_car=False``, no reserve either); the priors
    (mean and standard deviation): what the team already knows; ``fixed_distance``: the
    race's laps are known, so energy the flag would waste is spent; ``paper_rules``: a
    neutralised lap's energy is the paper's rule (:class:`~.car_learner.CarLearner`)."""
    if not learn_car:
        return strategy
    from fe_strategy_ros.strategies.car_learner import CarLearner, CarPrior

    prior = CarPrior(energy_bias_mean=energy_bias_prior, heat_bias_mean=heat_bias_prior,
                     energy_bias_sd=energy_bias_prior_sd, heat_bias_sd=heat_bias_prior_sd)
    return CarLearner(strategy, finish_risk, prior,
                      sc_reserve_quantile=sc_reserve_quantile,
                      spend_at_flag=fixed_distance, neutral_energy_known=paper_rules)


def _build(b, track: Track, regs: Regulations, options: dict[str, Any]):
    """The strategist itself, on the track (paper rules) or its planning track."""
    if regs.is_paper:
        context = {"regulations": regs}
        return _checked(b, b.build(track, **options, **_given(b, context)))
    from fe_strategy_ros.strategies.regulated import PlanningFrameStrategy

    plan = race_rules.planning_track(track, regs)
    context = {"regulations": regs, "binding_track": track,
               "sc_energy_kwh": race_rules.planning_sc_energy_kwh(track, regs)}
    inner = _checked(b, b.build(plan, **options, **_given(b, context)))
    return PlanningFrameStrategy(inner, plan)


def _given(b, context: dict) -> dict:
    return {k: v for k, v in context.items() if k in b.context}


def _checked(b, strategy):
    from fe_strategy_ros.strategies.interface import Strategist

    if not isinstance(strategy, Strategist):
        raise TypeError(f"{b.name}: build returned {type(strategy).__name__}, expected a "
                        f"strategies.interface.Strategist")
    return strategy
