"""``dp_policy_strategist``: the DP-policy / stochastic-DP strategists as a node.

Parameter ``strategy`` (a strategist whose builder names this node: ``dp_policy``, ``sdp``; read
at start) picks the strategist; its options
(:mod:`fe_strategy_ros.strategies.dp_policy`) are ROS parameters. The value tables are solved
once at start; each decision is a one-lap lookahead on them. Parameter changes re-solve the
tables, used from the next decision.
"""

from __future__ import annotations

import sys

from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.nodes import common as c
from fe_strategy_ros.nodes.strategist import StrategistNode
from fe_strategy_ros.strategies import registry


class DpPolicyStrategist(StrategistNode):
    def __init__(self, **kwargs):
        super().__init__("dp_policy_strategist", **kwargs)
        choices = registry.on_node("dp_policy_strategist")
        if self.builder.name not in choices:
            raise ConfigError(f"strategy = {self.builder.name!r}: expected one of "
                              f"{', '.join(choices)}")


def main(args=None) -> int:
    return c.run_node("dp_policy_strategist", DpPolicyStrategist, args)


if __name__ == "__main__":
    sys.exit(main())
