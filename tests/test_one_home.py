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


def _changed(value):
    """Another valid value of a shipped default (numbers halved or plus one, bools flipped)."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, float):
        return value / 2
    if isinstance(value, int):
        return value + 1
    return value


@pytest.mark.ros
@pytest.mark.parametrize("node", ["plant_simulator", "strategist", "dp_policy_strategist"])
def test_nodes_declare_the_params_files_defaults(node, tmp_path, monkeypatch):
    """config/race_params.yaml is the one home of the defaults it lists: a node started without
    a params file declares them, and declares a changed copy's values once the package's file
    is that copy (the launcher and --help read the same file)."""
    import yaml
    from ros_helpers import private_rclpy

    from fe_strategy_ros.core import resources
    from fe_strategy_ros.nodes.dp_strategist import DpPolicyStrategist
    from fe_strategy_ros.nodes.plant_simulator import PlantSimulator
    from fe_strategy_ros.nodes.rosenv import fresh_domain_id
    from fe_strategy_ros.nodes.strategist import StrategistNode

    cls = {"plant_simulator": PlantSimulator, "strategist": StrategistNode,
           "dp_policy_strategist": DpPolicyStrategist}[node]

    def declared(keys):
        with private_rclpy(fresh_domain_id()) as ctx:
            n = cls(context=ctx)
            try:
                return {k: n.get_parameter(k).value for k in keys}
            finally:
                n.destroy_node()

    shipped = {k: v for k, v in resources.node_defaults(node).items() if v != []}
    assert len(shipped) >= 2
    assert declared(shipped) == shipped
    doc = yaml.safe_load(resources.race_params().read_text())
    changed = {k: _changed(v) for k, v in shipped.items()}
    assert changed != shipped
    doc[f"/**/{node}"]["ros__parameters"].update(changed)
    copy = tmp_path / "race_params.yaml"
    copy.write_text(yaml.safe_dump(doc))
    monkeypatch.setattr(resources, "race_params", lambda: copy)
    assert declared(changed) == changed


def _literal_defaults(path) -> dict[str, int]:
    """Parameter name -> line of every ``declare(self, NAME, <literal>, ...)`` /
    ``d(self, NAME, <literal>, ...)`` call of a node module."""
    import ast

    out = {}
    for call in ast.walk(ast.parse(path.read_text())):
        if (isinstance(call, ast.Call) and len(call.args) >= 3
                and getattr(call.func, "id", getattr(call.func, "attr", "")) in ("d", "declare")
                and isinstance(call.args[1], ast.Constant)
                and isinstance(call.args[2], (ast.Constant, ast.List, ast.UnaryOp))):
            out[call.args[1].value] = call.lineno
    return out


def test_no_node_declares_a_literal_default_the_params_file_lists(tmp_path):
    """Each default has one home: a key of config/race_params.yaml is declared from it, never
    with a value of its own in the node's code (the check is shown to find one)."""
    from pathlib import Path

    import yaml

    from fe_strategy_ros.core import resources

    doc = yaml.safe_load(resources.race_params().read_text())
    listed = {k for section in doc.values() for k in section["ros__parameters"]}
    nodes = Path(resources.__file__).resolve().parents[1] / "nodes"
    twice = [f"{path.name}:{line} {name}" for path in sorted(nodes.glob("*.py"))
             for name, line in _literal_defaults(path).items() if name in listed]
    assert not twice, twice
    probe = tmp_path / "probe_node.py"
    probe.write_text('d(self, "t0_c", 30.0, "T0")\nc.declare(self, "x", [1], "x")\n'
                     'd(self, "seed", s["seed"], "seed")\n')
    assert set(_literal_defaults(probe)) == {"t0_c", "x"}
