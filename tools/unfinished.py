"""Unfinished of the finishable races of one strategist on one car, without a bound per race.

Usage: bash tools/dev.sh run python tools/unfinished.py STRATEGIST CAR N SEED [--sc-law LAW]
e.g.   ... sdp exact+sigma_e=0.02 10000 2

The robustness study's races and cars (`fe-strategy robustness --n N --seed SEED --cars CAR`:
the same SC law, race i on the car of (SEED, i)), the strategist with its default options. A
race the strategist finishes is finishable (the ex-post bound finishes whatever anyone can), so
only the races it does not finish need their bound: finishable = finished + those the bound
finishes, exactly the study's count, at the cost of the strategist's runs and a few hundred
bounds (docs/robustness.md, "Single causes"). It gives counts, not gaps. Prints one line per
unfinished finishable race and a summary; ``--json FILE`` writes them too.
"""

import argparse
import json
import os
import sys

import numpy as np

from fe_strategy_ros.core import car as car_model
from fe_strategy_ros.core.race import simulate
from fe_strategy_ros.core.scenarios import ScenarioBatch
from fe_strategy_ros.core.scenarios import sc_law as sc_law_named
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.solvers.dp import DPGrid
from fe_strategy_ros.strategies import registry
from fe_strategy_ros.studies.backend import LocalBackend
from fe_strategy_ros.studies.montecarlo import build_cached, car_bounds, draw_cars
from fe_strategy_ros.studies.robustness import scenarios

CHUNK = 500  # races per strategist batch


def count(name: str, car: str, n: int, seed: int, sc_law: str = "mc") -> dict:
    track = load_track("marrakesh")
    base, *sets = car.split("+")
    prof = car_model.load_profile(base, sets or None, track=track.name, field="car")
    if name not in registry.names():
        raise ConfigError(f"strategist = {name!r}: expected one of {', '.join(registry.names())}")
    sc_law_named(sc_law)  # an unknown law: ConfigError naming --sc-law
    if n < 1:
        raise ConfigError(f"N = {n}: expected a positive number of races")
    scen = scenarios(track, n, seed, sc_law)
    strat = build_cached(name, track, {})
    out: list[tuple[int, str]] = []
    for lo in range(0, n, CHUNK):
        ids = list(range(lo, min(lo + CHUNK, n)))
        log = simulate(track, ScenarioBatch.from_scenarios(scen[lo:lo + CHUNK], track.laps),
                       strat, car=draw_cars(prof, ids, track, seed))
        out += [(ids[j], log.reasons[j]) for j in np.flatnonzero(~log.feasible)]
    bad = []
    if out:
        with LocalBackend(2) as backend:
            bd = car_bounds(track, [scen[i] for i in (i for i, _ in out)], [i for i, _ in out],
                            prof, seed, DPGrid.parse("paper"), backend)
        ok = bd["feasible"]
        bad = [{"race": i, "why": why, "sc_periods": [list(p) for p in scen[i].sc_periods],
                "t0_c": scen[i].t0_c} for j, (i, why) in enumerate(out) if ok[j]]
    finishable = n - len(out) + len(bad)
    energy = sum("SOC" in b["why"] for b in bad)
    return {"strategist": name, "car": car, "n": n, "seed": seed, "sc_law": sc_law,
            "finishable": finishable, "unfinished": len(bad), "unfinished_energy": energy,
            "unfinished_temperature": len(bad) - energy,
            "unfinished_pct": 100.0 * len(bad) / finishable if finishable else float("nan"),
            "races": bad}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("strategist")
    p.add_argument("car", help="a profile with optional +KEY=VALUE overrides, as --cars takes")
    p.add_argument("n", type=int)
    p.add_argument("seed", type=int)
    p.add_argument("--sc-law", default="mc")
    p.add_argument("--json", help="write the result here as well")
    a = p.parse_args(argv)
    try:
        r = count(a.strategist, a.car, a.n, a.seed, a.sc_law)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for b in r["races"]:
        print(f"  race {b['race']}: {b['why'][:60]}; SC {b['sc_periods']}")
    print(f"{r['strategist']} on {r['car']} ({r['sc_law']}, N = {r['n']}, seed {r['seed']}): "
          f"{r['unfinished']} of {r['finishable']} finishable unfinished "
          f"({r['unfinished_pct']:.2f} %; energy {r['unfinished_energy']}, temperature "
          f"{r['unfinished_temperature']})")
    if a.json:
        with open(a.json + ".tmp", "w") as f:
            json.dump(r, f, indent=1)
        os.replace(a.json + ".tmp", a.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
