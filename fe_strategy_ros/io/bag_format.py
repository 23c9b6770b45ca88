"""What a rosbag2 (Jazzy, bag format version 9) MCAP bag contains, byte for byte where it can.

Read from ros2/rosbag2 at the jazzy branch: ``rosbag2_storage/include/rosbag2_storage/yaml.hpp``
(BagMetadata, TopicMetadata, FileInformation encoders), ``rosbag2_storage/src/rosbag2_storage/
qos.cpp`` (QoS: policy names as strings from version 9 on, durations as ``sec``/``nsec``),
``metadata_io.cpp`` (``metadata.yaml`` = the BagMetadata under ``rosbag2_bagfile_information:``)
and ``rosbag2_storage_mcap/src/mcap_storage.cpp`` (schemas, channels with ``offered_qos_profiles``
and ``topic_type_hash`` metadata, and the ``rosbag2`` metadata record whose
``serialized_metadata`` is the BagMetadata YAML itself, ``version`` at the top level).

rosbag2 writes its YAML with yaml-cpp; :func:`dump_yaml` emits the same block style (sequences
indented under their key, ``""`` for an empty string, ``~`` for an empty map, no final newline).
"""

from __future__ import annotations

import functools
import json
import re
import sys
from pathlib import Path

import yaml

PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
              "int32", "uint32", "int64", "uint64", "string", "wstring"}
SEPARATOR = "=" * 80
BAG_FORMAT_VERSION = 9
ROS_DISTRO = "jazzy"
#: rosbag2's start time before the first message (``nanoseconds::max()``)
NO_START_NS = 2**63 - 1


# -- message definitions and type hashes ----------------------------------------------------
def interface_file(pkg: str, name: str, ext: str = "msg") -> Path:
    """The installed ``share/<pkg>/msg/<name>.<ext>`` (ament index, else the venv's share/)."""
    candidates = []
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory(pkg)) / "msg" / f"{name}.{ext}")
    except Exception:  # no AMENT_PREFIX_PATH or package not indexed
        pass
    candidates.append(Path(sys.prefix) / "share" / pkg / "msg" / f"{name}.{ext}")
    for path in candidates:
        if path.is_file():
            return path
    raise FileNotFoundError(f"no .{ext} file for {pkg}/{name} (looked in "
                            f"{', '.join(str(p) for p in candidates)})")


def msg_file(pkg: str, name: str) -> Path:
    return interface_file(pkg, name, "msg")


#: rosbag2_cpp local_message_definition_source.cpp: a field type at a line start
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
#: its PRIMITIVE_TYPES (no wstring: rosbag2 looks a wstring field up as a message type)
_ROSBAG2_PRIMITIVES = PRIMITIVES - {"wstring"}


def _dependencies(text: str, pkg: str) -> list[str]:
    """rosbag2's ``parse_msg_dependencies``: ``pkg/Type`` of every non-primitive field type,
    as a ``std::set`` holds them (sorted, each once)."""
    deps = set()
    for m in _FIELD_TYPE.finditer(text):
        ftype = m.group(1)
        if ftype not in _ROSBAG2_PRIMITIVES:
            deps.add(ftype if "/" in ftype else f"{pkg}/{ftype}")
    return sorted(deps)


def _split(type_name: str) -> tuple[str, str]:
    parts = type_name.split("/")
    return parts[0], parts[-1]


def schema_text(type_name: str) -> str:
    """rosbag2's ``ros2msg`` schema data for ``pkg/msg/Type`` (or ``pkg/Type``), as
    ``LocalMessageDefinitionSource::get_full_text`` builds it: the .msg text verbatim, then
    for each dependency not seen yet (sorted by name, depth first) ``"\n"``, the separator
    line, ``MSG: pkg/Type`` and that type's text with its own dependencies."""
    seen: set[str] = set()

    def full_text(pkg: str, name: str) -> str:
        text = msg_file(pkg, name).read_text()
        out = text
        for dep in _dependencies(text, pkg):
            if dep not in seen:
                seen.add(dep)
                out += f"\n{SEPARATOR}\nMSG: {dep}\n" + full_text(*_split(dep))
        return out

    return full_text(*_split(type_name))


@functools.cache
def type_hash(type_name: str) -> str:
    """The ``RIHS01_...`` type description hash of ``pkg/msg/Type``, as rosidl generated it
    (``share/<pkg>/msg/<Type>.json``, ``type_hashes``); rosbag2 stores it per topic."""
    pkg, name = _split(type_name)
    doc = json.loads(interface_file(pkg, name, "json").read_text())
    full = f"{pkg}/msg/{name}"
    for entry in doc.get("type_hashes", []):
        if entry.get("type_name") == full:
            return str(entry["hash_string"])
    raise ValueError(f"{interface_file(pkg, name, 'json')}: no type hash for {full}")


def type_name_of(msg_type) -> str:
    """``pkg/msg/Type`` of a generated rclpy message class."""
    mod = msg_type.__module__.split(".")
    return f"{mod[0]}/msg/{msg_type.__name__}"


# -- QoS ------------------------------------------------------------------------------------
def _duration(ns: int) -> dict:
    return {"sec": int(ns // 1_000_000_000), "nsec": int(ns % 1_000_000_000)}


def qos_profiles(profiles) -> list[dict]:
    """rclpy QoSProfiles as rosbag2 (bag format 9) encodes them (``rclcpp::QoS`` encoder)."""
    return [{"history": q.history.name.lower(), "depth": int(q.depth),
             "reliability": q.reliability.name.lower(),
             "durability": q.durability.name.lower(),
             "deadline": _duration(q.deadline.nanoseconds),
             "lifespan": _duration(q.lifespan.nanoseconds),
             "liveliness": q.liveliness.name.lower(),
             "liveliness_lease_duration": _duration(q.liveliness_lease_duration.nanoseconds),
             "avoid_ros_namespace_conventions": bool(q.avoid_ros_namespace_conventions)}
            for q in profiles]


def qos_yaml(profiles) -> str:
    """A channel's ``offered_qos_profiles`` metadata: the profiles' YAML string, as
    ``serialize_rclcpp_qos_vector(profiles, 9)`` writes it."""
    return dump_yaml(qos_profiles(profiles))


# -- BagMetadata ----------------------------------------------------------------------------
def bag_metadata(topics: list[dict], files: list[dict]) -> dict:
    """The BagMetadata mapping (format version 9) of one or more storage files.

    ``topics``: ``{"name", "type", "offered_qos_profiles" (list of dicts), "type_hash",
    "message_count"}``; ``files``: ``{"path", "first_ns", "last_ns", "message_count"}`` (first_ns
    None for a file without messages). Field order and content as SequentialWriter fills them.
    """
    firsts = [f["first_ns"] for f in files if f["first_ns"] is not None]
    start = min(firsts) if firsts else NO_START_NS
    end = max((f["last_ns"] for f in files if f["first_ns"] is not None), default=start)
    return {
        "version": BAG_FORMAT_VERSION, "storage_identifier": "mcap",
        "duration": {"nanoseconds": int(end - start)},
        "starting_time": {"nanoseconds_since_epoch": int(start)},
        "message_count": sum(t["message_count"] for t in topics),
        "topics_with_message_count": [
            {"topic_metadata": {"name": t["name"], "type": t["type"],
                                "serialization_format": "cdr",
                                "offered_qos_profiles": list(t["offered_qos_profiles"]),
                                "type_description_hash": t["type_hash"]},
             "message_count": int(t["message_count"])} for t in topics],
        "compression_format": "", "compression_mode": "",
        "relative_file_paths": [f["path"] for f in files],
        "files": [{"path": f["path"],
                   "starting_time": {"nanoseconds_since_epoch": int(
                       NO_START_NS if f["first_ns"] is None else f["first_ns"])},
                   "duration": {"nanoseconds": int(0 if f["first_ns"] is None
                                                   else f["last_ns"] - f["first_ns"])},
                   "message_count": int(f["message_count"])} for f in files],
        "custom_data": {}, "ros_distro": ROS_DISTRO,
    }


def metadata_record(metadata: dict) -> dict[str, str]:
    """The MCAP ``rosbag2`` metadata record's map (``MCAPStorage::update_metadata``)."""
    return {"serialized_metadata": dump_yaml(metadata)}


def metadata_yaml(metadata: dict) -> str:
    """A bag directory's ``metadata.yaml`` (``MetadataIo::write_metadata``)."""
    return dump_yaml({"rosbag2_bagfile_information": metadata})


def parse_metadata_yaml(text: str) -> dict:
    """The BagMetadata of a ``metadata.yaml`` text (refuses one without the wrapper key)."""
    doc = yaml.safe_load(text)
    if not isinstance(doc, dict) or "rosbag2_bagfile_information" not in doc:
        raise ValueError("not a rosbag2 metadata.yaml (no rosbag2_bagfile_information key)")
    return doc["rosbag2_bagfile_information"]


# -- yaml-cpp style emitter -----------------------------------------------------------------
_PLAIN = re.compile(r"[A-Za-z_/.][A-Za-z0-9_./+-]*|[0-9]+[A-Za-z_/.][A-Za-z0-9_./+-]*")
_RESERVED = {"true", "false", "yes", "no", "on", "off", "y", "n", "null", "~"}


def _scalar(value) -> str:
    if value is None:
        return "~"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    text = str(value)
    if _PLAIN.fullmatch(text) and text.lower() not in _RESERVED:
        return text
    return json.dumps(text)


def _lines(value, indent: int) -> list[str]:
    pad = " " * indent
    if isinstance(value, dict):
        out = []
        for key, item in value.items():
            if isinstance(item, dict) and item:
                out += [f"{pad}{_scalar(key)}:", *_lines(item, indent + 2)]
            elif isinstance(item, list) and item:
                out += [f"{pad}{_scalar(key)}:", *_lines(item, indent + 2)]
            else:
                out.append(f"{pad}{_scalar(key)}: {_inline(item)}")
        return out
    if isinstance(value, list):
        out = []
        for item in value:
            if isinstance(item, dict | list) and item:
                sub = _lines(item, indent + 2)
                out += [f"{pad}- {sub[0][indent + 2:]}", *sub[1:]]
            else:
                out.append(f"{pad}- {_inline(item)}")
        return out
    return [pad + _scalar(value)]


def _inline(value) -> str:
    if isinstance(value, dict):
        return "~"  # only empty maps come here; yaml-cpp emits an empty map node as null
    if isinstance(value, list):
        return "[]"
    return _scalar(value)


def dump_yaml(value) -> str:
    """``YAML::Dump`` of a mapping or sequence: block style, 2-space indent, no final newline."""
    return "\n".join(_lines(value, 0))
