"""``aecms_strategist``: the A-ECMS strategist (paper section 4) as a ROS 2 node.

The equivalence-factor tables ``s_soc``, ``s_t`` (125 doubles each, 5 x 5 x 5 over the SOC,
temperature and lap breakpoints), the breakpoints and the other options of
:mod:`fe_strategy_ros.strategies.aecms.builder` are ROS parameters, normally from
``--ros-args --params-file config/aecms_marrakesh.yaml`` (keyed ``/**/aecms_strategist``, so it
binds under any namespace). They are validated on load (the process exits 2 naming the field)
and on every parameter set (rejected with the reason); new tables set between laps are used from
the next decision. Everything else is :class:`~fe_strategy_ros.nodes.strategist.StrategistNode`.
"""

from __future__ import annotations

import sys

from fe_strategy_ros.nodes import common as c
from fe_strategy_ros.nodes.strategist import StrategistNode


class AecmsStrategist(StrategistNode):
    STRATEGY = "aecms"

    def __init__(self, **kwargs):
        super().__init__("aecms_strategist", **kwargs)


def main(args=None) -> int:
    return c.run_node("aecms_strategist", AecmsStrategist, args)


if __name__ == "__main__":
    sys.exit(main())
