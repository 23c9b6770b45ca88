"""The shipped reconstruction reproduces the paper's Table 3 DP column; the fit is re-runnable."""

import dataclasses

import numpy as np
import pytest

from fe_strategy_ros.core.reconstruct import LapTimeModel
from fe_strategy_ros.core.track import load_track, track_metadata
from fe_strategy_ros.studies.fit import PAPER_DP_S, FitParams, dp_table3, fit


@pytest.fixture(scope="module")
def cells():
    return dp_table3(load_track("marrakesh"), "paper")


def test_every_table3_dp_cell_within_the_claimed_0_3_percent(cells):
    """README and docs/model.md claim every cell within 0.29 %: the test holds the claim."""
    err = (cells - PAPER_DP_S) / PAPER_DP_S
    assert np.all(np.abs(err) <= 0.003), err


def test_table3_ordering(cells):
    by_t0 = cells.reshape(3, 4)  # rows T0 22/26/30; cols none, SC 7, 15, 23
    assert np.all(by_t0[:, 0] < by_t0[:, 1:].min(axis=1)), "no SC must be fastest"
    spread_with_sc = np.ptp(by_t0[:, 1:], axis=0)
    assert np.all(spread_with_sc <= 0.002 * by_t0[:, 1:].mean(axis=0)), "T0 matters little"


def test_reconstruction_metadata_and_anchors():
    meta = track_metadata("marrakesh", "reconstruction")
    model = LapTimeModel(meta["a_s"], meta["b_s_kwh"], meta["c_tm_s"])
    track = load_track("marrakesh")
    np.testing.assert_allclose(model.table().lap_time_s, track.lap_time.lap_time_s, atol=1e-4)
    # the paper's anchors: the SC lap 112.91 s, the mean green lap 1.4 times faster
    assert model.sc_anchor_s() == pytest.approx(112.9329, abs=5e-5)  # 0.02 % over 112.91
    assert track.lap_time.mean_s == pytest.approx(80.3369, abs=5e-5)  # 0.39 % under 80.65


def test_fit_reduces_the_loss_from_a_perturbed_start():
    """10 evaluations: the initial simplex (the start, then a step along each parameter: the
    best 1 % lower) and two reflect-then-contract steps of Nelder-Mead, the second 22 % lower."""
    track = load_track("marrakesh")
    start = FitParams(75.5, 8.0, 0.2, 0.9, 0.6)
    seen = []
    best, terms = fit(track, start, grid="coarse", max_evals=10,
                      progress=lambda n, val: seen.append((n, val)))
    assert [n for n, _ in seen] == list(range(1, 11))
    assert seen[0][1] == pytest.approx(7.960205639479952, rel=1e-9)  # the start's loss
    assert min(val for _, val in seen[:6]) == pytest.approx(7.886920098579616, rel=1e-9)
    assert terms["loss"] == pytest.approx(6.234363496245557, rel=1e-9)  # 22 % lower
    assert terms["loss"] == min(val for _, val in seen)  # the best evaluation, re-evaluated
    assert terms["evaluations"] == 10
    assert dataclasses.astuple(best) == pytest.approx((75.375, 8.53, 0.213, 0.90325, 0.613),
                                                      abs=1e-12)
