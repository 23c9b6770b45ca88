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
