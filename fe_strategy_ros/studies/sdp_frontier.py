"""What safety costs: the SDP's unfinished-but-finishable rate against its mean gap to the
clairvoyant DP, for each lever: the terminal penalty ``penalty_s`` of the expected
cost, the SC model's longest period ``max_sc_laps`` and the chance constraint
``reserve_sc_laps`` (energy held back for the worst plausible SC from here). One set of
references per SC law, every point on the same scenarios; with several SC laws
(:data:`~fe_strategy_ros.core.scenarios.SC_LAWS`) every point is raced under each, so one
setting's price under the law the SDP plans with sits beside its failures under another.
"""

from __future__ import annotations

from collections.abc import Callable

from fe_strategy_ros.core.scenarios import SC_LAWS
from fe_strategy_ros.core.track import Track
from fe_strategy_ros.solvers.dp import DPGrid
from fe_strategy_ros.studies.montecarlo import (
    dnf_classes,
    dp_references,
    run_strategist,
    strategist_stats,
)
from fe_strategy_ros.studies.robustness import scenarios

#: (lever, options) of the default sweep: the DNF price under the former SC model and under the
#: default one, then the chance constraint (SC energy reserve) at a fixed price.
_FORMER = {"hazard_model": "expected_starts", "max_sc_laps": 10}
DEFAULT_POINTS = (
    [("penalty_s, former SC model (expected starts, <= 8 laps)",
      {**_FORMER, "penalty_s": p, "reserve_sc_laps": 0.0}) for p in (30.0, 100.0, 300.0, 1000.0,
                                                                      3000.0)]
    + [("penalty_s, SC hazard given green, <= 6 laps (default)",
        {"penalty_s": p, "reserve_sc_laps": 0.0}) for p in (100.0, 300.0, 1000.0, 3000.0)]
    + [("reserve_sc_laps, default SC model, penalty 300 s",
        {"penalty_s": 300.0, "reserve_sc_laps": r}) for r in (3.0, 6.0)])
LEVERS = ("hazard_model", "max_sc_laps", "penalty_s", "reserve_sc_laps")


def lever_defaults() -> dict:
    """The SDP's declared defaults of the levers (what a row says where a point leaves one
    out)."""
    from fe_strategy_ros.strategies import registry

    return {o.name: o.default for o in registry.builder("sdp").options if o.name in LEVERS}


def label(opts: dict) -> str:
    """``key=value, ...`` of a point's options ("defaults" for none)."""
    def text(v) -> str:
        return str(v).lower() if isinstance(v, bool) else f"{v:g}" if isinstance(
            v, int | float) else str(v)

    return ", ".join(f"{k}={text(v)}" for k, v in opts.items()) or "defaults"


def frontier(track: Track, n: int, seed: int, points=DEFAULT_POINTS,
             grid: str | DPGrid = "paper", backend=None,
             progress: Callable | None = None, sc_laws=("mc",)) -> dict:
    """Rows (SC law, lever, options, unfinished rate, gaps) for every point under every law of
    ``sc_laws``, each law on its own seeded draw of ``n`` races (``mc``: the draw of
    :func:`~fe_strategy_ros.studies.montecarlo.run_montecarlo`)."""
    grid = DPGrid.parse(grid)
    unknown = [law for law in sc_laws if law not in SC_LAWS]
    if unknown or not sc_laws:
        raise ValueError(f"sc_laws = {list(sc_laws)!r}: expected names from {list(SC_LAWS)}")
    rows, impossible, defaults = [], {}, lever_defaults()
    for law in sc_laws:
        scen = scenarios(track, n, seed, law)
        ref_ok, ref_t = dp_references(track, scen, grid, backend, progress)
        impossible[law] = int((~ref_ok).sum())
        for lever, opts in points:
            sim = run_strategist(track, "sdp", dict(opts), scen, backend, progress,
                                 f"{law}: {label(opts)}")
            st = strategist_stats(sim, ref_ok, ref_t)
            unfinished = ref_ok & ~sim["feasible"]
            rows.append({
                "sc_law": law, "lever": lever, "label": label(opts), **defaults, **opts,
                "finishable": st["scenarios"], "unfinished": st["violations"],
                "unfinished_pct": 100.0 * st["violations"] / max(st["scenarios"], 1),
                "mean_gap_pct": st["mean_gap_pct"], "p95_gap_pct": st["p95_gap_pct"],
                "worst_gap_pct": st["worst_gap_pct"],
                "penalised_mean_gap_pct": st["penalised_mean_gap_pct"],
                "dnf_classes": dnf_classes(scen, unfinished, track.laps)})
    return {"track": track.name, "n": n, "seed": seed, "grid": grid.as_dict(),
            "sc_laws": list(sc_laws), "car": "the model's (exact)",
            "reference": "clairvoyant DP, mu_SC = 1", "impossible_for_anyone":
            impossible[sc_laws[0]], "impossible_by_law": impossible, "rows": rows}


def by_point(report: dict) -> list[dict]:
    """One row per point: its label and, per SC law, unfinished / finishable and mean gap."""
    out: dict[tuple, dict] = {}
    for r in report["rows"]:
        row = out.setdefault((r["lever"], r["label"]), {"lever": r["lever"],
                                                          "label": r["label"]})
        row[r["sc_law"]] = {k: r[k] for k in ("unfinished", "finishable", "unfinished_pct",
                                               "mean_gap_pct")}
    return list(out.values())
