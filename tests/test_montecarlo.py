"""Monte Carlo report: reproducible for a seed, well-formed."""

import json
import struct

import pytest

from fe_strategy_ros.cli.main import main
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.studies.montecarlo import markdown_table, run_montecarlo


def test_same_seed_same_report():
    track = load_track("marrakesh")
    kw = dict(n=5, strategists=["baseline", "dp_policy"], grid="coarse", workers=1,
              strategy_options={"dp_policy": {"grid": "coarse"}})
    a = run_montecarlo(track, seed=3, **kw)
    b = run_montecarlo(track, seed=3, **kw)
    c = run_montecarlo(track, seed=4, **kw)
    a.pop("timing"), b.pop("timing"), c.pop("timing")
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    assert a["scenarios"] != c["scenarios"]
    r = a["results"]["dp_policy"]["paper"]
    assert r["scenarios"] == 12 and len(r["gaps_pct"]) == 12
    assert "| dp_policy | paper (12) |" in markdown_table(a)
    assert r["finished"] + r["violations"] == 12
    # another SC law: its own draw of the random races (the paper's 12 as published)
    from fe_strategy_ros.studies.robustness import scenarios

    d = run_montecarlo(track, seed=3, sc_law="long_late", **kw)
    assert d["sc_law"] == "long_late" and a["sc_law"] == "mc"
    assert d["scenarios"]["random"] == [
        {"t0_c": x.t0_c, "sc_periods": [list(p) for p in x.sc_periods]}
        for x in scenarios(track, 5, 3, "long_late")] != a["scenarios"]["random"]
    assert d["scenarios"]["paper"] == a["scenarios"]["paper"]
    assert "SC law long_late" in markdown_table(d) and "SC law" not in markdown_table(a)


def test_cli_writes_json_markdown_and_png(tmp_path):
    """The files are the study's report, its table and a plot; the numbers are seed 1's for
    the even spread on the model's car (learn_car=false: the strategist itself)."""
    rc = main(["montecarlo", "--n", "3", "--seed", "1", "--strategists", "baseline",
               "--set", "baseline.learn_car=false",
               "--grid", "coarse", "--workers", "1", "--out", str(tmp_path)])
    assert rc == 0
    report = json.loads((tmp_path / "montecarlo.json").read_text())
    assert (tmp_path / "montecarlo.md").read_text().rstrip("\n") == \
        markdown_table(report).rstrip("\n")
    r = report["results"]["baseline"]
    assert (r["random"]["scenarios"], r["random"]["finished"], r["paper"]["finished"]) == \
        (3, 2, 12)
    assert r["random"]["feasible"] == [False, True, True]
    assert r["random"]["penalised_mean_gap_pct"] == pytest.approx(3.4168438014664027, rel=1e-9)
    assert r["random"]["gaps_pct"] == pytest.approx(
        [-0.11971756343655303, 0.12792280516241183, 0.12260859923679658], rel=1e-9)
    png = (tmp_path / "montecarlo.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert struct.unpack(">II", png[16:24]) == (935, 528)  # width, height [px]


def test_several_tracks_in_one_call_each_get_their_report_and_bad_ones_stop_all(tmp_path):
    """--tracks: one report per track in OUT/<track>/, the same as a one-track run; every track
    is checked before any work (A-ECMS tables bound to Marrakesh refuse the street track)."""
    import json

    from fe_strategy_ros.cli.main import main

    common = ["montecarlo", "--n", "6", "--seed", "3", "--strategists", "baseline,dp_policy",
              "--grid", "coarse", "--workers", "1"]
    assert main([*common, "--tracks", "marrakesh,synthetic_street",
                 "--out", str(tmp_path / "many")]) == 0
    assert main([*common, "--track", "synthetic_street", "--out", str(tmp_path / "one")]) == 0
    many = json.loads((tmp_path / "many" / "synthetic_street" / "montecarlo.json").read_text())
    one = json.loads((tmp_path / "one" / "montecarlo.json").read_text())
    assert many["track"] == "synthetic_street" and many["results"] == one["results"]
    assert (tmp_path / "many" / "marrakesh" / "montecarlo.md").is_file()
    bad = ["montecarlo", "--n", "6", "--tracks", "marrakesh,synthetic_street",
           "--out", str(tmp_path / "bad")]
    assert main(bad) == 2 and not (tmp_path / "bad").exists()


def _outputs(folder):
    """The JSON without its timings, the table without its wall-time line, the PNG."""
    report = json.loads((folder / "montecarlo.json").read_text())
    report.pop("timing")
    md = [line for line in (folder / "montecarlo.md").read_text().splitlines()
          if not line.startswith("Wall time")]
    return report, md, (folder / "montecarlo.png").read_bytes()


def test_the_default_car_is_the_model_and_leaves_every_output_as_it_was(tmp_path):
    """--car exact (the default), with any car seed or an override that changes nothing, gives
    the report, table and plot of a run without car flags, byte for byte (the pinned numbers
    of test_cli_writes_json_markdown_and_png are that run's)."""
    common = ["montecarlo", "--n", "3", "--seed", "1", "--strategists", "baseline",
              "--set", "baseline.learn_car=false", "--grid", "coarse", "--workers", "1"]
    runs = {"plain": [], "exact": ["--car", "exact", "--car-seed", "9"],
            "zero": ["--car-set", "energy_bias=0", "--car-set", "sigma_e=0"]}
    for name, extra in runs.items():
        assert main([*common, *extra, "--out", str(tmp_path / name)]) == 0
    plain = _outputs(tmp_path / "plain")
    assert "car" not in plain[0] and not any("Car:" in line for line in plain[1])
    assert plain[0]["results"]["baseline"]["random"]["gaps_pct"] == pytest.approx(
        [-0.11971756343655303, 0.12792280516241183, 0.12260859923679658], rel=1e-9)
    for name in ("exact", "zero"):
        assert _outputs(tmp_path / name) == plain, name


def test_a_drawn_car_races_the_robustness_studys_cars_against_their_ex_post_bound():
    """On a typical car, race i runs on the car of (car seed, i), the same car and bound as
    the robustness study of that seed (its counts and gaps equal), whatever the workers; the
    report says which car and splits the unfinished by energy / temperature."""
    from fe_strategy_ros.core.car import load_profile
    from fe_strategy_ros.studies.backend import LocalBackend
    from fe_strategy_ros.studies.robustness import run_robustness

    track, grid, typical = load_track("marrakesh"), "5,50,5,3", load_profile("typical")
    # without its SC reserve, so that some race runs flat and the unfinished counts are tested
    opts = {"baseline": {"sc_reserve_quantile": 0.0}}
    kw = dict(n=6, seed=4, strategists=["baseline"], grid=grid, strategy_options=opts)
    mc = run_montecarlo(track, **kw, workers=1, car=typical, car_seed=4)
    rob = run_robustness(track, 6, 4, {"typical": typical}, ["baseline"], grid=grid,
                         workers=1, strategy_options=opts
                         )["results"]["typical"]["strategists"]["baseline"]
    r = mc["results"]["baseline"]["random"]
    assert (r["scenarios"], r["finished"], r["violations"], r["violations_energy"],
            r["violations_temperature"]) == (rob["finishable"], rob["finished"],
                                             rob["unfinished"], rob["unfinished_energy"],
                                             rob["unfinished_temperature"])
    assert r["violations"] >= 1  # an SC runs the reserve-less plan of some race flat
    assert r["mean_gap_pct"] == pytest.approx(rob["mean_gap_pct"], rel=1e-12)
    assert mc["car"]["profile"] == "typical" and mc["car"]["seed"] == 4
    assert mc["reference"].startswith("ex-post")
    exact = run_montecarlo(track, **kw, workers=1)
    assert mc["dp_race_time_s"]["random"] != exact["dp_race_time_s"]["random"]
    with LocalBackend(2) as backend:
        two = run_montecarlo(track, **kw, backend=backend, car=typical, car_seed=4)
    mc.pop("timing"), two.pop("timing")
    assert json.dumps(two, sort_keys=True) == json.dumps(mc, sort_keys=True)
    md = markdown_table(mc)
    assert "Car: **typical** (overrides: none; car seed 4)" in md
    assert "DNF (energy / temp.)" in md


@pytest.mark.parametrize("flags, field", [
    (["--car", "nope"], "car = 'nope'"),
    (["--car", "typical", "--car-set", "sigma_e=-1"], "sigma_e = -1.0"),
    (["--car-set", "energy_bias=0.3"], "energy_bias = 0.3"),
    (["--car-set", "colour=red"], "car-set.colour: unknown key"),
])
def test_a_bad_car_exits_2_naming_the_field_before_any_work(tmp_path, capsys, flags, field):
    out = tmp_path / "o"
    assert main(["montecarlo", "--n", "2", *flags, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert field in err and "Traceback" not in err and not out.exists()
