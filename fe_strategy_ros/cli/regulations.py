"""``fe-strategy regulations``: the DP and the strategists under each race format."""

from __future__ import annotations

import sys

import numpy as np

from fe_strategy_ros.cli.args import HelpFormatter
from fe_strategy_ros.cli.car_args import add_car_args, study_car
from fe_strategy_ros.core import resources
from fe_strategy_ros.core.regulations import PRESETS, for_track
from fe_strategy_ros.core.scenarios import paper_scenarios, valencia_like_scenarios
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.core.validation import ConfigError, load_yaml_text
from fe_strategy_ros.io.files import check_writable, output_set, write_json, write_text

SETS = ("paper12", "valencia", "random")
DEFAULT_TRACK = {"paper12": resources.DEFAULT_TRACK, "valencia": "valencia_synthetic",
                 "random": resources.DEFAULT_TRACK}


def register(sub) -> None:
    from fe_strategy_ros.strategies import registry

    p = sub.add_parser(
        "regulations", formatter_class=HelpFormatter,
        help="DP optimum and strategists under each race format (paper, s6, s7, s8, gen3)",
        description="Solve the clairvoyant DP (mu_SC = 1) of every scenario of a set under "
                    "each preset, run the strategists on the same races, and write "
                    "DIR/SET.json and DIR/SET.md (see docs/regulations.md).")
    p.add_argument("--scenarios", choices=SETS, default="paper12",
                   help="paper12 = Table 3's 12; valencia = the Valencia-2021-like stress set; "
                        "random = N seeded random scenarios (25 %% of periods FCY)")
    p.add_argument("--track", default=None,
                   help="track (default: marrakesh; valencia_synthetic for --scenarios valencia)")
    p.add_argument("--presets", default="paper,s6", help="comma-separated presets")
    p.add_argument("--strategists", default=None,
                   help="comma-separated strategists run on every race of the set, each "
                        "against the DP reference (default: the registry's set of this "
                        f"study, {','.join(registry.default_set('regulations'))})")
    p.add_argument("--n", type=int, default=40, help="random scenarios")
    p.add_argument("--seed", type=int, default=0, help="seed of the random scenarios")
    p.add_argument("--grid", default="paper", help="DP grid of the references")
    add_car_args(p, study=True)
    p.add_argument("--set", action="append", default=[], metavar="NAME.KEY=VALUE",
                   help="strategist option, repeatable, e.g. dp_policy.reserve_sc_laps=4")
    p.add_argument("--tag", default="", help="suffix of the output files (SET-TAG.json)")
    p.add_argument("--out", default="out/regulations", metavar="DIR",
                   help="output folder (DIR/SET.json and DIR/SET.md)")
    p.set_defaults(func=run)


def run(args) -> int:
    from tqdm import tqdm

    from fe_strategy_ros.strategies import registry
    from fe_strategy_ros.studies import regulations as study

    presets = [s.strip() for s in args.presets.split(",") if s.strip()]
    for name in presets:
        if name not in PRESETS:
            raise ConfigError(f"--presets {name!r}: expected names from {', '.join(PRESETS)}")
    if args.n < 1:
        raise ConfigError(f"--n = {args.n}: expected an integer >= 1")
    stem = args.scenarios + (f"-{args.tag}" if args.tag else "")
    out = check_writable(args.out, "--out", folder=True, members=(f"{stem}.json", f"{stem}.md"))
    track = load_track(args.track or DEFAULT_TRACK[args.scenarios])
    profile, car_seed = study_car(args, track)  # a bad profile: exit 2 naming the field
    if args.scenarios == "paper12":
        scens = paper_scenarios()
    elif args.scenarios == "valencia":
        scens = valencia_like_scenarios()
    else:
        scens = study.random_scenarios(track, args.n, np.random.default_rng(args.seed))
    names = (registry.default_set("regulations") if args.strategists is None
             else [s.strip() for s in args.strategists.split(",") if s.strip()])
    opts = _options(args.set)
    rules = {name: for_track(name, track.regulations) for name in presets}
    cars = study.race_cars(track, list(rules.values()), profile, len(scens), car_seed)
    report = {}
    for name, regs in rules.items():
        report[name] = study.run_preset(
            track, regs, scens, names, args.grid, opts,
            progress=lambda it, n=name: tqdm(it, desc=f"DP {n}", unit="race"), car=cars)
        for strategist, notes in report[name].get("warnings", {}).items():
            for note in dict.fromkeys(notes):  # tables of another format: said on the console
                print(f"fe-strategy regulations: warning: {name}: {strategist}: {note}",
                      file=sys.stderr, flush=True)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"track": track.name, "scenarios": args.scenarios, "n": len(scens),
            "seed": args.seed if args.scenarios == "random" else None, "grid": args.grid,
            "command": "fe-strategy regulations " + " ".join(
                f"--{k} {v}" for k, v in (("scenarios", args.scenarios), ("presets", args.presets),
                                          ("track", track.name), ("n", args.n),
                                          ("seed", args.seed)))
            + "".join(f" --set {x}" for x in args.set) + (f" --tag {args.tag}" if args.tag else "")}
    meta["options"] = opts
    if cars is not None:  # which car every figure is on
        meta.update(_car_meta(args, profile, car_seed, meta["command"]))
    md = study.markdown(report, f"{args.scenarios} on {track.name} ({len(scens)} races)",
                        meta.get("car"))
    if args.scenarios == "paper12" and len(presets) >= 2:
        md += "\n" + study.per_scenario_table(report, presets[0], presets[1], names)
    with output_set(out, (f"{stem}.json", f"{stem}.md")) as tmp:  # one set: both or neither
        write_json(tmp[f"{stem}.json"], {"meta": meta, "presets": report})
        write_text(tmp[f"{stem}.md"], md)
    print(md)
    print(f"wrote {out}/{stem}.json, {stem}.md")
    return 0


def _car_meta(args, profile, car_seed: int, command: str) -> dict:
    from fe_strategy_ros.core.car import car_record

    return {"car": car_record(profile, car_seed, args.car_set),
            "reference": "ex-post clairvoyant DP of each race's real car (SC laps, biases and "
                         "every lap's disturbance known), mu_SC = 1",
            "command": command + f" --car {args.car}" + "".join(
                f" --car-set {x}" for x in args.car_set) + f" --car-seed {car_seed}"}


def _options(items: list[str]) -> dict[str, dict]:
    opts: dict[str, dict] = {}
    for item in items:
        try:
            key, value = item.split("=", 1)
            name, opt = key.split(".", 1)
        except ValueError:
            raise ConfigError(f"--set {item!r}: expected NAME.KEY=VALUE") from None
        opts.setdefault(name, {})[opt] = load_yaml_text(value, f"--set {item!r}")
    return opts
