"""``dp_policy_strategist``: the DP-policy / stochastic-DP strategists (issue 6) as a node.

A few lines on :class:`~fe_strategy_ros.nodes.strategist.StrategistNode`: the value tables
are solved once at start (``strategy``: ``dp_policy`` or ``sdp``), each decision is a one-lap
lookahead on them. Parameter changes re-solve the tables, used from the next decision.
"""

from __future__ import annotations

import sys

from fe_strategy_ros.core.validation import ConfigError, number
from fe_strategy_ros.nodes import common as c
from fe_strategy_ros.nodes.strategist import StrategistNode
from fe_strategy_ros.strategies import registry


class DpPolicyStrategist(StrategistNode):
    STRATEGY_PARAMETERS = {
        "strategy": ("dp_policy", "dp_policy (deterministic DP, no-SC future) or sdp "
                                  "(stochastic DP, SC as a Markov event)"),
        "t_ref_c": (26.0, "reference T0 the value tables are solved for [C]"),
        "reserve_sc_laps": (0.0, "dp_policy: energy held back for this many SC laps"),
    }

    def __init__(self, **kwargs):
        super().__init__("dp_policy_strategist", **kwargs)

    def build_strategy(self, values: dict):
        if values["strategy"] not in ("dp_policy", "sdp"):
            raise ConfigError(f"strategy = {values['strategy']!r}: expected dp_policy or sdp")
        t_ref = number(values["t_ref_c"], "t_ref_c", -30.0, 80.0)
        reserve = number(values["reserve_sc_laps"], "reserve_sc_laps", 0.0, 100.0)
        return registry.make_strategy(values["strategy"], self.track, t_ref_c=t_ref,
                                      reserve_sc_laps=reserve)


def main(args=None) -> int:
    return c.run_node("dp_policy_strategist", DpPolicyStrategist, args)


if __name__ == "__main__":
    sys.exit(main())
