"""``fe-strategy sdp-frontier``: what safety costs, per lever of the SDP."""

from __future__ import annotations

from pathlib import Path

from fe_strategy_ros.cli.args import HelpFormatter, add_backend_args, add_track_arg, tqdm_bar
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.io.files import check_writable, write_csv, write_json


def register(sub) -> None:
    p = sub.add_parser(
        "sdp-frontier", formatter_class=HelpFormatter,
        help="SDP: unfinished-but-finishable rate vs mean gap, per lever (penalty, reserve)",
        description="Draws N Monte Carlo scenarios, solves their clairvoyant DP references "
                    "once, runs the SDP at every point of the sweep (terminal penalty alone; "
                    "the SC energy reserve at penalty 100 s and 30 s) and writes DIR/"
                    "sdp_frontier.csv, .json (with the DNF classes) and .png.")
    add_track_arg(p)
    p.add_argument("--n", type=int, default=1000, help="random scenarios")
    p.add_argument("--seed", type=int, default=2026, help="seed of the scenario draw")
    p.add_argument("--grid", default="paper", help="grid of the clairvoyant DP references")
    add_backend_args(p)
    p.add_argument("--out", default="out/sdp_frontier", metavar="DIR", help="output folder")
    p.set_defaults(func=run)


def run(args) -> int:
    from fe_strategy_ros.io.plots import plot_frontier
    from fe_strategy_ros.studies.backend import make_backend
    from fe_strategy_ros.studies.sdp_frontier import frontier

    if args.n < 1:
        raise ConfigError(f"n = {args.n}: out of range, expected an integer >= 1")
    track = load_track(args.track)
    out = check_writable(Path(args.out), "out", folder=True)
    with make_backend(args.cluster, args.workers) as backend:
        rep = frontier(track, args.n, args.seed, grid=args.grid, backend=backend,
                       progress=tqdm_bar)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "sdp_frontier.json", rep)
    write_csv(out / "sdp_frontier.csv",
              [{k: v for k, v in r.items() if k != "dnf_classes"} for r in rep["rows"]])
    plot_frontier(rep["rows"], out / "sdp_frontier.png",
                  f"SDP, {rep['n']} random scenarios (seed {rep['seed']}), "
                  f"{rep['impossible_for_anyone']} impossible for anyone left out")
    for r in rep["rows"]:
        print(f"{r['lever']:<34} {r['label']:<38} unfinished {r['unfinished']:>4} of "
              f"{r['finishable']} ({r['unfinished_pct']:.2f} %), mean gap "
              f"{r['mean_gap_pct']:.3f} %")
    print(f"wrote {out}/sdp_frontier.csv, .json, .png")
    return 0
