"""The CLI as a Unix tool: a closed stdout ends quietly, each subcommand's own usage on a bad
flag, one spelling per flag (the old one warns), --help says each default once, no command
writes over a shipped file by default, non-finite numbers in a track file exit 2."""

import os
import re
import subprocess
import sys

import pytest
import yaml

from fe_strategy_ros.cli.main import build_parser, main
from fe_strategy_ros.core import resources


def subcommands() -> dict:
    parser = build_parser()
    return next(a for a in parser._actions if a.dest == "command").choices


@pytest.fixture
def closed_stdout(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))  # where crash logs would go
    return tmp_path


def main_into_closed_pipe(argv: list[str]) -> int:
    """``main(argv)`` with stdout a block-buffered pipe whose reader has gone (``| head -1``
    after head quit); set here, inside the test, where pytest's capture does not replace it."""
    r, w = os.pipe()
    os.close(r)
    out, saved = os.fdopen(w, "w", encoding="utf-8"), sys.stdout
    sys.stdout = out
    try:
        return main(argv)
    finally:
        sys.stdout = saved
        try:
            out.close()
        except OSError:
            pass


def _quiet(rc: int, capsys, tmp_path) -> None:
    err = capsys.readouterr().err
    assert rc == 141, err  # 128 + SIGPIPE, as a process killed by the signal
    assert "unexpected error" not in err and "Traceback" not in err and "Broken" not in err
    assert not list((tmp_path / "cache").rglob("crash-*"))


@pytest.mark.parametrize("name", sorted(subcommands()))
def test_help_into_a_closed_pipe_ends_quietly(name, closed_stdout, capsys):
    _quiet(main_into_closed_pipe([name, "--help"]), capsys, closed_stdout)


def _cheap_runs(tmp: str) -> list[list[str]]:
    """Every subcommand that prints before its expensive work, with cheap arguments (race and
    replay: tests/test_readme_examples.py and the ros test below)."""
    params = str(resources.default_aecms_params())
    return [
        ["simulate", "--t0", "26", "--sc", "15:3"],
        ["simulate", "--quiet"],
        ["dp", "--grid", "5,50,5,3", "--out", f"{tmp}/dp"],
        ["dp-sweep", "--be-points", "6", "--temp-points", "11", "--out", f"{tmp}/sweep"],
        ["fit", "--grid", "5,50,5,3", "--max-evals", "1", "--out", f"{tmp}/fit.yaml",
         "--report", f"{tmp}/fit.json"],
        ["calibrate", "--swarm", "3", "--iters", "1", "--out", f"{tmp}/p.yaml",
         "--no-progress"],
        ["generalise", "--params", params, "--n", "1", "--grid", "coarse", "--out",
         f"{tmp}/gen"],
        ["montecarlo", "--n", "1", "--workers", "1", "--strategists", "baseline", "--grid",
         "coarse", "--out", f"{tmp}/mc"],
        ["regulations", "--presets", "paper", "--strategists", "baseline", "--grid", "coarse",
         "--scenarios", "random", "--n", "1", "--out", f"{tmp}/regs"],
        ["bench", "--only", "dp", "--repeats", "1", "--estimate"],
    ]


@pytest.mark.parametrize("index", range(len(_cheap_runs(""))))
def test_output_into_a_closed_pipe_ends_quietly(index, closed_stdout, capsys):
    argv = _cheap_runs(str(closed_stdout))[index]
    _quiet(main_into_closed_pipe(argv), capsys, closed_stdout)


def test_replay_into_a_closed_pipe_ends_quietly(closed_stdout, capsys):
    tmp = closed_stdout
    assert main(["dp", "--grid", "5,50,5,3", "--out", str(tmp / "dp"), "--quiet"]) == 0
    capsys.readouterr()
    _quiet(main_into_closed_pipe(["replay", str(tmp / "dp" / "race"), "--strategist",
                                  "baseline", "--grid", "5,50,5,3", "--out", str(tmp / "r")]),
           capsys, tmp)


@pytest.mark.ros
def test_a_team_race_into_a_closed_pipe_ends_quietly_after_recording_it(tmp_path):
    """``fe-strategy race --cars 2 | head`` once head has quit."""
    from fe_strategy_ros.nodes.rosenv import fresh_domain_id, ros_env

    (tmp_path / "tmp").mkdir()
    env = dict(ros_env(fresh_domain_id()), XDG_CACHE_HOME=str(tmp_path),
               TMPDIR=str(tmp_path / "tmp"), PYTHONUNBUFFERED="")
    r, w = os.pipe()
    os.close(r)
    proc = subprocess.run([sys.executable, "-m", "fe_strategy_ros.cli", "race", "--cars", "2",
                           "--strategist", "baseline", "--record", str(tmp_path / "t.mcap"),
                           "--json", str(tmp_path / "t.json")], stdout=w,
                          stderr=subprocess.PIPE, text=True, env=env, timeout=120)
    os.close(w)
    assert (proc.returncode, proc.stderr) == (141, "")
    assert not list(tmp_path.rglob("crash-*")) and not list((tmp_path / "tmp").iterdir())
    assert (tmp_path / "t.mcap").is_file()  # the race itself was done and recorded


def test_a_real_process_into_a_closed_pipe_exits_141_without_a_word(tmp_path):
    env = dict(os.environ, XDG_CACHE_HOME=str(tmp_path))
    for unbuffered in ("", "1"):  # block-buffered stdout (a user's pipe) and unbuffered
        env["PYTHONUNBUFFERED"] = unbuffered
        r, w = os.pipe()
        os.close(r)
        proc = subprocess.run([sys.executable, "-m", "fe_strategy_ros.cli", "simulate",
                               "--t0", "26"], stdout=w, stderr=subprocess.PIPE, text=True,
                              env=env, timeout=60)
        os.close(w)
        assert (proc.returncode, proc.stderr) == (141, ""), unbuffered
    assert not list(tmp_path.rglob("crash-*"))


@pytest.mark.parametrize("name", ["simulate", "race", "replay", "dp", "montecarlo"])
def test_unknown_flag_prints_the_subcommands_usage(name, capsys):
    assert main([name, *(["b.mcap"] if name == "replay" else []), "--no-such-flag"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"usage: fe-strategy {name} ")
    assert f"fe-strategy {name}: error: unrecognized arguments: --no-such-flag" in err


def test_strategist_is_one_spelling_and_the_old_one_warns(tmp_path, capsys):
    for name in ("simulate", "race", "replay"):
        assert "--strategist" in subcommands()[name].format_help(), name
    assert "--strategy " not in subcommands()["simulate"].format_help()
    new, old = tmp_path / "new.json", tmp_path / "old.json"
    assert main(["simulate", "--strategist", "aecms", "--json", str(new), "--quiet"]) == 0
    assert "deprecated" not in capsys.readouterr().err
    assert main(["simulate", "--strategy", "aecms", "--json", str(old), "--quiet"]) == 0
    assert "--strategy is deprecated, use --strategist" in capsys.readouterr().err
    assert new.read_text() == old.read_text()


def test_race_takes_regulations_like_the_offline_tools():
    args = build_parser().parse_args(["race", "--regulations", "s6"])
    assert args.regulations == "s6"
    from fe_strategy_ros.cli.race import config_from_args

    assert config_from_args(args).regulations == "s6"


def test_help_says_each_default_once_and_every_option_is_explained():
    for name, p in subcommands().items():
        text = p.format_help()
        assert "(default: None)" not in text and "(default: False)" not in text, name
        for action in p._actions:
            if action.help == "==SUPPRESS==" or action.dest == "help":
                continue
            assert action.help, f"{name} {action.option_strings}: no help text"
            said = p.formatter_class(name)._get_help_string(action).replace("%(default)s", "")
            assert len(re.findall(r"\bdefault\b", said)) <= 1, (name, action.option_strings)


def test_fit_never_writes_over_the_shipped_track_by_default(capsys):
    shipped = resources.tracks_dir() / "marrakesh.yaml"
    before = shipped.read_bytes()
    args = build_parser().parse_args(["fit"])
    assert args.out is None  # the default is decided in run_fit: out/fit/<track>.yaml
    for argv in (["fit", "--out", str(shipped)],
                 ["fit", "--report", str(resources.config_dir() / "r.json")],
                 ["calibrate", "--out", str(resources.default_aecms_params())]):
        assert main([*argv, "--grid", "coarse"] if argv[0] == "fit" else argv) == 2
        err = capsys.readouterr().err
        assert "inside the package's shipped files" in err and "--overwrite-shipped" in err
    assert shipped.read_bytes() == before


def test_fit_default_out_is_under_out(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "out").write_text("a file where the folder would go")  # refused before work
    assert main(["fit", "--grid", "coarse", "--max-evals", "1"]) == 2
    assert "--out = 'out/fit/marrakesh.yaml'" in capsys.readouterr().err


def _numbers(node, path=()):
    """(path, value) of every number in a YAML tree."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _numbers(v, (*path, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _numbers(v, (*path, i))
    elif isinstance(node, (int, float)) and not isinstance(node, bool):
        yield path, node


def _set(doc, path, value):
    for key in path[:-1]:
        doc = doc[key]
    doc[path[-1]] = value


def test_non_finite_numbers_in_a_track_file_exit_2_naming_the_field(tmp_path, capsys):
    from fe_strategy_ros.core.track import load_track
    from fe_strategy_ros.core.validation import ConfigError

    text = (resources.tracks_dir() / "marrakesh.yaml").read_text()
    fields = [p for p, _v in _numbers(yaml.safe_load(text))  # each list by its first value
              if p[0] != "reconstruction" and all(k == 0 for k in p if isinstance(k, int))]
    assert ("laps",) in fields and len(fields) > 20
    for path in fields:
        for bad in (float("nan"), float("inf"), -float("inf")):
            doc = yaml.safe_load(text)
            _set(doc, path, bad)
            f = tmp_path / "t.yaml"
            f.write_text(yaml.safe_dump(doc))
            with pytest.raises(ConfigError, match="not finite") as exc:
                load_track(f)
            named = str(path[-2] if isinstance(path[-1], int) else path[-1])
            assert named in str(exc.value), (path, str(exc.value))
    f.write_text(text.replace("\nlaps: 35", "\nlaps: .nan"))
    assert main(["simulate", "--track", str(f)]) == 2
    err = capsys.readouterr().err
    assert "laps = nan: not finite" in err and "unexpected" not in err
