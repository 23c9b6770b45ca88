"""Strategist options as data: one declaration per option, used by the CLI, the studies and the
ROS nodes alike (a node declares one ROS parameter per option), so no path can drop one.

A :class:`Builder` is a strategist's name, its options and the function that makes it. Every
option given is checked (unknown name, type, range, choices) before anything is built; the
error names ``<strategist>.<option>``, the value and what is allowed.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from fe_strategy_ros.core.track import Track
from fe_strategy_ros.core.validation import ConfigError

#: option kinds and what they accept
KINDS = ("float", "int", "bool", "str", "float_list")


@dataclass(frozen=True)
class Option:
    """One option: ``default`` None means "not set" (the builder decides)."""

    name: str
    kind: str
    default: Any
    description: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] = ()

    def allowed(self) -> str:
        if self.choices:
            return "one of " + ", ".join(self.choices)
        if self.kind in ("float", "int", "float_list"):
            what = {"float": "a number", "int": "an integer",
                    "float_list": "a list of numbers"}[self.kind]
            lo = "-inf" if self.lo is None else f"{self.lo:g}"
            hi = "inf" if self.hi is None else f"{self.hi:g}"
            return f"{what} in [{lo}, {hi}]"
        return {"bool": "true or false", "str": "a string"}[self.kind]

    def check(self, value: Any, where: str) -> Any:
        """The value converted to the option's kind, or ConfigError naming ``where``."""
        if value is None:
            return None
        bad = ConfigError(f"{where} = {value!r}: expected {self.allowed()}")
        if self.kind == "bool":
            if not isinstance(value, (bool, np.bool_)):
                raise bad
            return bool(value)
        if self.kind == "str":
            if not isinstance(value, str):
                raise bad
            if self.choices and value not in self.choices:
                raise bad
            return value
        if self.kind == "float_list":
            if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
                raise bad
            vals = [self._number(v, bad) for v in value]
            return [float(v) for v in vals]
        v = self._number(value, bad)
        if self.kind == "int":
            if float(v) != int(v):
                raise bad
            return int(v)
        return float(v)

    def _number(self, value: Any, bad: ConfigError) -> float:
        if isinstance(value, (bool, np.bool_)) or not isinstance(
                value, (int, float, np.integer, np.floating)):
            raise bad
        if not math.isfinite(float(value)):
            raise bad
        if (self.lo is not None and value < self.lo) or (self.hi is not None and value > self.hi):
            raise bad
        return value


#: options every strategist has: how it copes with a car that is not its model
#: (:mod:`fe_strategy_ros.strategies.car_learner`); the registry applies them, not the builder
CAR_OPTIONS: tuple[Option, ...] = (
    Option("learn_car", "bool", True,
           "learn the real car's energy and heating biases from what it reports and keep a "
           "margin to the flag sized from what is still unknown (false: trust the model)"),
    Option("finish_risk", "float", 1e-3,
           "accepted chance of running the battery flat or past T_max because the car is not "
           "the model (the margin's chance constraint)", lo=1e-6, hi=0.2),
    Option("energy_bias_prior", "float", 0.0,
           "what the team already knows of the car: it draws (1 + this) x the model's energy "
           "(0.02: 'the car is using 2 % more than we modelled'); learnt from there",
           lo=-0.2, hi=0.2),
    Option("heat_bias_prior", "float", 0.0,
           "the same for the heating: the battery heats (1 + this) x eq. 2's rise",
           lo=-0.2, hi=0.2),
    Option("energy_bias_prior_sd", "float", 0.03,
           "how sure the team is of energy_bias_prior: the standard deviation of the energy "
           "bias before lap 1 (0.005: 'to half a percent'); a smaller one keeps a smaller "
           "margin on the first laps", lo=1e-4, hi=0.2),
    Option("heat_bias_prior_sd", "float", 0.10,
           "the same for heat_bias_prior", lo=1e-4, hi=0.5),
    Option("sc_reserve_quantile", "float", None,
           "energy held back from the strategist's view for the SC laps still to come: the "
           "extra energy (an SC lap's less a BE_min lap's) of the SC laps that the rest of the "
           "race holds with this probability under the SDP's SC model; 0: none (default: the "
           "strategist's own, Builder.sc_reserve_quantile, under the paper rules; 0 under a "
           "race-format preset)", lo=0.0, hi=0.9999),
)
CAR_OPTION_NAMES = tuple(o.name for o in CAR_OPTIONS)

#: what :func:`~.registry.make_strategy` can hand a build besides its options: the race's
#: rules, the real track when the build gets its planning track, a neutralised lap's energy
CONTEXT = ("regulations", "binding_track", "sc_energy_kwh")
#: studies whose default strategist set a builder can be part of
STUDIES = ("montecarlo", "regulations")
#: the generic strategist node (any registered name, by its ``strategy`` parameter)
GENERIC_NODE = "strategist"


@dataclass(frozen=True)
class Builder:
    """A strategist: its registry name, options, ``build(track, **options) -> Strategist`` and
    what it offers, declared here so no caller checks a name:

    - ``context``: which of :data:`CONTEXT` ``build`` takes;
    - ``build_cost``: a DP-sized build: ``build_cost(track, values) -> (Cost, option)``
      estimates it from the validated option values, ``option`` the one that sizes it
      (:meth:`estimate`); None: cheap (made at once to check it);
    - ``default_params``: ``(track name, preset) -> path`` of the shipped params file it reads
      when none is given (its ``params`` option); None: it needs none;
    - ``node``: the ROS node that runs it (default: the generic ``strategist`` node);
    - ``studies``: the studies of :data:`STUDIES` that run it by default;
    - ``sc_reserve_quantile``: the default of that car option under the paper rules
      (:mod:`.sc_reserve`; 0 for one that plans the SC itself).

    ``all_options`` are its own options and the :data:`CAR_OPTIONS` every strategist has.
    """

    name: str
    options: tuple[Option, ...]
    build: Callable[..., Any]
    description: str = ""
    context: tuple[str, ...] = ()
    build_cost: Callable[..., Any] | None = None
    default_params: Callable[[str, str], Any] | None = None
    node: str = GENERIC_NODE
    studies: tuple[str, ...] = STUDIES
    sc_reserve_quantile: float = 0.0

    def __post_init__(self):
        for what, given, allowed in (("context", self.context, CONTEXT),
                                     ("studies", self.studies, STUDIES)):
            bad = [x for x in given if x not in allowed]
            if bad:
                raise ValueError(f"{self.name}.{what} = {bad[0]!r}: expected one of "
                                 f"{', '.join(allowed)}")

    @property
    def dp_sized(self) -> bool:
        """Whether making it solves DP tables (its cost is estimated first)."""
        return self.build_cost is not None

    def estimate(self, track: Track, given: Mapping[str, Any]):
        """``(Cost, "<name>.<option>", value)`` of building it with ``given`` (None if not
        :attr:`dp_sized`); an invalid option is a ConfigError naming ``<name>.<option>``."""
        if self.build_cost is None:
            return None
        values = self.validate(given)
        try:
            est, option = self.build_cost(track, values)
        except ConfigError as exc:  # e.g. "grid = 'x': ..." from the option's own parser
            raise ConfigError(f"{self.name}.{exc}") from None
        return est, f"{self.name}.{option}", values[option]

    @property
    def all_options(self) -> tuple[Option, ...]:
        return self.options + CAR_OPTIONS

    def option(self, name: str) -> Option:
        for o in self.all_options:
            if o.name == name:
                return o
        raise ConfigError(f"{self.name}.{name}: unknown option, expected one of "
                          f"{', '.join(o.name for o in self.all_options)}")

    def validate(self, given: Mapping[str, Any]) -> dict[str, Any]:
        """Every option of the builder with its default, ``given`` checked and applied (the
        :data:`CAR_OPTIONS` are checked here too, and left out: see :meth:`split`)."""
        return self.split(given)[0]

    def split(self, given: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
        """``(builder options, car options)``, each with its defaults, ``given`` checked."""
        values = {o.name: o.default for o in self.all_options}
        for key, value in given.items():
            values[key] = self.option(key).check(value, f"{self.name}.{key}")
        car = {k: values.pop(k) for k in CAR_OPTION_NAMES}
        return values, car

    def make(self, track: Track, **given: Any):
        return self.build(track, **self.validate(given))
