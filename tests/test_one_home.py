"""Facts kept in one place and the copies that cannot import it tied to it: the layout's
per-car topics are the graph's topics."""

import pytest

from fe_strategy_ros.io.messages import CLOCK, GRAPH_TOPICS
from fe_strategy_ros.nodes import race_layout
from fe_strategy_ros.nodes.common import RECORDABLE


def test_layout_rewrites_exactly_the_graphs_per_car_topics():
    """race_layout imports no ROS, so it spells the topics out; they must be GRAPH_TOPICS but
    /clock (one per run), and /diagnostics stays shared."""
    per_car = [t for t in GRAPH_TOPICS if t != CLOCK]
    matched = [t for t in RECORDABLE if race_layout._TOPIC.match("/" + t.lstrip("/"))]
    assert matched == per_car
    assert race_layout._prefixed("/car_state.soc", "car23") == "/car23/car_state.soc"
    assert race_layout._prefixed("/diagnostics", "car23") == "/diagnostics"


@pytest.mark.ros
@pytest.mark.parametrize("node", ["plant_simulator", "strategist", "dp_policy_strategist"])
def test_nodes_declare_the_params_files_defaults(node):
    """The launcher and --help read config/race_params.yaml; a node started without it declares
    the same values (an empty list is an unset typed parameter)."""
    from ros_helpers import private_rclpy

    from fe_strategy_ros.core.resources import node_defaults
    from fe_strategy_ros.nodes.dp_strategist import DpPolicyStrategist
    from fe_strategy_ros.nodes.plant_simulator import PlantSimulator
    from fe_strategy_ros.nodes.rosenv import fresh_domain_id
    from fe_strategy_ros.nodes.strategist import StrategistNode

    cls = {"plant_simulator": PlantSimulator, "strategist": StrategistNode,
           "dp_policy_strategist": DpPolicyStrategist}[node]
    shipped = {k: v for k, v in node_defaults(node).items() if v != []}
    assert len(shipped) >= 3
    with private_rclpy(fresh_domain_id()) as ctx:
        n = cls(context=ctx)
        try:
            declared = {k: n.get_parameter(k).value for k in shipped}
        finally:
            n.destroy_node()
    assert declared == shipped
