"""Monte Carlo report: reproducible for a seed, well-formed."""

import json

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
    rc = main(["montecarlo", "--n", "3", "--seed", "1", "--strategists", "baseline",
               "--grid", "coarse", "--workers", "1", "--out", str(tmp_path)])
    assert rc == 0
    for name in ("montecarlo.json", "montecarlo.md", "montecarlo.png"):
        assert (tmp_path / name).stat().st_size > 0
