"""Every PNG of the tools: races per lap, PSO convergence (Fig. 6), Table 3 gaps, DP grid sweep
(Fig. 3), Monte Carlo gaps. Each is written atomically (a temporary file renamed into place)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fe_strategy_ros.core import record


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path, dpi: int = 110) -> Path:
    from fe_strategy_ros.io.files import atomic_path

    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    return Path(path)


def _panels() -> list[tuple[str, str, bool]]:
    """(key, axis label, per state) of every plotted series of the race record."""
    return [(s.name, f"{s.name} [{s.unit}]", s.per == record.STATE) for s in record.PLOTTED]


def _panel_grid(plt, n: int, width: float, height: float):
    """A figure of ``n`` panels, two per row (``width x height`` for three rows; the spare
    panel of an odd count removed): the figure and its ``n`` axes, row by row."""
    rows = -(-n // 2)
    fig, grid = plt.subplots(rows, 2, figsize=(width, height * rows / 3), sharex=True,
                             squeeze=False)
    for ax in grid.flat[n:]:
        ax.remove()
    axes = list(grid.flat[:n])
    for ax in axes[-2:]:
        ax.set_xlabel("lap")
    return fig, axes


MARKERS = ("o", "s", "^", "D", "v")


def series_styles(n: int) -> list[dict]:
    """Line styles of ``n`` races drawn on one panel, so that equal values stay visible: the
    first race on top, thin, the later ones under it, each wider and lighter (a replay over
    the recorded race over the DP bound)."""
    return [{"zorder": 3 + n - i, "lw": 1.2 + 1.6 * i, "alpha": 1.0 if i == 0 else 0.6,
             "marker": MARKERS[i % len(MARKERS)], "ms": 3 + 1.5 * i} for i in range(n)]


def plot_races(races: dict[str, dict], path: str | Path, title: str = "") -> Path:
    """One panel per plotted series of the race record (BE, TM, AM, lap time, SOC, T) for one
    or more race dicts.

    Each race dict has the keys of ``fe-strategy simulate --json``; SC laps are shaded.
    """
    plt = _pyplot()
    panels = _panels()
    fig, axes = _panel_grid(plt, len(panels), 11, 8.5)
    first = next(iter(races.values()))
    laps = np.arange(1, len(first["lap_time_s"]) + 1)
    sc = np.asarray(first.get("safety_car", np.zeros(laps.size, bool)), dtype=bool)
    for ax, (key, label, is_state) in zip(axes, panels, strict=True):
        for k in np.flatnonzero(sc):
            ax.axvspan(k + 0.5, k + 1.5, color="gold", alpha=0.25, lw=0)
        styles = series_styles(len(races))
        for (name, race), st in zip(races.items(), styles, strict=True):
            y = np.asarray(race[key], dtype=float)  # each on its own laps (timed races differ)
            x = np.arange(y.size) if is_state else np.arange(1, y.size + 1)
            ax.plot(x, y, label=name, drawstyle="default" if is_state else "steps-mid",
                    **{**st, "marker": None if is_state else st["marker"]})
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title + ("  (SC laps shaded)" if sc.any() else ""))
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _save(fig, path, 110)
    plt.close(fig)
    return path


def plot_history(history: list[dict], path: str | Path) -> None:
    """Best J_PSO per iteration (paper Fig. 6); right panel: the feasible iterations only."""
    plt = _pyplot()
    it = np.array([h["iteration"] for h in history])
    best = np.array([h["best_cost_s"] for h in history])
    feas = best < 1e4  # one infeasible race adds >= 1e5 / 12 s
    fig, axes = plt.subplots(1, 2 if feas.any() and not feas.all() else 1, figsize=(9, 3.5),
                             squeeze=False)
    ax = axes[0, 0]
    ax.plot(it, best, "o-", ms=3)
    if best.max() > 5 * best.min():
        ax.set_yscale("log")
    ax.set_title(f"PSO convergence: best {best[-1]:.2f} s")
    if axes.shape[1] == 2:
        axes[0, 1].plot(it[feas], best[feas], "o-", ms=3, color="C1")
        axes[0, 1].set_title("iterations with an all-feasible best")
    for ax in axes[0]:
        ax.set_xlabel("PSO iteration")
        ax.set_ylabel("best J_PSO [s]")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    _save(fig, path, 120)
    plt.close(fig)


def plot_table3(rows: list[dict], paper_gap_pct: list[float], path: str | Path,
                title: str = "") -> None:
    """Gap A-ECMS vs DP per scenario, ours beside the paper's."""
    plt = _pyplot()
    labels = [r["label"] for r in rows]
    ours = [r["gap_pct"] if r["gap_pct"] is not None else np.nan for r in rows]
    x = np.arange(len(rows))
    fig, ax = plt.subplots(figsize=(9, 3.8))
    ax.bar(x - 0.2, ours, 0.4, label="this work")
    ax.bar(x + 0.2, paper_gap_pct, 0.4, label="Anselma 2022, Table 3")
    ax.set_xticks(x, labels, rotation=45, ha="right", fontsize=8)
    ax.set_ylabel("A-ECMS vs DP race time [%]")
    ax.axhline(1.7, color="k", lw=0.8, ls="--")
    ax.set_title(title or "Table 3: A-ECMS gap to the DP optimum")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    _save(fig, path, 120)
    plt.close(fig)


def plot_race_comparison(races: dict[str, dict], path: str | Path, title: str) -> None:
    """Figs. 8-11: BE, TM, AM, lap time, SOC and T (every plotted series of the race record)
    per lap for each race dict (simulate JSON)."""
    plt = _pyplot()
    panels = _panels()
    fig, axes = _panel_grid(plt, len(panels), 10, 8)
    for ax, (key, ylabel, is_state) in zip(axes, panels, strict=True):
        for name, race in races.items():
            y = np.asarray(race[key], dtype=float)  # SC laps too: what was driven there
            laps = np.arange(0, y.size) if is_state else np.arange(1, y.size + 1)
            ax.step(laps, y, where="mid", label=name) if key == "attack_mode" \
                else ax.plot(laps, y, ".-", ms=3, label=name)
        sc = np.asarray(next(iter(races.values()))["safety_car"], dtype=bool)
        for k in np.flatnonzero(sc):
            ax.axvspan(k + 0.5, k + 1.5, color="orange", alpha=0.15, lw=0)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    _save(fig, path, 110)
    plt.close(fig)


def plot_sweep(rows: list[dict], path: Path, title: str) -> None:
    plt = _pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    for nb in sorted({r["n_be"] for r in rows}):
        sel = [r for r in rows if r["n_be"] == nb]
        nt = [r["n_temp"] for r in sel]
        ax1.plot(nt, [r["race_time_s"] for r in sel], "-o", ms=3, label=f"BE {nb}")
        ax2.plot(nt, [r["compute_time_s"] for r in sel], "-o", ms=3, label=f"BE {nb}")
    ax1.set_xlabel("T points")
    ax1.set_ylabel("estimated race time [s]")
    ax1.ticklabel_format(axis="y", useOffset=False, style="plain")  # seconds, not +2.925e3
    ax2.set_xlabel("T points")
    ax2.set_ylabel("compute time [s]")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    _save(fig, path, 110)
    plt.close(fig)


def plot_gaps(report: dict, path) -> None:
    """Gaps of the finished races per strategist, each box labelled with its real size and the
    DNFs it leaves out; strategists in ranking order (penalised mean gap, DNFs counted)."""
    plt = _pyplot()
    ranking = report.get("ranking", {})
    names = ranking.get("random") if isinstance(ranking, dict) else None
    names = names or list(report["results"])
    fig, ax = plt.subplots(figsize=(8.5, 4.8))
    data, labels = [], []
    for name in names:
        r = report["results"][name]["random"]
        g = np.array(r["gaps_pct"])[np.array(r["feasible"])]
        data.append(g[np.isfinite(g)])
        pen = r.get("penalised_mean_gap_pct", float("nan"))
        labels.append(f"{name}\nfinished {r.get('finished', len(data[-1]))} of {r['scenarios']}"
                      f"\nDNF {r['violations']}, penalised mean {pen:.3f} %")
    ax.boxplot(data, showfliers=True)
    ax.set_xticks(range(1, len(names) + 1), labels, fontsize=8)
    car = report.get("car")
    ax.set_ylabel("gap to the ex-post bound of each race's car [%]" if car else
                  "gap to clairvoyant DP (mu_SC = 1) [%]")
    dnf = report.get("dnf_gap_pct", 10.0)
    on = f", car {car['profile']} (car seed {car['seed']})" if car else ""
    ax.set_title(f"{report['n']} random scenarios (seed {report['seed']}{on}): boxes over the "
                 f"finished races;\nranked by the mean over all finishable races with a DNF "
                 f"= {dnf:g} %", fontsize=9)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    _save(fig, path, 110)
    plt.close(fig)


def plot_frontier(rows: list[dict], path, title: str) -> None:
    """Unfinished-but-finishable rate vs mean gap to the clairvoyant DP, one line per lever."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    for lever in dict.fromkeys(r["lever"] for r in rows):
        pts = [r for r in rows if r["lever"] == lever]
        x = [r["mean_gap_pct"] for r in pts]
        y = [r["unfinished_pct"] for r in pts]
        ax.plot(x, y, "o-", label=lever)
        for r in pts:
            short = f"{r['penalty_s']:g} s" + (f", R {r['reserve_sc_laps']:g}"
                                               if r.get("reserve_sc_laps") else "")
            ax.annotate(short, (r["mean_gap_pct"], r["unfinished_pct"]), fontsize=7,
                        textcoords="offset points", xytext=(4, 4))
    ax.axhline(0.1, color="grey", ls="--", lw=0.8)
    ax.axvline(0.2, color="grey", ls=":", lw=0.8)
    ax.set_xlabel("mean gap to clairvoyant DP, finished races [%]  (labels: penalty_s, "
                  "R = reserve_sc_laps)", fontsize=9)
    ax.set_ylabel("finishable races not finished [%]")
    ax.set_yscale("symlog", linthresh=0.1)
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path, 110)
    plt.close(fig)


def plot_robustness(report: dict, path) -> None:
    """Unfinished share of the finishable races vs mean gap to the ex-post bound, one marker
    per strategist and car case."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    markers = "osD^v<>Ph*X"
    colours = {n: f"C{i}" for i, n in enumerate(report.get("strategists") or [])}
    for j, (label, res) in enumerate(report["results"].items()):
        for name, r in res["strategists"].items():
            ax.plot(r["mean_gap_pct"], max(r["unfinished_pct"], 1e-3), markers[j % len(markers)],
                    color=colours.get(name), label=f"{name} / {label}", ms=7, alpha=0.8)
            if j == 0:
                ax.annotate(name, (r["mean_gap_pct"], max(r["unfinished_pct"], 1e-3)),
                            fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax.set_yscale("log")
    ax.set_xlabel("mean gap to the ex-post bound over the finished races [%]")
    ax.set_ylabel("unfinished of the finishable races [%] (0 drawn at 0.001)")
    ax.set_title(f"{report['track']}: {report['n']} races per car, seed {report['seed']}, "
                 f"SC law {report['sc_law']}", fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    _save(fig, path, 110)
    plt.close(fig)


def plot_sc_law_tradeoff(points: list[dict], laws: list[str], path, title: str) -> None:
    """One numbered marker per SDP setting (the key beside the plot): its mean gap under the
    first SC law (what the setting costs there) against its unfinished rate under each other
    law (what it survives there)."""
    plt = _pyplot()
    fig, (ax, key) = plt.subplots(1, 2, figsize=(10.5, 4.8), width_ratios=(2.2, 1))
    for j, law in enumerate(laws[1:]):
        x = [p[laws[0]]["mean_gap_pct"] for p in points]
        y = [p[law]["unfinished_pct"] for p in points]
        ax.plot(x, y, "os^D"[j % 4], color=f"C{j}", label=f"unfinished under {law}")
        for i, (xi, yi) in enumerate(zip(x, y, strict=True)):
            ax.annotate(str(i + 1), (xi, yi), fontsize=7, textcoords="offset points",
                        xytext=(3, 3))
    ax.axhline(0.1, color="grey", ls="--", lw=0.8)
    ax.set_xlabel(f"mean gap to clairvoyant DP under {laws[0]}, finished races [%]",
                  fontsize=9)
    ax.set_ylabel("finishable races not finished [%]")
    ax.set_yscale("symlog", linthresh=0.1)
    ax.set_ylim(bottom=0)
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    key.axis("off")
    key.text(0, 1, "\n".join(f"{i + 1}: {p['label']}" for i, p in enumerate(points)),
             va="top", fontsize=7, family="monospace", transform=key.transAxes)
    fig.tight_layout()
    _save(fig, path, 110)
    plt.close(fig)
