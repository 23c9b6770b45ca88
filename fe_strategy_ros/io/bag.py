"""rosbag2 bags of a race: writing (live recorder and offline), reading, recovery.

:class:`BagWriter` decides from the path: ``x.mcap`` is one MCAP file; any other path is a
rosbag2 bag directory ``DIR/<name>_0.mcap`` + ``DIR/metadata.yaml`` (``<name>`` = the folder's
name), what ``ros2 bag record -s mcap -o DIR`` writes. Both carry what rosbag2_storage_mcap
writes (:mod:`fe_strategy_ros.io.bag_format`): profile ``ros2``; one schema per type named
``pkg/msg/Type``, encoding ``ros2msg``, data = the .msg text then each dependency once; one
channel per fully qualified topic, message encoding ``cdr``, metadata ``offered_qos_profiles``
and ``topic_type_hash`` (RIHS01); log_time = receive time, publish_time = send time, messages
in log-time order, ``sequence`` 0 (as rosbag2 jazzy); a ``rosbag2`` metadata record at close.

Crash safety and atomicity: until :meth:`BagWriter.close` the MCAP is written as
``<file>.mcap.part``, one chunk per message (``chunk_size`` bytes, default 1) and flushed after
every message, so a SIGKILLed recorder leaves a ``.part`` whose complete chunks hold every
message it had received. ``close`` finishes the file (summary, footer), renames it onto its
final name and then writes ``metadata.yaml`` (atomically), so a complete name is only ever a
complete file. An older recording under the same name is removed when a writer opens (nobody
mistakes it for the new one). :func:`recover` (``python -m fe_strategy_ros.io.bag recover
PATH``) streams a ``.part`` up to the cut and rewrites it as a complete file (and bag), like
``mcap recover`` followed by ``ros2 bag reindex``.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import IO

import yaml
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.io import messages, race_messages
from fe_strategy_ros.io.bag_format import (
    SEPARATOR,
    bag_metadata,
    dump_yaml,
    metadata_record,
    metadata_yaml,
    qos_yaml,
    schema_text,
    type_hash,
    type_name_of,
)
from fe_strategy_ros.io.bag_reader import (
    METADATA_FILE,
    PART_SUFFIX,
    RACE_METADATA,
    inside,
    metadata_paths,
)
from fe_strategy_ros.io.files import write_text

__all__ = ["SEPARATOR", "BagWriter", "bag_files", "part_path", "qos_yaml", "race_from_mcap",
           "read_mcap_messages", "recover", "schema_text", "type_hash", "type_name_of",
           "write_race_mcap"]

RECORDER_LIBRARY = "fe_strategy_ros io.bag"


# -- paths ----------------------------------------------------------------------------------
def is_bag_dir(path: str | Path) -> bool:
    """A recording path names a bag directory unless it ends in ``.mcap`` (or ``.mcap.part``)."""
    name = Path(path).name
    return not (name.endswith(".mcap") or name.endswith(".mcap" + PART_SUFFIX))


def storage_path(path: str | Path) -> Path:
    """The finished MCAP file of a recording path (``DIR/<name>_0.mcap`` for a bag)."""
    p = Path(path)
    return p / f"{p.name}_0.mcap" if is_bag_dir(p) else p


def part_path(path: str | Path) -> Path:
    """The file a :class:`BagWriter` for ``path`` writes until it closes."""
    s = storage_path(path)
    return s.with_name(s.name + PART_SUFFIX)


def check_bag_target(path: str | Path) -> Path:
    """Refuse a bag directory path that is a file, or a folder holding anything but a bag of
    the same name (``ConfigError``); returns the path."""
    d = Path(path)
    if not is_bag_dir(d):
        return d
    if d.exists() and not d.is_dir():
        raise ConfigError(f"bag directory = {str(d)!r}: exists and is not a folder (a name "
                          f"ending in .mcap records one MCAP file)")
    if d.is_dir():
        ours = {storage_path(d).name, part_path(d).name, METADATA_FILE}
        other = sorted(p.name for p in d.iterdir()
                       if p.name not in ours and not p.name.startswith("."))
        if other:
            raise ConfigError(f"bag directory = {str(d)!r}: holds other files "
                              f"({', '.join(other[:3])}); give a new or empty folder, or a "
                              f"bag written here before")
    return d


def bag_files(path: str | Path) -> list[Path]:
    """The MCAP files of a recording: the file itself, or a bag directory's files in order
    (``metadata.yaml``'s ``relative_file_paths``, else every ``*.mcap`` in it)."""
    p = Path(path)
    if not p.is_dir():
        return [p]
    meta = p / METADATA_FILE
    if meta.is_file():  # each name checked: a bag never reads outside its directory
        return [inside(p, f) for f in metadata_paths(p)]
    files = sorted(p.glob("*.mcap"))
    if not files:
        raise FileNotFoundError(f"{p}: no {METADATA_FILE} and no .mcap file (a recording cut "
                                f"by a crash leaves *.mcap.part: python -m "
                                f"fe_strategy_ros.io.bag recover {p})")
    return files


# -- writing --------------------------------------------------------------------------------
class BagWriter:
    """A rosbag2 MCAP file (``*.mcap``) or bag directory written from serialized messages."""

    def __init__(self, path: str | Path, chunk_size: int = 1):
        self.path = check_bag_target(path)
        self.bag_dir = self.path if is_bag_dir(self.path) else None
        self.storage_path, self.part_path = storage_path(self.path), part_path(self.path)
        self.part_path.parent.mkdir(parents=True, exist_ok=True)
        for stale in (self.storage_path, self.path / METADATA_FILE if self.bag_dir else None):
            if stale is not None:
                stale.unlink(missing_ok=True)
        self._file: IO[bytes] = open(self.part_path, "wb")  # noqa: SIM115 (closed in close())
        self._writer = Writer(self._file, chunk_size=max(int(chunk_size), 1),
                              compression=CompressionType.NONE)
        self._writer.start(profile="ros2", library=RECORDER_LIBRARY)
        self._file.flush()
        self._schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.topics: dict[str, dict] = {}
        self.count = 0
        self.first_ns: int | None = None
        self.last_ns = 0
        self.closed = False

    def add_topic(self, topic: str, type_name: str, offered_qos, *, topic_type_hash=None,
                  schema: tuple[str, bytes] | None = None) -> None:
        """A channel for ``topic``. ``offered_qos``: the ``offered_qos_profiles`` YAML string
        (:func:`qos_yaml`) or its list of dicts. The type hash and schema come from the
        installed interface files unless given (recovery keeps the file's own)."""
        if topic in self.channels:
            return
        if isinstance(offered_qos, str):
            offered_qos = yaml.safe_load(offered_qos) or []
        if type_name not in self._schemas:
            encoding, data = schema or ("ros2msg", schema_text(type_name).encode())
            self._schemas[type_name] = self._writer.register_schema(type_name, encoding, data)
        digest = type_hash(type_name) if topic_type_hash is None else str(topic_type_hash)
        self.channels[topic] = self._writer.register_channel(
            topic, "cdr", self._schemas[type_name],
            {"offered_qos_profiles": dump_yaml(offered_qos), "topic_type_hash": digest})
        self.topics[topic] = {"name": topic, "type": type_name, "type_hash": digest,
                              "offered_qos_profiles": offered_qos, "message_count": 0}

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        """One message, ``log_time_ns`` not before the last one written (the file is in
        log-time order, as ``mcap doctor --strict-message-order`` wants; ValueError else).
        ``sequence`` is 0, as rosbag2 (jazzy) writes it: the per-channel count of written
        messages would tell a reader nothing it cannot count itself."""
        log_time_ns = int(log_time_ns)
        if self.first_ns is not None and log_time_ns < self.last_ns:
            raise ValueError(f"{topic}: log time {log_time_ns} ns is before the last message "
                             f"written ({self.last_ns} ns); a bag is written in log-time order")
        info = self.topics[topic]
        self._writer.add_message(self.channels[topic], log_time=log_time_ns, data=data,
                                 publish_time=int(publish_time_ns), sequence=0)
        self._file.flush()
        info["message_count"] += 1
        self.count += 1
        if self.first_ns is None:
            self.first_ns = log_time_ns
        self.last_ns = log_time_ns

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """An MCAP metadata record besides the ``rosbag2`` one written at close."""
        self._writer.add_metadata(name, dict(data))

    def metadata(self) -> dict:
        """rosbag2 BagMetadata (format version 9) for the messages written so far."""
        return bag_metadata(list(self.topics.values()), [
            {"path": self.storage_path.name, "first_ns": self.first_ns,
             "last_ns": self.last_ns, "message_count": self.count}])

    def close(self) -> None:
        """Finish the file, rename it to its final name, then write ``metadata.yaml``."""
        if self.closed:
            return
        self.closed = True
        meta = self.metadata()
        self._writer.add_metadata("rosbag2", metadata_record(meta))
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        os.replace(self.part_path, self.storage_path)
        if self.bag_dir is not None:
            write_text(self.bag_dir / METADATA_FILE, metadata_yaml(meta))


def track_metadata(track_file: str | Path) -> dict[str, str]:
    """The RACE_METADATA record of a track file: its name and its YAML text, verbatim."""
    from fe_strategy_ros.core.track import load_track, resolve_track_path

    path = resolve_track_path(track_file)
    return {"track_name": load_track(path).name, "track_yaml": Path(path).read_text()}


def read_race_metadata(path: str | Path) -> dict[str, str]:
    """The RACE_METADATA record of a complete recording (empty when it has none)."""
    from mcap.reader import make_reader

    for file in bag_files(path):
        with open(file, "rb") as f:
            for rec in make_reader(f).iter_metadata():
                if rec.name == RACE_METADATA:
                    return dict(rec.metadata)
    return {}


def track_from_bag(path: str | Path, meta: dict[str, str] | None = None):
    """The track recorded in the bag (RACE_METADATA, or ``meta`` read before), or None. Its
    YAML is read within the loader's limits and checked like a track file."""
    from fe_strategy_ros.core.track import track_from_dict
    from fe_strategy_ros.core.validation import load_yaml_text, printable

    text = (read_race_metadata(path) if meta is None else meta).get("track_yaml")
    if not text:
        return None
    where = f"bag = {printable(path, 300)}: {RACE_METADATA} track_yaml"
    try:
        return track_from_dict(load_yaml_text(str(text), where))
    except ConfigError as exc:
        raise ConfigError(str(exc) if str(exc).startswith(where) else f"{where}: {exc}") from None


def write_race_mcap(path: str | Path, track, race: dict, strategist: str,
                    start_time_ns: int | None = None, track_file: str | Path | None = None,
                    car: dict | None = None) -> int:
    """Write a race (the per-lap dict of ``RaceLog.race(i)``) as the live graph records it.

    Same topics, types and QoS metadata as ``fe-strategy race``: ``car_state`` (the grid state,
    then one per lap), ``safety_car`` (one per CarState), ``strategy_command`` (one per lap) and
    ``race_result``. Times are ``start_time_ns`` (default: now) + race time. The track is
    recorded (RACE_METADATA: ``track_file``'s text, else the track written out as YAML). Returns
    the number of messages written. ``car``: the real car (``car_profile``, ``car_seed``) the
    recorder would record beside the track, for replays.
    """
    from rclpy.serialization import serialize_message

    from fe_strategy_ros.core.track import track_yaml

    c = messages

    bag = BagWriter(path)
    meta = track_metadata(track_file) if track_file is not None else \
        {"track_name": track.name, "track_yaml": track_yaml(track)}
    bag.add_metadata(RACE_METADATA, {**meta, **{k: str(v) for k, v in (car or {}).items()}})
    t0 = time.time_ns() if start_time_ns is None else int(start_time_ns)
    ordered = sorted(race_messages.race_to_messages(track, race, strategist, t0),
                     key=lambda m: m[2])
    sent = {topic for topic, _m, _s in ordered}
    for topic, (msg_type, qos) in c.GRAPH_TOPICS.items():  # the truth only of a real car
        if topic != c.CLOCK and (topic != c.GROUND_TRUTH or topic in sent):
            bag.add_topic("/" + topic, type_name_of(msg_type), qos_yaml([qos]))
    for topic, msg, stamp_ns in ordered:  # stable: same-stamp messages keep the graph's order
        bag.write("/" + topic, serialize_message(msg), stamp_ns, stamp_ns)
    bag.close()
    return bag.count


# -- reading and recovery -------------------------------------------------------------------
def read_mcap_messages(path: str | Path) -> list[tuple[str, object, int]]:
    """Every message of a complete file or bag directory as ``(topic, decoded message,
    log_time_ns)``, decoded by mcap-ros2-support from the file's own schemas (no ROS needed)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out = []
    for file in bag_files(path):
        with open(file, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            out += [(ch.topic, msg, m.log_time)
                    for _s, ch, m, msg in reader.iter_decoded_messages(log_time_order=False)]
    return out


def race_from_mcap(path: str | Path) -> dict:
    """The race dict of a recording (``fe-strategy race`` output or ``write_race_mcap``)."""
    return race_messages.race_from_messages(read_mcap_messages(path))


def _read_records(path: Path) -> tuple[dict, dict, list, list, str]:
    """Schemas, channels, messages and non-rosbag2 metadata of a file, up to its first
    incomplete record; and the error that stopped the stream ("" if none)."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    msgs: list[Message] = []
    metadata = []
    error = ""
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message):
                    msgs.append(rec)
                elif type(rec).__name__ == "Metadata" and rec.name != "rosbag2":
                    metadata.append(rec)
        except Exception as exc:  # the cut: an incomplete record or chunk
            error = f"{type(exc).__name__}: {exc}"
    return schemas, channels, msgs, metadata, error


def _recover_paths(path_in: Path, path_out) -> tuple[Path, Path]:
    if is_bag_dir(path_in):  # a bag directory: its .part, else its finished file
        src = part_path(path_in) if part_path(path_in).exists() else storage_path(path_in)
        return src, Path(path_out) if path_out is not None else path_in
    if path_out is None:
        if not path_in.name.endswith(PART_SUFFIX):
            raise ConfigError(f"recover {path_in}: give the output file (only a .part file "
                              f"is recovered onto its own name)")
        path_out = path_in.with_name(path_in.name.removesuffix(PART_SUFFIX))
    return path_in, Path(path_out)


def recover(path_in: str | Path, path_out: str | Path | None = None) -> dict:
    """Rewrite a cut (SIGKILLed: ``*.part``) or complete recording as a complete one.

    ``path_in``: an MCAP file (``path_out`` defaults to a ``.part`` file's own final name) or a
    bag directory (recovered in place unless ``path_out`` is given). Streams the records up
    to the first incomplete one; keeps every schema, channel (QoS, type hash) and message of
    the complete chunks and writes fresh rosbag2 metadata for them. Returns ``{"messages": n,
    "truncated": bool, "error": str, "path": output path}``.
    """
    src, out = _recover_paths(Path(path_in), path_out)
    schemas, channels, msgs, metadata, error = _read_records(src)
    bag = BagWriter(out, chunk_size=1 << 20)
    names = {}
    for cid, ch in channels.items():
        s = schemas.get(ch.schema_id)
        if s is None:
            continue
        bag.add_topic(ch.topic, s.name, ch.metadata.get("offered_qos_profiles", ""),
                      topic_type_hash=ch.metadata.get("topic_type_hash", ""),
                      schema=(s.encoding, s.data))
        names[cid] = ch.topic
    kept = 0
    for m in sorted(msgs, key=lambda m: m.log_time):  # an older file's order may not be
        if m.channel_id in names:
            bag.write(names[m.channel_id], m.data, m.log_time, m.publish_time)
            kept += 1
    for md in metadata:
        bag.add_metadata(md.name, md.metadata)
    bag.close()  # in place, the writer's .part is src itself: read above, replaced here
    return {"messages": kept, "truncated": bool(error), "error": error, "path": str(out)}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) not in (2, 3) or argv[0] != "recover":
        print("usage: python -m fe_strategy_ros.io.bag recover BAG_DIR | IN.mcap[.part] "
              "[OUT]", file=sys.stderr)
        return 2
    try:
        info = recover(argv[1], argv[2] if len(argv) == 3 else None)
    except (ConfigError, OSError) as exc:
        print(f"recover: error: {exc}", file=sys.stderr)
        return 2
    print(f"recovered {info['messages']} messages into {info['path']}"
          + (f" (input cut: {info['error']})" if info["truncated"] else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
