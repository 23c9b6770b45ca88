"""``fe-strategy robustness``: every strategist on real (disturbed) cars vs the ex-post bound."""

from __future__ import annotations

from pathlib import Path

from fe_strategy_ros.cli.args import (
    HelpFormatter,
    add_backend_args,
    add_force_arg,
    add_track_arg,
    int_arg,
    policy_cost_guard,
    tqdm_bar,
)
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.io.files import check_writable, output_set, write_json, write_text

OUTPUTS = ["robustness.json", "robustness.md", "robustness.png"]


def register(sub) -> None:
    p = sub.add_parser(
        "robustness", formatter_class=HelpFormatter,
        help="strategists on real cars (config/cars/ profiles) vs the ex-post DP bound",
        description="Draws N seeded random races (SC law --sc-law), gives every race its own "
                    "real car of each --cars profile (drawn from the seed and the race index: "
                    "the same car for every strategist and backend), solves the ex-post bound "
                    "of each (the clairvoyant DP of the car as it ran, mu_SC = 1), runs every "
                    "strategist with its default options (it is not told the car) and writes "
                    "DIR/robustness.json, robustness.md and robustness.png (unfinished rate vs "
                    "mean gap per strategist and car).")
    add_track_arg(p)
    p.add_argument("--n", type=int_arg(1, 100000), default=200, help="races per car")
    p.add_argument("--seed", type=int_arg(0), default=0,
                   help="seed of the races and of every car's draws")
    p.add_argument("--cars", default="exact,typical", metavar="A,B,...",
                   help="car cases: profiles (names in config/cars/ or YAML paths), each with "
                        "optional overrides joined by '+' (exact+energy_bias=0.01: the model "
                        "but 1 %% more energy); 'exact' gives each strategist's loss against "
                        "the model's car")
    p.add_argument("--car-set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a field of every non-exact profile, e.g. sigma_e=0.02")
    p.add_argument("--strategists", default="aecms,dp_policy,sdp,baseline",
                   help="comma-separated strategist names")
    p.add_argument("--sc-law", default="mc", help="SC law of the races: mc (the Monte Carlo's, "
                   "the SDP's model) or long_late (longer, later periods: not tuned on)")
    p.add_argument("--grid", default="paper", help="grid of the ex-post DP bounds")
    add_backend_args(p)
    p.add_argument("--set", action="append", default=[], metavar="NAME.KEY=VALUE",
                   help="strategist option, repeatable, e.g. sdp.finish_risk=0.01")
    p.add_argument("--out", default="out/robustness", metavar="DIR", help="output folder")
    add_force_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from fe_strategy_ros.cli.montecarlo import strategist_options
    from fe_strategy_ros.core.car import load_profile
    from fe_strategy_ros.core.scenarios import sc_law
    from fe_strategy_ros.core.track import load_track
    from fe_strategy_ros.io.plots import plot_robustness
    from fe_strategy_ros.studies.backend import make_backend
    from fe_strategy_ros.studies.robustness import markdown_table, run_robustness

    track = load_track(args.track)
    sc_law(args.sc_law)  # an unknown law: exit 2 naming --sc-law
    labels = [c.strip() for c in args.cars.split(",") if c.strip()]
    if not labels or len(set(labels)) != len(labels):
        raise ConfigError(f"--cars = {args.cars!r}: expected distinct comma-separated profiles")
    cars = {}
    for c in labels:
        name, *own = c.split("+")
        prof = load_profile(name, own + ([] if c == "exact" else args.car_set),
                            track=track.name)
        cars[c] = prof
    names, opts = strategist_options(args.strategists, args.set, None, track)
    for name in names:
        policy_cost_guard(name, opts.get(name, {}), track, args.force)
    out = check_writable(Path(args.out), "--out", folder=True, members=OUTPUTS)
    with make_backend(args.cluster, args.workers) as backend:
        report = run_robustness(track, args.n, args.seed, cars, names, args.sc_law, args.grid,
                                strategy_options=opts, progress=tqdm_bar, backend=backend)
    report["command"] = "fe-strategy robustness " + " ".join(_argv(args))
    md = markdown_table(report)
    with output_set(out, OUTPUTS) as tmp:
        write_json(tmp["robustness.json"], report)
        write_text(tmp["robustness.md"], md)
        plot_robustness(report, tmp["robustness.png"])
    print(md)
    print(f"wrote {out}/robustness.json, robustness.md, robustness.png")
    return 0


def _argv(args) -> list[str]:
    out = [f"--track {args.track}", f"--n {args.n}", f"--seed {args.seed}",
           f"--cars {args.cars}", f"--strategists {args.strategists}",
           f"--sc-law {args.sc_law}", f"--grid {args.grid}"]
    out += [f"--car-set {s}" for s in args.car_set] + [f"--set {s}" for s in args.set]
    return out
