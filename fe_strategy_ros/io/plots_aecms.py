"""Figures of the A-ECMS tools: PSO convergence (Fig. 6), Table 3 gaps, Figs. 8-11 per-lap plots."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_history(history: list[dict], path: str | Path) -> None:
    """Best J_PSO per iteration (paper Fig. 6); right panel: the feasible iterations only."""
    plt = _plt()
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
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_table3(rows: list[dict], paper_gap_pct: list[float], path: str | Path,
                title: str = "") -> None:
    """Gap A-ECMS vs DP per scenario, ours beside the paper's."""
    plt = _plt()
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
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_race_comparison(races: dict[str, dict], path: str | Path, title: str) -> None:
    """Figs. 8-11: BE, TM, AM, lap time, SOC and T per lap for each race dict (simulate JSON)."""
    plt = _plt()
    fig, axes = plt.subplots(3, 2, figsize=(10, 8), sharex=True)
    panels = (("be_lap_kwh", "BE_lap [kWh]"), ("thermal_mode", "TM [-]"),
              ("attack_mode", "AM [-]"), ("lap_time_s", "lap time [s]"),
              ("soc", "SOC [-]"), ("battery_temp_c", "T_batt [C]"))
    for ax, (key, ylabel) in zip(axes.ravel(), panels, strict=True):
        for name, race in races.items():
            y = np.asarray(race[key], dtype=float)
            if key in ("be_lap_kwh", "thermal_mode", "attack_mode"):  # ignored behind the SC
                y = np.where(np.asarray(race["safety_car"], dtype=bool), np.nan, y)
            laps = np.arange(1, y.size + 1) if key not in ("soc", "battery_temp_c") \
                else np.arange(0, y.size)
            ax.step(laps, y, where="mid", label=name) if key == "attack_mode" \
                else ax.plot(laps, y, ".-", ms=3, label=name)
        sc = np.asarray(next(iter(races.values()))["safety_car"], dtype=bool)
        for k in np.flatnonzero(sc):
            ax.axvspan(k + 0.5, k + 1.5, color="orange", alpha=0.15, lw=0)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("lap")
    fig.suptitle(title)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
