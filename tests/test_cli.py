"""The offline CLI: simulate, dp, dp-sweep; --help everywhere; errors name the field."""

import csv
import json
import struct

import pytest

from fe_strategy_ros.cli.main import build_parser, main
from fe_strategy_ros.core import record

PER_LAP = tuple(s.name for s in record.SERIES if s.name not in record.NOT_IN_DICT)


def test_every_subcommand_has_help(capsys):
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert {"simulate", "dp", "dp-sweep", "fit", "bench", "montecarlo"} <= set(sub.choices)
    for name in sub.choices:
        assert main([name, "--help"]) == 0
        assert "usage: fe-strategy" in capsys.readouterr().out


def test_simulate_json(tmp_path):
    out = tmp_path / "race.json"
    rc = main(["simulate", "--t0", "26", "--sc", "15:3", "--json", str(out), "--quiet"])
    race = json.loads(out.read_text())
    assert rc == 0 and race["feasible"] is True
    assert race["race_time_s"] == pytest.approx(sum(race["lap_time_s"]))
    for key in PER_LAP:
        assert key in race
    assert len(race["soc"]) == 36 and len(race["lap_time_s"]) == 35
    assert race["safety_car"][14:17] == [True, True, True]


def test_dp_writes_result_png_and_mcap(tmp_path):
    rc = main(["dp", "--t0", "30", "--sc", "15:3", "--grid", "coarse", "--out", str(tmp_path),
               "--quiet"])
    assert rc == 0
    res = json.loads((tmp_path / "result.json").read_text())
    for key in ("race_time_s", "weighted_cost_s", "feasible", "compute_time_s", "grid", *PER_LAP):
        assert key in res
    assert res["grid"] == {"n_be": 11, "n_soc": 110, "n_temp": 21, "n_tm": 5}
    assert (tmp_path / "race.png").stat().st_size > 0
    from fe_strategy_ros.io.bag import read_mcap_messages

    msgs = read_mcap_messages(tmp_path / "race")  # a rosbag2 bag directory
    assert (tmp_path / "race" / "metadata.yaml").is_file()
    states = [m for topic, m, _ in msgs if topic.endswith("car_state")]
    commands = [m for topic, m, _ in msgs if topic.endswith("strategy_command")]
    assert len(states) == 36 and len(commands) == 35  # the grid state + one per lap
    assert states[-1].race_time_s == pytest.approx(res["race_time_s"])
    assert [c.be_lap_kwh for c in commands] == pytest.approx(res["be_lap_kwh"])


def test_dp_infeasible_exit_code_and_reason(tmp_path, capsys):
    rc = main(["dp", "--t0", "26", "--sc", "2:12", "--sc", "18:12", "--grid", "coarse",
               "--out", str(tmp_path)])
    assert rc == 1
    err = capsys.readouterr().err
    assert "SOC(N) > 0 is impossible" in err and "nothing written" in err
    assert not (tmp_path / "result.json").exists()


def test_dp_sweep(tmp_path):
    rc = main(["dp-sweep", "--be-points", "6", "--temp-points", "11,21", "--out", str(tmp_path)])
    assert rc == 0
    rows = list(csv.DictReader((tmp_path / "sweep.csv").open()))
    assert list(rows[0]) == ["n_be", "n_soc", "n_temp", "n_tm", "feasible", "race_time_s",
                             "weighted_cost_s", "compute_time_s"]
    assert [(r["n_be"], r["n_soc"], r["n_temp"], r["n_tm"], r["feasible"]) for r in rows] == \
        [("6", "60", "11", "3", "True"), ("6", "60", "21", "5", "True")]
    for r in rows:  # the default SC 15:3 at T0 = 30 C: both T grids find the same optimum
        assert float(r["race_time_s"]) == pytest.approx(2925.1846112800013, rel=1e-12)
        assert float(r["weighted_cost_s"]) == pytest.approx(2179.3645649758, rel=1e-12)
        assert float(r["compute_time_s"]) > 0
    png = (tmp_path / "sweep.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert struct.unpack(">II", png[16:24]) == (1210, 462)  # width, height [px]


def test_bad_track_file_names_the_field(tmp_path, capsys):
    bad = tmp_path / "t.yaml"
    bad.write_text("name: x\n")
    assert main(["simulate", "--track", str(bad)]) == 2
    assert "attack_mode: missing" in capsys.readouterr().err


def test_bad_sc_argument(capsys):
    assert main(["simulate", "--sc", "15"]) == 2
    assert "START:LAPS" in capsys.readouterr().err


def test_race_prints_the_cars_truth_beside_what_was_learnt():
    """``race``'s summary: what the strategist learnt, beside the car's true biases where the
    race's JSON has them (a drawn car; its record, ``car``, comes from the plant)."""
    from fe_strategy_ros.cli.race import learnt_lines
    from fe_strategy_ros.core.track import load_track
    from fe_strategy_ros.nodes.common import race_car

    track = load_track("marrakesh")
    car, record = race_car(track, "typical", ["sigma_e=0.02"], 7)
    assert record["profile"].startswith("typical") and record["fields"]["sigma_e"] == 0.02
    assert (record["seed"], record["overrides"]) == (7, ["sigma_e=0.02"])
    assert record["energy_bias"] == float(car.energy_bias[0])
    none, exact = race_car(track, None, None, 7)
    assert none is None and exact["profile"] == "exact" and "energy_bias" not in exact
    reason = {"energy_bias_est": 0.01, "energy_bias_sd": 0.004, "heat_bias_est": 0.05,
              "heat_bias_sd": 0.02, "car_energy_margin_kwh": 0.3, "car_thermal_margin_c": 0.6}
    race = {"reasons": [reason], "soc": [1.0, 0.9], "soc_reported": [1.0, 0.9], "car": record}
    line, = learnt_lines(race)
    assert f"m = +1.00 +- 0.40 % (true {100 * record['energy_bias']:+.2f} %)" in line
    assert f"h = +5.00 +- 2.00 % (true {100 * record['heat_bias']:+.2f} %)" in line
    assert "true" not in learnt_lines({**race, "car": exact})[0]
