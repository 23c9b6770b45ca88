"""The DP step compiled (solvers/dp/kernel.py) against its numpy reference: the same value
tables, bit for bit, on every path that runs it (the clairvoyant DP from the grid and from the
start only, a real car's, the stochastic DP's edge padding) and on integer shifts."""

import numpy as np
import pytest

from fe_strategy_ros.core import car as car_model
from fe_strategy_ros.core.scenarios import Scenario
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.solvers.dp import kernel, solver
from fe_strategy_ros.solvers.dp.grid import DPGrid, StateBoxes
from fe_strategy_ros.solvers.dp.stochastic import backward_stochastic
from fe_strategy_ros.strategies.dp_policy import sdp_hazard

pytestmark = pytest.mark.skipif(not kernel.AVAILABLE, reason="numba not installed")
TRACK = load_track("marrakesh")
GRID = DPGrid(11, 110, 15, 5)


def _both(monkeypatch, run):
    """``run()`` compiled, then on the numpy reference."""
    kernel.load()
    compiled = run()
    monkeypatch.setattr(kernel, "AVAILABLE", False)
    reference = run()
    monkeypatch.setattr(kernel, "AVAILABLE", True)
    return compiled, reference


def _same(a, b) -> bool:
    return all(x.shape == y.shape and np.array_equal(x.view(np.int64), y.view(np.int64))
               for x, y in zip(a, b, strict=True))


@pytest.mark.parametrize("from_start", [False, True])
def test_a_real_cars_value_tables_are_the_numpy_recursions_bit_for_bit(monkeypatch, from_start):
    car = car_model.draw(car_model.load_profile("typical"), [3], TRACK.laps, 1)
    scen = Scenario(24.0, ((12, 3), (30, 2)))
    a, b = _both(monkeypatch, lambda: solver.backward(TRACK, scen, GRID, car=car,
                                                      from_start=from_start).value)
    assert _same(a, b)
    assert np.isfinite(a[0]).any() and np.isinf(a[20]).any()  # feasible and infeasible nodes


def test_the_stochastic_dps_edge_padded_tables_are_the_numpy_ones_bit_for_bit(monkeypatch):
    hazard = sdp_hazard(TRACK)
    a, b = _both(monkeypatch, lambda: backward_stochastic(TRACK, hazard, GRID).by_status)
    assert _same([x for v in a[:-1] for x in v], [x for v in b[:-1] for x in v])


def test_integer_shifts_and_every_padding_match_the_reference():
    """Shifts on nodes take the copy branch; the SOC and T pads, +inf or the edge, both."""
    rng = np.random.default_rng(4)
    n_soc, n_temp = 12, 9
    boxes = StateBoxes(soc_lo=np.array([0.5, 0.45]), temp_top=np.array([50.0, 50.5]),
                       h_soc=0.01, h_temp=0.5, n_soc=n_soc, n_temp=n_temp,
                       energy_min_kwh=np.zeros(2))
    v_next = rng.uniform(100.0, 200.0, (3, n_soc, n_temp))
    v_next[:, :2] = np.inf
    d_soc = np.array([-0.08, -0.05, -0.0325, -0.01])  # on nodes and between
    d_temp = np.array([0.0, 0.5, 1.25])
    t_lap = rng.uniform(80.0, 90.0, (4, 3))
    for pad in (np.inf, None):
        for corner in ((0, 0), (2, 3)):
            got, ref = (solver._q_mode(v_next, boxes, 0, (d_soc, d_temp, t_lap), 1.0, pad,
                                       corner, compiled=c) for c in (True, False))
            assert _same([got], [ref]), (pad, corner)


def test_a_process_loads_the_compiler_only_after_enough_numpy_work(monkeypatch):
    """A small DP (a node's tables) stays on numpy, without numba's ~0.8 s load; past
    LOAD_AFTER_S of numpy step the process switches, to the same numbers."""
    scen = Scenario(28.0, ((10, 2),))
    monkeypatch.setattr(kernel, "_COMPILED", {})
    monkeypatch.setattr(kernel, "_NUMPY_S", [0.0])
    monkeypatch.setattr(kernel, "LOAD_AFTER_S", 1e9)
    first = solver.backward(TRACK, scen, GRID).value
    assert kernel._COMPILED == {} and kernel._NUMPY_S[0] > 0.0  # numpy, and counted
    assert not kernel.wanted()
    monkeypatch.setattr(kernel, "LOAD_AFTER_S", kernel._NUMPY_S[0])
    assert kernel.wanted()
    again = solver.backward(TRACK, scen, GRID).value
    assert kernel._COMPILED  # loaded by the pass past the threshold
    assert _same(first, again)
