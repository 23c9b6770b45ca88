"""A replay trusts no bag: every damaged, hostile or ambiguous recording is refused with exit 2,
the problem named (and the recover command where recovery helps), no traceback, the earlier
replay outputs untouched. Table-driven; each case builds its bag from one good recording."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from file_helpers import snapshot
from rclpy.serialization import serialize_message
from std_msgs.msg import String

from fe_strategy_ros.cli.main import main
from fe_strategy_ros.core.race import simulate
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.io import bag as bagio
from fe_strategy_ros.io import messages, race_messages
from fe_strategy_ros.io.bag import BagWriter, qos_yaml, type_name_of, write_race_mcap
from fe_strategy_ros.strategies import registry

TRACK = load_track("marrakesh")
#: A 342-byte "billion laughs": 9 ** 9 strings once its aliases are expanded.
BOMB = 'a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]\n' + "".join(
    f"{c}: &{c} [{', '.join([f'*{p}'] * 9)}]\n" for p, c in zip("abcdefgh", "bcdefghi",
                                                                 strict=True))


@pytest.fixture(scope="module")
def race():
    return simulate(TRACK, ScenarioBatch.from_scenarios([Scenario(27.0, ((9, 2),))], TRACK.laps),
                    registry.make_strategy("aecms", TRACK)).race(0)


def write_bag(path: Path, race: dict, cars=("",), strategist="aecms", edit=None,
              track_yaml: str | None = None, meta_extra: dict | None = None) -> Path:
    """A recording of ``race`` for each namespace in ``cars``; ``edit(list)`` may change the
    (topic, msg, stamp) list before it is written; ``meta_extra``: more race metadata."""
    bag = BagWriter(path)
    meta = bagio.track_metadata("marrakesh")
    if track_yaml is not None:
        meta["track_yaml"] = track_yaml
    meta.update(meta_extra or {})
    bag.add_metadata(bagio.RACE_METADATA, meta)
    items = []
    for car in cars:
        prefix = f"/fe_1/{car}/" if car else "/"
        items += [(prefix + t, m, s) for t, m, s in
                  race_messages.race_to_messages(TRACK, race, strategist, 10**18)]
    if edit is not None:
        items = edit(items)
    for topic, msg, stamp in sorted(items, key=lambda x: x[2]):  # bags are in log-time order
        if topic not in bag.channels:
            name = topic.rsplit("/", 1)[-1]
            qos = messages.GRAPH_TOPICS.get(name, (None, messages.LATCHED_QOS))[1]
            bag.add_topic(topic, type_name_of(type(msg)), qos_yaml([qos]))
        bag.write(topic, serialize_message(msg), stamp, stamp)
    bag.close()
    return path


def _cut(frac=None, drop=None):
    def make(d, race):
        p = write_race_mcap(d / "r.mcap", TRACK, race, "aecms", track_file="marrakesh") and \
            d / "r.mcap"
        data = p.read_bytes()
        p.write_bytes(data[:int(len(data) * frac)] if frac is not None else data[:-drop])
        return p
    return make


def _part(d, race):
    write_race_mcap(d / "r.mcap", TRACK, race, "aecms", track_file="marrakesh")
    os.replace(d / "r.mcap", d / "r.mcap.part")
    return d / "r.mcap.part"


def _bytes(data):
    def make(d, race):
        (d / "r.mcap").write_bytes(data)
        return d / "r.mcap"
    return make


def _meta(edit):
    """A bag directory whose metadata.yaml is rewritten by ``edit(text, d)``."""
    def make(d, race):
        b = write_race_mcap(d / "race", TRACK, race, "aecms", track_file="marrakesh") and \
            d / "race"
        text = edit((b / "metadata.yaml").read_text(), d)
        if text is None:
            (b / "metadata.yaml").unlink()
        else:
            (b / "metadata.yaml").write_text(text)
        return b
    return make


def _files(names):
    def edit(text, d):
        shutil.copy(d / "race" / "race_0.mcap", d / "other_race.mcap")
        doc = yaml.safe_load(text)
        doc["rosbag2_bagfile_information"]["relative_file_paths"] = names
        return yaml.safe_dump(doc)
    return edit


def _no_paths(text, d):
    doc = yaml.safe_load(text)
    del doc["rosbag2_bagfile_information"]["relative_file_paths"]
    return yaml.safe_dump(doc)


def _only_part(d, race):
    b = write_race_mcap(d / "race", TRACK, race, "aecms", track_file="marrakesh") and d / "race"
    (b / "metadata.yaml").unlink()
    os.replace(b / "race_0.mcap", b / "race_0.mcap.part")
    return b


def _symlink_out(d, race):
    b = _meta(_files(["race_0.mcap"]))(d, race)
    (b / "race_0.mcap").unlink()
    (b / "race_0.mcap").symlink_to(d / "other_race.mcap")
    return b


def _wrong_type(d, race):
    def edit(items):
        return [(t, String(data="lap"), s) if t == "/car_state" else (t, m, s)
                for t, m, s in items]
    return write_bag(d / "w.mcap", race, edit=edit)


def _conflict(lap):
    def make(d, race):
        def edit(items):
            states = [(t, m, s) for t, m, s in items if t.endswith("/car_state")]
            t, m, s = next(x for x in states if x[1].lap_completed == lap)
            other = type(m)()
            for f in m.get_fields_and_field_types():
                setattr(other, f, getattr(m, f))
            other.soc = float(m.soc) - 0.01
            return [*items, (t, other, s + 1)]
        return write_bag(d / "dup.mcap", race, edit=edit)
    return make


def _second_result(d, race):
    def edit(items):
        t, m, s = next(x for x in items if x[0].endswith("/race_result"))
        other = type(m)()
        for f in m.get_fields_and_field_types():
            setattr(other, f, getattr(m, f))
        other.race_time_s = 1.0  # the forged result of a rogue
        return [*items, (t, other, s + 1)]
    return write_bag(d / "res.mcap", race, edit=edit)


def _car(text, name=None, cars=("",)):
    """A bag whose race metadata records ``text`` as the resolved car profile (of car2 in a
    team), with ``name`` as its car_profile."""
    def make(d, race):
        ns = "fe_1/car2/" if cars != ("",) else ""  # write_bag records cars under /fe_1
        extra = {f"{ns}car_profile_json": text, f"{ns}car_seed": "3",
                 **({f"{ns}car_profile": name} if name else {})}
        return write_bag(d / "car.mcap", race, cars=cars, meta_extra=extra)
    return make


def _fifo(d, race):
    os.mkfifo(d / "pipe.mcap")
    return d / "pipe.mcap"


RECOVER = "fe_strategy_ros.io.bag recover"
# (case id, bag builder, extra argv, text the message must contain, recover hint expected)
CASES = [
    ("truncated 10 %", _cut(0.10), [], "incomplete MCAP", True),
    ("truncated 50 %", _cut(0.50), [], "incomplete MCAP", True),
    ("truncated 99 %", _cut(0.99), [], "incomplete MCAP", True),
    ("last 8 bytes cut", _cut(drop=8), [], "incomplete MCAP", True),
    ("a .part file", _part, [], ".part", True),
    ("random bytes", _bytes(np.random.default_rng(1).bytes(4096)), [], "not an MCAP", False),
    ("empty file", _bytes(b""), [], "empty file", False),
    ("magic only", _bytes(b"\x89MCAP0\r\n" * 2), [], "damaged MCAP", True),
    ("metadata malformed", _meta(lambda t, d: "rosbag2_bagfile_information: [\n"), [],
     "malformed YAML", True),
    ("metadata missing, .part only", _only_part, [], "no metadata.yaml", True),
    ("metadata without paths", _meta(_no_paths), [], "relative_file_paths", True),
    ("metadata not rosbag2", _meta(lambda t, d: "a: 1\n"), [], "rosbag2_bagfile_information",
     True),
    ("metadata alias bomb", _meta(lambda t, d: BOMB), [], "alias", True),
    ("path outside: ..", _meta(_files(["../other_race.mcap"])), [], "'../other_race.mcap'",
     False),
    ("path outside: absolute", _meta(_files(["/etc/passwd"])), [], "'/etc/passwd'", False),
    ("path outside: symlink", _symlink_out, [], "outside the bag directory", False),
    ("path missing", _meta(_files(["race_1.mcap"])), [], "race_1.mcap", True),
    ("car_state of another type", _wrong_type, [], "std_msgs/msg/String", False),
    ("conflicting lap 7", _conflict(7), [], "car_state for lap 7", False),
    ("second grid state", _conflict(0), [], "grid state (lap 0)", False),
    ("second race result", _second_result, [], "a second, different race_result", False),
    ("track_yaml alias bomb", lambda d, r: write_bag(d / "b.mcap", r, track_yaml=BOMB), [],
     "track_yaml", False),
    ("track named to escape", lambda d, r: write_bag(
        d / "n.mcap", r, track_yaml=bagio.track_metadata("marrakesh")["track_yaml"].replace(
            "name: marrakesh", "name: x/../../escaped/pwned")), [], "path separators", False),
    ("two cars, none named", lambda d, r: write_bag(d / "t.mcap", r, cars=("car1", "car2")),
     [], "records 2 cars (car1, car2)", False),
    ("two cars, unknown named", lambda d, r: write_bag(d / "t.mcap", r, cars=("car1", "car2")),
     ["--car", "car3"], "expected one of car1, car2", False),
    ("car profile not JSON", _car("{sigma_e: 0.02", "typical"), [],
     "fe_strategy_race.car_profile_json = '{sigma_e: 0.02': not JSON", False),
    ("car profile not a mapping", _car('"/etc/passwd"'), [],
     "car_profile_json = '\"/etc/passwd\"': expected a JSON mapping of car profile fields",
     False),
    ("car profile negative sigma", _car('{"sigma_e": -0.5}'), [],
     "fe_strategy_race.car_profile_json.sigma_e = -0.5: out of range, expected a number in "
     "[0, 0.2]", False),
    ("car profile bias too large", _car('{"energy_bias": [0.0, 0.5]}', "typical"), [],
     "car_profile_json.energy_bias[1] = 0.5: out of range", False),
    ("car profile NaN", _car('{"sigma_h": NaN}'), [], "car_profile_json = '{\"sigma_h\": "
     "NaN}': not JSON", False),
    ("car profile unknown key", _car('{"colour": "red"}'), [],
     "car_profile_json.colour: unknown key, expected one of name,", False),
    ("car profile huge", _car('{"name": "' + "x" * 50000 + '"}'), [],
     "more characters)': expected JSON text of at most 10000 characters", False),
    ("car profile of another track", _car('{"track": "valencia_synthetic"}'), [],
     "car_profile_json.track = 'valencia_synthetic': the race runs on 'marrakesh'", False),
    ("car profile of a team car", _car('{"sigma_e": "lots"}', cars=("car1", "car2")),
     ["--car", "car2"], "car_profile_json.sigma_e = 'lots': wrong type str", False),
    ("a named pipe", _fifo, [], "named pipe", False),
    ("no such bag", lambda d, r: d / "nosuch.mcap", [], "no such file", False),
]


@pytest.mark.parametrize(("builder", "extra", "needle", "hint"),
                         [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_damaged_or_hostile_bag_is_refused(race, tmp_path, capsys, builder, extra, needle, hint):
    out = tmp_path / "out"
    out.mkdir()
    for name in ("replay.json", "replay.md", "replay.png"):
        (out / name).write_text(f"earlier {name}\n")
    before = snapshot(out)
    path = builder(tmp_path, race)
    rc = main(["replay", str(path), "--strategist", "aecms", "--out", str(out), "--quiet",
               *extra])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert needle in err, err
    assert (RECOVER in err) == hint, err
    assert "Traceback" not in err and "unexpected error" not in err
    assert len(err) < 2500
    assert snapshot(out) == before
    assert not (tmp_path.parent / "escaped").exists()


@pytest.mark.parametrize(("case", "after"), [
    ("truncated 50 %", "car_state missing for laps [25, "),  # the cut race: its first 24 laps
    ("a .part file", ""), ("metadata missing, .part only", ""), ("metadata without paths", "")])
def test_the_recover_command_named_makes_the_bag_readable(race, tmp_path, capsys, case, after):
    builder = dict((c[0], c[1]) for c in CASES)[case]
    path = builder(tmp_path, race)
    assert main(["replay", str(path), "--out", str(tmp_path / "o")]) == 2
    command = capsys.readouterr().err.split(f"{RECOVER} ", 1)[1].split(" (")[0].split()
    assert bagio.main(["recover", *command]) == 0
    fixed = command[-1] if len(command) == 2 else str(path).removesuffix(".part")
    rc = main(["replay", fixed, "--strategist", "aecms", "--out", str(tmp_path / "o"),
               "--quiet"])
    assert (rc, after in capsys.readouterr().err) == (2 if after else 0, True)


def test_one_car_of_a_team_is_chosen_by_name(race, tmp_path, capsys):
    path = write_bag(tmp_path / "team.mcap", race, cars=("car1", "car2"))
    assert main(["replay", str(path), "--car", "car2", "--strategist", "aecms",
                 "--out", str(tmp_path / "o"), "--quiet"]) == 0
    assert "car1" not in capsys.readouterr().err


def test_an_identical_duplicate_is_no_conflict(race, tmp_path):
    path = write_bag(tmp_path / "d.mcap", race, edit=lambda items: [*items, items[0]])
    assert main(["replay", str(path), "--strategist", "aecms", "--out", str(tmp_path / "o"),
                 "--quiet"]) == 0


def test_terminal_escapes_in_bag_strings_never_reach_the_terminal(race, tmp_path, capsys):
    evil = "\x1b]0;pwned\x07\x1b[2J\x1b[31maecms\x9b"
    path = write_bag(tmp_path / "e.mcap", race, strategist=evil)
    assert main(["replay", str(path), "--strategist", "aecms", "--out", str(tmp_path / "o")]) \
        == 0
    text = capsys.readouterr()
    for stream in (text.out, text.err):
        assert "\x1b" not in stream and "\x07" not in stream and "\x9b" not in stream
    assert "\\x1b]0;pwned" in text.out
