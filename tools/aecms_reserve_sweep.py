"""The A-ECMS safety layer's SC reserve per track and race format (docs/regulations.md).

Usage: bash tools/dev.sh run python tools/aecms_reserve_sweep.py TRACK N SEED PRESETS
e.g.   ... marrakesh 60 1 s6,s7,s8,gen3

For each preset, runs the shipped A-ECMS tables of TRACK with safety_sc_reserve_laps = 0..6 on
N random scenarios drawn with SEED (a training set: seed 1, not the reported sets, which are
seed 0 and the Valencia-like set) against the clairvoyant DP, and prints per reserve: races the
DP finishes that A-ECMS does not, races the DP finishes, races finished a lap down, and the mean
gap over the races finished on the DP's laps. The shipped params take the smallest reserve with
the fewest unfinished finishable races (0 where none helps). Writes
docs/results/aecms_presets/reserve_sweep_TRACK.json: the presets swept replace theirs, the
others are kept, each with the command that made it.
"""

import json
import sys
from pathlib import Path

import numpy as np

from fe_strategy_ros.core.regulations import for_track
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.io.files import write_json
from fe_strategy_ros.studies import regulations as study

RESERVES = range(0, 7)


def sweep(track, regs, scens) -> list[dict]:
    """Per reserve: the study's summary of A-ECMS (races, unfinished, laps down, gaps)."""
    dps = study.dp_references(track, regs, scens)
    rows = []
    for r in RESERVES:
        rep = study.run_preset(track, regs, scens, ["aecms"],
                               options={"aecms": {"safety_sc_reserve_laps": r}}, dps=dps)
        rows.append({"reserve": r, **rep["summary"]["aecms"],
                     "warnings": rep["warnings"]["aecms"]})
    return rows


def main(argv: list[str]) -> None:
    name, n, seed, presets = argv[0], int(argv[1]), int(argv[2]), argv[3].split(",")
    track = load_track(name)
    scens = study.random_scenarios(track, n, np.random.default_rng(seed))
    out = {}
    for p in presets:
        out[p] = sweep(track, for_track(p, track.regulations), scens)
        for row in out[p]:
            print(name, p, *(row[k] for k in ("reserve", "violations", "dp_finishable",
                                              "laps_down")),
                  f"{row['mean_gap_pct']:.3f}", flush=True)
    cmd = " ".join(["python tools/aecms_reserve_sweep.py", *argv])
    path = Path("docs/results/aecms_presets") / f"reserve_sweep_{name}.json"
    old = json.loads(path.read_text()) if path.exists() else {}
    write_json(path, {"commands": {**old.get("commands", {}), **{p: cmd for p in out}},
                      "presets": {**old.get("presets", {}), **out}})


if __name__ == "__main__":
    main(sys.argv[1:])
