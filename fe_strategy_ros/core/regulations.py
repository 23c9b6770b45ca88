"""Race regulations as data: race length, the SC/FCY energy rule and extra time.

The paper (Anselma 2022, section 3.1) fixes the race at the track's laps and spreads the
1 kWh-per-minute SC deduction over the SC laps (2.11 kWh per SC lap at Marrakesh, eq. 1 with
a constant SC lap). The Formula E rules of the seasons it belongs to were different
(as reported in the motorsport press):

* ``s6`` (2019-20, Gen2): 45 min + 1 lap; at the restart 1 kWh per *full* minute under SC/FCY;
  nothing if the race ends neutralised.
* ``s7`` (from Monaco 2021): as s6, and nothing for a period that ends after the 40th minute.
* ``s8`` (2021-22, "Extra Time"): no deduction; 45 s added to the race per minute of
  neutralisation, nothing for neutralisation during or after the 40th minute.
* ``gen3`` (2023-): a number of laps, plus one lap per lap run under SC/FCY. The car model stays
  the track's Gen2 model: a labelled placeholder until Gen3 car data exist.

This module is data and validation only: each rule kind is an object of :mod:`.rule_kinds`,
the per-lap bookkeeping is :mod:`.race_rules`.
Assumptions where the rules are silent are listed in docs/regulations.md.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

from fe_strategy_ros.core.rule_kinds import ENERGY_RULES as ENERGY_RULE_KINDS
from fe_strategy_ros.core.rule_kinds import LENGTH_RULES as LENGTH_RULE_KINDS
from fe_strategy_ros.core.rule_kinds import (  # noqa: F401  (RuleEvent: public here too)
    EnergyRule,
    LengthRule,
    RuleEvent,
)
from fe_strategy_ros.core.validation import ConfigError, number

LENGTH_RULES = tuple(LENGTH_RULE_KINDS)
ENERGY_RULES = tuple(ENERGY_RULE_KINDS)


def _num(default, lo: float, hi: float, integer: bool = False, optional: bool = False):
    """A number field a regulations mapping may set, in [lo, hi] (None allowed if optional)."""
    return field(default=default, metadata={"number": dict(lo=lo, hi=hi, integer=integer,
                                                           optional=optional)})


def _choice(default: str, choices: dict):
    """A field a regulations mapping may set to a key of ``choices`` (a table of rule kinds)."""
    return field(default=default, metadata={"choices": choices})


@dataclass(frozen=True)
class Regulations:
    """One race format. ``None`` fields take the track's value (laps, SC deduction rate).
    Each field is declared once, here, with what a regulations mapping may set it to."""

    name: str = "paper"
    length_rule: str = _choice("fixed_laps", LENGTH_RULE_KINDS)
    #: fixed_laps / laps_plus_neutralised: base distance [laps]
    laps: int | None = _num(None, 1, 500, integer=True, optional=True)
    race_duration_s: float = _num(2700.0, 60.0, 36000.0)  # timed: 45 min
    #: timed: laps after the clock expires (45 min + 1 lap)
    extra_laps: int = _num(1, 0, 10, integer=True)
    #: laps_plus_neutralised: cap (None: no cap)
    max_added_laps: int | None = _num(None, 0, 500, integer=True, optional=True)
    energy_rule: str = _choice("per_neutralised_lap", ENERGY_RULE_KINDS)
    #: None: the track's safety_car value
    deduction_kwh_per_min: float | None = _num(None, 0.0, 10.0, optional=True)
    #: s7: 2400 (a period ending later: nothing)
    deduction_cutoff_s: float | None = _num(None, 0.0, 36000.0, optional=True)
    extra_time_s_per_min: float = _num(0.0, 0.0, 600.0)  # s8: 45 s per full minute neutralised
    #: s8: none during/after the 40th minute (from 39:00)
    extra_time_cutoff_s: float = _num(2340.0, 0.0, 36000.0)
    #: green-lap pace of the leader; None: our car
    leader_lap_time_s: float | None = _num(None, 1.0, 3600.0, optional=True)
    #: FCY lap [s]; None: the SC lap (ASSUMPTION)
    fcy_lap_time_s: float | None = _num(None, 1.0, 3600.0, optional=True)
    car_model: str = "track"  # "track" = the track file's car; gen3 = Gen2 placeholder
    note: str = field(default="", metadata={"text": True})

    @property
    def length(self) -> LengthRule:
        """The race-length rule kind (:mod:`.rule_kinds`)."""
        return LENGTH_RULE_KINDS[self.length_rule]

    @property
    def energy(self) -> EnergyRule:
        """The energy rule kind (:mod:`.rule_kinds`)."""
        return ENERGY_RULE_KINDS[self.energy_rule]

    @property
    def is_paper(self) -> bool:
        """The paper's rules exactly (the code path that reproduces Table 3)."""
        return (self.length.fixed and self.energy.in_lap
                and self.extra_time_s_per_min == 0.0 and self.laps is None
                and self.deduction_kwh_per_min is None)

    @property
    def preset(self) -> str:
        """The preset these rules started from (``s6+custom`` -> ``s6``)."""
        return self.name.split("+")[0]

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def fingerprint(self) -> str:
        """sha256 (16 hex digits) of the rules themselves, not their name or note: tables
        calibrated under a format record it (``s6`` on a track and that track's ``s6+custom``
        with the same values are the same rules)."""
        import hashlib
        import json

        data = {k: v for k, v in self.as_dict().items() if k not in ("name", "note")}
        return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


PRESETS: dict[str, Regulations] = {
    "paper": Regulations(
        note="Anselma 2022: the track's laps, the 1 kWh/min deduction spread over SC laps"),
    "s6": Regulations(
        name="s6", length_rule="timed", energy_rule="full_minutes_at_restart",
        note="FE season 6 (2019-20): 45 min + 1 lap, 1 kWh per full minute at the restart"),
    "s7": Regulations(
        name="s7", length_rule="timed", energy_rule="full_minutes_at_restart",
        deduction_cutoff_s=2400.0,
        note="FE season 7 from Monaco 2021: as s6, nothing for a period ending after 40 min"),
    "s8": Regulations(
        name="s8", length_rule="timed", energy_rule="none", extra_time_s_per_min=45.0,
        note="FE season 8 (2021-22): no deduction, 45 s Extra Time per minute neutralised"),
    "gen3": Regulations(
        name="gen3", length_rule="laps_plus_neutralised", energy_rule="none",
        car_model="gen2_placeholder",
        note="Gen3 (2023-): laps + one per neutralised lap; Gen2 car model as a PLACEHOLDER"),
}

_FIELDS = {f.name: f.metadata["number"] for f in fields(Regulations) if "number" in f.metadata}
_CHOICES = {f.name: f.metadata["choices"] for f in fields(Regulations)
            if "choices" in f.metadata}
_TEXT = tuple(f.name for f in fields(Regulations) if f.metadata.get("text"))


def preset(name: str) -> Regulations:
    """A named preset; an unknown name raises naming the choices."""
    if not isinstance(name, str) or name not in PRESETS:
        raise ConfigError(f"regulations.preset = {name!r}: unknown, expected one of "
                          f"{', '.join(PRESETS)}")
    return PRESETS[name]


def for_track(name: str, track_regs: Regulations) -> Regulations:
    """Preset ``name`` keeping what a track file says about the track itself (its FCY lap
    time, the leader's pace), e.g. ``--regulations s6`` on valencia_synthetic."""
    base = preset(name)
    return replace(base, fcy_lap_time_s=track_regs.fcy_lap_time_s or base.fcy_lap_time_s,
                   leader_lap_time_s=track_regs.leader_lap_time_s or base.leader_lap_time_s)


def regulations_from_dict(d: Any, where: str = "regulations") -> Regulations:
    """``{preset: s6, <field>: value, ...}``: a preset with overrides, validated field by
    field; unknown keys are refused."""
    if d is None:
        return PRESETS["paper"]
    if isinstance(d, str):
        return preset(d)
    if not isinstance(d, dict):
        raise ConfigError(f"{where} = {d!r}: expected a preset name or a mapping")
    allowed = {"preset", *_FIELDS, *_CHOICES, *_TEXT}
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise ConfigError(f"{where}.{unknown[0]}: unknown key, expected one of "
                          f"{', '.join(sorted(allowed))}")
    base = preset(d.get("preset", "paper"))
    changes: dict[str, Any] = {}
    for key, spec in _FIELDS.items():
        if key in d:
            v = d[key]
            if v is None and spec.get("optional"):
                changes[key] = None
            else:
                changes[key] = number(v, f"{where}.{key}", spec["lo"], spec["hi"],
                                      integer=spec.get("integer", False))
    for key, choices in _CHOICES.items():
        if key in d:
            if d[key] not in choices:
                raise ConfigError(f"{where}.{key} = {d[key]!r}: expected one of "
                                  f"{', '.join(choices)}")
            changes[key] = d[key]
    for key in _TEXT:
        if key in d:
            changes[key] = str(d[key])
    if changes:
        changes.setdefault("name", f"{base.name}+custom")
    return replace(base, **changes)
