"""What one launcher run starts: the race configuration, its validation, the params document.

Everything a run needs is checked here, before any process starts (``ConfigError`` naming the
field, the value and what is allowed): track, pacing, time scale, timeouts, each car's name,
strategist, scenario and parameter file, and that the outputs can be written.

Names: the run lives under a root namespace (default ``/fe_<race id>``, unique per run, so
runs sharing a domain never see each other); each car under ``<root>/<car>`` (a single car
with no name: the root itself). The params document is keyed by each node's fully qualified
name, so it binds whatever the namespace.
"""

from __future__ import annotations

import math
import re
import secrets
from dataclasses import dataclass, field, fields
from pathlib import Path

from fe_strategy_ros.core import resources
from fe_strategy_ros.core.regulations import for_track
from fe_strategy_ros.core.scenarios import T0_RANGE_TEXT, Scenario, sc_law
from fe_strategy_ros.core.track import load_track, resolve_track_path
from fe_strategy_ros.core.validation import ConfigError, read_yaml
from fe_strategy_ros.io.bag import check_bag_target
from fe_strategy_ros.io.files import check_writable
from fe_strategy_ros.nodes.rosenv import parse_domain_id

GENERIC_STRATEGIST = ("strategist", "strategist", "fe_strategy_ros.nodes.strategist")
#: strategist node name (a builder's ``node``) -> (node name, console script, module)
STRATEGIST_NODES = {spec[0]: spec for spec in (
    GENERIC_STRATEGIST,
    ("aecms_strategist", "aecms_strategist", "fe_strategy_ros.nodes.aecms_strategist"),
    ("dp_policy_strategist", "dp_policy_strategist", "fe_strategy_ros.nodes.dp_strategist"),
)}
#: nodes whose ``strategy`` parameter selects the registered strategy by name
BY_NAME_NODES = ("strategist", "dp_policy_strategist")
PLANT = ("plant_simulator", "plant_simulator", "fe_strategy_ros.nodes.plant_simulator")
RECORDER = ("mcap_recorder", "mcap_recorder", "fe_strategy_ros.nodes.mcap_recorder")
BRIDGE = ("foxglove_bridge", "foxglove_bridge", "fe_strategy_ros.nodes.foxglove_bridge")
PACINGS = ("lockstep", "timed")
#: the plant's fallback policies (nodes/common.fallback_command)
FALLBACKS = ("baseline", "safe")
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
#: the strategist a race runs when none is named: the SDP, the one that keeps its finish and its
#: gap on a car that is not the model (docs/robustness.md); "aecms" is the design card's node
DEFAULT_STRATEGIST = "sdp"


@dataclass
class CarConfig:
    """One car: its namespace (``name``), strategist and scenario; None = the params file's."""

    name: str = ""
    strategist: str = DEFAULT_STRATEGIST
    t0_c: float | None = None
    sc_periods: list[tuple[int, int]] | None = None
    random_sc: bool = False
    sc_law: str | None = None  # the law random_sc draws from (SC_LAWS; given: random_sc)
    seed: int | None = None
    strategist_params: str | Path | None = None
    fallback_policy: str | None = None
    command_timeout_s: float | None = None
    car_profile: str | None = None  # the real car (config/cars/; None: the model itself)
    car_set: list[str] | None = None  # KEY=VALUE overrides of the profile


@dataclass
class RaceConfig:
    """One run of the graph. The single-car fields describe the car when ``cars`` is None."""

    track: str = resources.DEFAULT_TRACK
    regulations: str | None = None  # a preset replacing the track file's own (None: keep)
    strategist: str = DEFAULT_STRATEGIST
    t0_c: float | None = None
    sc_periods: list[tuple[int, int]] | None = None
    random_sc: bool = False
    sc_law: str | None = None
    seed: int | None = None
    pacing: str = "lockstep"
    time_scale: float | None = None
    command_timeout_s: float | None = None
    fallback_policy: str | None = None
    race_params: str | Path | None = None  # None: the package's config/race_params.yaml
    strategist_params: str | Path | None = None
    car_profile: str | None = None
    car_set: list[str] | None = None
    record: str | Path = "out/race.mcap"
    timeout_s: float | None = None
    logs_dir: str | Path | None = None
    domain_id: int | None = None
    namespace: str = ""  # the single car's namespace
    cars: list[CarConfig] | None = None
    root: str | None = None  # None: /fe_<race id>; "" or "/": the global namespace
    race_id: str = field(default_factory=lambda: secrets.token_hex(4))
    extra: dict = field(default_factory=dict)  # node name -> {param: value} (every car)
    #: also start foxglove_bridge (at the root) with these parameters (host, port, ...)
    live: dict | None = None

    def car_list(self) -> list[CarConfig]:
        if self.cars:
            return list(self.cars)
        names = {f.name for f in fields(CarConfig)} - {"name"}
        return [CarConfig(name=self.namespace.strip("/"),
                          **{k: getattr(self, k) for k in names})]

    @property
    def root_ns(self) -> str:
        """``/fe_<race id>``, the given root, or ``""`` (global)."""
        if self.root is None:
            return f"/fe_{self.race_id}"
        return "/" + self.root.strip("/") if self.root.strip("/") else ""


@dataclass
class CarPlan:
    car: CarConfig
    ns: str  # fully qualified namespace ("" = global)
    strategist_node: tuple[str, str, str]
    strategist_params: dict
    plant_params: dict
    profile: object = None  # the real car's resolved CarProfile (None: no car given)


# -- validation -----------------------------------------------------------------------------
def _positive(value, name: str, hi: float = math.inf) -> None:
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)) or \
            not math.isfinite(value) or not 0 < value <= hi:
        raise ConfigError(f"{name} = {value!r}: expected a number > 0"
                          + (f" and <= {hi:g}" if math.isfinite(hi) else ""))


def _check_name(value: str, name: str) -> None:
    parts = [p for p in value.strip("/").split("/") if p]
    if value.strip("/") and not all(_NAME.match(p) for p in parts):
        raise ConfigError(f"{name} = {value!r}: expected a ROS name (letters, digits, _; "
                          f"not starting with a digit; '/' between parts)")


def _choice(value, name: str, allowed) -> None:
    if value is not None and value not in allowed:
        raise ConfigError(f"{name} = {value!r}: expected one of {', '.join(sorted(allowed))}")


def strategist_names() -> list[str]:
    from fe_strategy_ros.strategies import registry

    return registry.names()


def validate(cfg: RaceConfig) -> tuple:
    """Check the whole run; return ``(track, track_file, [CarPlan])``. Starts nothing."""
    track = load_track(cfg.track)
    track_file = str(resolve_track_path(cfg.track).resolve())
    if cfg.regulations is not None:  # the launcher writes this track as the nodes' track file
        track = track.with_changes(regulations=for_track(cfg.regulations, track.regulations))
    _choice(cfg.pacing, "pacing", PACINGS)
    _positive(cfg.time_scale, "time_scale", 100000.0)
    _positive(cfg.timeout_s, "timeout_s")
    if cfg.domain_id is not None:
        parse_domain_id(cfg.domain_id)
    if cfg.root is not None:
        _check_name(cfg.root, "root")
    _check_name(f"fe_{cfg.race_id}", "race_id")
    check_writable(cfg.record, "record", folder=Path(cfg.record).suffix != ".mcap")
    check_bag_target(cfg.record)
    if cfg.logs_dir is not None:
        check_writable(cfg.logs_dir, "logs", folder=True)
    base = _read_mapping(cfg.race_params or resources.race_params(), "race params file")
    cars = cfg.car_list()
    if not cars:
        raise ConfigError("cars = []: expected at least one car")
    names = [car.name.strip("/") for car in cars]
    if len(set(names)) != len(names):
        raise ConfigError(f"cars = {names}: car names must be unique")
    if len(cars) > 1 and "" in names:
        raise ConfigError(f"cars = {names}: every car of a team needs a name")
    plans = [_plan_car(cfg, car, base, track, track_file) for car in cars]
    return track, track_file, plans


def _plan_car(cfg: RaceConfig, car: CarConfig, base: dict, track, track_file) -> CarPlan:
    where = f"car {car.name}: " if car.name else ""
    try:
        _check_name(car.name, "name")
        _choice(car.strategist, "strategist", strategist_names())
        _choice(car.fallback_policy, "fallback_policy", FALLBACKS)
        _positive(car.command_timeout_s, "command_timeout_s", 3600.0)
        if car.seed is not None and not 0 <= int(car.seed) < 2**31:
            raise ConfigError(f"seed = {car.seed}: expected an integer in [0, 2147483647]")
        plant_p = _section(base, "plant_simulator")
        if (car.random_sc or car.sc_law is not None) and car.sc_periods:
            raise ConfigError(f"sc_periods = {car.sc_periods}: give SC periods or "
                              f"random_sc / sc_law, not both")
        shipped = resources.node_defaults("plant_simulator")
        sc_law(car.sc_law or plant_p.get("sc_law", shipped["sc_law"]), "sc_law")
        t0 = plant_p.get("t0_c", shipped["t0_c"]) if car.t0_c is None else car.t0_c
        periods = car.sc_periods if car.sc_periods is not None else \
            _pairs(plant_p.get("sc_periods") or [])
        if isinstance(t0, bool) or not isinstance(t0, (int, float)):
            raise ConfigError(f"t0_c = {t0!r}: expected a number in {T0_RANGE_TEXT}")
        Scenario(float(t0), tuple(sorted(tuple(p) for p in periods))).validate(track.laps)
        profile = None
        if car.car_profile is not None or car.car_set:  # refused here, before any node
            from fe_strategy_ros.core.car import load_profile

            profile = load_profile(car.car_profile or "exact", car.car_set, track=track.name)
        node = strategist_node(car.strategist)
        strat_p = _strategist_params(car, base, node, track)
    except ConfigError as exc:
        raise ConfigError(f"{where}{exc}") from None
    ns = cfg.root_ns + (f"/{car.name.strip('/')}" if car.name.strip("/") else "")
    return CarPlan(car, ns, node, strat_p, _plant_params(cfg, car, plant_p, track_file),
                   profile)


def _pairs(flat: list) -> list[tuple[int, int]]:
    if len(flat) % 2:
        raise ConfigError(f"sc_periods = {flat}: expected pairs [start_lap, laps, ...]")
    return list(zip(flat[0::2], flat[1::2], strict=True))


def _read_mapping(path, what: str) -> dict:
    doc = read_yaml(path, what) or {}
    if not isinstance(doc, dict):
        raise ConfigError(f"{what} {path}: expected a mapping of node names")
    return doc


def _section(doc: dict, node: str) -> dict:
    """A node's ``ros__parameters``: keyed ``node``, ``/node``, ``/**/node`` or ``/**``."""
    for key in ("/**/" + node, node, "/" + node, "/**"):
        if isinstance(doc.get(key), dict) and "ros__parameters" in doc[key]:
            return dict(doc[key]["ros__parameters"])
    return {}


def strategist_node(name: str) -> tuple[str, str, str]:
    """The node that runs strategist ``name`` (its builder's ``node``; the generic node if that
    node is not installed)."""
    import importlib.util

    from fe_strategy_ros.strategies import registry

    node = STRATEGIST_NODES.get(registry.builder(name).node)
    if node and importlib.util.find_spec(node[2]) is not None:
        return node
    return GENERIC_STRATEGIST


def _strategist_params(car: CarConfig, base: dict, node: tuple[str, str, str], track) -> dict:
    from fe_strategy_ros.strategies import registry

    s_node = node[0]
    strat_p = _section(base, s_node)
    tables = car.strategist_params
    shipped = registry.builder(car.strategist).default_params
    if tables is None and shipped:  # the shipped tables of track and format
        tables = shipped(track.name, track.regulations.preset)
    if tables is not None:
        if s_node == GENERIC_STRATEGIST[0]:
            _read_mapping(tables, "strategist params file")
            strat_p["strategy_params"] = str(Path(tables).resolve())
        else:
            section = _section(_read_mapping(tables, "strategist params file"), s_node)
            if not section:
                raise ConfigError(f"strategist params file {tables}: {s_node}.ros__parameters: "
                                  f"missing (required mapping)")
            strat_p = {**section, **strat_p}
    if s_node == "aecms_strategist":
        _check_aecms(strat_p, tables)
    if s_node in BY_NAME_NODES:
        strat_p["strategy"] = car.strategist
    return strat_p


def _check_aecms(params: dict, path) -> None:
    from fe_strategy_ros.strategies.aecms.params import (
        options_from_parameters,
        tables_from_parameters,
    )

    try:
        tables_from_parameters(params)
        options_from_parameters(params)
    except ConfigError as exc:
        raise ConfigError(f"aecms_strategist params file {path}: {exc}") from None


def _plant_params(cfg: RaceConfig, car: CarConfig, plant_p: dict, track_file: str) -> dict:
    p = dict(plant_p)
    p.update(track_file=track_file, pacing=cfg.pacing, min_subscribers=2,
             min_safety_car_subscribers=1)
    if car.random_sc or car.sc_law is not None:  # else the params file's (given periods: off)
        p["random_sc"] = True
    elif car.sc_periods is not None:
        p["random_sc"] = False
    if car.sc_law is not None:
        p["sc_law"] = car.sc_law
    for key, value in (("t0_c", car.t0_c), ("seed", car.seed), ("time_scale", cfg.time_scale),
                       ("command_timeout_s", car.command_timeout_s),
                       ("fallback_policy", car.fallback_policy)):
        if value is not None:
            p[key] = float(value) if key in ("t0_c", "time_scale", "command_timeout_s") \
                else value
    if car.sc_periods is not None:
        p["sc_periods"] = [int(x) for per in sorted(car.sc_periods) for x in per]
    if car.car_profile is not None:
        p["car_profile"] = str(Path(car.car_profile).resolve()) if Path(
            car.car_profile).suffix in (".yaml", ".yml") else car.car_profile
    if car.car_set:
        p["car_set"] = [str(x) for x in car.car_set]
    return p


# -- the params document --------------------------------------------------------------------
def _car_seed(plan: CarPlan) -> int:
    """The seed of a car's draws: its plant's, else the shipped default."""
    return int(plan.plant_params.get("seed", resources.node_defaults("plant_simulator")["seed"]))


def recorded_car(plan: CarPlan) -> tuple[str, str, int] | None:
    """What the bag records of a car's real car: (name, resolved profile JSON, seed); None
    when none was given (the model's car). The name is a shipped profile's when the car is
    that profile as shipped, else a label that names no shipped profile (``typical+custom``),
    so a reader that knows only names refuses it rather than racing the shipped car."""
    from fe_strategy_ros.core.car import load_profile, profile_json, profile_names

    prof = plan.profile
    if prof is None:
        return None
    name = prof.name
    if name in profile_names() and load_profile(name) != prof:
        name = f"{name}+custom"
    return name, profile_json(prof), _car_seed(plan)


def params_document(cfg: RaceConfig, plans: list[CarPlan], track_file: str,
                    record_tmp: Path, results: dict[str, Path]) -> dict:
    """``{fully qualified node name: {ros__parameters: ...}}`` for every node of the run."""
    timed = cfg.pacing == "timed"
    base = _read_mapping(cfg.race_params or resources.race_params(), "race params file")
    rec_p = _section(base, "mcap_recorder")
    rel = [plan.ns[len(cfg.root_ns):].strip("/") for plan in plans]
    rec_p.update(output=str(record_tmp), record_clock=timed, stop_on_race_result=True,
                 namespaces=rel, strip_namespace=True, track_file=track_file)
    cars = [recorded_car(p) for p in plans]
    if len(plans) == 1 and cars[0]:
        rec_p.update(zip(("car_profile", "car_profile_json", "car_seed"), cars[0], strict=True))
    elif len(plans) > 1 and any(cars):  # a team: each car's, per namespace, as for one car
        rec_p.update(car_profiles=[c[0] if c else "" for c in cars],
                     car_profiles_json=[c[1] if c else "" for c in cars],
                     car_seeds=[_car_seed(p) for p in plans])
    doc = {f"{cfg.root_ns}/mcap_recorder": rec_p}
    if cfg.live is not None:
        doc[f"{cfg.root_ns}/foxglove_bridge"] = dict(cfg.live, race_clock=timed)
    for plan in plans:
        plant = dict(plan.plant_params, result_file=str(results[plan.car.name]),
                     publish_clock=True)
        if cfg.live is not None:  # the bridge is one more subscriber the plant waits for
            plant["min_subscribers"] += 1
            plant["min_safety_car_subscribers"] += 1
            wait = float(cfg.live.get("wait_for_client_s", 0.0))
            shipped = resources.node_defaults("plant_simulator")["startup_timeout_s"]
            plant["startup_timeout_s"] = max(float(plant.get("startup_timeout_s", shipped)),
                                             wait + 30.0)
        strat = dict(plan.strategist_params, track_file=track_file,
                     min_command_subscribers=2, use_sim_time=timed)
        doc[f"{plan.ns}/plant_simulator"] = plant
        doc[f"{plan.ns}/{plan.strategist_node[0]}"] = strat
    for node, values in cfg.extra.items():
        for key in list(doc):
            if key.rsplit("/", 1)[-1] == node:
                doc[key].update(values)
    return {node: {"ros__parameters": p} for node, p in doc.items()}
