"""The race record is declared once: the race loop, the race dict, the graph's messages and the
bag reader all follow the declaration."""

import dataclasses

import numpy as np
import pytest

from fe_strategy_ros.core import car as C
from fe_strategy_ros.core import record
from fe_strategy_ros.core.race import simulate
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.strategies.registry import make_strategy

TRACK = load_track("marrakesh")


def _race(car=None):
    b = ScenarioBatch.from_scenarios([Scenario(26.0, ((15, 3),))], TRACK.laps)
    return simulate(TRACK, b, make_strategy("baseline", TRACK), car=car)


def test_every_declared_series_is_in_the_log_and_the_race_dict():
    log = _race()
    race = log.race(0)
    n = race["laps_run"]
    for s in record.SERIES:
        assert log.series[s.name].shape == (1, s.length(log.lap_time_s.shape[1]))
        if s.name not in record.NOT_IN_DICT:
            assert len(race[s.name]) == s.length(n), s.name
            assert all(type(v) is {"float": float, "int": int, "bool": bool}[s.dtype]
                       for v in race[s.name]), s.name


def test_recorded_series_round_trip_through_the_graphs_messages():
    pytest.importorskip("fe_strategy_msgs")
    from fe_strategy_ros.io.messages import GROUND_TRUTH
    from fe_strategy_ros.io.race_messages import race_from_messages, race_to_messages

    car = C.draw(C.load_profile("typical"), [4], TRACK.laps, 2)
    race = _race(car).race(0)
    race["t0_c"] = 26.0
    msgs = race_to_messages(TRACK, race, "baseline", 10**18)
    assert any(t == GROUND_TRUTH for t, _m, _s in msgs)
    back = race_from_messages([(("/" + t).replace("//", "/"), m, s) for t, m, s in msgs])
    for s in record.RECORDED:
        np.testing.assert_allclose(back[s.name], race[s.name], rtol=0, atol=1e-12,
                                   err_msg=s.name)
    assert back["soc"] != back["soc_reported"]  # truth and report kept apart


def test_a_new_series_follows_from_its_declaration(monkeypatch):
    """One declared line for a quantity the plant state already has (the reported T0): logged,
    in the race dict, sent in CarState and read back from a recording with no other edit."""
    pytest.importorskip("fe_strategy_msgs")
    from fe_strategy_ros.io import race_messages

    extra = record.Series("t0_reported_c", "C", record.STATE, "float", "battery_temp_start_c",
                          "T0 as the car reports it", ("reported", "battery_temp_start_c"))
    series = (*record.SERIES, extra)
    monkeypatch.setattr(record, "SERIES", series)
    monkeypatch.setattr(record, "STATE_SERIES", tuple(s for s in series
                                                      if s.per == record.STATE))
    monkeypatch.setattr(record, "RECORDED", tuple(s for s in series if s.msg))
    race = _race().race(0)
    assert race["t0_reported_c"] == [26.0] * (race["laps_run"] + 1)
    msgs = race_messages.race_to_messages(TRACK, race, "baseline", 0)
    back = race_messages.race_from_messages([("/" + t, m, s) for t, m, s in msgs])
    assert back["t0_reported_c"] == race["t0_reported_c"]


def test_series_names_carry_units_and_sources_exist():
    from fe_strategy_ros.core.lap import Lap
    from fe_strategy_ros.core.plant import Command, LapResult, PlantState

    fields = {"truth": PlantState, "reported": PlantState, "applied": Command,
              "result": LapResult, "lap": Lap}
    for s in record.SERIES:
        kind, attr = s.source
        if kind == "run":
            continue
        assert attr in {f.name for f in dataclasses.fields(fields[kind])}, s.name
        if s.unit not in ("-",):
            assert s.name.endswith(("_kwh", "_s", "_c")), s.name
