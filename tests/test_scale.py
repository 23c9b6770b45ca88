"""Scale-out: batched references, the separable lookahead, execution backends."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fe_strategy_ros.core.plant import initial_state
from fe_strategy_ros.core.scenarios import Scenario
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.solvers.dp import DPGrid, solve
from fe_strategy_ros.solvers.dp.batch import plan_tasks, solve_many
from fe_strategy_ros.solvers.dp.forward import best_command
from fe_strategy_ros.solvers.dp.lookahead import best_command_fast
from fe_strategy_ros.solvers.dp.solver import backward
from fe_strategy_ros.strategies import registry
from fe_strategy_ros.studies.aecms_cost import SwarmCost, default_bounds, swarm_evaluator
from fe_strategy_ros.studies.backend import LocalBackend, make_backend
from fe_strategy_ros.studies.montecarlo import race_time_track, run_montecarlo

TRACK = load_track("marrakesh")


def _random_states(rng, n, lap):
    st = initial_state(TRACK, rng.uniform(18, 40, n), 1.0)
    st.soc[:] = rng.uniform(-0.05, 1.0, n)
    st.am_phase[:] = rng.integers(0, 3, n)
    st.am_used[:] = rng.integers(0, TRACK.attack.max_activations + 1, n)
    return st


@pytest.mark.parametrize("kind", ["reference", "dp_policy", "sdp"])
def test_fast_lookahead_is_the_corner_lookahead(kind):
    """Same commands as forward.best_command on states all over (and outside) the boxes."""
    if kind == "reference":
        tables = backward(race_time_track(TRACK), Scenario(27.0, ((20, 4),)),
                          DPGrid.parse("coarse"))
    else:
        tables = registry.make_strategy(kind, TRACK, grid="coarse").tables
    rng = np.random.default_rng(5)
    for k in (0, 12, 19, 30, TRACK.laps - 1):
        st = _random_states(rng, 300, k)
        sc = rng.random(300) < 0.2
        a = best_command(tables, k, st, sc, 4)
        b = best_command_fast(tables, k, st, sc, 4)
        assert np.array_equal(a.be_lap_kwh, b.be_lap_kwh)
        assert np.array_equal(a.thermal_mode, b.thermal_mode)
        assert np.array_equal(a.attack_mode, b.attack_mode)


def test_batched_references_match_per_scenario_dp():
    """Shared grids and shared tails stay within 0.01 % of solve(), hot T0s included; one
    scenario alone in its family gets exactly solve()'s grid."""
    ref = race_time_track(TRACK)
    scen = [Scenario(29.95), Scenario(20.5), Scenario(26.0),  # a 3-scenario family (no SC)
            Scenario(29.8, ((30, 5),)), Scenario(24.0, ((25, 5),)),  # 5 SC laps, shared tail
            Scenario(25.0, ((1, 2), (20, 3)))]  # alone in its family
    ok, rt = solve_many(ref, scen, "paper")
    for i, s in enumerate(scen):
        r = solve(ref, s, "paper")
        assert ok[i] == r.feasible
        assert abs(rt[i] - r.race_time_s) <= 1e-4 * r.race_time_s
    assert rt[5] == solve(ref, scen[5], "paper").race_time_s


def test_reference_tasks_do_not_change_the_numbers():
    """Cutting the families into one-scenario tasks (no shared tails) gives the same bits."""
    ref = race_time_track(TRACK)
    scen = [Scenario(22.0, ((10, 3),)), Scenario(28.0, ((12, 3),)), Scenario(25.0, ((12, 3),)),
            Scenario(21.0), Scenario(27.5)]
    assert len(plan_tasks(scen, TRACK.laps, 256)) < len(plan_tasks(scen, TRACK.laps, 1))
    a = solve_many(ref, scen, "coarse", chunk=256)
    b = solve_many(ref, scen, "coarse", chunk=1)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


MC_KW = dict(n=4, strategists=["baseline", "dp_policy"], grid="coarse",
             strategy_options={"dp_policy": {"grid": "coarse"}})


def _report(backend):
    rep = run_montecarlo(TRACK, seed=11, backend=backend, **MC_KW)
    rep.pop("timing")
    return json.dumps(rep, sort_keys=True)


@pytest.fixture(scope="module")
def dask_cluster():
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       host="127.0.0.1", dashboard_address=None,
                                       worker_dashboard_address=None)
    yield cluster.scheduler_address
    cluster.close()


def test_local_and_dask_reports_are_bit_identical(dask_cluster):
    with LocalBackend(1) as serial:
        a = _report(serial)
    with LocalBackend(2) as two:
        b = _report(two)
    with make_backend(dask_cluster) as dask:
        assert dask.workers == 2
        c = _report(dask)
    assert a == b == c


def test_swarm_costs_identical_on_every_backend(dask_cluster):
    cost = SwarmCost(TRACK)
    lo, hi = default_bounds(TRACK)
    x = lo + (hi - lo) * np.random.default_rng(2).random((6, lo.size))
    serial = swarm_evaluator(cost, 2)(x)
    with LocalBackend(2) as two:
        local = swarm_evaluator(cost, 2, two)(x)
    with make_backend(dask_cluster) as dask:
        remote = swarm_evaluator(cost, 2, dask)(x)
    assert np.array_equal(serial, local) and np.array_equal(serial, remote)


def _die_once(args):
    flag, x = args
    if x == 1 and not Path(flag).exists():
        Path(flag).write_text("killed")
        os._exit(1)  # the worker process dies mid-task
    return x * x


def test_lost_worker_task_is_retried(dask_cluster, tmp_path):
    with make_backend(dask_cluster) as dask:
        out = dask.map(_die_once, [(str(tmp_path / "flag"), x) for x in range(4)])
    assert out == [0, 1, 4, 9]
    assert (tmp_path / "flag").exists()


def test_bad_cluster_address_is_a_config_error():
    from fe_strategy_ros.core.validation import ConfigError

    with pytest.raises(ConfigError, match="cluster = 'localhost:1'"):
        make_backend("localhost:1")
    with pytest.raises(ConfigError, match="workers = 0"):
        LocalBackend(0)


def test_calibrate_many_tracks_writes_one_params_file_each(tmp_path):
    from fe_strategy_ros.cli.main import main

    rc = main(["calibrate", "--tracks", "marrakesh,synthetic_street", "--swarm", "3",
               "--iters", "1", "--chunk", "2", "--no-progress", "--out", str(tmp_path)])
    assert rc == 0
    import yaml

    from fe_strategy_ros.core.track import load_track, track_fingerprint

    for name in ("marrakesh", "synthetic_street"):  # each file bound to its own track's data
        doc = yaml.safe_load((tmp_path / f"aecms_{name}.yaml").read_text())
        params = doc["/**/aecms_strategist"]["ros__parameters"]
        assert params["calibrated_track"] == name
        assert params["calibrated_track_fingerprint"] == track_fingerprint(load_track(name))
        assert len(params["s_soc"]) == len(params["s_t"]) == 125
    rc = main(["calibrate", "--tracks", "marrakesh,marrakesh", "--swarm", "3", "--iters", "1",
               "--out", str(tmp_path)])
    assert rc == 2


def _slow_square(x):
    import time

    time.sleep(0.05)
    return x * x


class _CtrlCBar:
    """A progress bar whose first update raises KeyboardInterrupt (Ctrl-C mid-run)."""

    def __init__(self, total=0, desc=""):
        pass

    def update(self, n=1):
        raise KeyboardInterrupt

    def close(self):
        pass


@pytest.mark.parametrize("kind", ["local", "dask"])
def test_ctrl_c_cancels_and_the_backend_stays_usable(kind, request):
    backend = (LocalBackend(2) if kind == "local"
               else make_backend(request.getfixturevalue("dask_cluster")))
    with backend:
        with pytest.raises(KeyboardInterrupt):
            backend.map(_slow_square, list(range(40)), progress=_CtrlCBar)
        assert backend.map(_slow_square, [3, 4]) == [9, 16]


def test_conditional_hazard_is_closer_to_the_generator_late_in_the_race():
    """P(SC starts on lap j | lap j-1 green), laps 16-34, measured on the generator's own
    draws: the conditional hazard (the SDP default) is closer than the expected-starts one."""
    from fe_strategy_ros.solvers.dp.stochastic import SCHazard
    from fe_strategy_ros.studies.montecarlo import MC_DISTRIBUTION

    laps, lo, hi = TRACK.laps, 15, 34
    scen = MC_DISTRIBUTION.sample(np.random.default_rng(0), 20000, laps)
    masks = np.array([s.sc_mask(laps) for s in scen])
    starts = np.zeros_like(masks)
    for i, s in enumerate(scen):
        for start, _ in s.sc_periods:
            starts[i, start - 1] = True
    green_before = ~masks[:, lo - 1:hi - 1]
    measured = starts[:, lo:hi][green_before].sum() / green_before.sum()
    w = green_before.sum(axis=0) / green_before.sum()
    cond = float(SCHazard.conditional(MC_DISTRIBUTION, laps).start_p[lo:hi] @ w)
    expected = float(SCHazard.from_distribution(MC_DISTRIBUTION, laps).start_p[lo:hi] @ w)
    assert abs(cond - measured) < abs(expected - measured)
    assert expected < cond < measured * 1.05


def _worker_pids(pid: int) -> list[int]:
    from ros_launch_helpers import children

    return list(children(pid))


@pytest.mark.parametrize(("command", "sig"), [
    (["montecarlo", "--n", "40", "--strategists", "baseline,dp_policy", "--grid", "coarse",
      "--out", "o"], signal.SIGKILL),
    (["montecarlo", "--n", "40", "--strategists", "baseline,dp_policy", "--grid", "coarse",
      "--out", "o"], signal.SIGTERM),
    (["calibrate", "--swarm", "6", "--iters", "50", "--chunk", "2", "--no-progress",
      "--out", "p.yaml"], signal.SIGKILL),
    (["calibrate", "--swarm", "6", "--iters", "50", "--chunk", "2", "--no-progress",
      "--out", "p.yaml"], signal.SIGTERM),
], ids=["montecarlo-kill", "montecarlo-term", "calibrate-kill", "calibrate-term"])
def test_no_worker_outlives_its_parent(tmp_path, command, sig):
    """SIGKILL (the OOM killer) or SIGTERM (a job scheduler) to a ``--workers 2`` study: both
    workers end with it (parent-death signal), none is left reparented to init."""
    from ros_launch_helpers import alive, reap, wait_until

    proc = subprocess.Popen([sys.executable, "-m", "fe_strategy_ros.cli.main", *command,
                             "--workers", "2"], cwd=tmp_path, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL)
    workers = []
    try:
        workers = wait_until(lambda: len(_worker_pids(proc.pid)) >= 2 and
                             _worker_pids(proc.pid), 120, "two workers")
        proc.send_signal(sig)
        proc.wait(30)
        wait_until(lambda: not any(alive(p) for p in workers), 10, "the workers to end")
    finally:
        if proc.poll() is None:
            proc.kill()
        reap(workers)
