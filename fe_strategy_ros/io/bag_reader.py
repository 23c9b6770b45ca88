"""A recording read as untrusted input (``replay``): every check before a message is decoded.

What a bag may name and hold is checked like any other input, each failure a ConfigError
(exit 2) naming the bag, what is wrong and, where :func:`~fe_strategy_ros.io.bag.recover` can
help, the command that runs it:

- a bag directory's ``metadata.yaml`` is a regular YAML file within the loader's limits, a
  rosbag2 ``rosbag2_bagfile_information`` with ``relative_file_paths``; each is a plain relative
  path that stays inside the directory (no ``..``, not absolute, no symlink out) and names a
  regular file (rosbag2's own reader would open ``../x`` or ``/etc/passwd``);
- each MCAP file is a regular, non-empty file starting and ending with the MCAP magic (a cut
  file lacks the footer: ``recover``), whose race topics have the race's message types;
- one car: topics are grouped by namespace; with several cars ``car`` must name one;
- one state per lap: a second, different ``car_state`` for a lap (the grid state included) or a
  second, different ``race_result`` is refused naming the lap.

Strings from the bag shown to a terminal go through
:func:`~fe_strategy_ros.core.validation.printable` (no terminal escapes reach it).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path, PurePosixPath

from fe_strategy_ros.core.validation import (
    ConfigError,
    file_kind,
    load_yaml_text,
    printable,
    read_regular,
)
from fe_strategy_ros.io import messages, race_messages
from fe_strategy_ros.io.bag_format import type_name_of

MCAP_MAGIC = b"\x89MCAP0\r\n"
#: MCAP metadata record of the race's conditions a replay needs: the track, as YAML text
RACE_METADATA = "fe_strategy_race"
METADATA_FILE = "metadata.yaml"
PART_SUFFIX = ".part"
RECOVER = "python -m fe_strategy_ros.io.bag recover"
#: The race topics (last name component) and the type each must have.
RACE_TYPES = {name: type_name_of(t) for name, (t, _qos) in messages.GRAPH_TOPICS.items()
              if not name.startswith("/")}


def _show(path) -> str:
    return printable(path, 300)


def recover_hint(path: Path) -> str:
    """``; recover it with: python -m ... recover ...`` for a recording, "" where it cannot
    help."""
    if path.is_dir():
        name = path.name
        if any((path / f"{name}_0.mcap{s}").is_file() for s in ("", PART_SUFFIX)):
            return f"; recover it with: {RECOVER} {_show(path)}"
        return ""
    if path.name.endswith(PART_SUFFIX):
        return f"; recover it with: {RECOVER} {_show(path)}"
    out = path.with_name(f"{path.stem}_recovered.mcap")
    return f"; recover what it holds with: {RECOVER} {_show(path)} {_show(out)}"


def metadata_paths(bag_dir: Path, field: str = "bag") -> list[str]:
    """``relative_file_paths`` of a bag directory's metadata.yaml, read within limits."""
    meta = bag_dir / METADATA_FILE
    where = f"{field} = {_show(bag_dir)}: {METADATA_FILE}"
    hint = recover_hint(bag_dir) + " (it rewrites metadata.yaml from the MCAP)"
    try:
        data = read_regular(meta, where)
        doc = load_yaml_text(data.decode(errors="replace"), where)
    except ConfigError as exc:
        raise ConfigError(f"{exc}{hint if recover_hint(bag_dir) else ''}") from None
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise ConfigError(f"{where}: not a rosbag2 metadata file (no "
                          f"rosbag2_bagfile_information mapping){hint}")
    files = info.get("relative_file_paths")
    if not isinstance(files, list) or not files or not all(isinstance(f, str) for f in files):
        raise ConfigError(f"{where}: relative_file_paths = {files!r}: expected a non-empty "
                          f"list of file names{hint}")
    return files


def inside(bag_dir: Path, name: str, field: str = "bag") -> Path:
    """The file ``name`` of a bag directory; refuses a path that leaves it."""
    pure = PurePosixPath(name)
    where = f"{field} = {_show(bag_dir)}: {METADATA_FILE} relative_file_paths"
    if (not name or pure.is_absolute() or ".." in pure.parts or "\\" in name
            or not name.isprintable()):
        raise ConfigError(f"{where} names {name!r}: expected a file inside the bag directory "
                          f"(a relative path without '..'); a bag never reads outside its "
                          f"directory")
    path = bag_dir / pure
    real, root = os.path.realpath(path), os.path.realpath(bag_dir)
    if os.path.commonpath([real, root]) != root:
        raise ConfigError(f"{where} names {name!r}, a link to {_show(real)} outside the bag "
                          f"directory: refused")
    return path


def recording_files(path: str | Path, field: str = "bag") -> list[Path]:
    """The MCAP files of a recording (a file or a bag directory), every one checked
    (:func:`check_mcap`)."""
    p = Path(path)
    if not p.exists():
        part = Path(f"{p}{PART_SUFFIX}")
        hint = (f" (a recording cut short is left as {_show(part)}; recover it with: "
                f"{RECOVER} {_show(part)})" if part.is_file() else "")
        raise ConfigError(f"{field} = {_show(p)}: no such file or bag directory{hint}")
    if p.is_dir():
        if (p / METADATA_FILE).exists() or (p / METADATA_FILE).is_symlink():
            files = [inside(p, f, field) for f in metadata_paths(p, field)]
        else:
            files = sorted(p.glob("*.mcap"))
            if not files:
                raise ConfigError(f"{field} = {_show(p)}: no {METADATA_FILE} and no .mcap "
                                  f"file{recover_hint(p) or ' (not a recording)'}")
    else:
        files = [p]
    for f in files:
        check_mcap(f, p, field)
    return files


def check_mcap(file: Path, bag: Path, field: str = "bag") -> None:
    """Refuse a file that is not a complete MCAP (missing, not regular, empty, no magic)."""
    where = f"{field} = {_show(bag)}" + ("" if file == bag else f": {_show(file.name)}")
    try:
        st = os.stat(file)
    except OSError as exc:
        raise ConfigError(f"{where}: cannot read ({exc.strerror}){recover_hint(bag)}") from None
    if not stat.S_ISREG(st.st_mode):
        raise ConfigError(f"{where}: is {file_kind(st.st_mode)}, expected an MCAP file")
    if file.name.endswith(PART_SUFFIX):
        raise ConfigError(f"{where}: a recording still being written or cut by a crash "
                          f"(.part){recover_hint(file if file == bag else bag)}")
    if st.st_size == 0:
        raise ConfigError(f"{where}: an empty file, expected an MCAP recording")
    with open(file, "rb") as fh:
        head = fh.read(len(MCAP_MAGIC))
        fh.seek(max(0, st.st_size - len(MCAP_MAGIC)))
        tail = fh.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        raise ConfigError(f"{where}: not an MCAP file (it does not start with the MCAP magic "
                          f"bytes)")
    if tail != MCAP_MAGIC or st.st_size < 2 * len(MCAP_MAGIC):
        raise ConfigError(f"{where}: incomplete MCAP file (no footer: cut short, e.g. a "
                          f"recorder killed or a disk that filled){recover_hint(bag)}")


def read_raw(path: str | Path, field: str = "bag") -> tuple[list[tuple], dict[str, str]]:
    """Every message of a recording as ``(topic, type name, raw bytes, decoded, log_time)`` and
    its race metadata record; any damage a ConfigError."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    p = Path(path)
    out, meta = [], {}
    factory = DecoderFactory()
    for file in recording_files(p, field):
        try:
            with open(file, "rb") as f:
                reader = make_reader(f)
                for rec in reader.iter_metadata():
                    if rec.name == RACE_METADATA and not meta:
                        meta = dict(rec.metadata)
                decoders = {}
                for schema, ch, m in reader.iter_messages(log_time_order=False):
                    if ch.id not in decoders:
                        check_type(ch.topic, schema, p, field)
                        decoders[ch.id] = factory.decoder_for(ch.message_encoding, schema)
                    if decoders[ch.id] is None:
                        raise ValueError(f"topic {ch.topic}: no decoder for encoding "
                                         f"{ch.message_encoding!r}")
                    out.append((ch.topic, schema.name, m.data, decoders[ch.id](m.data),
                                m.log_time))
        except ConfigError:
            raise
        except Exception as exc:  # noqa: BLE001 (any damage inside the file)
            what = printable(f"{type(exc).__name__}: {exc}", 200)
            raise ConfigError(f"{field} = {_show(p)}: damaged MCAP {_show(file.name)} "
                              f"({what}){recover_hint(p)}") from None
    return out, meta


def check_type(topic: str, schema, bag: Path, field: str = "bag") -> None:
    """A race topic must carry the race's type (a ``car_state`` of another type is refused)."""
    name = topic.rsplit("/", 1)[-1]
    want = RACE_TYPES.get(name)
    got = schema.name if schema is not None else "(no schema)"
    if want is not None and got != want:
        raise ConfigError(f"{field} = {_show(bag)}: topic {_show(topic)} has type "
                          f"{_show(got)}, expected {want}")


def car_of(topic: str) -> str:
    """The namespace of a race topic (``/fe_1/car2/car_state`` -> ``/fe_1/car2``)."""
    return topic.rsplit("/", 1)[0] or "/"


def cars(raw: list[tuple]) -> list[str]:
    """The namespaces that recorded a car_state, in order."""
    return sorted({car_of(t) for t, *_ in raw if t.rsplit("/", 1)[-1] == messages.CAR_STATE})


def select_car(raw: list[tuple], car: str | None, bag: Path, field: str = "bag") -> list[tuple]:
    """The race messages of one car (``car``: its namespace or the namespace's last name)."""
    found = cars(raw)
    shown = ", ".join(_show(c.rsplit("/", 1)[-1] or c) for c in found)
    if car is None:
        if len(found) > 1:
            raise ConfigError(f"{field} = {_show(bag)}: records {len(found)} cars ({shown}); "
                              f"expected --car NAME to choose one")
        chosen = found[0] if found else None
    else:
        want = car.strip("/")
        match = [c for c in found if c.strip("/") == want or c.rsplit("/", 1)[-1] == want]
        if len(match) != 1:
            raise ConfigError(f"--car = {car!r}: the bag records "
                              f"{'no such car' if not match else 'several of that name'}, "
                              f"expected one of {shown or '(no car_state recorded)'}")
        chosen = match[0]
    return [r for r in raw if r[0].rsplit("/", 1)[-1] in RACE_TYPES and car_of(r[0]) == chosen]


def check_unique(raw: list[tuple], bag: Path, field: str = "bag") -> None:
    """One car_state per lap and one race_result: a second, different one is refused."""
    seen: dict[tuple, bytes] = {}
    for topic, _type, data, msg, _t in raw:
        name = topic.rsplit("/", 1)[-1]
        if name == messages.CAR_STATE:
            key = (name, int(msg.lap_completed))
        elif name == messages.RACE_RESULT:
            key = (name, 0)
        else:
            continue
        if key in seen and seen[key] != bytes(data):
            what = ("race_result" if name == messages.RACE_RESULT else
                    "grid state (lap 0)" if key[1] == 0 else f"car_state for lap {key[1]}")
            raise ConfigError(f"{field} = {_show(bag)}: a second, different {what} on "
                              f"{_show(topic)}; a recording holds one per lap (two "
                              f"publishers, or two races in one bag?): refused")
        seen.setdefault(key, bytes(data))


def clean(value):
    """Every string of a race dict made printable (bag strings reach the terminal)."""
    if isinstance(value, str):
        return printable(value, 500)
    if isinstance(value, list):
        return [clean(v) for v in value]
    if isinstance(value, dict):
        return {k: clean(v) for k, v in value.items()}
    return value


def car_metadata(meta: dict, namespace: str) -> dict:
    """The race metadata as seen by the car of ``namespace`` (bag name, e.g. ``/car23``):
    a team records each car's real car as ``car23/car_profile`` / ``car23/car_profile_json``
    / ``car23/car_seed``."""
    ns = namespace.strip("/")
    if not ns:
        return meta
    keys = ("car_profile", "car_profile_json", "car_seed")
    own = {k: meta[f"{ns}/{k}"] for k in keys if f"{ns}/{k}" in meta}
    if not own:
        return meta
    return {**{k: v for k, v in meta.items() if k not in keys}, **own}


def read_recording(path: str | Path, car: str | None = None, field: str = "bag"):
    """(race dict of one car, race metadata record) of an untrusted recording."""
    p = Path(path)
    raw, meta = read_raw(p, field)
    mine = select_car(raw, car, p, field)
    check_unique(mine, p, field)
    if mine:  # a team's car: its own car_profile / car_seed, as a single race records them
        meta = car_metadata(meta, car_of(mine[0][0]))
    try:
        race = race_messages.race_from_messages([(t, m, lt) for t, _s, _d, m, lt in mine],
                                           require_result=False)
    except (ValueError, AttributeError, TypeError) as exc:
        raise ConfigError(f"{field} = {_show(p)}: {printable(exc, 300)}") from None
    return clean(race), meta
