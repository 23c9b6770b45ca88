"""rosbag2-style MCAP files of a race: writing (live recorder and offline), reading, recovery.

The layout follows rosbag2_storage_mcap: profile ``ros2``; one schema per type named
``pkg/msg/Type``, encoding ``ros2msg``, data = the .msg text then each dependency once,
depth-first, each after a line of 80 '=' and ``MSG: pkg/Type``; one channel per fully qualified
topic, message encoding ``cdr``, metadata ``offered_qos_profiles`` (YAML); log_time = receive
time, publish_time = send time; a ``rosbag2`` metadata record at close.

Crash safety: the writer uses small chunks (``chunk_size`` bytes, default 1 = one chunk per
message) and flushes after every message, so a SIGKILLed recorder leaves a file whose complete
chunks hold every message it had received. Such a file has no summary or footer;
:func:`recover` (``python -m fe_strategy_ros.mcap_io recover IN OUT``) streams its records up to
the cut and rewrites them as a complete file, like ``mcap recover``.
"""

from __future__ import annotations

import re
import sys
import time
from pathlib import Path
from typing import IO

import yaml
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from fe_strategy_ros.io import messages

PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
              "int32", "uint32", "int64", "uint64", "string", "wstring"}
SEPARATOR = "=" * 80
RECORDER_LIBRARY = "fe_strategy_ros mcap_io"
#: MCAP metadata record naming the race's conditions a replay needs (the track, as YAML text)
RACE_METADATA = "fe_strategy_race"


# -- schemas --------------------------------------------------------------------------------
def msg_file(pkg: str, name: str) -> Path:
    """The installed ``share/<pkg>/msg/<name>.msg`` (ament index, else the venv's share/)."""
    candidates = []
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory(pkg)) / "msg" / f"{name}.msg")
    except Exception:  # no AMENT_PREFIX_PATH or package not indexed
        pass
    candidates.append(Path(sys.prefix) / "share" / pkg / "msg" / f"{name}.msg")
    for path in candidates:
        if path.is_file():
            return path
    raise FileNotFoundError(f"no .msg file for {pkg}/{name} (looked in "
                            f"{', '.join(str(p) for p in candidates)})")


def _dependencies(text: str, pkg: str) -> list[tuple[str, str]]:
    """(pkg, Type) of every non-primitive field type of a .msg text, in field order."""
    out = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        ftype = line.split()[0]
        if "=" in line.split(None, 1)[-1] and ftype in PRIMITIVES | {"string"}:
            continue  # constant
        base = re.sub(r"\[.*\]$", "", ftype)
        base = re.sub(r"<=\d+$", "", base)
        if base in PRIMITIVES:
            continue
        parts = base.split("/")
        dep = (parts[0], parts[-1]) if len(parts) > 1 else (pkg, parts[0])
        if dep not in out:
            out.append(dep)
    return out


def schema_text(type_name: str) -> str:
    """rosbag2's ``ros2msg`` schema data for ``pkg/msg/Type`` (or ``pkg/Type``)."""
    parts = type_name.split("/")
    pkg, name = parts[0], parts[-1]
    root = msg_file(pkg, name).read_text()
    seen: set[tuple[str, str]] = {(pkg, name)}
    chunks = [root]

    def visit(text: str, p: str) -> None:
        for dep in _dependencies(text, p):
            if dep in seen:
                continue
            seen.add(dep)
            dep_text = msg_file(*dep).read_text()
            chunks.append(f"{SEPARATOR}\nMSG: {dep[0]}/{dep[1]}\n{dep_text}")
            visit(dep_text, dep[0])

    visit(root, pkg)
    return "\n".join(c.rstrip("\n") for c in chunks) + "\n"


def type_name_of(msg_type) -> str:
    """``pkg/msg/Type`` of a generated rclpy message class."""
    mod = msg_type.__module__.split(".")
    return f"{mod[0]}/msg/{msg_type.__name__}"


def _duration(ns: int) -> dict:
    return {"sec": int(ns // 1_000_000_000), "nsec": int(ns % 1_000_000_000)}


def qos_yaml(profiles) -> str:
    """``offered_qos_profiles`` as rosbag2 (bag format 9) writes it, for rclpy QoSProfiles."""
    out = []
    for q in profiles:
        out.append({
            "history": q.history.name.lower(), "depth": int(q.depth),
            "reliability": q.reliability.name.lower(), "durability": q.durability.name.lower(),
            "deadline": _duration(q.deadline.nanoseconds),
            "lifespan": _duration(q.lifespan.nanoseconds),
            "liveliness": q.liveliness.name.lower(),
            "liveliness_lease_duration": _duration(q.liveliness_lease_duration.nanoseconds),
            "avoid_ros_namespace_conventions": bool(q.avoid_ros_namespace_conventions),
        })
    return yaml.safe_dump(out, sort_keys=False)


# -- writing --------------------------------------------------------------------------------
class BagWriter:
    """A rosbag2-style MCAP file written from serialized (CDR) messages."""

    def __init__(self, path: str | Path, chunk_size: int = 1):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 (closed in close())
        self._writer = Writer(self._file, chunk_size=max(int(chunk_size), 1),
                              compression=CompressionType.NONE)
        self._writer.start(profile="ros2", library=RECORDER_LIBRARY)
        self._file.flush()
        self._schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.topics: dict[str, dict] = {}
        self.count = 0
        self.race_metadata: dict[str, str] = {}  # written at close as RACE_METADATA
        self.first_ns: int | None = None
        self.last_ns = 0
        self.closed = False

    def add_topic(self, topic: str, type_name: str, offered_qos: str) -> None:
        if topic in self.channels:
            return
        if type_name not in self._schemas:
            self._schemas[type_name] = self._writer.register_schema(
                type_name, "ros2msg", schema_text(type_name).encode())
        self.channels[topic] = self._writer.register_channel(
            topic, "cdr", self._schemas[type_name],
            {"offered_qos_profiles": offered_qos, "topic_type_hash": ""})
        self.topics[topic] = {"type": type_name, "qos": offered_qos, "count": 0}

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        self._writer.add_message(self.channels[topic], log_time=int(log_time_ns), data=data,
                                 publish_time=int(publish_time_ns),
                                 sequence=self.topics[topic]["count"])
        self._file.flush()
        self.topics[topic]["count"] += 1
        self.count += 1
        self.first_ns = log_time_ns if self.first_ns is None else min(self.first_ns,
                                                                       log_time_ns)
        self.last_ns = max(self.last_ns, log_time_ns)

    def metadata(self) -> dict:
        """rosbag2 BagMetadata (format version 9) for the messages written so far."""
        start = self.first_ns or 0
        dur = max(self.last_ns - start, 0)
        topics = [{"topic_metadata": {"name": t, "type": v["type"],
                                      "serialization_format": "cdr",
                                      "offered_qos_profiles": v["qos"],
                                      "type_description_hash": ""},
                   "message_count": v["count"]} for t, v in self.topics.items()]
        return {"version": 9, "storage_identifier": "mcap",
                "duration": {"nanoseconds": dur},
                "starting_time": {"nanoseconds_since_epoch": start},
                "message_count": self.count, "topics_with_message_count": topics,
                "compression_format": "", "compression_mode": "",
                "relative_file_paths": [self.path.name],
                "files": [{"path": self.path.name,
                           "starting_time": {"nanoseconds_since_epoch": start},
                           "duration": {"nanoseconds": dur}, "message_count": self.count}],
                "custom_data": {}, "ros_distro": "jazzy"}

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        if self.race_metadata:
            self._writer.add_metadata(RACE_METADATA, dict(self.race_metadata))
        self._writer.add_metadata("rosbag2", {"serialized_metadata": yaml.safe_dump(
            {"rosbag2_bagfile_information": self.metadata()}, sort_keys=False)})
        self._writer.finish()
        self._file.close()


def track_metadata(track_file: str | Path) -> dict[str, str]:
    """The RACE_METADATA record of a track file: its name and its YAML text, verbatim."""
    from fe_strategy_ros.core.track import load_track, resolve_track_path

    path = resolve_track_path(track_file)
    return {"track_name": load_track(path).name, "track_yaml": Path(path).read_text()}


def read_race_metadata(path: str | Path) -> dict[str, str]:
    """The RACE_METADATA record of a complete file (empty when the bag has none)."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        for rec in make_reader(f).iter_metadata():
            if rec.name == RACE_METADATA:
                return dict(rec.metadata)
    return {}


def track_from_bag(path: str | Path):
    """The track recorded in the bag (RACE_METADATA), or None."""
    from fe_strategy_ros.core.track import track_from_dict

    text = read_race_metadata(path).get("track_yaml")
    return track_from_dict(yaml.safe_load(text)) if text else None


def write_race_mcap(path: str | Path, track, race: dict, strategist: str,
                    start_time_ns: int | None = None, track_file: str | Path | None = None) -> int:
    """Write a race (the per-lap dict of ``RaceLog.race(i)``) as the live graph records it.

    Same topics, types and QoS metadata as ``fe-strategy race``: ``car_state`` (the grid state,
    then one per lap), ``safety_car`` (one per CarState), ``strategy_command`` (one per lap) and
    ``race_result``. Times are ``start_time_ns`` (default: now) + race time. The track is
    recorded (RACE_METADATA: ``track_file``'s text, else the track written out as YAML). Returns
    the number of messages written.
    """
    from rclpy.serialization import serialize_message

    c = messages

    bag = BagWriter(path)
    if track_file is not None:
        bag.race_metadata = track_metadata(track_file)
    else:
        from fe_strategy_ros.core.track import track_yaml

        bag.race_metadata = {"track_name": track.name, "track_yaml": track_yaml(track)}
    t0 = time.time_ns() if start_time_ns is None else int(start_time_ns)
    for topic, (msg_type, qos) in c.GRAPH_TOPICS.items():
        if topic != c.CLOCK:
            bag.add_topic("/" + topic, type_name_of(msg_type), qos_yaml([qos]))
    for topic, msg, stamp_ns in c.race_to_messages(track, race, strategist, t0):
        bag.write("/" + topic, serialize_message(msg), stamp_ns, stamp_ns)
    bag.close()
    return bag.count


# -- reading and recovery -------------------------------------------------------------------
def read_mcap_messages(path: str | Path) -> list[tuple[str, object, int]]:
    """Every message of a complete file as ``(topic, decoded message, log_time_ns)``.

    Messages are decoded by mcap-ros2-support from the file's own schemas (no ROS needed).
    """
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(ch.topic, msg, m.log_time)
                for _s, ch, m, msg in reader.iter_decoded_messages(log_time_order=False)]


def race_from_mcap(path: str | Path) -> dict:
    """The race dict of a recording (``fe-strategy race`` output or ``write_race_mcap``)."""
    return messages.race_from_messages(read_mcap_messages(path))


def recover(path_in: str | Path, path_out: str | Path) -> dict:
    """Rewrite a truncated (SIGKILL-cut) or complete MCAP as a complete file.

    Streams records up to the first incomplete one; keeps every schema, channel and message of
    the complete chunks, and any ``rosbag2`` metadata. Returns ``{"messages": n, "truncated":
    bool, "error": str}``.
    """
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    metadata = []
    error = ""
    with open(path_in, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message):
                    messages.append(rec)
                elif type(rec).__name__ == "Metadata":
                    metadata.append(rec)
        except Exception as exc:  # the cut: an incomplete record or chunk
            error = f"{type(exc).__name__}: {exc}"
    with open(path_out, "wb") as out:
        w = Writer(out, compression=CompressionType.NONE)
        w.start(profile="ros2", library=RECORDER_LIBRARY + " (recovered)")
        sid = {i: w.register_schema(s.name, s.encoding, s.data) for i, s in schemas.items()}
        cid = {i: w.register_channel(ch.topic, ch.message_encoding, sid.get(ch.schema_id, 0),
                                     dict(ch.metadata)) for i, ch in channels.items()}
        kept = 0
        for m in messages:
            if m.channel_id in cid:
                w.add_message(cid[m.channel_id], log_time=m.log_time, data=m.data,
                              publish_time=m.publish_time, sequence=m.sequence)
                kept += 1
        for md in metadata:
            w.add_metadata(md.name, dict(md.metadata))
        w.finish()
    return {"messages": kept, "truncated": bool(error), "error": error}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 3 or argv[0] != "recover":
        print("usage: python -m fe_strategy_ros.mcap_io recover IN.mcap OUT.mcap",
              file=sys.stderr)
        return 2
    info = recover(argv[1], argv[2])
    print(f"recovered {info['messages']} messages into {argv[2]}"
          + (f" (input cut: {info['error']})" if info["truncated"] else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
