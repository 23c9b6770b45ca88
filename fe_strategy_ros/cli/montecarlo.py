"""``fe-strategy montecarlo``: held-out benchmark of the real-time strategists (issue 6)."""

from __future__ import annotations

import argparse
from pathlib import Path

import yaml

from fe_strategy_ros.cli.args import add_backend_args, add_track_arg, tqdm_bar
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.io.files import check_writable, write_json, write_text


def register(sub) -> None:
    p = sub.add_parser(
        "montecarlo", formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        help="strategists vs clairvoyant DP on N seeded random scenarios (+ the paper's 12)",
        description="Draws N random scenarios (T0, 0-3 SC periods of up to 6 laps, F1 "
                    "statistics), solves the clairvoyant DP of each (mu_SC = 1) in parallel, "
                    "runs every strategist on all of them and on the 12 paper scenarios, and "
                    "writes DIR/montecarlo.json, montecarlo.md and montecarlo.png.")
    add_track_arg(p)
    p.add_argument("--n", type=int, default=200, help="random scenarios")
    p.add_argument("--seed", type=int, default=0, help="seed of the scenario draw")
    p.add_argument("--strategists", default="aecms,dp_policy,sdp",
                   help="comma-separated strategist names")
    p.add_argument("--params", default=None, help="A-ECMS parameter file (default: shipped)")
    p.add_argument("--grid", default="paper", help="grid of the clairvoyant DP references")
    add_backend_args(p)
    p.add_argument("--set", action="append", default=[], metavar="NAME.KEY=VALUE",
                   help="strategist option, repeatable, e.g. sdp.penalty_s=300 or "
                        "dp_policy.reserve_sc_laps=2")
    p.add_argument("--out", default="out/montecarlo", metavar="DIR", help="output folder")
    p.set_defaults(func=run)


def run(args) -> int:
    from fe_strategy_ros.io.plots import plot_gaps
    from fe_strategy_ros.strategies import registry
    from fe_strategy_ros.studies.backend import make_backend
    from fe_strategy_ros.studies.montecarlo import markdown_table, run_montecarlo

    track = load_track(args.track)
    names = [s.strip() for s in args.strategists.split(",") if s.strip()]
    unknown = [n for n in names if n not in registry.names()]
    if unknown or not names:
        raise ConfigError(f"strategists = {args.strategists!r}: expected names among "
                          f"{', '.join(registry.names())}")
    if args.n < 1:
        raise ConfigError(f"n = {args.n}: out of range, expected an integer >= 1")
    opts: dict[str, dict] = {"aecms": {"params": args.params}} if args.params else {}
    for item in args.set:
        try:
            key, value = item.split("=", 1)
            name, opt = key.split(".", 1)
        except ValueError:
            raise ConfigError(f"--set {item!r}: expected NAME.KEY=VALUE") from None
        opts.setdefault(name, {})[opt] = yaml.safe_load(value)
    out = Path(args.out)
    check_writable(out, "out", folder=True)
    with make_backend(args.cluster, args.workers) as backend:
        report = run_montecarlo(track, args.n, args.seed, names, args.grid,
                                strategy_options=opts, progress=tqdm_bar, backend=backend)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "montecarlo.json", report)
    md = markdown_table(report)
    write_text(out / "montecarlo.md", md)
    plot_gaps(report, out / "montecarlo.png")
    print(md)
    print(f"wrote {out}/montecarlo.json, montecarlo.md, montecarlo.png")
    return 0
