"""The robustness study: every race has its own car whatever the backend, the bound finishes
what can be finished and no strategist beats it, unfinished races are counted."""

import json
import subprocess
import sys

import pytest

from fe_strategy_ros.core import car as C
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.studies.backend import LocalBackend
from fe_strategy_ros.studies.robustness import markdown_table, run_robustness

TRACK = load_track("marrakesh")
GRID = "5,50,5,3"


@pytest.fixture(scope="module")
def cars():
    return {"exact": C.load_profile("exact"),
            "plus3": C.load_profile("exact", ["energy_bias=0.03"]),
            "typical": C.load_profile("typical")}


def test_report_counts_every_finishable_race_and_nobody_beats_the_bound(cars):
    rep = run_robustness(TRACK, 6, 4, cars, ["baseline", "sdp"], grid=GRID, workers=1)
    for label, res in rep["results"].items():
        for name, r in res["strategists"].items():
            assert r["finishable"] == res["finishable"]
            assert r["finished"] + r["unfinished"] == r["finishable"], (label, name)
            assert r["unfinished"] >= r["unfinished_energy"]
            if r["finished"]:
                assert r["mean_gap_pct"] >= -1e-6, (label, name)  # the bound is a bound
    # a car drawing 3 % more every lap: the model-trusting baseline runs flat in every race;
    # learning it, it leaves no more unfinished than on the model's car (its SC blind spot)
    res = rep["results"]
    assert res["plus3"]["strategists"]["baseline"]["unfinished"] <= \
        res["exact"]["strategists"]["baseline"]["unfinished"] + 1
    assert "loss_vs_exact_pct" in rep["results"]["typical"]["strategists"]["sdp"]
    # a car the same in every race is bounded per SC mask, a drawn one per race
    assert res["plus3"]["bound_passes"].startswith("one backward pass per SC mask")
    assert res["typical"]["bound_passes"] == "one backward pass per race"
    assert "Bounds shared by SC mask" in markdown_table(rep)
    # speed per car case (its bounds and strategists); the model's car is the Monte Carlo's work
    t = rep["timing"]
    for label in cars:
        case_s = t[f"{label}_bounds_s"] + t[f"{label}_baseline_s"] + t[f"{label}_sdp_s"]
        assert t["case_races_per_s"][label] == 6 / case_s
    assert t["montecarlo_races_per_s"] == t["case_races_per_s"]["exact"]
    assert f"the model's car) {t['montecarlo_races_per_s']:.1f}." in markdown_table(rep)


def test_same_seed_same_report_on_one_or_two_workers(cars):
    one = {"exact": cars["exact"], "typical": cars["typical"]}
    a = run_robustness(TRACK, 4, 9, one, ["baseline"], grid=GRID, workers=1)
    with LocalBackend(2) as backend:
        b = run_robustness(TRACK, 4, 9, one, ["baseline"], grid=GRID, backend=backend)
    assert json.dumps(a["results"], sort_keys=True) == json.dumps(b["results"], sort_keys=True)


def test_cli_refuses_a_bad_car_before_any_work(tmp_path):
    for bad, field in (("exact+sigma_e=-1", "sigma_e = -1.0"), ("nope", "car = 'nope'"),
                       ("exact+energy_bias=0.3", "energy_bias = 0.3")):
        proc = subprocess.run(
            [sys.executable, "-m", "fe_strategy_ros.cli.main", "robustness", "--cars", bad,
             "--n", "2", "--out", str(tmp_path / "o")], capture_output=True, text=True,
            timeout=60)
        assert proc.returncode == 2 and field in proc.stderr, proc.stderr
        assert "Traceback" not in proc.stderr and not (tmp_path / "o").exists()


def test_sdp_frontier_races_every_point_under_every_sc_law():
    from fe_strategy_ros.studies.sdp_frontier import by_point, frontier

    cautious = {"max_sc_laps": 10, "penalty_s": 30000.0}
    pts = [("--point", {}), ("--point", cautious)]
    with LocalBackend(1) as backend:
        rep = frontier(TRACK, 8, 3, pts, grid=GRID, backend=backend, sc_laws=("mc", "long_late"))
    assert [(r["sc_law"], r["label"]) for r in rep["rows"]] == [
        ("mc", "defaults"), ("mc", "max_sc_laps=10, penalty_s=30000"),
        ("long_late", "defaults"), ("long_late", "max_sc_laps=10, penalty_s=30000")]
    for r in rep["rows"]:  # each law on its own draw; a row says every lever's value
        assert r["finishable"] + rep["impossible_by_law"][r["sc_law"]] == 8
        assert r["penalty_s"] == (30000.0 if r["label"] != "defaults" else 3000.0)
        assert r["max_sc_laps"] == (10 if r["label"] != "defaults" else 6)
    default, careful = by_point(rep)
    # the cautious SDP pays under the law it plans with and leaves no more unfinished elsewhere
    assert careful["mc"]["mean_gap_pct"] > default["mc"]["mean_gap_pct"]
    assert careful["long_late"]["unfinished"] <= default["long_late"]["unfinished"]
    with pytest.raises(ValueError, match="sc_laws"):
        frontier(TRACK, 2, 3, pts, grid=GRID, backend=backend, sc_laws=("nosuch",))
