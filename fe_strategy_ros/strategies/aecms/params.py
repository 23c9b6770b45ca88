"""A-ECMS parameter files: ROS 2 params YAML for the ``aecms_strategist`` node.

Layout::

    aecms_strategist:
      ros__parameters:
        s_soc: [125 doubles]          # C order over (soc, temp, lap): 25*i_soc + 5*i_temp + i_lap
        s_t: [125 doubles]
        soc_breakpoints: [5 doubles]
        temp_breakpoints_c: [5 doubles]
        lap_breakpoints: [5 doubles]
        safety_layer: true
        candidate_be_points: 33
        candidate_tm_points: 31
        track_file: config/tracks/marrakesh.yaml
        # optional: safety_sc_reserve_laps: 0   (see safety.py; written only when > 0)

Every double is written with a decimal point (``1.0``, never ``1``) so ROS 2 types the lists as
double arrays, and with ``repr`` precision so a file loads back into identical tables.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from fe_strategy_ros.core.regulations import Regulations
from fe_strategy_ros.core.track import Track, track_fingerprint
from fe_strategy_ros.core.validation import ConfigError, check_keys, number, read_yaml, vector
from fe_strategy_ros.strategies.aecms.controller import N_BE_DEFAULT, N_TM_DEFAULT
from fe_strategy_ros.strategies.aecms.tables import EquivalenceTables

NODE_NAME = "aecms_strategist"
#: the file's key: the node of that name under any namespace (rcl wildcard syntax)
NODE_KEY = "/**/" + NODE_NAME
TABLE_KEYS = ("s_soc", "s_t", "soc_breakpoints", "temp_breakpoints_c", "lap_breakpoints")
S_RANGE = "[0, 1)"
#: Keys a parameter file's ``ros__parameters`` may hold (``use_sim_time``: any ROS 2 node's;
#: ``track_file``: written by older versions, ignored).
PARAM_KEYS = (*TABLE_KEYS, "safety_layer", "candidate_be_points", "candidate_tm_points",
              "safety_sc_reserve_laps", "calibrated_track", "calibrated_track_fingerprint",
              "calibrated_regulations", "calibrated_regulations_fingerprint", "use_sim_time",
              "track_file")


def _s_table(value: Any, field: str, shape: tuple[int, int, int]) -> np.ndarray:
    n = int(np.prod(shape))
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
        raise ConfigError(f"{field} = {value!r}: expected a list of {n} numbers in {S_RANGE}")
    if any(isinstance(v, bool) for v in value):
        raise ConfigError(f"{field}: expected numbers in {S_RANGE}, got a boolean")
    arr = vector(value, field, 0.0, 1.0)
    if arr.size != n:
        raise ConfigError(f"{field}: has {arr.size} values, expected exactly {n} "
                          f"(= {shape[0]} x {shape[1]} x {shape[2]} breakpoints), "
                          f"each a number in {S_RANGE}")
    if np.any(arr >= 1.0):
        i = int(np.argmax(arr >= 1.0))
        raise ConfigError(f"{field}[{i}] = {arr[i]:g}: out of range, expected a number in "
                          f"{S_RANGE}")
    return arr.reshape(shape)


def tables_from_parameters(mapping: Mapping[str, Any]) -> EquivalenceTables:
    """Validate a ``ros__parameters`` mapping into tables; ConfigError names the field."""
    if not isinstance(mapping, Mapping):
        raise ConfigError(f"ros__parameters: expected a mapping, got {type(mapping).__name__}")
    bps = {}
    for key, lo, hi in (("soc_breakpoints", -1.0, 2.0), ("temp_breakpoints_c", -50.0, 150.0),
                        ("lap_breakpoints", 1.0, 1000.0)):
        if key not in mapping:
            raise ConfigError(f"{key}: missing (required field, strictly increasing numbers "
                              f"in [{lo:g}, {hi:g}])")
        bps[key] = vector(mapping[key], key, lo, hi, min_length=2, increasing=True)
    shape = (bps["soc_breakpoints"].size, bps["temp_breakpoints_c"].size,
             bps["lap_breakpoints"].size)
    tabs = {}
    for key in ("s_soc", "s_t"):
        if key not in mapping:
            raise ConfigError(f"{key}: missing (required field, {int(np.prod(shape))} numbers "
                              f"in {S_RANGE})")
        tabs[key] = _s_table(mapping[key], key, shape)
    return EquivalenceTables(tabs["s_soc"], tabs["s_t"], soc_bp=bps["soc_breakpoints"],
                             temp_bp_c=bps["temp_breakpoints_c"], lap_bp=bps["lap_breakpoints"])


def options_from_parameters(mapping: Mapping[str, Any]) -> dict[str, Any]:
    """The non-table options, validated, with defaults."""
    out: dict[str, Any] = {"safety_layer": True, "n_be": N_BE_DEFAULT, "n_tm": N_TM_DEFAULT,
                           "sc_reserve_laps": 0, "calibrated_track": "",
                           "calibrated_track_fingerprint": "", "calibrated_regulations": "",
                           "calibrated_regulations_fingerprint": ""}
    if "safety_layer" in mapping:
        v = mapping["safety_layer"]
        if not isinstance(v, bool):
            raise ConfigError(f"safety_layer = {v!r}: expected true or false")
        out["safety_layer"] = v
    for key, name, lo, hi in (("candidate_be_points", "n_be", 2, 1001),
                              ("candidate_tm_points", "n_tm", 2, 1001),
                              ("safety_sc_reserve_laps", "sc_reserve_laps", 0, 1000)):
        if key in mapping:
            out[name] = number(mapping[key], key, lo, hi, integer=True)
    for key in ("calibrated_track", "calibrated_track_fingerprint", "calibrated_regulations",
                "calibrated_regulations_fingerprint"):
        if key in mapping:
            if not isinstance(mapping[key], str):
                raise ConfigError(f"{key} = {mapping[key]!r}: expected a string")
            out[key] = mapping[key]
    return out


def read_params_mapping(path: str | Path, node_name: str = NODE_NAME) -> dict[str, Any]:
    """The ``ros__parameters`` of the strategist in a params YAML (keyed ``/**/<node>``,
    ``<node>``, ``/<node>`` or ``/**``), as a new dict."""
    p = Path(path)
    data = read_yaml(p, "parameter file")
    if not isinstance(data, Mapping):
        raise ConfigError(f"parameter file {p}: expected a mapping '{NODE_KEY}:'")
    for key in ("/**/" + node_name, node_name, "/" + node_name, "/**"):
        node = data.get(key)
        if isinstance(node, Mapping) and isinstance(node.get("ros__parameters"), Mapping):
            try:
                check_keys(node["ros__parameters"], PARAM_KEYS, "ros__parameters")
            except ConfigError as exc:
                raise ConfigError(f"parameter file {p}: {exc}") from None
            return dict(node["ros__parameters"])
    raise ConfigError(f"parameter file {p}: {NODE_KEY}.ros__parameters: missing "
                      f"(required mapping)")


def load_params(path: str | Path, node_name: str = NODE_NAME):
    """Read a params YAML -> ``(EquivalenceTables, options)``; errors name the field."""
    params = read_params_mapping(path, node_name)
    try:
        return tables_from_parameters(params), options_from_parameters(params)
    except ConfigError as exc:
        msg = str(exc).removeprefix("ros__parameters.")
        raise ConfigError(f"parameter file {path}: ros__parameters.{msg}") from None


def _floats(values) -> str:
    out = []
    for v in np.asarray(values, dtype=float).ravel():
        if not math.isfinite(v):
            raise ValueError(f"cannot write non-finite value {v}")
        out.append(repr(float(v)))
    return "[" + ", ".join(out) + "]"


def parameters_dict(tables: EquivalenceTables, safety_layer: bool = True,
                    track: Track | None = None, n_be: int = N_BE_DEFAULT,
                    n_tm: int = N_TM_DEFAULT, sc_reserve_laps: int = 0,
                    regulations: Regulations | None = None) -> dict[str, Any]:
    """The ``ros__parameters`` mapping (plain Python types) of a table pair; ``regulations``:
    the race format the tables were calibrated under (None: not recorded)."""
    if tables.n_tables != 1:
        raise ValueError("a parameter file holds exactly one table pair")
    return {
        "s_soc": [float(x) for x in tables.s_soc.ravel()],
        "s_t": [float(x) for x in tables.s_t.ravel()],
        "soc_breakpoints": [float(x) for x in tables.soc_bp],
        "temp_breakpoints_c": [float(x) for x in tables.temp_bp_c],
        "lap_breakpoints": [float(x) for x in tables.lap_bp],
        "safety_layer": bool(safety_layer),
        "candidate_be_points": int(n_be),
        "candidate_tm_points": int(n_tm),
        "calibrated_track": track.name if track else "",
        "calibrated_track_fingerprint": track_fingerprint(track) if track else "",
        "safety_sc_reserve_laps": int(sc_reserve_laps),
        "calibrated_regulations": regulations.name if regulations else "",
        "calibrated_regulations_fingerprint": regulations.fingerprint() if regulations else "",
    }


def params_yaml(tables: EquivalenceTables, safety_layer: bool = True,
                track: Track | None = None, header: str = "",
                    node_key: str = NODE_KEY,
                n_be: int = N_BE_DEFAULT, n_tm: int = N_TM_DEFAULT,
                sc_reserve_laps: int = 0, regulations: Regulations | None = None) -> str:
    """The params YAML text (``header`` lines become ``#`` comments), keyed ``/**/<node>`` so
    it binds under any namespace; ``track`` binds the tables to the track they are for,
    ``regulations`` names the race format they were calibrated under."""
    d = parameters_dict(tables, safety_layer, track, n_be, n_tm, sc_reserve_laps, regulations)
    lines = [f"# {h}".rstrip() for h in header.strip().splitlines()] if header else []
    lines += [
        "# s_soc, s_t: 125 values each, C order over (soc, temp, lap): "
        "index = 25 * i_soc + 5 * i_temp + i_lap",
        f"{node_key}:",
        "  ros__parameters:",
        f"    s_soc: {_floats(d['s_soc'])}",
        f"    s_t: {_floats(d['s_t'])}",
        f"    soc_breakpoints: {_floats(d['soc_breakpoints'])}",
        f"    temp_breakpoints_c: {_floats(d['temp_breakpoints_c'])}",
        f"    lap_breakpoints: {_floats(d['lap_breakpoints'])}",
        f"    safety_layer: {'true' if d['safety_layer'] else 'false'}",
        f"    candidate_be_points: {d['candidate_be_points']}",
        f"    candidate_tm_points: {d['candidate_tm_points']}",
        f"    calibrated_track: {json.dumps(d['calibrated_track'])}",
        f"    calibrated_track_fingerprint: {json.dumps(d['calibrated_track_fingerprint'])}",
    ]
    for key in ("calibrated_regulations", "calibrated_regulations_fingerprint"):
        if d[key]:
            lines.append(f"    {key}: {json.dumps(d[key])}")
    if d["safety_sc_reserve_laps"] > 0:
        lines.append(f"    safety_sc_reserve_laps: {d['safety_sc_reserve_laps']}")
    return "\n".join(lines) + "\n"
