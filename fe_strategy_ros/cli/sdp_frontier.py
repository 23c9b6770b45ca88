"""``fe-strategy sdp-frontier``: what safety costs, per lever of the SDP, under one SC law or
several."""

from __future__ import annotations

from pathlib import Path

from fe_strategy_ros.cli.args import HelpFormatter, add_backend_args, add_track_arg, tqdm_bar
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.io.files import check_writable, output_set, write_csv, write_json

OUTPUTS = ("sdp_frontier.json", "sdp_frontier.csv", "sdp_frontier.png")


def register(sub) -> None:
    p = sub.add_parser(
        "sdp-frontier", formatter_class=HelpFormatter,
        help="SDP: unfinished-but-finishable rate vs mean gap, per lever (penalty, SC model, "
             "reserve), under one SC law or several",
        description="Draws N seeded random races of each SC law, solves their clairvoyant DP "
                    "references once (the model's car), runs the SDP (learning the car, as "
                    "by default) at every point of the sweep (default: the terminal penalty "
                    "alone; the SC energy reserve at penalty 100 s and 30 s; or the --point "
                    "settings) under each law and writes DIR/sdp_frontier.csv, .json (with "
                    "the DNF classes) and .png (with two laws or more: the mean gap under the "
                    "first against the unfinished rate under the others, one marker per "
                    "point).")
    add_track_arg(p)
    p.add_argument("--n", type=int, default=1000, help="random races per SC law")
    p.add_argument("--seed", type=int, default=2026, help="seed of each law's race draw")
    p.add_argument("--sc-laws", default="mc", metavar="LAW,...",
                   help="SC laws of the races, comma-separated: mc (the Monte Carlo's, the "
                        "SDP's model) and/or long_late (longer, later periods: not tuned on)")
    p.add_argument("--point", action="append", default=[], metavar="KEY=VALUE,...",
                   help="one setting of the SDP's options to race (repeatable; 'defaults' "
                        "for none), e.g. max_sc_laps=10,penalty_s=30000; replaces the "
                        "default sweep")
    p.add_argument("--grid", default="paper", help="grid of the clairvoyant DP references")
    add_backend_args(p)
    p.add_argument("--out", default="out/sdp_frontier", metavar="DIR", help="output folder")
    p.set_defaults(func=run)


def points(texts: list[str], track) -> list[tuple[str, dict]]:
    """``--point`` settings as (lever, options), each checked against the SDP's options."""
    from fe_strategy_ros.cli.montecarlo import strategist_options

    out = []
    for text in texts:
        items = [] if text.strip() == "defaults" else \
            [s.strip() for s in text.split(",") if s.strip()]
        if text.strip() != "defaults" and (not items or any("=" not in s for s in items)):
            raise ConfigError(f"--point = {text!r}: expected KEY=VALUE[,KEY=VALUE...] of the "
                              f"SDP's options, or 'defaults'")
        _, opts = strategist_options("sdp", [f"sdp.{s}" for s in items], None, track)
        out.append(("--point", opts.get("sdp", {})))
    return out


def run(args) -> int:
    from fe_strategy_ros.core.scenarios import SC_LAWS
    from fe_strategy_ros.io.plots import plot_frontier, plot_sc_law_tradeoff
    from fe_strategy_ros.studies.backend import make_backend
    from fe_strategy_ros.studies.sdp_frontier import DEFAULT_POINTS, by_point, frontier

    if args.n < 1:
        raise ConfigError(f"n = {args.n}: out of range, expected an integer >= 1")
    laws = [s.strip() for s in args.sc_laws.split(",") if s.strip()]
    if not laws or len(set(laws)) != len(laws) or any(s not in SC_LAWS for s in laws):
        raise ConfigError(f"--sc-laws = {args.sc_laws!r}: expected distinct comma-separated "
                          f"names from {', '.join(SC_LAWS)}")
    track = load_track(args.track)
    sweep = points(args.point, track) if args.point else DEFAULT_POINTS
    out = check_writable(Path(args.out), "--out", folder=True, members=OUTPUTS)
    with make_backend(args.cluster, args.workers) as backend:
        rep = frontier(track, args.n, args.seed, sweep, grid=args.grid, backend=backend,
                       progress=tqdm_bar, sc_laws=laws)
    rep["command"] = "fe-strategy sdp-frontier " + " ".join(
        [f"--track {args.track}", f"--n {args.n}", f"--seed {args.seed}",
         f"--sc-laws {','.join(laws)}", *(f"--point {p}" for p in args.point),
         f"--grid {args.grid}"])
    with output_set(out, OUTPUTS) as tmp:
        write_json(tmp["sdp_frontier.json"], rep)
        write_csv(tmp["sdp_frontier.csv"],
                  [{k: v for k, v in r.items() if k != "dnf_classes"} for r in rep["rows"]])
        title = (f"SDP, model's car, {rep['n']} random races per SC law (seed {rep['seed']}), "
                 f"races impossible for anyone left out")
        if len(laws) > 1:
            plot_sc_law_tradeoff(by_point(rep), laws, tmp["sdp_frontier.png"], title)
        else:
            plot_frontier(rep["rows"], tmp["sdp_frontier.png"], title)
    for p in by_point(rep):
        name = p["label"] if p["lever"] == "--point" else f"{p['lever']}: {p['label']}"
        print(f"{name:<44} " + "; ".join(
            f"{law}: unfinished {p[law]['unfinished']:>4} of {p[law]['finishable']} "
            f"({p[law]['unfinished_pct']:.2f} %), mean gap {p[law]['mean_gap_pct']:.3f} %"
            for law in laws))
    print(f"wrote {out}/sdp_frontier.csv, .json, .png")
    return 0
