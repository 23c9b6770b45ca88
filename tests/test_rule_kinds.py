"""Rules as data: each rule kind is one object, each Regulations field declared once, and the
DP plans a restart deduction with the very function the simulator applies."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest

from fe_strategy_ros.core import race_rules, rule_kinds
from fe_strategy_ros.core.race import simulate
from fe_strategy_ros.core.regulations import (
    PRESETS,
    Regulations,
    RuleEvent,
    regulations_from_dict,
)
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.solvers.dp.regulated import lap_plan, nominal_clock
from fe_strategy_ros.strategies.baseline import EvenSpreadStrategy

TRACK = load_track("marrakesh")
SCEN = Scenario(30.0, ((10, 3),))


class FlatPerPeriod(rule_kinds.FullMinutesAtRestart):
    """A new energy rule kind: 2 kWh at every restart, however long the period."""

    name = "flat_per_period"

    def at_restart(self, rate, period_s, clock_s, cutoff_s, ending, race_over):
        apply = np.asarray(ending) & ~np.asarray(race_over)
        return np.where(apply, 2.0, 0.0), np.where(apply, RuleEvent.DEDUCTED, 0)


def _race(regs: Regulations):
    batch = ScenarioBatch.from_scenarios([SCEN], race_rules.horizon_laps(TRACK, regs))
    return simulate(TRACK, batch, EvenSpreadStrategy(), regulations=regs)


def test_every_settable_field_is_declared_once_on_the_dataclass():
    settable = {f.name for f in fields(Regulations)} - {"name", "car_model"}
    with pytest.raises(ConfigError) as err:
        regulations_from_dict({"nope": 1})
    listed = str(err.value).split("expected one of ")[1].split(", ")
    assert set(listed) == settable | {"preset"}
    assert regulations_from_dict({"preset": "s6", "extra_laps": 0}).extra_laps == 0
    with pytest.raises(ConfigError, match=r"^regulations\.extra_laps = 11: out of range, "
                                          r"expected an integer in \[0, 10\]"):
        regulations_from_dict({"extra_laps": 11})


def test_each_preset_selects_its_kind_objects():
    kinds = {name: (PRESETS[name].length.name, PRESETS[name].energy.name)
             for name in ("paper", "s6", "s7", "s8", "gen3")}
    assert kinds == {"paper": ("fixed_laps", "per_neutralised_lap"),
                     "s6": ("timed", "full_minutes_at_restart"),
                     "s7": ("timed", "full_minutes_at_restart"),
                     "s8": ("timed", "none"), "gen3": ("laps_plus_neutralised", "none")}
    assert isinstance(PRESETS["s6"].length, rule_kinds.Timed)


def test_a_new_energy_rule_is_one_object_and_reaches_simulator_and_dp(monkeypatch):
    with pytest.raises(ConfigError, match="energy_rule = 'flat_per_period': expected one of "
                                          "per_neutralised_lap, full_minutes_at_restart, none"):
        regulations_from_dict({"preset": "s6", "energy_rule": "flat_per_period"})
    monkeypatch.setitem(rule_kinds.ENERGY_RULES, "flat_per_period", FlatPerPeriod())
    regs = regulations_from_dict({"preset": "s6", "energy_rule": "flat_per_period"})
    log = _race(regs)
    assert log.deduction_kwh[0, 11] == 2.0 and log.deduction_kwh[0].sum() == 2.0
    assert log.rule_events[0, 11] & RuleEvent.DEDUCTED
    n = int(log.laps_run[0])
    plan = lap_plan(TRACK, SCEN, regs, n, nominal_clock(TRACK, SCEN, regs, n))
    drive = TRACK.safety_car.drive_energy_kwh_per_lap
    assert plan.energy_kwh[9:12].tolist() == [drive, drive, drive + 2.0]


def test_dp_plan_and_simulator_share_the_restart_rule(monkeypatch):
    """Doubling the s6 restart rule doubles both the simulator's deduction and the DP's."""
    regs = PRESETS["s6"]
    n = 34
    before = lap_plan(TRACK, SCEN, regs, n, nominal_clock(TRACK, SCEN, regs, n)).energy_kwh
    ded_before = _race(regs).deduction_kwh[0, 11]
    assert ded_before == 5.0  # 3 SC laps of 112.91 s = 5.6 min: 5 full minutes at 1 kWh
    orig = rule_kinds.FullMinutesAtRestart.at_restart

    def doubled(self, *args):
        ded, ev = orig(self, *args)
        return 2 * ded, ev

    monkeypatch.setattr(rule_kinds.FullMinutesAtRestart, "at_restart", doubled)
    after = lap_plan(TRACK, SCEN, regs, n, nominal_clock(TRACK, SCEN, regs, n)).energy_kwh
    assert after[11] - before[11] == ded_before
    assert np.array_equal(np.delete(after, 11), np.delete(before, 11))
    assert _race(regs).deduction_kwh[0, 11] == 2 * ded_before
