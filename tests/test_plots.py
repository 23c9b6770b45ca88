"""What the PNGs show: plain seconds on the sweep's axis, every race visible where races agree,
SC laps drawn in the figures as in the dp and replay plots."""

import numpy as np
import pytest

from fe_strategy_ros.core.race import simulate
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.io import plots
from fe_strategy_ros.strategies import registry

TRACK = load_track("marrakesh")


@pytest.fixture
def figures(monkeypatch):
    """The figures the plot functions draw (kept open instead of closed)."""
    import matplotlib.pyplot as plt

    drawn = []
    monkeypatch.setattr(plt, "close", lambda fig: drawn.append(fig))
    yield drawn
    for fig in drawn:
        plt.figure(fig.number)
        plt.clf()


def _race(name: str, t0: float = 26.0) -> dict:
    batch = ScenarioBatch.from_scenarios([Scenario(t0, ((15, 3),))], TRACK.laps)
    return simulate(TRACK, batch, registry.make_strategy(name, TRACK)).race(0)


def test_sweep_race_time_axis_has_no_offset(tmp_path, figures):
    rows = [{"n_be": 6, "n_soc": 60, "n_temp": nt, "n_tm": 3, "race_time_s": 2925.0 + 0.01 * nt,
             "compute_time_s": 0.1 * nt} for nt in (11, 21, 31)]
    plots.plot_sweep(rows, tmp_path / "sweep.png", "sweep")
    ax = figures[0].axes[0]
    figures[0].canvas.draw()
    assert ax.yaxis.get_major_formatter().get_offset() == ""
    labels = [t.get_text() for t in ax.get_yticklabels() if t.get_text()]
    assert any(lab.startswith("2925") for lab in labels), labels


def test_replay_over_the_bound_stays_visible(tmp_path, figures):
    race = _race("baseline")
    races = {"recorded (baseline)": race, "replay (baseline)": race, "clairvoyant DP bound": race}
    plots.plot_races(races, tmp_path / "replay.png", "replay")
    for ax in figures[0].axes:  # every panel: equal series drawn thinner on top
        lines = {ln.get_label(): ln for ln in ax.get_lines()}
        rec, rep, bound = (lines[k] for k in races)
        assert rec.get_zorder() > rep.get_zorder() > bound.get_zorder()
        assert rec.get_linewidth() < rep.get_linewidth() < bound.get_linewidth()


def test_figures_draw_the_sc_laps(tmp_path, figures):
    races = {"DP": _race("dp_policy"), "A-ECMS": _race("aecms")}
    plots.plot_race_comparison(races, tmp_path / "fig.png", "fig")
    for ax in figures[0].axes:
        for line in ax.get_lines():
            y = np.asarray(line.get_ydata(), dtype=float)
            assert np.isfinite(y).all(), (ax.get_ylabel(), line.get_label())
    be = {ln.get_label(): ln for ln in figures[0].axes[0].get_lines()}["DP"].get_ydata()
    assert np.asarray(be)[14:17] == pytest.approx(races["DP"]["be_lap_kwh"][14:17])
