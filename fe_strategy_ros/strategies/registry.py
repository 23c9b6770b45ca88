"""Every strategist, reachable from one place by name.

The registry names each strategist's :class:`~.options.Builder` as a ``"module:attribute"``
string and imports it on demand: nothing registers itself on import (no import cycles), and a
DP policy builds its tables only when it is made. The CLI (``--strategy``, ``--set``), the studies
and the ROS strategist nodes all make strategists through :func:`make_strategy`.
"""

from __future__ import annotations

import importlib
from typing import Any

from fe_strategy_ros.core.track import Track
from fe_strategy_ros.core.validation import ConfigError

#: strategist name -> "module:Builder attribute"
BUILDERS: dict[str, str] = {
    "baseline": "fe_strategy_ros.strategies.baseline:BUILDER",
    "aecms": "fe_strategy_ros.strategies.aecms.builder:BUILDER",
    "dp_policy": "fe_strategy_ros.strategies.dp_policy:DP_POLICY",
    "sdp": "fe_strategy_ros.strategies.dp_policy:SDP",
}


def names() -> list[str]:
    return sorted(BUILDERS)


def builder(name: str):
    """The :class:`~.options.Builder` of ``name`` (ConfigError listing the names if unknown)."""
    if name not in BUILDERS:
        raise ConfigError(f"strategy = {name!r}: unknown strategist, expected one of "
                          f"{', '.join(names())}")
    module, attr = BUILDERS[name].split(":")
    return getattr(importlib.import_module(module), attr)


def make_strategy(name: str, track: Track, **options: Any):
    """Build strategist ``name`` for ``track``; every option is validated first."""
    return builder(name).make(track, **options)
