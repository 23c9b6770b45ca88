"""The real car: how it differs from the strategist's model (a disturbance model), as data.

The paper's plant (eq. 1-2, Table 1) is the strategist's model. A real car differs from it:

* per racing lap k: energy drawn = commanded BE_lap x (1 + m) x (1 + e_k), e_k ~ N(0, sigma_e)
  (the driver hits the target to within e_k; the car needs (1 + m) x the model's energy for the
  same lap: ambient, tyres, traffic); heating = eq. 2's rise x (1 + h) x (1 + n_k),
  n_k ~ N(0, sigma_h); lap time = the model's + offset + N(0, sigma_t);
* per race, unknown to the strategist: the energy bias m, the heating bias h, the lap-time
  offset, each drawn uniformly from its range (a fixed value is a range of width 0);
* on a neutralised (SC/FCY) lap: the driving part of the lap's energy x (1 + m) x (1 + e_sc),
  the cooling x (1 + n_sc), with their own (smaller) spreads; the regulations' deduction is
  exact, and the SC sets the lap time;
* what the car reports: SOC and battery temperature = the truth + a sensor bias (per race) +
  noise (per reading). The plant keeps the truth; the end-of-race check is on the truth.

A profile is a YAML file of ``config/cars/`` (``exact``: the model itself, every draw 0;
``typical``: what a team should expect). :func:`draw` turns a profile into one
:class:`CarRealisation` per race, seeded per race (``race_ids``), so a race gets the same car
whatever batch, worker or backend runs it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from fe_strategy_ros.core.validation import ConfigError, number, printable, read_yaml

#: the largest per-race bias a profile may ask for (relative, +-20 %)
BIAS_LIMIT = 0.20
#: stream id that keeps the car's draws apart from any other draw seeded with the same seed
_CAR_STREAM = 0x0CA7
#: the longest profile JSON read back (a resolved profile is well under 1,000 characters)
PROFILE_JSON_MAX_CHARS = 10_000


@dataclass(frozen=True)
class CarProfile:
    """How the real car differs from the model. Ranges are (lo, hi): uniform per race."""

    name: str = "exact"
    description: str = "the strategist's model itself (no disturbance)"
    track: str | None = None  # the track whose car this is; None: any track
    sigma_e: float = 0.0  # per racing lap, relative spread of the energy drawn
    energy_bias: tuple[float, float] = (0.0, 0.0)  # m per race (relative)
    sigma_h: float = 0.0  # per racing lap, relative spread of the heating
    heat_bias: tuple[float, float] = (0.0, 0.0)  # h per race (relative)
    sigma_t_s: float = 0.0  # per racing lap, lap-time spread [s]
    lap_time_offset_s: tuple[float, float] = (0.0, 0.0)  # per race [s]
    sc_sigma_e: float = 0.0  # per neutralised lap, relative spread of its driving energy
    sc_sigma_h: float = 0.0  # per neutralised lap, relative spread of its cooling
    soc_sensor_bias: tuple[float, float] = (0.0, 0.0)  # per race, SOC units (0.003 = 0.3 %)
    soc_sensor_sigma: float = 0.0  # per reading, SOC units
    temp_sensor_bias_c: tuple[float, float] = (0.0, 0.0)  # per race [C]
    temp_sensor_sigma_c: float = 0.0  # per reading [C]

    @property
    def is_exact(self) -> bool:
        """No draw can differ from the model (the plant is then the model, bit for bit)."""
        return all(_width0(getattr(self, f.name)) for f in fields(self) if f.name in _NUMERIC)

    @property
    def same_every_race(self) -> bool:
        """Every race's car *runs* the same: its per-race draws are fixed values and its laps
        have no spread, so its ex-post bound depends on the race's SC laps and T0 alone (only
        its sensors, which change what it reports and not what it does, may differ)."""
        return all(getattr(self, name)[0] == getattr(self, name)[1] if kind == "range"
                   else getattr(self, name) == 0.0
                   for name, (kind, _, _) in _NUMERIC.items() if name not in _SENSORS)

    def as_dict(self) -> dict[str, Any]:
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out


def _width0(v) -> bool:
    return v == (0.0, 0.0) if isinstance(v, tuple) else v == 0.0


#: field -> (kind, lo, hi): "sigma" a non-negative spread, "range" a per-race (lo, hi)
_NUMERIC: dict[str, tuple[str, float, float]] = {
    "sigma_e": ("sigma", 0.0, 0.2),
    "energy_bias": ("range", -BIAS_LIMIT, BIAS_LIMIT),
    "sigma_h": ("sigma", 0.0, 0.5),
    "heat_bias": ("range", -BIAS_LIMIT, BIAS_LIMIT),
    "sigma_t_s": ("sigma", 0.0, 10.0),
    "lap_time_offset_s": ("range", -10.0, 10.0),
    "sc_sigma_e": ("sigma", 0.0, 0.2),
    "sc_sigma_h": ("sigma", 0.0, 0.5),
    "soc_sensor_bias": ("range", -0.05, 0.05),
    "soc_sensor_sigma": ("sigma", 0.0, 0.05),
    "temp_sensor_bias_c": ("range", -5.0, 5.0),
    "temp_sensor_sigma_c": ("sigma", 0.0, 5.0),
}
_TEXT = ("name", "description", "track")
#: what the car reports, not what it does
_SENSORS = ("soc_sensor_bias", "soc_sensor_sigma", "temp_sensor_bias_c", "temp_sensor_sigma_c")


def _range(value: Any, field: str, lo: float, hi: float) -> tuple[float, float]:
    """A per-race range: a number (fixed) or a pair [lo, hi] (uniform), each within [lo, hi]."""
    if isinstance(value, str) and ":" in value:  # --car-set energy_bias=-0.03:0.03
        value = value.split(":", 1)
    if isinstance(value, (list, tuple)):
        if len(value) != 2:
            raise ConfigError(f"{field} = {value!r}: expected a number or a pair [lo, hi]")
        a = number(_num(value[0]), f"{field}[0]", lo, hi)
        b = number(_num(value[1]), f"{field}[1]", lo, hi)
        if b < a:
            raise ConfigError(f"{field} = {list(value)!r}: expected lo <= hi")
        return (a, b)
    v = number(_num(value), field, lo, hi)
    return (v, v)


def _num(v: Any) -> Any:
    """A number given as text (``--car-set sigma_e=0.02``) as a float; anything else as is."""
    if isinstance(v, str):
        try:
            return float(v)
        except ValueError:
            return v
    return v


def profile_from_dict(d: Any, where: str = "car") -> CarProfile:
    """Validate a profile mapping field by field; unknown keys are refused."""
    if not isinstance(d, dict):
        raise ConfigError(f"{where} = {d!r}: expected a mapping of car profile fields")
    allowed = (*_TEXT, *_NUMERIC)
    for key in d:
        if key not in allowed:
            raise ConfigError(f"{where}.{key}: unknown key, expected one of "
                              f"{', '.join(allowed)}")
    changes: dict[str, Any] = {}
    for key in _TEXT:
        if key in d:
            v = d[key]
            if v is not None and (not isinstance(v, str) or not v.isprintable() or len(v) > 200):
                raise ConfigError(f"{where}.{key} = {str(v)[:40]!r}: expected printable text "
                                  "of at most 200 characters")
            changes[key] = v
    for key, (kind, lo, hi) in _NUMERIC.items():
        if key in d:
            f = f"{where}.{key}"
            changes[key] = (_range(d[key], f, lo, hi) if kind == "range"
                            else number(_num(d[key]), f, lo, hi))
    prof = replace(CarProfile(), **changes)
    if "description" not in d and not prof.is_exact:  # the default describes the model's car
        prof = replace(prof, description="a car that differs from the model (no description)")
    return prof


def profile_json(profile: CarProfile) -> str:
    """The resolved profile as JSON text (what a bag records: the car as data, not a path);
    floats written exactly, so :func:`profile_from_json` gives the same car back."""
    return json.dumps(profile.as_dict(), sort_keys=True, allow_nan=False)


def profile_from_json(text: Any, where: str) -> CarProfile:
    """A profile from untrusted JSON text (a bag's metadata), validated as a profile file is;
    every error names ``where``, the value (shortened) and what is allowed."""
    def bad(why: str) -> ConfigError:
        return ConfigError(f"{where} = {printable(text, 80)!r}: {why}")

    if not isinstance(text, str) or len(text) > PROFILE_JSON_MAX_CHARS:
        raise bad(f"expected JSON text of at most {PROFILE_JSON_MAX_CHARS} characters")

    def no_constant(name: str):
        raise ValueError(f"{name} is not a number a profile may hold")

    try:
        d = json.loads(text, parse_constant=no_constant)
    except (ValueError, RecursionError) as exc:
        raise bad(f"not JSON ({printable(exc, 80)}), expected a JSON mapping of car profile "
                  f"fields") from None
    if not isinstance(d, dict):
        raise bad("expected a JSON mapping of car profile fields")
    try:
        return profile_from_dict(d, where)
    except ConfigError as exc:
        raise ConfigError(printable(exc, 300)) from None


def cars_dir() -> Path:
    from fe_strategy_ros.core.resources import config_path

    return config_path("cars")


def profile_names() -> list[str]:
    try:
        return sorted(p.stem for p in cars_dir().glob("*.yaml"))
    except OSError:
        return []


def load_profile(name_or_path: str, overrides: list[str] | None = None,
                 track: str | None = None, field: str = "car",
                 set_field: str = "car-set") -> CarProfile:
    """A shipped profile by name (``typical``) or a YAML path, then ``KEY=VALUE`` overrides
    (``--car-set``). ``track``: refuse a profile made for another track's car. ``field`` /
    ``set_field``: the names the errors give the profile and the overrides (a node's
    ``car_profile`` / ``car_set`` parameters)."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.parent != Path("."):
        path, label = p, str(p)
    else:
        names = profile_names()
        if name_or_path not in names:
            raise ConfigError(f"{field} = {name_or_path!r}: unknown car profile, expected one of "
                              f"{', '.join(names)} or a path to a .yaml file")
        path, label = cars_dir() / f"{name_or_path}.yaml", name_or_path
    d = read_yaml(path, f"car profile {label}")
    if not isinstance(d, dict):
        raise ConfigError(f"car profile {label}: expected a mapping of fields")
    d = dict(d)
    for item in overrides or []:
        key, sep, value = str(item).partition("=")
        if not sep or not key:
            raise ConfigError(f"{set_field} = {item!r}: expected KEY=VALUE, KEY one of "
                              f"{', '.join(_NUMERIC)}")
        if key not in _NUMERIC:
            raise ConfigError(f"{set_field}.{key}: unknown key, expected one of "
                              f"{', '.join(_NUMERIC)}")
        d[key] = value
    if overrides:
        d["name"] = f"{d.get('name', label)}+custom"
    prof = profile_from_dict(d, f"car profile {label}")
    if track is not None and prof.track is not None and prof.track != track:
        raise ConfigError(f"car profile {label}: track = {prof.track!r}, but the race runs on "
                          f"{track!r} (a car profile belongs to its track's car)")
    return prof


@dataclass(frozen=True)
class CarRealisation:
    """One real car per race: per-race truths ``[B]`` and per-lap draws ``[B, laps]``
    (readings ``[B, laps + 1]``, index 0 = the grid)."""

    energy_bias: np.ndarray  # m [B]
    heat_bias: np.ndarray  # h [B]
    lap_time_offset_s: np.ndarray  # [B]
    energy_mult: np.ndarray  # racing laps: (1 + m)(1 + e_k)
    sc_energy_mult: np.ndarray  # neutralised laps, driving part: (1 + m)(1 + e_sc)
    heat_mult: np.ndarray  # racing laps: (1 + h)(1 + n_k)
    sc_cool_mult: np.ndarray  # neutralised laps: 1 + n_sc
    lap_time_add_s: np.ndarray  # racing laps: offset + N(0, sigma_t)
    soc_sensor: np.ndarray  # reading - truth, SOC units [B, laps + 1]
    temp_sensor_c: np.ndarray  # reading - truth [B, laps + 1]
    profile: str = "exact"

    @property
    def batch(self) -> int:
        return self.energy_mult.shape[0]

    @property
    def laps(self) -> int:
        return self.energy_mult.shape[1]

    def lap(self, k: int) -> LapDisturbance:
        """What the car does differently on lap ``k + 1`` (0-based ``k``), per race."""
        return LapDisturbance(self.energy_mult[:, k], self.sc_energy_mult[:, k],
                              self.heat_mult[:, k], self.sc_cool_mult[:, k],
                              self.lap_time_add_s[:, k])

    def take(self, idx) -> CarRealisation:
        """The races ``idx`` of the batch."""
        sel = {f.name: getattr(self, f.name)[idx] for f in fields(self) if f.name != "profile"}
        return CarRealisation(**sel, profile=self.profile)


@dataclass(frozen=True)
class LapDisturbance:
    """Per race ``[B]``, one lap: multipliers on the model's energy / heat and added time."""

    energy_mult: np.ndarray
    sc_energy_mult: np.ndarray
    heat_mult: np.ndarray
    sc_cool_mult: np.ndarray
    lap_time_add_s: np.ndarray


def exact(batch: int, laps: int) -> CarRealisation:
    """The model itself: every multiplier 1, every added value 0."""
    one, zero = np.ones((batch, laps)), np.zeros((batch, laps))
    z = np.zeros(batch)
    return CarRealisation(z, z.copy(), z.copy(), one, one.copy(), one.copy(), one.copy(), zero,
                          np.zeros((batch, laps + 1)), np.zeros((batch, laps + 1)))


def draw(profile: CarProfile, race_ids, laps: int, seed: int) -> CarRealisation:
    """One car per race of ``race_ids`` (ints), ``laps`` laps long; race ``i``'s car depends
    only on ``(seed, i)`` and the profile, never on the batch it is drawn in."""
    ids = np.atleast_1d(np.asarray(race_ids, dtype=np.int64))
    if profile.is_exact:
        out = exact(ids.size, laps)
        return replace(out, profile=profile.name)
    rows = [_draw_one(profile, laps, np.random.default_rng([int(seed), int(i), _CAR_STREAM]))
            for i in ids]
    stacked = {k: np.stack([r[k] for r in rows]) for k in rows[0]}
    return CarRealisation(**stacked, profile=profile.name)


def _draw_one(p: CarProfile, laps: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """One race's draws, always in the same order (so a profile change of one spread leaves
    the other draws of the race as they were)."""
    def uni(r):
        return rng.uniform(r[0], r[1]) if r[1] > r[0] else r[0]

    m, h, off = uni(p.energy_bias), uni(p.heat_bias), uni(p.lap_time_offset_s)
    b_soc, b_temp = uni(p.soc_sensor_bias), uni(p.temp_sensor_bias_c)
    e, n_h, n_t = (rng.standard_normal(laps) for _ in range(3))
    e_sc, h_sc = rng.standard_normal(laps), rng.standard_normal(laps)
    s_soc, s_temp = rng.standard_normal(laps + 1), rng.standard_normal(laps + 1)
    return {
        "energy_bias": np.float64(m), "heat_bias": np.float64(h),
        "lap_time_offset_s": np.float64(off),
        "energy_mult": (1.0 + m) * (1.0 + p.sigma_e * e),
        "sc_energy_mult": (1.0 + m) * (1.0 + p.sc_sigma_e * e_sc),
        "heat_mult": (1.0 + h) * (1.0 + p.sigma_h * n_h),
        "sc_cool_mult": 1.0 + p.sc_sigma_h * h_sc,
        "lap_time_add_s": off + p.sigma_t_s * n_t,
        "soc_sensor": b_soc + p.soc_sensor_sigma * s_soc,
        "temp_sensor_c": b_temp + p.temp_sensor_sigma_c * s_temp,
    }


def car_record(profile: CarProfile, seed: int, overrides: list[str] | None = None,
               drawn: CarRealisation | None = None) -> dict:
    """A report's or race's ``car``: which car every figure is on; with ``drawn`` (one race's
    car, batch 1) its true per-race biases too (a simulation's truth: no strategist sees it)."""
    out = {"profile": profile.name, "overrides": list(overrides or []), "seed": int(seed),
           "fields": profile.as_dict(),
           "rule": "race i's car drawn from (car seed, i) alone (core.car.draw)"}
    if drawn is not None:
        out.update(energy_bias=float(drawn.energy_bias[0]), heat_bias=float(drawn.heat_bias[0]),
                   lap_time_offset_s=float(drawn.lap_time_offset_s[0]))
    return out
