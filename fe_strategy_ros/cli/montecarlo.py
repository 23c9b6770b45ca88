"""``fe-strategy montecarlo``: held-out benchmark of the real-time strategists."""

from __future__ import annotations

from pathlib import Path

from fe_strategy_ros.cli.args import (
    HelpFormatter,
    add_backend_args,
    add_force_arg,
    add_track_arg,
    dp_cost_guard,
    int_arg,
    parse_grid,
    policy_cost_guard,
    print_table_warnings,
    tqdm_bar,
    track_list,
)
from fe_strategy_ros.cli.car_args import add_car_args, study_car
from fe_strategy_ros.core.scenarios import SC_LAWS, paper_scenarios, sc_law
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.io.files import check_writable, output_set, write_json, write_text

OUTPUTS = ["montecarlo.json", "montecarlo.md", "montecarlo.png"]


def register(sub) -> None:
    from fe_strategy_ros.strategies import registry

    p = sub.add_parser(
        "montecarlo", formatter_class=HelpFormatter,
        help="strategists vs clairvoyant DP on N seeded random scenarios (+ the paper's 12)",
        description="Draws N random scenarios (T0, 0-3 SC periods of up to 6 laps, F1 "
                    "statistics), solves the clairvoyant DP of each (mu_SC = 1) in parallel, "
                    "runs every strategist on all of them and on the 12 paper scenarios, and "
                    "writes DIR/montecarlo.json, montecarlo.md and montecarlo.png.")
    add_track_arg(p)
    p.add_argument("--n", type=int_arg(1, 100000), default=200, help="random scenarios")
    p.add_argument("--seed", type=int_arg(0), default=0, help="seed of the scenario draw")
    p.add_argument("--strategists", default=None,
                   help="comma-separated strategist names (default: the registry's Monte "
                        f"Carlo set, {','.join(registry.default_set('montecarlo'))})")
    p.add_argument("--tracks", default=None, metavar="A,B,...",
                   help="several tracks in one call (names or YAMLs): one report per track in "
                        "OUT/<track>/; the same seed draws each track's scenarios")
    p.add_argument("--params", default=None,
                   help="A-ECMS parameter file (default: shipped); with --tracks, '{track}' in "
                        "it is replaced by each track's name, e.g. cal/aecms_{track}.yaml (what "
                        "calibrate --tracks writes)")
    p.add_argument("--sc-law", default="mc", help="SC law of the random "
                   f"races: {' or '.join(SC_LAWS)} (mc: the F1 statistics above, the SDP's model "
                   f"of the SC; long_late: 0-3 periods of 3-10 laps, mostly late, not tuned on)")
    p.add_argument("--grid", default="paper", help="grid of the clairvoyant DP references")
    add_car_args(p, study=True)
    add_backend_args(p)
    p.add_argument("--set", action="append", default=[], metavar="NAME.KEY=VALUE",
                   help="strategist option, repeatable, e.g. sdp.penalty_s=300 or "
                        "dp_policy.reserve_sc_laps=2")
    p.add_argument("--out", default="out/montecarlo", metavar="DIR", help="output folder")
    add_force_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from fe_strategy_ros.studies.backend import make_backend

    names = track_list(args.tracks) if args.tracks else [args.track]
    plans = [_plan(args, name, len(names) > 1) for name in names]  # every input checked first
    with make_backend(args.cluster, args.workers) as backend:
        for plan in plans:
            _run_track(args, plan, backend)
    return 0


def _plan(args, track_name: str, several: bool) -> dict:
    """Everything one track's run needs, checked before any work."""
    from fe_strategy_ros.studies.montecarlo import bounds_shared, reference_backward_passes

    track = load_track(track_name)
    sc_law(args.sc_law)  # an unknown law: exit 2 naming --sc-law
    car, car_seed = study_car(args, track)  # a bad profile: exit 2 naming the field
    params = args.params.replace("{track}", track.name) if args.params else None
    names, opts = strategist_options(args.strategists, args.set, params, track)
    for name in names:
        policy_cost_guard(name, opts.get(name, {}), track, args.force)
    print_table_warnings("montecarlo", names, opts, track)
    grid = parse_grid(args.grid)
    out = Path(args.out) / track.name if several else Path(args.out)
    out = check_writable(out, "--out", folder=True, members=OUTPUTS)
    # references are batched by SC mask: one backward pass per distinct mask; on a drawn car
    # one per race (no two races share a car) unless it runs every race the same
    passes = (args.n + len(paper_scenarios()) if not bounds_shared(car, track)
              else reference_backward_passes(track, args.n, args.seed, args.sc_law))
    dp_cost_guard(track, paper_scenarios(), grid, args.force, runs=passes,
                  parallel=max(args.workers or 1, 1), value=args.grid)
    return {"track": track, "names": names, "opts": opts, "grid": grid, "out": out,
            "car": car, "car_seed": car_seed}


def _run_track(args, plan: dict, backend) -> None:
    from fe_strategy_ros.io.plots import plot_gaps
    from fe_strategy_ros.studies.montecarlo import markdown_table, run_montecarlo

    report = run_montecarlo(plan["track"], args.n, args.seed, plan["names"], plan["grid"],
                            strategy_options=plan["opts"], progress=tqdm_bar, backend=backend,
                            car=plan["car"], car_seed=plan["car_seed"], sc_law=args.sc_law)
    if "car" in report:
        report["car"]["overrides"] = list(args.car_set)
    md = markdown_table(report)
    out = plan["out"]
    with output_set(out, OUTPUTS) as tmp:
        write_json(tmp["montecarlo.json"], report)
        write_text(tmp["montecarlo.md"], md)
        plot_gaps(report, tmp["montecarlo.png"])
    print(md)
    print(f"wrote {out}/montecarlo.json, montecarlo.md, montecarlo.png")


def strategist_options(strategists: str, sets: list[str], params: str | None, track):
    """``--strategists`` and ``--set NAME.KEY=VALUE`` checked against each strategist's
    declared options before any work (unknown names and keys refused); the strategists that
    are cheap to make (not DP-sized: baseline, A-ECMS with its params file) are made once here
    to check them. ``strategists`` None: the registry's Monte Carlo set; ``params``: the
    params file of every strategist that reads one (a ``params`` option)."""
    from fe_strategy_ros.core.validation import load_yaml_text
    from fe_strategy_ros.strategies import registry

    if strategists is None:
        strategists = ",".join(registry.default_set("montecarlo"))
    names = [s.strip() for s in strategists.split(",") if s.strip()]
    if not names:
        raise ConfigError(f"--strategists = {strategists!r}: expected comma-separated names "
                          f"from {', '.join(registry.names())}")
    if len(set(names)) != len(names):
        raise ConfigError(f"--strategists = {strategists!r}: a name is repeated, expected each "
                          f"strategist once")
    for name in names:
        if name not in registry.names():
            raise ConfigError(f"--strategists = {strategists!r}: unknown strategist {name!r}, "
                              f"expected names from {', '.join(registry.names())}")
    opts: dict[str, dict] = {n: {"params": params} for n in names if params and any(
        o.name == "params" for o in registry.builder(n).options)}
    for item in sets:
        try:
            key, value = item.split("=", 1)
            name, opt = key.split(".", 1)
        except ValueError:
            raise ConfigError(f"--set = {item!r}: expected NAME.KEY=VALUE") from None
        if name not in names:
            raise ConfigError(f"--set = {item!r}: strategist {name!r} is not in --strategists "
                              f"({', '.join(names)})")
        opts.setdefault(name, {})[opt] = load_yaml_text(value, f"--set {item!r}")
    for name in names:
        registry.builder(name).validate(opts.get(name, {}))
        if not registry.builder(name).dp_sized:
            registry.make_strategy(name, track, **opts.get(name, {}))
    return names, {k: v for k, v in opts.items() if k in names}
