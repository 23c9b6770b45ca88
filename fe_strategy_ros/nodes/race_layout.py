"""The Foxglove layout for a recording of namespaced cars (no ROS import).

``config/foxglove_race_layout.json`` is written for one car at the root (``/car_state``, ...).
:func:`layout_for` rewrites it for the cars of a run: every plot and raw-message panel gets one
copy per car, side by side (``/car23/car_state.soc``, titled ``car23: ...``); the /diagnostics
panel is shared (each status names its node and car). ``fe-strategy race`` writes it
beside a recording of namespaced cars (``<record stem>.foxglove.json``).
"""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path

from fe_strategy_ros.core import resources

_TOPIC = re.compile(r"^/(car_state|car_truth|strategy_command|race_result|safety_car)\b")


def template() -> dict:
    return json.loads(resources.config_path("foxglove_race_layout.json").read_text())


def _prefixed(path: str, car: str) -> str:
    return _TOPIC.sub(lambda m: f"/{car}/{m.group(1)}", path) if car else path


def layout_for(cars: list[str], base: dict | None = None) -> dict:
    """The layout with each car's topics (``cars`` are the bag's namespaces; ``""`` = root)."""
    doc = copy.deepcopy(base or template())
    configs = doc["configById"]
    if cars == [""]:
        return doc
    split: dict[str, list[str]] = {}
    for pid, cfg in list(configs.items()):
        if not (pid.startswith("Plot!") or _TOPIC.match(cfg.get("topicPath", ""))):
            continue  # /diagnostics: one panel for all
        del configs[pid]
        split[pid] = [f"{pid}_{car}" for car in cars]
        for car in cars:
            configs[f"{pid}_{car}"] = _for_car(cfg, car)
    doc["layout"] = _replace(doc["layout"], split)
    return doc


def _for_car(cfg: dict, car: str) -> dict:
    out = copy.deepcopy(cfg)
    if "title" in out:
        out["title"] = f"{car}: {out['title']}"
    for p in out.get("paths", []):
        p["value"] = _prefixed(p["value"], car)
    if "xAxisPath" in out:
        out["xAxisPath"]["value"] = _prefixed(out["xAxisPath"]["value"], car)
    if "topicPath" in out:
        out["topicPath"] = _prefixed(out["topicPath"], car)
    return out


def _replace(node, split: dict[str, list[str]]):
    """Each leaf id in ``split`` becomes a row of its copies."""
    if isinstance(node, str):
        ids = split.get(node)
        if not ids:
            return node
        tree = ids[-1]
        for i in range(len(ids) - 2, -1, -1):
            tree = {"direction": "row", "first": ids[i], "second": tree,
                    "splitPercentage": 100.0 / (len(ids) - i)}
        return tree
    return {k: (_replace(v, split) if k in ("first", "second") else v) for k, v in node.items()}


def layout_path(record: str | Path) -> Path:
    p = Path(record)
    return p.with_name(f"{p.stem if p.suffix else p.name}.foxglove.json")
