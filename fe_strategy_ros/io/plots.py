"""PNG plots of races (per-lap controls and states), shared by the CLI subcommands."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_races(races: dict[str, dict], path: str | Path, title: str = "") -> Path:
    """Six panels per lap (BE, TM, AM, lap time, SOC, T) for one or more race dicts.

    Each race dict has the keys of ``fe-strategy simulate --json``; SC laps are shaded.
    """
    plt = _pyplot()
    fig, axes = plt.subplots(3, 2, figsize=(11, 8.5), sharex=True)
    panels = [("be_lap_kwh", "BE_lap [kWh]", False), ("thermal_mode", "TM [-]", False),
              ("attack_mode", "AM [-]", False), ("lap_time_s", "lap time [s]", False),
              ("soc", "SOC [-]", True), ("battery_temp_c", "battery T [C]", True)]
    first = next(iter(races.values()))
    laps = np.arange(1, len(first["lap_time_s"]) + 1)
    sc = np.asarray(first.get("safety_car", np.zeros(laps.size, bool)), dtype=bool)
    for ax, (key, label, is_state) in zip(axes.flat, panels, strict=True):
        for k in np.flatnonzero(sc):
            ax.axvspan(k + 0.5, k + 1.5, color="gold", alpha=0.25, lw=0)
        for name, race in races.items():
            y = np.asarray(race[key], dtype=float)
            x = np.arange(0, laps.size + 1) if is_state else laps
            style = "-" if is_state else "-o"
            ax.plot(x, y, style, ms=3, label=name, drawstyle="default" if is_state else
                    "steps-mid")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("lap")
    fig.suptitle(title + ("  (SC laps shaded)" if sc.any() else ""))
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
