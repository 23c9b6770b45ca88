"""Faults of offline runs: an unexpected error is one line and a log, a failed or
infeasible run leaves the previous outputs as they were, checkpoints and saves survive write
failures and interrupts, and the installed entry point exits 2 with one message.

Split from ``test_bad_inputs.py`` (bad inputs), which it shares ``file_helpers.snapshot`` with.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from file_helpers import snapshot

from fe_strategy_ros.cli.main import main
from fe_strategy_ros.strategies.aecms.params import load_params


def test_unexpected_error_is_one_line_and_a_log(monkeypatch, tmp_path, capsys):
    import fe_strategy_ros.cli.simulate as sim

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setattr(sim, "simulate", lambda *a, **k: 1 / 0)
    assert main(["simulate", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.count("\n") == 1
    log = Path(err.split("full traceback in ")[1].split(";")[0])
    assert log.parent == tmp_path / "fe_strategy_ros" and "ZeroDivisionError" in log.read_text()
    assert main(["--debug", "simulate", "--quiet"]) == 1
    assert "Traceback" in capsys.readouterr().err


def test_infeasible_dp_keeps_the_previous_set(tmp_path, capsys):
    """An infeasible dp into the same folder leaves the good set as it was."""
    out = tmp_path / "D"
    assert main(["dp", "--grid", "coarse", "--quiet", "--out", str(out)]) == 0
    before = snapshot(out)
    assert {"result.json", "race.png"} <= set(before)
    assert main(["dp", "--t0", "57.9", "--grid", "coarse", "--quiet", "--out", str(out)]) == 1
    assert "nothing written" in capsys.readouterr().err
    assert snapshot(out) == before


def test_failed_dp_write_leaves_the_set_and_removes_stale_members(tmp_path, monkeypatch):
    """A write failure half-way through the set changes nothing; a member a later run cannot
    write (no MCAP support) is removed rather than left beside a newer result."""
    import fe_strategy_ros.io.plots as plots

    out = tmp_path / "D"
    assert main(["dp", "--grid", "coarse", "--quiet", "--out", str(out)]) == 0
    before = snapshot(out)
    monkeypatch.setattr(plots, "plot_races", lambda *a, **k: (_ for _ in ()).throw(
        OSError(28, "No space left on device")))
    assert main(["dp", "--t0", "26", "--grid", "coarse", "--quiet", "--out", str(out)]) == 1
    assert snapshot(out) == before and not any(p.name.startswith(".") for p in out.iterdir())
    monkeypatch.undo()
    import fe_strategy_ros.io.bag as bag

    monkeypatch.setattr(bag, "write_race_mcap", lambda *a, **k: (_ for _ in ()).throw(
        ImportError("no rclpy")))
    assert main(["dp", "--t0", "26", "--grid", "coarse", "--quiet", "--out", str(out)]) == 0
    assert json.loads((out / "result.json").read_text())["t0_c"] == 26.0
    assert not (out / "race").exists() and not (out / "race.mcap").exists()


CALIB = ["calibrate", "--swarm", "3", "--iters", "2", "--chunk", "3", "--no-progress"]


def test_checkpoint_path_exact_interrupt_truthful_resume_checked(tmp_path, monkeypatch, capsys):
    """--checkpoint my.ckpt is that file; Ctrl-C says what it holds; --resume
    refuses a checkpoint for another track or other hyperparameters."""
    import fe_strategy_ros.studies.calibrate as study

    ckpt = tmp_path / "my.ckpt"
    real = study.run_pso

    def interrupted(rng, config, lo, hi, cost, state, on_iteration):
        def then_stop(st):
            on_iteration(st)
            raise KeyboardInterrupt
        return real(rng, config, lo, hi, cost, state, then_stop)

    monkeypatch.setattr(study, "run_pso", interrupted)
    args = [*CALIB, "--out", str(tmp_path / "c.yaml"), "--checkpoint", str(ckpt)]
    assert main(args) == 130
    err = capsys.readouterr().err
    assert f"{ckpt} holds iteration 1 of 2" in err
    assert ckpt.is_file() and not (tmp_path / "my.ckpt.npz").exists()
    assert not (tmp_path / "c.yaml").exists()
    monkeypatch.undo()
    for extra, field in ((["--track", "synthetic_street"], "track"),
                         (["--swarm", "4"], "pso.swarm"), (["--weighted"], "option.weighted"),
                         (["--seed", "9"], "option.seed"), (["--s-t-max", "0.4"], "s_t_max")):
        assert main([*args, "--resume", *extra]) == 2
        assert field in capsys.readouterr().err
    assert main([*args, "--resume"]) == 0
    load_params(tmp_path / "c.yaml")


def test_calibrate_output_must_pass_the_loader(tmp_path, monkeypatch):
    """Tables the loader would refuse are never written."""
    import fe_strategy_ros.studies.calibrate as study

    monkeypatch.setattr(study, "params_yaml", lambda *a, **k: "/**/aecms_strategist:\n"
                        "  ros__parameters: {s_soc: [2.0]}\n")
    (tmp_path / "c.yaml").write_text("earlier")
    assert main([*CALIB, "--out", str(tmp_path / "c.yaml")]) == 1
    assert (tmp_path / "c.yaml").read_text() == "earlier"


SAVE_UNDER_LIMIT = textwrap.dedent("""
    import resource, signal, sys
    import numpy as np
    from fe_strategy_ros.io.files import write_bytes
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))
    try:
        write_bytes(sys.argv[1], np.random.default_rng(0).bytes(100000))
    except OSError as exc:
        print("write failed:", exc.strerror)
        sys.exit(3)
""")


@pytest.mark.parametrize("killed", [False, True], ids=["EFBIG", "SIGXFSZ"])
def test_write_failure_mid_save_keeps_the_old_file(tmp_path, killed):
    """A save that fails half-way (file-size limit; the process killed by SIGXFSZ, or the write
    failing) leaves the previous good file whole."""
    target = tmp_path / "my.ckpt"
    target.write_bytes(b"previous good checkpoint")
    code = SAVE_UNDER_LIMIT.replace("signal.SIG_IGN", "signal.SIG_DFL") if killed \
        else SAVE_UNDER_LIMIT
    r = subprocess.run([sys.executable, "-c", code, str(target)], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == (-signal.SIGXFSZ if killed else 3), r.stderr
    assert target.read_bytes() == b"previous good checkpoint"


def test_checkpoint_save_past_the_file_size_limit_keeps_the_good_one(tmp_path):
    """Disk full: a resumed calibrate whose checkpoint save fails (RLIMIT_FSIZE
    below the checkpoint's size) exits 1 in one line and the previous checkpoint still loads."""
    import resource

    from fe_strategy_ros.solvers.pso import PsoState

    ckpt = tmp_path / "my.ckpt"
    args = [*CALIB, "--out", str(tmp_path / "c.yaml"), "--checkpoint", str(ckpt)]
    assert main(args) == 0
    good = ckpt.read_bytes()
    limit = len(good) - 1000

    def small_files():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    args[args.index("--iters") + 1] = "3"
    r = subprocess.run([sys.executable, "-m", "fe_strategy_ros.cli", *args, "--resume"],
                       capture_output=True, text=True, timeout=120, preexec_fn=small_files,
                       env={**os.environ, "XDG_CACHE_HOME": str(tmp_path)})
    assert r.returncode == 1 and "File too large" in r.stderr and "Traceback" not in r.stderr
    assert ckpt.read_bytes() == good and PsoState.load(ckpt)[0].iteration == 2
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize(("argv", "field"), [
    (["dp", "--grid", "100000,100000,1000,100"], "--grid"),
    (["simulate", "--strategist", "nosuch"], "--strategist"),
    (["montecarlo", "--set", "sdp.nosuch=1"], "sdp.nosuch")])
def test_console_script_exit_code_and_message(argv, field, tmp_path):
    """Through the installed entry point, as a user runs it: exit 2 at once, one message."""
    exe = Path(sys.executable).with_name("fe-strategy")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "fe_strategy_ros.cli"]
    r = subprocess.run([*cmd, *argv], capture_output=True, text=True, timeout=120,
                       cwd=tmp_path, env={**os.environ, "XDG_CACHE_HOME": str(tmp_path)})
    assert r.returncode == 2 and field in r.stderr and "Traceback" not in r.stderr + r.stdout
    assert not list(tmp_path.iterdir())  # nothing written, not even a crash log
