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


def _declare(monkeypatch, extra: record.Series, free: str = "") -> None:
    """The record with one more series, as if declared in core/record.py (every view of the
    declaration re-derived); ``free``: a series whose CarState field the copy leaves unused."""
    series = (*(dataclasses.replace(s, msg=None) if s.name == free else s
                for s in record.SERIES), extra)
    monkeypatch.setattr(record, "SERIES", series)
    for name, view in record.views(series).items():
        monkeypatch.setattr(record, name, view)


def test_a_new_series_follows_from_its_declaration(monkeypatch):
    """One declared line for a quantity the plant state already has (the reported T0): logged,
    in the race dict, sent in CarState and read back from a recording with no other edit."""
    pytest.importorskip("fe_strategy_msgs")
    from fe_strategy_ros.io import race_messages

    _declare(monkeypatch, record.Series(
        "t0_reported_c", "C", record.STATE, "float", "battery_temp_start_c",
        "T0 as the car reports it", ("reported", "battery_temp_start_c")))
    race = _race().race(0)
    assert race["t0_reported_c"] == [26.0] * (race["laps_run"] + 1)
    msgs = race_messages.race_to_messages(TRACK, race, "baseline", 0)
    back = race_messages.race_from_messages([("/" + t, m, s) for t, m, s in msgs])
    assert back["t0_reported_c"] == race["t0_reported_c"]


def _unplotted(layout: dict) -> list[str]:
    """The plotted series with a CarState field that no Plot panel of ``layout`` draws."""
    paths = {p["value"].split(".", 1)[-1] for pid, cfg in layout["configById"].items()
             if pid.startswith("Plot!") for p in cfg.get("paths", [])
             if p["value"].startswith("/car_state")}
    return [s.name for s in record.PLOTTED if s.msg and s.msg not in paths]


def test_the_layout_plots_every_plotted_series():
    from fe_strategy_ros.nodes import race_layout

    assert _unplotted(race_layout.template()) == []


def test_a_new_lap_series_with_a_carstate_field_follows_from_its_declaration(monkeypatch):
    """One declared lap series on a CarState field no series uses (the energy each lap drew,
    on the lap time's field, freed in the copy): logged, in the race dict, sent in the
    CarState after the lap by the offline bag writer and by the live plant's lap step, read
    back from a recording, compared by the recorder, in the replay's table and the plots'
    panels, with no other edit."""
    pytest.importorskip("fe_strategy_msgs")
    from fe_strategy_ros.core import plant
    from fe_strategy_ros.core.race_session import RaceSession
    from fe_strategy_ros.io import messages, plots, race_messages
    from fe_strategy_ros.nodes import recording
    from fe_strategy_ros.studies import replay

    _declare(monkeypatch, record.Series(
        "drawn_sent_kwh", "kWh", record.LAP, "float", "last_lap_time_s", "energy drawn, sent",
        ("lap", "energy_drawn_kwh"), plot=True), free="lap_time_s")
    race = {**_race().race(0), "t0_c": 26.0}
    drawn = race["energy_drawn_kwh"]
    assert race["drawn_sent_kwh"] == drawn and drawn != race["lap_time_s"]
    msgs = race_messages.race_to_messages(TRACK, race, "baseline", 0)
    assert [m.last_lap_time_s for t, m, _s in msgs if t == "car_state"][1:] == drawn
    back = race_messages.race_from_messages([("/" + t, m, s) for t, m, s in msgs])
    assert back["drawn_sent_kwh"] == drawn
    assert recording.same_race(back, race)
    assert not recording.same_race({**back, "drawn_sent_kwh": drawn[::-1]}, race)
    row = replay.per_lap(race, race)[0]
    assert row["recorded_drawn_sent_kwh"] == drawn[0]
    assert "drawn_sent_kwh" in [key for key, _label, _state in plots._panels()]
    # the live plant: RaceSession's lap row is what its CarState after the lap sends
    session = RaceSession(TRACK, Scenario(26.0, ((15, 3),)))
    state = plant.initial_state(TRACK, 26.0)
    res = session.step(state, plant.Command.constant(1, 1.5, 1.0))
    used = float(res.state.energy_used_kwh[0])
    assert session.last_lap["drawn_sent_kwh"] == used
    msg = messages.state_to_msg(TRACK, res.state, stamp_ns=0, sc_next=False,
                                lap=session.last_lap)
    assert msg.last_lap_time_s == used


def test_a_series_on_a_new_carstate_field_fails_loudly_until_the_msg_has_it(monkeypatch):
    """A plotted series declared on a field CarState.msg does not have yet: the race runs and
    logs it; the first CarState sent names the missing field (the .msg is the file to change)
    and the layout check names the series (the Foxglove layout is the other)."""
    pytest.importorskip("fe_strategy_msgs")
    from fe_strategy_ros.io import race_messages
    from fe_strategy_ros.nodes import race_layout

    _declare(monkeypatch, record.Series(
        "deducted_lap_kwh", "kWh", record.LAP, "float", "last_deduction_kwh",
        "the rules' deduction of the lap", ("lap", "deduction_kwh"), plot=True))
    race = _race().race(0)
    assert len(race["deducted_lap_kwh"]) == race["laps_run"]
    with pytest.raises(AttributeError, match="last_deduction_kwh"):
        race_messages.race_to_messages(TRACK, race, "baseline", 0)
    assert _unplotted(race_layout.template()) == ["deducted_lap_kwh"]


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
