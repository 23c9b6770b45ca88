"""The one way to make the A-ECMS strategist: from a params file, or from the same values given
one by one (what the ROS node declares as parameters), with per-option overrides.

The option names are the params file's keys, so ``--ros-args --params-file P.yaml`` and
``make_strategy("aecms", track, params="P.yaml")`` mean the same thing. Tables carry the track
they were calibrated for (``calibrated_track``, ``calibrated_track_fingerprint``): using them on
another track is refused unless ``allow_track_mismatch`` is set, which is then reported in the
strategy's ``warnings``. They also name the race format they were calibrated under
(``calibrated_regulations``): without a params file the shipped tables of the track and
format are used (:func:`~fe_strategy_ros.core.resources.default_aecms_params`), and tables run
under another format than their own are reported in ``warnings``.
"""

from __future__ import annotations

from fe_strategy_ros.core import resources
from fe_strategy_ros.core.regulations import PRESETS, Regulations
from fe_strategy_ros.core.track import Track, track_fingerprint
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.strategies.aecms.params import (
    TABLE_KEYS,
    options_from_parameters,
    read_params_mapping,
    tables_from_parameters,
)
from fe_strategy_ros.strategies.aecms.strategy import AecmsStrategy
from fe_strategy_ros.strategies.options import Builder, Option

_TABLE_HELP = {
    "s_soc": "s_SOC at the breakpoint grid (125 doubles, index [soc][temp][lap], C order)",
    "s_t": "s_T at the breakpoint grid (125 doubles)",
    "soc_breakpoints": "SOC breakpoints of the tables (increasing)",
    "temp_breakpoints_c": "battery temperature breakpoints [C] (increasing)",
    "lap_breakpoints": "lap breakpoints (increasing)",
}

OPTIONS = (
    Option("params", "str", "", "A-ECMS params file (written by fe-strategy calibrate); empty: "
           "the tables given as options, else the shipped Marrakesh tables"),
    *(Option(k, "float_list", None, _TABLE_HELP[k]) for k in TABLE_KEYS),
    Option("safety_layer", "bool", None, "mask commands that would break SOC(N) > 0 or "
           "T(N) <= T_max (default: the params file's value)"),
    Option("candidate_be_points", "int", None, "BE_lap candidates searched per decision", 2, 1001),
    Option("candidate_tm_points", "int", None, "thermal-mode candidates per decision", 2, 1001),
    Option("safety_sc_reserve_laps", "int", None, "safety layer: energy reserve for an SC of "
           "this many laps (default: the params file's value, 0)", 0, 1000),
    Option("calibrated_track", "str", None, "track the tables were calibrated for"),
    Option("calibrated_track_fingerprint", "str", None, "fingerprint of that track's data"),
    Option("calibrated_regulations", "str", None, "race format the tables were calibrated "
           "under (empty: paper)"),
    Option("calibrated_regulations_fingerprint", "str", None, "fingerprint of those rules"),
    Option("allow_track_mismatch", "bool", False, "use tables calibrated for another track "
           "(reported as a warning)"),
)


def build(track: Track, params: str, allow_track_mismatch: bool,
          binding_track: Track | None = None, regulations: Regulations | None = None,
          **values) -> AecmsStrategy:
    """The strategist for ``track`` (options as in :data:`OPTIONS`, already validated).
    ``binding_track``: the track the tables must have been calibrated for, when ``track`` is
    only its planning track under other ``regulations``; default ``track``."""
    given = {k: v for k, v in values.items() if v is not None}
    tables_given = [k for k in TABLE_KEYS if k in given]
    bound = binding_track or track
    regs = regulations or bound.regulations
    if params or not tables_given:
        mapping = read_params_mapping(params or BUILDER.default_params(bound.name, regs.preset))
        mapping.update(given)
    elif len(tables_given) != len(TABLE_KEYS):
        missing = [k for k in TABLE_KEYS if k not in given]
        raise ConfigError(f"aecms.{missing[0]}: missing (the tables are given as options, so "
                          f"all of {', '.join(TABLE_KEYS)} are required)")
    else:
        mapping = given
    tables = tables_from_parameters(mapping)
    opts = options_from_parameters(mapping)
    warnings = check_binding(bound, opts, allow_track_mismatch) + check_regulations(regs, opts)
    strat = AecmsStrategy(track, tables, safety_layer=opts["safety_layer"], n_be=opts["n_be"],
                          n_tm=opts["n_tm"], sc_reserve_laps=opts["sc_reserve_laps"])
    strat.warnings = warnings
    return strat


def check_binding(track: Track, opts: dict, allow: bool) -> list[str]:
    """Refuse tables calibrated for another track, or for none recorded (no provenance keys:
    an unknown track); with ``allow`` a warning instead."""
    name, fp = opts.get("calibrated_track") or "", opts.get("calibrated_track_fingerprint") or ""
    have = track_fingerprint(track)
    if fp == have:
        return []
    why = (f"aecms.calibrated_track_fingerprint = {fp!r}: the tables were calibrated for track "
           f"{name or '?'!r}, not for {track.name!r} (fingerprint {have})" if fp else
           f"aecms.calibrated_track_fingerprint: missing, the tables record no track (an "
           f"unknown track, not {track.name!r})")
    if not allow:
        raise ConfigError(f"{why}; calibrate tables for this track with 'fe-strategy "
                          f"calibrate --track {track.name} --out aecms_{track.name}.yaml', or "
                          f"allow the mismatch explicitly (allow_track_mismatch / "
                          f"--allow-track-mismatch)")
    return [f"track mismatch allowed: {why}"]


def check_regulations(regs: Regulations, opts: dict) -> list[str]:
    """A warning when the tables were calibrated under other rules than ``regs`` (compared by
    :meth:`~..core.regulations.Regulations.fingerprint`; tables that record none are the
    paper's)."""
    have = opts.get("calibrated_regulations") or "paper"
    fp = opts.get("calibrated_regulations_fingerprint") or PRESETS["paper"].fingerprint()
    if fp == regs.fingerprint():
        return []
    return [f"aecms.calibrated_regulations = {have!r}: the tables were calibrated under "
            f"{have} (fingerprint {fp}), running under {regs.name} ({regs.fingerprint()}); "
            f"calibrate for it: 'fe-strategy calibrate --regulations "
            f"{regs.preset} ...'"]


#: the SC reserve the car learner keeps for A-ECMS under the paper rules (:mod:`..sc_reserve`;
#: the tables' own safety-layer reserve, ``safety_sc_reserve_laps``, stays the params file's;
#: what it costs and saves: docs/robustness.md)
SC_RESERVE_QUANTILE = 0.995

BUILDER = Builder("aecms", OPTIONS, build, "A-ECMS (eq. 6) with PSO-calibrated tables",
                  context=("regulations", "binding_track"),
                  default_params=resources.default_aecms_params, node="aecms_strategist",
                  sc_reserve_quantile=SC_RESERVE_QUANTILE)
