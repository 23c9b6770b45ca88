"""Facts kept in one place and the copies that cannot import it tied to it: the layout's
per-car topics are the graph's topics."""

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
