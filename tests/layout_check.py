"""Foxglove / Lichtblick layouts checked against a recorded bag, as the viewer reads them.

A message path is ``/topic``, then filters ``{field OP value}`` (OP one of == != < <= > >=) and
``.field`` / ``[index]`` steps, the topic being the longest bag topic the path starts with
(topics hold slashes). The Plot panel draws path ``i``'s k-th value at the k-th value of its
``xAxisPath`` (pairing by index), so both series must come from the same messages: a filter on
y but not on x draws lap k's value at lap k-1.
"""

from __future__ import annotations

import operator
import re

_OPS = {"==": operator.eq, "!=": operator.ne, "<=": operator.le, ">=": operator.ge,
        "<": operator.lt, ">": operator.gt}
_STEP = re.compile(r"\.([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]|\{([A-Za-z_][A-Za-z0-9_.]*)"
                   r"\s*(==|!=|<=|>=|<|>)\s*([^}]+)\}")


def split_path(path: str, topics) -> tuple[str, list]:
    """(topic, steps) of a message path; AssertionError naming the path if no topic fits."""
    fits = [t for t in topics if path == t or (path.startswith(t) and path[len(t)] in ".{[")]
    assert fits, f"{path!r}: no topic of the bag ({', '.join(sorted(topics))})"
    topic = max(fits, key=len)
    rest, steps = path[len(topic):], []
    while rest:
        m = _STEP.match(rest)
        assert m, f"{path!r}: cannot parse {rest!r}"
        steps.append(m.groups())
        rest = rest[m.end():]
    return topic, steps


def _literal(text: str):
    text = text.strip()
    if text in ("true", "false"):
        return text == "true"
    try:
        return int(text)
    except ValueError:
        try:
            return float(text)
        except ValueError:
            return text.strip("\"'")


def _get(obj, dotted: str, path: str):
    for name in dotted.split("."):
        assert hasattr(obj, name), f"{path!r}: {type(obj).__name__} has no field {name!r}"
        obj = getattr(obj, name)
    return obj


def resolve(path: str, messages: dict[str, list]) -> list[tuple[int, object]]:
    """``(message index, value)`` of every message of the path's topic that passes its
    filters (``messages``: topic -> decoded messages in log-time order)."""
    topic, steps = split_path(path, messages)
    out = []
    for i, msg in enumerate(messages[topic]):
        value, keep = msg, True
        for field, index, f_field, op, f_value in steps:
            if field:
                value = _get(value, field, path)
            elif index is not None:
                assert int(index) < len(value), f"{path!r}: index {index} past {len(value)}"
                value = value[int(index)]
            elif not _OPS[op](_get(value, f_field, path), _literal(f_value)):
                keep = False
                break
        if keep:
            out.append((i, value))
    return out


def check_layout(layout: dict, messages: dict[str, list], types: dict[str, str]) -> int:
    """Every panel's paths resolve on the bag; every plot's x/y series pair the same messages
    (equal lengths, lap k's value at lap k); plotted values are numbers. Returns the number of
    paths checked."""
    checked = 0
    for pid, cfg in layout["configById"].items():
        if pid.startswith("Plot!"):
            x = None
            if cfg.get("xAxisVal") == "custom":
                x = resolve(cfg["xAxisPath"]["value"], messages)
                assert x, f"{pid}: x axis {cfg['xAxisPath']['value']!r} has no values"
                checked += 1
            for p in cfg["paths"]:
                y = resolve(p["value"], messages)
                checked += 1
                assert y, f"{pid}: {p['value']!r} has no values in the bag"
                bad = [v for _, v in y if isinstance(v, str) or not isinstance(v, int | float)]
                assert not bad, f"{pid}: {p['value']!r} plots non-numbers ({bad[:2]})"
                if x is not None:
                    assert len(x) == len(y), (
                        f"{pid}: {p['value']!r} has {len(y)} values, its x axis "
                        f"{cfg['xAxisPath']['value']!r} {len(x)}")
                    assert [i for i, _ in x] == [i for i, _ in y], (
                        f"{pid}: {p['value']!r} and its x axis pair different messages")
        elif "topicPath" in cfg:
            assert resolve(cfg["topicPath"], messages), f"{pid}: {cfg['topicPath']!r} empty"
            checked += 1
        elif "topicToRender" in cfg:
            topic = cfg["topicToRender"]
            assert types.get(topic) == "diagnostic_msgs/msg/DiagnosticArray", (pid, topic)
            assert messages[topic], f"{pid}: no {topic} in the bag"
            checked += 1
    return checked


def bag_messages(path) -> tuple[dict[str, list], dict[str, str]]:
    """(topic -> decoded messages in log-time order, topic -> type name) of a recording."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from fe_strategy_ros.io.bag import bag_files

    messages: dict[str, list] = {}
    types: dict[str, str] = {}
    for file in bag_files(path):
        with open(file, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for schema, ch, _m, msg in reader.iter_decoded_messages(log_time_order=True):
                messages.setdefault(ch.topic, []).append(msg)
                types[ch.topic] = schema.name
    return messages, types
