"""Track and car data (paper section 2, Table 1) loaded from a validated YAML file."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from fe_strategy_ros.core import resources
from fe_strategy_ros.core.laptime import LapTimeTable
from fe_strategy_ros.core.regulations import PRESETS, Regulations, regulations_from_dict
from fe_strategy_ros.core.validation import (
    ConfigError,
    check_keys,
    number,
    path_name,
    read_yaml,
    require,
    vector,
)
from fe_strategy_ros.core.validation import array as num_array


@dataclass(frozen=True)
class AttackMode:
    """Attack-mode multipliers (Table 1) and the regulation limits of eq. 3."""

    soc_mult: float = 1.079
    temp_mult: float = 1.023
    time_mult: float = 0.983
    max_activations: int = 2
    max_laps: int = 2
    min_laps: int = 1
    first_lap: int = 3


@dataclass(frozen=True)
class SafetyCar:
    """Safety-car lap model (paper section 3.1)."""

    lap_time_s: float = 112.91
    cooling_c_per_lap: float = 0.952
    drive_energy_kwh_per_lap: float = 0.23
    deduction_kwh_per_min: float = 1.0
    weight_before: float = 1.0  # mu_SC for the laps before the (first) SC enters
    #: Behind the SC the battery cools by ``cooling_c_per_lap`` but never below T0 minus this
    #: (our bound, not the paper's: the coolant cannot take the pack below the ambient, and T0
    #: is about the ambient on the grid; see docs/model.md "Temperature floor").
    max_cooling_below_t0_c: float = 15.0

    @property
    def deduction_kwh_per_lap(self) -> float:
        """The rules' 1 kWh-per-minute deduction over one SC lap (1.88 kWh at Marrakesh)."""
        return self.deduction_kwh_per_min * self.lap_time_s / 60.0

    @property
    def energy_kwh_per_lap(self) -> float:
        """Driving energy plus the deduction (2.11 kWh at Marrakesh)."""
        return self.drive_energy_kwh_per_lap + self.deduction_kwh_per_lap


@dataclass(frozen=True)
class Track:
    """Everything the reduced-order plant needs for one e-prix."""

    name: str
    laps: int
    battery_kwh: float
    battery_temp_max_c: float
    temp_rise_c_per_lap: float  # T_rise of eq. 2
    thermal_base: float  # the 0.95 of eq. 2
    be_lap_min_kwh: float
    be_lap_max_kwh: float
    thermal_mode_min: float
    thermal_mode_max: float
    attack: AttackMode
    safety_car: SafetyCar
    lap_time: LapTimeTable
    description: str = ""
    source: str = ""
    regulations: Regulations = PRESETS["paper"]  # race format; paper = Table 3

    @property
    def min_heating_c_per_lap(self) -> float:
        """Least heating of a racing lap: eq. 2 at the maximum thermal mode (AM = 0)."""
        return self.temp_rise_c_per_lap * self.thermal_base ** self.thermal_mode_max

    def with_changes(self, **kwargs: Any) -> Track:
        """A copy with some fields replaced (used by the model fit)."""
        return replace(self, **kwargs)


def load_track(path: str | Path) -> Track:
    """Load a track YAML; a name without a path looks in ``config/tracks/``, and a relative
    path that does not exist from here is also tried from the repository root."""
    p = resolve_track_path(path)
    if not p.exists():
        names = ", ".join(sorted(x.stem for x in resources.tracks_dir().glob("*.yaml")))
        raise ConfigError(f"track = {str(path)!r}: no such file, expected a track YAML path or "
                          f"one of {names}")
    data = read_yaml(p, "track file")
    try:
        return track_from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"track file {p}: {exc}") from None


#: Top-level keys of a track file; ``reconstruction`` is informational (:func:`track_metadata`).
TRACK_KEYS = ("name", "description", "source", "laps", "battery_kwh", "battery_temp_max_c",
              "temp_rise_c_per_lap", "thermal_base", "be_lap_kwh_range", "thermal_mode_range",
              "attack_mode", "safety_car", "lap_time_table", "reconstruction", "regulations")
ATTACK_KEYS = ("soc_mult", "temp_mult", "time_mult", "max_activations", "max_laps", "min_laps",
               "first_lap")
SAFETY_CAR_KEYS = ("lap_time_s", "cooling_c_per_lap", "drive_energy_kwh_per_lap",
                   "deduction_kwh_per_min", "weight_before", "max_cooling_below_t0_c")
TABLE_KEYS = ("be_lap_kwh", "thermal_mode", "lap_time_s")


def _check_structure(d: Any) -> tuple[Any, Any, Any]:
    """Required mappings present, no unknown keys anywhere, a non-empty string name."""
    name = require(d, "name", "track")
    check_keys(d, TRACK_KEYS, "track")
    path_name(name, "name")  # it names output files (aecms_<name>.yaml) and reaches terminals
    for key in ("description", "source"):
        if not isinstance(d.get(key, ""), str):
            raise ConfigError(f"{key} = {d[key]!r}: expected a string")
    parts = []
    for key, allowed in (("attack_mode", ATTACK_KEYS), ("safety_car", SAFETY_CAR_KEYS),
                         ("lap_time_table", TABLE_KEYS)):
        part = require(d, key, "track")
        if not isinstance(part, dict):
            raise ConfigError(f"{key} = {part!r}: expected a mapping")
        check_keys(part, allowed, key)
        parts.append(part)
    return tuple(parts)


def track_from_dict(d: Any) -> Track:
    """Validate a parsed track mapping field by field."""
    am, sc, tab = _check_structure(d)
    be_range = vector(require(d, "be_lap_kwh_range", "track"), "be_lap_kwh_range",
                      0.01, 10.0, length=2, increasing=True)
    tm_range = vector(require(d, "thermal_mode_range", "track"), "thermal_mode_range",
                      0.0, 20.0, length=2, increasing=True)
    be_bp = vector(require(tab, "be_lap_kwh", "lap_time_table"), "lap_time_table.be_lap_kwh",
                   0.01, 10.0, min_length=2, increasing=True)
    tm_bp = vector(require(tab, "thermal_mode", "lap_time_table"), "lap_time_table.thermal_mode",
                   0.0, 20.0, min_length=2, increasing=True)
    times = num_array(require(tab, "lap_time_s", "lap_time_table"), "lap_time_table.lap_time_s",
                      1.0, 3600.0, ndim=2, shape=(be_bp.size, tm_bp.size))
    if be_bp[0] > be_range[0] or be_bp[-1] < be_range[1]:
        raise ConfigError(f"lap_time_table.be_lap_kwh = [{be_bp[0]:g} .. {be_bp[-1]:g}]: must "
                          f"cover be_lap_kwh_range [{be_range[0]:g}, {be_range[1]:g}]")
    if tm_bp[0] > tm_range[0] or tm_bp[-1] < tm_range[1]:
        raise ConfigError(f"lap_time_table.thermal_mode = [{tm_bp[0]:g} .. {tm_bp[-1]:g}]: must "
                          f"cover thermal_mode_range [{tm_range[0]:g}, {tm_range[1]:g}]")
    attack = _attack_mode(am)
    safety = _safety_car(sc)
    return Track(
        name=str(d["name"]),
        description=str(d.get("description", "")),
        source=str(d.get("source", "")),
        laps=number(require(d, "laps", "track"), "laps", 1, 500, integer=True),
        battery_kwh=number(require(d, "battery_kwh", "track"), "battery_kwh", 1.0, 1000.0),
        battery_temp_max_c=number(require(d, "battery_temp_max_c", "track"),
                                  "battery_temp_max_c", 0.0, 150.0),
        temp_rise_c_per_lap=number(require(d, "temp_rise_c_per_lap", "track"),
                                   "temp_rise_c_per_lap", 0.0, 20.0),
        thermal_base=number(require(d, "thermal_base", "track"), "thermal_base", 0.01, 1.0),
        be_lap_min_kwh=float(be_range[0]), be_lap_max_kwh=float(be_range[1]),
        thermal_mode_min=float(tm_range[0]), thermal_mode_max=float(tm_range[1]),
        attack=attack, safety_car=safety,
        lap_time=LapTimeTable(be_bp, tm_bp, times),
        regulations=regulations_from_dict(d.get("regulations")),
    )


def _attack_mode(am: Any) -> AttackMode:
    """Table 1 multipliers and the eq. 3 attack-mode limits, validated."""
    attack = AttackMode(
        soc_mult=number(require(am, "soc_mult", "attack_mode"), "attack_mode.soc_mult", 1.0, 2.0),
        temp_mult=number(require(am, "temp_mult", "attack_mode"), "attack_mode.temp_mult",
                         1.0, 2.0),
        time_mult=number(require(am, "time_mult", "attack_mode"), "attack_mode.time_mult",
                         0.5, 1.0),
        max_activations=number(require(am, "max_activations", "attack_mode"),
                               "attack_mode.max_activations", 0, 5, integer=True),
        max_laps=number(require(am, "max_laps", "attack_mode"), "attack_mode.max_laps", 1, 5,
                        integer=True),
        min_laps=number(require(am, "min_laps", "attack_mode"), "attack_mode.min_laps", 1, 5,
                        integer=True),
        first_lap=number(require(am, "first_lap", "attack_mode"), "attack_mode.first_lap", 1,
                         1000, integer=True),
    )
    if attack.min_laps > attack.max_laps:
        raise ConfigError(f"attack_mode.min_laps = {attack.min_laps}: out of range, expected "
                          f"an integer in [1, max_laps = {attack.max_laps}]")
    return attack


def _safety_car(sc: Any) -> SafetyCar:
    """The SC lap model of section 3.1, validated."""
    safety = SafetyCar(
        lap_time_s=number(require(sc, "lap_time_s", "safety_car"), "safety_car.lap_time_s",
                          1.0, 3600.0),
        cooling_c_per_lap=number(require(sc, "cooling_c_per_lap", "safety_car"),
                                 "safety_car.cooling_c_per_lap", 0.0, 20.0),
        drive_energy_kwh_per_lap=number(require(sc, "drive_energy_kwh_per_lap", "safety_car"),
                                        "safety_car.drive_energy_kwh_per_lap", 0.0, 10.0),
        deduction_kwh_per_min=number(require(sc, "deduction_kwh_per_min", "safety_car"),
                                     "safety_car.deduction_kwh_per_min", 0.0, 10.0),
        weight_before=number(require(sc, "weight_before", "safety_car"),
                             "safety_car.weight_before", 0.01, 1.0),
        max_cooling_below_t0_c=number(sc.get("max_cooling_below_t0_c", 15.0),
                                      "safety_car.max_cooling_below_t0_c", 0.0, 100.0),
    )
    return safety


def track_to_dict(track: Track) -> dict[str, Any]:
    """Inverse of :func:`track_from_dict` (plain Python types, ready for YAML)."""
    am, sc, lt = track.attack, track.safety_car, track.lap_time
    return {
        "name": track.name,
        "description": track.description,
        "source": track.source,
        "laps": track.laps,
        "battery_kwh": track.battery_kwh,
        "battery_temp_max_c": track.battery_temp_max_c,
        "temp_rise_c_per_lap": round(track.temp_rise_c_per_lap, 6),
        "thermal_base": track.thermal_base,
        "be_lap_kwh_range": [track.be_lap_min_kwh, track.be_lap_max_kwh],
        "thermal_mode_range": [track.thermal_mode_min, track.thermal_mode_max],
        "attack_mode": {
            "soc_mult": am.soc_mult, "temp_mult": am.temp_mult, "time_mult": am.time_mult,
            "max_activations": am.max_activations, "max_laps": am.max_laps,
            "min_laps": am.min_laps, "first_lap": am.first_lap,
        },
        "safety_car": {
            "lap_time_s": sc.lap_time_s, "cooling_c_per_lap": sc.cooling_c_per_lap,
            "drive_energy_kwh_per_lap": sc.drive_energy_kwh_per_lap,
            "deduction_kwh_per_min": sc.deduction_kwh_per_min,
            "weight_before": round(sc.weight_before, 6),
            **({} if sc.max_cooling_below_t0_c == 15.0
               else {"max_cooling_below_t0_c": sc.max_cooling_below_t0_c}),
        },
        "lap_time_table": {
            "be_lap_kwh": [round(float(x), 6) for x in lt.be_lap_kwh],
            "thermal_mode": [round(float(x), 6) for x in lt.thermal_mode],
            "lap_time_s": [[round(float(x), 4) for x in row] for row in np.asarray(lt.lap_time_s)],
        },
        **({} if track.regulations == PRESETS["paper"] else
           {"regulations": regulations_to_dict(track.regulations)}),
    }


def regulations_to_dict(regs: Regulations) -> dict[str, Any]:
    """The preset a regulations value started from, plus every field that differs."""
    base = PRESETS.get(regs.preset, PRESETS["paper"])
    out: dict[str, Any] = {"preset": base.name}
    for key, value in regs.as_dict().items():
        if key != "name" and value != getattr(base, key):
            out[key] = value
    return out


def track_fingerprint(track: Track) -> str:
    """sha256 (16 hex digits) of the track's model data: everything the plant reads, not the
    name, description, source or race format (``regulations``: the same car and track under
    other rules). Tables calibrated for a track record it."""
    import hashlib
    import json

    data = {k: v for k, v in track_to_dict(track).items()
            if k not in ("name", "description", "source", "regulations")}
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


def track_yaml(track: Track, header: str = "", extra: dict[str, Any] | None = None) -> str:
    """A track YAML text (``header`` lines become ``#`` comments at the top).

    ``extra`` adds informational top-level keys (e.g. ``reconstruction``) that the loader keeps
    in :func:`track_metadata` but the plant never reads.
    """
    lines = [f"# {h}".rstrip() for h in header.strip().splitlines()] if header else []
    data = track_to_dict(track)
    data.update(extra or {})
    body = yaml.safe_dump(data, sort_keys=False, width=100, default_flow_style=None)
    return "\n".join(lines) + ("\n" if lines else "") + body


def resolve_track_path(path: str | Path) -> Path:
    """``marrakesh`` -> the package's config/tracks/marrakesh.yaml; a relative ``config/...``
    path that does not exist from here is looked up in the package's data too."""
    p = Path(path)
    if p.exists():
        return p
    tracks = resources.tracks_dir()
    if p.suffix == "" and (tracks / f"{p.name}.yaml").exists():
        return tracks / f"{p.name}.yaml"
    base = resources.config_dir().parent
    if not p.is_absolute() and (base / p).exists():
        return base / p
    return p


def track_metadata(path: str | Path, key: str) -> Any:
    """An informational top-level block of a track file (``None`` when absent)."""
    p = resolve_track_path(path)
    data = read_yaml(p, "track file")
    return data.get(key) if isinstance(data, dict) else None
