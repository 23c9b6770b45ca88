"""Track loader errors (each names the field and the allowed range) and scenario generation."""

import copy

import numpy as np
import pytest
import yaml

from fe_strategy_ros.core.scenarios import (
    Scenario,
    ScenarioBatch,
    ScenarioDistribution,
    paper_scenarios,
    sc_weights,
)
from fe_strategy_ros.core.track import ConfigError, load_track, resolve_track_path, track_from_dict

MARRAKESH = yaml.safe_load((resolve_track_path("marrakesh")).read_text())


def bad(mutate):
    d = copy.deepcopy(MARRAKESH)
    mutate(d)
    with pytest.raises(ConfigError) as exc:
        track_from_dict(d)
    return str(exc.value)


def test_both_shipped_tracks_load():
    m = load_track("marrakesh")
    s = load_track("synthetic_street")
    assert m.laps == 35 and m.battery_kwh == 52.0 and m.battery_temp_max_c == 58.0
    assert s.laps != m.laps and "SYNTHETIC" in s.description


def test_missing_key_is_named():
    msg = bad(lambda d: d["safety_car"].pop("cooling_c_per_lap"))
    assert "safety_car.cooling_c_per_lap" in msg and "missing" in msg


def test_wrong_type_is_named_with_range():
    msg = bad(lambda d: d.__setitem__("battery_kwh", "lots"))
    assert "battery_kwh" in msg and "wrong type" in msg and "[1, 1000]" in msg


def test_out_of_range_is_named_with_range():
    msg = bad(lambda d: d["attack_mode"].__setitem__("time_mult", 1.5))
    assert "attack_mode.time_mult = 1.5" in msg and "[0.5, 1]" in msg


def test_nan_is_named():
    msg = bad(lambda d: d["lap_time_table"]["lap_time_s"][2].__setitem__(3, float("nan")))
    assert "lap_time_table.lap_time_s[2, 3]" in msg and "not finite" in msg


def test_non_monotonic_breakpoints():
    def swap(d):
        bp = d["lap_time_table"]["be_lap_kwh"]
        bp[1], bp[2] = bp[2], bp[1]

    msg = bad(swap)
    assert "lap_time_table.be_lap_kwh" in msg and "strictly increasing" in msg


def test_table_shape_mismatch():
    msg = bad(lambda d: d["lap_time_table"]["lap_time_s"].pop())
    assert "lap_time_table.lap_time_s" in msg and "shape" in msg


def test_table_must_cover_the_control_range():
    msg = bad(lambda d: d.__setitem__("be_lap_kwh_range", [1.0, 2.0]))
    assert "be_lap_kwh_range" in msg


def test_malformed_yaml_and_missing_file(tmp_path):
    p = tmp_path / "broken.yaml"
    p.write_text("name: x\nlaps: [1, 2\n")
    with pytest.raises(ConfigError, match="malformed YAML"):
        load_track(p)
    with pytest.raises(ConfigError, match="no such file"):
        load_track(tmp_path / "nope.yaml")


def test_paper_scenarios():
    s = paper_scenarios()
    assert len(s) == 12
    assert {x.t0_c for x in s} == {22.0, 26.0, 30.0}
    assert sorted({x.sc_periods for x in s}) == [(), ((7, 3),), ((15, 3),), ((23, 3),)]
    assert Scenario(22.0, ((15, 3),)).sc_mask(35).nonzero()[0].tolist() == [14, 15, 16]


def test_sc_weights_only_before_the_first_sc():
    mask = Scenario(22.0, ((3, 2),)).sc_mask(6)
    assert sc_weights(mask, 0.5)[0].tolist() == [0.5, 0.5, 1, 1, 1, 1]
    assert sc_weights(np.zeros(4, bool), 0.5)[0].tolist() == [1, 1, 1, 1]


def test_scenario_validation_names_the_field():
    with pytest.raises(ConfigError, match=r"sc_periods\[0\].start_lap = 40"):
        Scenario(22.0, ((40, 3),)).validate(35)
    with pytest.raises(ConfigError, match="overlaps"):
        Scenario(22.0, ((5, 3), (6, 2))).validate(35)


def test_random_scenarios_are_seeded_and_follow_the_rules():
    dist = ScenarioDistribution()
    a = dist.sample(np.random.default_rng(7), 300, 35)
    b = dist.sample(np.random.default_rng(7), 300, 35)
    c = dist.sample(np.random.default_rng(8), 300, 35)
    assert a == b and a != c
    counts = np.bincount([len(s.sc_periods) for s in a], minlength=4)
    assert counts.tolist() == [126, 123, 39, 12]  # seed 7 of the 45.5/41.3/9.9/3.3 % model
    for s in a:
        s.validate(35)
        assert 20.0 <= s.t0_c <= 30.0
        for start, n in s.sc_periods:
            assert start < 35 and 2 <= n <= 8
    ScenarioBatch.from_scenarios(a, 35)
    with pytest.raises(TypeError):
        dist.sample(np.random.RandomState(0), 1, 35)
