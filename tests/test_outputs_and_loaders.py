"""Outputs that are inputs, devices or links; loaders with limits; names in paths; terminal
escapes; bounded messages; the DP estimate on the race's real horizon; tables without
provenance; format warnings. Table-driven CLI cases run in-process: exit 2, the field named,
no traceback, the earlier outputs untouched, and fast (a pipe or /dev/zero refused at once)."""

from __future__ import annotations

import os
import time
from types import SimpleNamespace

import pytest
import yaml
from file_helpers import snapshot

from fe_strategy_ros.cli.main import main
from fe_strategy_ros.core import resources, validation
from fe_strategy_ros.core.regulations import PRESETS
from fe_strategy_ros.core.scenarios import Scenario
from fe_strategy_ros.core.track import load_track, resolve_track_path
from fe_strategy_ros.core.validation import ConfigError, printable
from fe_strategy_ros.solvers.dp import cost

BOMB = 'a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]\n' + "".join(
    f"{c}: &{c} [{', '.join([f'*{p}'] * 9)}]\n" for p, c in zip("abcdefgh", "bcdefghi",
                                                                 strict=True))
ANSI = "\x1b]0;pwned\x07\x1b[2J\x1b[31mred"


def _track_text(**changes) -> str:
    doc = yaml.safe_load(resolve_track_path("marrakesh").read_text())
    doc.update(changes)
    return yaml.safe_dump(doc)


def _params_doc() -> dict:
    return yaml.safe_load(resources.default_aecms_params().read_text())


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, str]:
    d = tmp_path_factory.mktemp("io")
    out = d / "out"
    out.mkdir()
    for name in ("r.json", "c.yaml", "table3.json"):
        (out / name).write_text(f"earlier {name}\n")
    (d / "t.yaml").write_text(_track_text())
    (d / "bomb.yaml").write_text(BOMB)
    os.mkfifo(d / "pipe.yaml")
    os.mkfifo(d / "pipe.json")
    (d / "evil.yaml").write_text(_track_text(name="x/../../escaped/pwned"))
    (d / "ansi.yaml").write_text(_track_text(name=ANSI).replace("\\e", "\\x1b"))
    (d / "huge.yaml").write_text(_track_text(laps=list(range(30_000))))
    (d / "long.yaml").write_text(_track_text(regulations={"preset": "s6",
                                                          "race_duration_s": 18000}))
    p = _params_doc()
    node = p["/**/aecms_strategist"]["ros__parameters"]
    for key in ("calibrated_track", "calibrated_track_fingerprint"):
        node.pop(key, None)
    (d / "noprov.yaml").write_text(yaml.safe_dump(p))
    (d / "dangling.json").symlink_to(d / "nowhere" / "x.json")
    return {"out": str(out), "dir": str(d), "long_name": str(out / ("x" * 300 + ".json")),
            "long_rec": str(out / ("x" * 250 + ".mcap")),
            **{k: str(d / f"{k}.yaml") for k in ("t", "bomb", "pipe", "evil", "ansi", "huge",
                                                  "long", "noprov")},
            "pipe_json": str(d / "pipe.json"), "dangling": str(d / "dangling.json")}


# (argv, text the message must contain)
CASES = [
    # outputs
    ("simulate --track {t} --json {t}", "is the input --track"),
    ("simulate --track marrakesh --json " + str(resolve_track_path("marrakesh")),
     "is the input --track"),
    ("calibrate --track {t} --out {t} --swarm 2 --iters 1", "is the input --track"),
    ("simulate --strategist aecms --params {noprov} --json {noprov}", "is the input --params"),
    ("simulate --json /dev/null", "character device"),
    ("simulate --json {pipe_json}", "named pipe"),
    ("simulate --json {long_name}", "bytes"),
    ("simulate --json {dangling}", "dangling"),
    ("dp --out /dev/null", "character device"),
    ("race --record {long_name}", "bytes a name"),
    ("race --record {long_rec}", "expected at most 200"),
    ("race --track {t} --json {t}", "is the input --track"),
    # loaders
    ("simulate --track {pipe}", "named pipe"),
    ("simulate --track /dev/zero", "character device"),
    ("simulate --track {bomb}", "alias"),
    ("simulate --strategist aecms --params {bomb}", "alias"),
    ("simulate --strategist aecms --params {pipe}", "named pipe"),
    ("simulate --strategist aecms --params /dev/zero", "character device"),
    ("simulate --track {huge}", "laps"),
    # names in paths and on the terminal
    ("calibrate --tracks marrakesh,{evil} --out {out} --swarm 2 --iters 1", "path separators"),
    ("simulate --track {ansi}", "name"),
    ("simulate --track " + ANSI, "no such file"),
    ("simulate --strategist " + ANSI, "strategist"),
    ("race --strategist " + ANSI, "strategist"),
    # tables without provenance: an unknown track, refused like another track's
    ("simulate --strategist aecms --params {noprov}", "calibrated_track_fingerprint: missing"),
    ("table3 --params {noprov} --out {out}", "calibrated_track_fingerprint: missing"),
    # the DP estimate on the race's horizon (a 5-hour timed race: ~230 laps, not 35)
    ("dp --track {long} --grid 101,410,201,61 --out {out}", "--force"),
]


@pytest.mark.parametrize(("argv", "needle"), CASES, ids=[c[0] for c in CASES])
def test_bad_output_or_input_is_refused_at_once(files, capsys, argv, needle):
    before = snapshot(files["out"])
    start = time.perf_counter()
    rc = main(argv.format(**files).split())
    err = capsys.readouterr().err
    assert (rc, needle in err) == (2, True), err
    assert "Traceback" not in err and "unexpected error" not in err
    assert "\x1b" not in err and "\x07" not in err
    assert len(err) < 2500  # bounded (a 30,000-value field quoted: about 199,000 characters)
    assert time.perf_counter() - start < 5.0  # refused before any work, never blocking
    assert snapshot(files["out"]) == before
    assert os.path.exists("/dev/null") and not os.path.isfile("/dev/null")
    assert not (os.path.dirname(files["dir"]) + "/escaped").startswith(files["out"])
    assert not os.path.exists(os.path.join(os.path.dirname(files["out"]), "..", "escaped"))


def _nested(levels: int) -> str:
    return "[" * levels + "]" * levels


def _aliases(n: int) -> str:
    return "a: &a 1\nb: [" + ", ".join(["*a"] * n) + "]\n"


# (YAML text, what the refusal says; None: taken) at each limit and one past it
LIMIT_CASES = [
    (_nested(validation.MAX_DEPTH), None),
    (_nested(validation.MAX_DEPTH + 1), f"nested deeper than {validation.MAX_DEPTH} levels"),
    (_aliases(validation.MAX_ALIASES), None),
    (_aliases(validation.MAX_ALIASES + 1), f"more than {validation.MAX_ALIASES} aliases"),
    ("a: &a [1, *a]\n", "alias *a refers to a node that contains it (a recursive alias)"),
    ("laps: 1\nname: x\nlaps: 2\n", "duplicate key 'laps' (line 3)"),
    (BOMB, "its aliases expand to more than 1,000,000 values"),
    ("x" * (validation.MAX_BYTES + 1), f"{validation.MAX_BYTES + 1:,} characters, expected at "
                                        f"most {validation.MAX_BYTES:,}"),
]


@pytest.mark.parametrize(("text", "refusal"), LIMIT_CASES,
                         ids=["depth", "depth+1", "aliases", "aliases+1", "recursive",
                              "duplicate", "bomb", "size+1"])
def test_yaml_limits_hold_exactly_at_their_bounds(text, refusal):
    """Each limit of the YAML loader (nesting, alias count, recursive alias, duplicate key,
    alias expansion, size) takes its bound and refuses one past it, naming what crossed it."""
    start = time.perf_counter()
    if refusal is None:
        assert validation.load_yaml_text(text, "t.yaml") is not None
    else:
        with pytest.raises(ConfigError) as err:
            validation.load_yaml_text(text, "t.yaml")
        assert str(err.value).startswith("t.yaml: ") and refusal in str(err.value)
    assert time.perf_counter() - start < 5.0


def test_a_yaml_file_past_the_size_limit_is_refused_before_it_is_read(tmp_path):
    big = tmp_path / "big.yaml"
    with open(big, "wb") as fh:  # sparse: nothing written but the size
        fh.truncate(validation.MAX_BYTES + 1)
    start = time.perf_counter()
    with pytest.raises(ConfigError, match=rf"track {big}: {validation.MAX_BYTES + 1:,} bytes, "
                                          rf"expected at most {validation.MAX_BYTES:,}"):
        validation.read_yaml(big, "track")
    assert time.perf_counter() - start < 0.5  # from fstat: not a byte read, nothing parsed
    at = tmp_path / "at.yaml"
    at.write_text("laps: 1\n#\n")  # 10 bytes
    assert validation.read_regular(at, "track", max_bytes=10) == b"laps: 1\n#\n"
    at.write_text("laps: 1\n#\n\n")  # 11 bytes
    with pytest.raises(ConfigError, match="11 bytes, expected at most 10"):
        validation.read_regular(at, "track", max_bytes=10)


def test_a_symlinked_output_is_followed_never_replaced(tmp_path):
    real, link = tmp_path / "real.json", tmp_path / "link.json"
    real.write_text("{}")
    link.symlink_to(real)
    assert main(["simulate", "--json", str(link)]) == 0
    assert link.is_symlink() and os.readlink(link) == str(real)
    assert '"race_time_s"' in real.read_text()


def test_printable_escapes_every_control_character_and_bounds_the_length():
    assert printable(ANSI) == "\\x1b]0;pwned\\x07\\x1b[2J\\x1b[31mred"
    assert printable("a\x9bb\u202ec\nd") == "a\\x9bb\\u202ec\\nd"
    assert printable("x" * 300, 10) == "x" * 10 + "... (290 more characters)"
    assert str(ConfigError("f = " + "9" * 10**6)).endswith("(998004 more characters)")


def test_the_dp_estimate_counts_the_laps_a_timed_race_can_run(files):
    long = load_track(files["long"])
    scen = Scenario(30.0)
    as_paper = cost.estimate(long.with_changes(regulations=PRESETS["paper"]), scen, "fine")
    timed = cost.estimate(long, scen, "fine")
    assert timed.time_s > 8 * as_paper.time_s  # 14 candidate lap counts of 220-233 laps
    with pytest.raises(ConfigError, match="--force"):
        cost.check(cost.estimate(long, scen, "101,410,201,61"), False, "--grid")
    cost.check(cost.estimate(long.with_changes(regulations=PRESETS["paper"]), scen,
                             "101,410,201,61"), False, "--grid")  # what the old guard saw


def test_tables_of_another_race_format_warn_on_the_console(files):
    from fe_strategy_ros.cli.aecms import table_checks
    from fe_strategy_ros.cli.race import table_warnings
    from fe_strategy_ros.strategies.aecms.params import load_params

    s6 = str(resources.config_dir() / "aecms_marrakesh_s6.yaml")
    _tables, opts = load_params(s6)
    track = load_track("marrakesh")
    assert ["calibrated under s6" in w for w in table_checks(track, opts)] == [True]
    args = SimpleNamespace(params=s6, track="marrakesh", regulations=None)
    assert ["calibrated under s6" in w for w in table_warnings(args)] == [True]
    args.regulations = "s6"
    assert table_warnings(args) == []


@pytest.mark.parametrize("tables, warned", [("aecms_marrakesh_s6.yaml", True),
                                            ("aecms_marrakesh.yaml", False)])
def test_table3_says_on_the_console_when_tables_are_of_another_format(tmp_path, capsys,
                                                                       tables, warned):
    """Before any work: the warning, then (a grid past the cost guard) the refusal."""
    rc = main(["table3", "--params", str(resources.config_dir() / tables), "--grid",
               "101,410,201,61", "--out", str(tmp_path / "t3")])
    err = capsys.readouterr().err.splitlines()
    assert rc == 2 and err[-1].startswith("fe-strategy table3: error: --grid = ")
    assert err[:-1] == ([] if not warned else [err[0]])
    assert err[0].startswith("fe-strategy table3: warning: aecms.calibrated_regulations = "
                             "'s6': the tables were calibrated under s6") == warned
    assert not (tmp_path / "t3").exists()


def test_montecarlo_and_replay_warn_once_per_table_strategist(capsys):
    from fe_strategy_ros.cli.args import print_table_warnings

    s6 = str(resources.config_dir() / "aecms_marrakesh_s6.yaml")
    track = load_track("marrakesh")
    print_table_warnings("montecarlo", ["aecms", "baseline"], {"aecms": {"params": s6}}, track)
    err = capsys.readouterr().err.splitlines()
    assert [line.startswith("fe-strategy montecarlo: warning: aecms.calibrated_regulations = "
                            "'s6'") for line in err] == [True]
    print_table_warnings("replay", ["aecms"], {"aecms": {"params": s6}}, track, PRESETS["s6"])
    assert capsys.readouterr().err == ""
    with pytest.raises(ConfigError, match="calibrated_track_fingerprint"):  # another track's
        print_table_warnings("montecarlo", ["aecms"], {"aecms": {"params": s6}},
                             load_track("synthetic_street"))


@pytest.mark.parametrize("outcome", ["committed", "run failed", "disk full at the JSON"])
def test_race_outputs_are_one_set(tmp_path, monkeypatch, outcome):
    """io.files.staged_pair, what ``race`` writes its recording and JSON through."""
    import errno

    from fe_strategy_ros.io import files as fileio

    rec, js = tmp_path / "r.mcap", tmp_path / "r.json"
    rec.write_bytes(b"previous recording")
    js.write_text("{}")
    real_fsync = os.fsync

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    with fileio.staged_pair(rec, js) as outputs:
        outputs["record"].write_bytes(b"this run")  # what the recorder node writes
        if outcome == "committed":
            outputs["commit"]({"race_time_s": 1.0})
        elif outcome == "disk full at the JSON":
            monkeypatch.setattr(os, "fsync", full)
            with pytest.raises(OSError, match="No space"):
                outputs["commit"]({"race_time_s": 1.0})
            monkeypatch.setattr(os, "fsync", real_fsync)
    if outcome == "committed":
        assert (rec.read_bytes(), js.read_text()) == (b"this run", '{\n  "race_time_s": 1.0\n}\n')
        assert outputs["kept"] is None
    else:
        assert (rec.read_bytes(), js.read_text()) == (b"previous recording", "{}")
        assert outputs["kept"] == tmp_path / "r.failed.mcap"
        assert outputs["kept"].read_bytes() == b"this run"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["r.mcap", "r.json"] + ([] if outcome == "committed" else ["r.failed.mcap"]))


def test_regulations_says_on_the_console_when_tables_are_of_another_format(tmp_path, capsys):
    paper = str(resources.config_dir() / "aecms_marrakesh.yaml")
    rc = main(["regulations", "--scenarios", "random", "--n", "1", "--presets", "s6",
               "--strategists", "aecms", "--set", f"aecms.params={paper}", "--grid", "coarse",
               "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 0
    assert [line.startswith("fe-strategy regulations: warning: s6: aecms: aecms.calibrated_"
                            "regulations = 'paper'") for line in err.splitlines()
            if "warning" in line] == [True]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["random.json", "random.md"]


def test_csv_has_a_column_for_every_key_of_any_row(tmp_path):
    import csv

    from fe_strategy_ros.io.files import write_csv

    write_csv(tmp_path / "r.csv", [{"a": 1, "b": 2}, {"a": 3, "learn_car": False}])
    rows = list(csv.DictReader((tmp_path / "r.csv").open()))
    assert rows == [{"a": "1", "b": "2", "learn_car": ""},
                    {"a": "3", "b": "", "learn_car": "False"}]
