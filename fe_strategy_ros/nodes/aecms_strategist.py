"""``aecms_strategist``: the A-ECMS strategist (paper section 3) as a ROS 2 node.

The equivalence-factor tables ``s_soc``, ``s_t`` (125 doubles each, 5 x 5 x 5 over the SOC,
temperature and lap breakpoints) and the breakpoints are ROS parameters, normally from
``--ros-args --params-file config/aecms_marrakesh.yaml``. They are validated on load (the
process exits 2 naming the field) and on every parameter set (rejected with the reason); new
tables set between laps are used from the next decision. Everything else is
:class:`~fe_strategy_ros.nodes.strategist.StrategistNode`.
"""

from __future__ import annotations

import sys

from rclpy.parameter import Parameter

from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.nodes import common as c
from fe_strategy_ros.nodes.strategist import StrategistNode

_DA = Parameter.Type.DOUBLE_ARRAY


class AecmsStrategist(StrategistNode):
    """StrategistNode whose strategy is ``AecmsStrategy(tables_from_parameters(...))``."""

    STRATEGY_PARAMETERS = {
        "s_soc": (_DA, "SOC equivalence factor s_SOC at the breakpoint grid (125 doubles, "
                       "index [soc][temp][lap], C order)"),
        "s_t": (_DA, "temperature equivalence factor s_T at the breakpoint grid (125 doubles)"),
        "soc_breakpoints": (_DA, "SOC breakpoints of the tables (5 doubles, increasing)"),
        "temp_breakpoints_c": (_DA, "battery temperature breakpoints [C] (5 doubles)"),
        "lap_breakpoints": (_DA, "lap breakpoints (5 doubles, increasing)"),
        "safety_layer": (True, "clip commands that would break SOC(N) > 0 or T(N) <= T_max"),
        "candidate_be_points": (33, "BE_lap candidates searched per decision"),
        "candidate_tm_points": (31, "thermal-mode candidates searched per decision"),
    }

    def __init__(self, **kwargs):
        super().__init__("aecms_strategist", **kwargs)

    def build_strategy(self, values: dict):
        from fe_strategy_ros.strategies.aecms.params import (
            options_from_parameters,
            tables_from_parameters,
        )
        from fe_strategy_ros.strategies.aecms.strategy import AecmsStrategy

        for name, value in values.items():
            if value is None:
                raise ConfigError(f"{name}: missing (required parameter; pass --ros-args "
                                  f"--params-file config/aecms_marrakesh.yaml)")
        plain = {k: list(v) if isinstance(v, (list, tuple)) or hasattr(v, "tolist") else v
                 for k, v in values.items()}
        tables = tables_from_parameters(plain)
        opts = options_from_parameters(plain)
        return AecmsStrategy(self.track, tables, safety_layer=opts["safety_layer"],
                             n_be=opts["n_be"], n_tm=opts["n_tm"])

def main(args=None) -> int:
    return c.run_node("aecms_strategist", AecmsStrategist, args)


if __name__ == "__main__":
    sys.exit(main())
