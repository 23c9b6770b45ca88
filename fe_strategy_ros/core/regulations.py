"""Race regulations as data (issue 12): race length, the SC/FCY energy rule and extra time.

The paper (Anselma 2022, section 3.1) fixes the race at the track's laps and spreads the
1 kWh-per-minute SC deduction over the SC laps (2.11 kWh per SC lap at Marrakesh, eq. 1 with
a constant SC lap). The Formula E rules of the seasons it belongs to were different
(issue 12, as reported in the motorsport press):

* ``s6`` (2019-20, Gen2): 45 min + 1 lap; at the restart 1 kWh per *full* minute under SC/FCY;
  nothing if the race ends neutralised.
* ``s7`` (from Monaco 2021): as s6, and nothing for a period that ends after the 40th minute.
* ``s8`` (2021-22, "Extra Time"): no deduction; 45 s added to the race per minute of
  neutralisation, nothing for neutralisation during or after the 40th minute.
* ``gen3`` (2023-): a number of laps, plus one lap per lap run under SC/FCY. The car model stays
  the track's Gen2 model: a labelled placeholder until Gen3 car data exist.

This module is data and validation only; the per-lap bookkeeping is :mod:`.race_rules`.
Assumptions where the rules are silent are listed in docs/regulations.md.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from enum import IntFlag
from typing import Any

from fe_strategy_ros.core.validation import ConfigError, number

LENGTH_RULES = ("fixed_laps", "timed", "laps_plus_neutralised")
ENERGY_RULES = ("per_neutralised_lap", "full_minutes_at_restart", "none")


class RuleEvent(IntFlag):
    """What the regulations did after a lap (per-lap bits in the race log)."""

    DEDUCTED = 1  # energy deducted at this restart (full minutes of the period just ended)
    WAIVED_RACE_ENDED = 2  # the race ended neutralised: no restart, no deduction
    WAIVED_LATE = 4  # s7: the period ended after the cut-off (40th minute): no deduction
    EXTRA_TIME = 8  # s8: time added to the race duration for the period just ended
    EXTRA_TIME_CUTOFF = 16  # s8: some of the period ran after the cut-off and earned nothing
    LAP_ADDED = 32  # gen3: this neutralised lap added a lap to the race distance
    CLOCK_EXPIRED = 64  # timed race: the leader's clock passed the race duration on this lap
    SC_LAP_ENERGY = 128  # paper rule: the deduction is part of this SC lap's energy

    @classmethod
    def describe(cls, bits: int) -> str:
        text = {
            cls.DEDUCTED: "energy deducted at the restart (full minutes neutralised)",
            cls.WAIVED_RACE_ENDED: "no deduction: the race ended neutralised",
            cls.WAIVED_LATE: "no deduction: the period ended after the cut-off",
            cls.EXTRA_TIME: "time added to the race duration (extra time)",
            cls.EXTRA_TIME_CUTOFF: "neutralisation after the extra-time cut-off earns nothing",
            cls.LAP_ADDED: "neutralised lap added to the race distance",
            cls.CLOCK_EXPIRED: "race clock expired: the next lap(s) are the last",
            cls.SC_LAP_ENERGY: "deduction drawn with the SC lap (paper rule)",
        }
        return "; ".join(v for k, v in text.items() if int(bits) & k)


@dataclass(frozen=True)
class Regulations:
    """One race format. ``None`` fields take the track's value (laps, SC deduction rate)."""

    name: str = "paper"
    length_rule: str = "fixed_laps"
    laps: int | None = None  # fixed_laps / laps_plus_neutralised: base distance [laps]
    race_duration_s: float = 2700.0  # timed: 45 min
    extra_laps: int = 1  # timed: laps after the clock expires (45 min + 1 lap)
    max_added_laps: int | None = None  # laps_plus_neutralised: cap (None: no cap)
    energy_rule: str = "per_neutralised_lap"
    deduction_kwh_per_min: float | None = None  # None: the track's safety_car value
    deduction_cutoff_s: float | None = None  # s7: 2400 (a period ending later: nothing)
    extra_time_s_per_min: float = 0.0  # s8: 45 s per full minute neutralised
    extra_time_cutoff_s: float = 2340.0  # s8: none during/after the 40th minute (from 39:00)
    leader_lap_time_s: float | None = None  # green-lap pace of the leader; None: our car
    fcy_lap_time_s: float | None = None  # FCY lap [s]; None: the SC lap (ASSUMPTION)
    car_model: str = "track"  # "track" = the track file's car; gen3 = Gen2 placeholder
    note: str = ""

    @property
    def is_paper(self) -> bool:
        """The paper's rules exactly (the code path that reproduces Table 3)."""
        return (self.length_rule == "fixed_laps" and self.energy_rule == "per_neutralised_lap"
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

_FIELDS = {
    "laps": dict(lo=1, hi=500, integer=True, optional=True),
    "race_duration_s": dict(lo=60.0, hi=36000.0),
    "extra_laps": dict(lo=0, hi=10, integer=True),
    "max_added_laps": dict(lo=0, hi=500, integer=True, optional=True),
    "deduction_kwh_per_min": dict(lo=0.0, hi=10.0, optional=True),
    "deduction_cutoff_s": dict(lo=0.0, hi=36000.0, optional=True),
    "extra_time_s_per_min": dict(lo=0.0, hi=600.0),
    "extra_time_cutoff_s": dict(lo=0.0, hi=36000.0),
    "leader_lap_time_s": dict(lo=1.0, hi=3600.0, optional=True),
    "fcy_lap_time_s": dict(lo=1.0, hi=3600.0, optional=True),
}
_CHOICES = {"length_rule": LENGTH_RULES, "energy_rule": ENERGY_RULES}
_TEXT = ("note",)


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
    if "note" in d:
        changes["note"] = str(d["note"])
    if changes:
        changes.setdefault("name", f"{base.name}+custom")
    return replace(base, **changes)
