"""Every ``fe-strategy`` command the README shows is parsed by the real CLI, and run with short
arguments (fewer races, a smaller grid: appended, argparse keeps the last) in one temporary
folder: the README cannot drift from the code."""

import re
import shlex
from pathlib import Path

import pytest

from fe_strategy_ros.cli.main import build_parser, main
from fe_strategy_ros.core import resources

README = Path(__file__).resolve().parents[1] / "README.md"

#: subcommand -> arguments appended to the README's to keep the run short (G: a small DP grid)
G = "5,50,5,3"
SHORT = {
    "simulate": [], "dp": ["--grid", G, "--quiet"],
    "regulations": ["--presets", "paper", "--strategists", "baseline", "--grid", G],
    "dp-sweep": ["--be-points", "6", "--temp-points", "11"],
    "fit": ["--max-evals", "1", "--grid", "3,30,3,2"],
    "calibrate": ["--swarm", "3", "--iters", "1", "--no-progress"],
    "table3": ["--grid", G], "figures": ["--grid", G],
    "generalise": ["--n", "2", "--grid", G],
    "montecarlo": ["--n", "2", "--workers", "1", "--strategists", "baseline", "--grid", G],
    "robustness": ["--n", "2", "--workers", "1", "--strategists", "baseline", "--grid", G],
    "replay": ["--grid", G, "--set", f"grid={G}"], "bench": ["--estimate"],
}
#: parsed, not run here: the ROS graph (test_readme_race_example_runs) and the SDP sweep, whose
#: smallest run builds a dozen SDP tables (minutes)
NOT_RUN = {"race", "sdp-frontier"}


def readme_commands() -> list[list[str]]:
    """argv of every ``fe-strategy``/``fe-race``/``tools/dev.sh race`` example of the README:
    inline code, table cells and code-block lines (``a|b`` alternatives: the first)."""
    text = README.read_text().replace("\\|", "|")
    parts = text.split("```")  # odd parts: code blocks, one command per line
    spans = [span for prose in parts[::2] for span in re.findall(r"`([^`\n]+)`", prose)]
    spans += [ln for block in parts[1::2] for ln in block.splitlines()]
    out = []
    for span in spans:
        span = span.split("#")[0].split(" | ")[0].strip()  # a comment, a shell pipe: not args
        m = re.search(r"(?:^|/| )(fe-strategy|fe-race|tools/dev\.sh race)( .*)?$", span)
        if m is None or span.startswith("bash tools/dev.sh run"):
            continue
        args = shlex.split((m.group(2) or "").replace("...", ""))
        argv = args if m.group(1) == "fe-strategy" else ["race", *args]
        argv = [a.split("|")[0] for a in argv]
        if argv and argv not in out:
            out.append(argv)
    return out


def test_the_readme_shows_every_subcommand():
    cmds = {argv[0] for argv in readme_commands()}
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert set(sub.choices) <= cmds, set(sub.choices) - cmds
    assert cmds <= set(SHORT) | NOT_RUN  # a new command in the README gets its short form


def test_every_readme_command_parses():
    parser = build_parser()
    for argv in readme_commands():
        if argv[1:] == ["--help"]:
            continue
        parser.parse_args(_placeholders(argv, Path("/x")))  # SystemExit on a stale flag


def _placeholders(argv: list[str], tmp: Path) -> list[str]:
    """DIR, P.yaml, BAG of the README's commands -> paths in ``tmp`` (P.yaml read: the shipped
    tables; written: a file in tmp)."""
    out = []
    for i, arg in enumerate(argv):
        before = argv[i - 1] if i else ""
        if arg == "DIR":
            arg = str(tmp / f"{argv[0]}-out")
        elif arg == "P.yaml":
            arg = str(resources.default_aecms_params() if before == "--params"
                      else tmp / "P.yaml")
        elif arg == "BAG":
            arg = str(tmp / "dp-out" / "race")  # the dp example's bag
        out.append(arg)
    return out


def test_readme_offline_examples_run(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # relative outputs (r.json, out/...) land here
    cmds = [c for c in readme_commands() if c[0] not in NOT_RUN and c[1:] != ["--help"]
            and "out/race.mcap" not in c]  # the race's own bag: the ros test below
    cmds.sort(key=lambda c: c[0] == "replay")  # the replay reads the dp example's bag
    failed = []
    for argv in cmds:
        full = _placeholders(argv, tmp_path) + SHORT[argv[0]]
        rc = main(full)
        err = capsys.readouterr().err
        if rc != 0:
            failed.append(f"fe-strategy {' '.join(full)}: exit {rc}: {err[-400:]}")
    assert not failed, "\n".join(failed)
    assert (tmp_path / "r.json").is_file() and (tmp_path / "dp-out" / "race.png").is_file()
    assert (tmp_path / "out" / "fit" / "marrakesh.yaml").is_file()


@pytest.mark.ros
def test_readme_race_example_runs(tmp_path, monkeypatch, capsys):
    """``bash tools/dev.sh race`` as the README runs it, with --explain, then the README's
    replay of its bag."""
    monkeypatch.chdir(tmp_path)
    assert ["race", "--explain"] in readme_commands()
    assert main(["race", "--explain", "--t0", "26", "--sc", "15:3"]) == 0
    out = capsys.readouterr().out
    lap15 = next(ln for ln in out.splitlines() if ln.startswith(" 15 SC"))
    assert "SC lap" in lap15 and " 64 " in lap15  # the reason in the lap's own line
    assert "flags 64 = the lap ran behind the safety car" in out
    assert (tmp_path / "out" / "race.mcap").is_file() and (tmp_path / "out" / "race.json").is_file()
    replay = ["replay", "out/race.mcap", "--strategist", "sdp"]
    assert replay in readme_commands()
    assert main(replay) == 0
    assert (tmp_path / "out" / "replay" / "replay.png").is_file()
