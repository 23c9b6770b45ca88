"""A strategist added by one registry line reaches every place a strategist is listed.

``hold`` (defined here) is registered in a temporary copy of the registry only; nothing else is
edited. It must appear in ``--strategy`` choices, pass through the DP cost guard (it declares a
DP-sized build), be in the Monte Carlo and regulations studies' default sets, run on the
generic ROS node and be accepted by ``race --strategist``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from fe_strategy_ros.cli.args import policy_cost_guard
from fe_strategy_ros.cli.main import main
from fe_strategy_ros.cli.montecarlo import strategist_options
from fe_strategy_ros.core.scenarios import Scenario
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.nodes import launch_config
from fe_strategy_ros.solvers.dp.cost import Cost
from fe_strategy_ros.strategies import registry
from fe_strategy_ros.strategies.baseline import EvenSpreadStrategy
from fe_strategy_ros.strategies.options import Builder, Option

TRACK = load_track("marrakesh")


class Hold(EvenSpreadStrategy):
    """The even spread under another name, with a warning and a declared build size."""

    name = "hold"

    def __init__(self, reserve_kwh: float):
        super().__init__(reserve_kwh)
        self.warnings = ["hold: a test strategist"]


BUILDER = Builder(
    "hold", (Option("reserve_kwh", "float", 0.5, "energy held back [kWh]", 0.0, 100.0),
             Option("size_gib", "float", 0.001, "declared table size [GiB]", 0.0, 1e6)),
    lambda track, reserve_kwh, size_gib, regulations: Hold(reserve_kwh),
    "test strategist", context=("regulations",),
    build_cost=lambda track, values: (Cost(values["size_gib"] * 2**30, 1.0), "size_gib"))


@pytest.fixture
def hold(monkeypatch):
    monkeypatch.setitem(registry.BUILDERS, "hold", f"{__name__}:BUILDER")
    return "hold"


def test_hold_is_a_strategy_choice_and_simulates(hold, tmp_path, capsys):
    assert "hold" in registry.names()
    out = tmp_path / "r.json"
    assert main(["simulate", "--strategist", "hold", "--json", str(out), "--quiet"]) == 0
    race = json.loads(out.read_text())
    assert race["strategy"] == "hold" and race["warnings"] == ["hold: a test strategist"]
    assert "warning: hold: a test strategist" in capsys.readouterr().err


def test_unregistered_name_is_refused_naming_the_choices(capsys):
    assert main(["simulate", "--strategist", "hold"]) == 2
    err = capsys.readouterr().err
    assert f"--strategist = 'hold': unknown strategist, expected one of " \
           f"{', '.join(registry.names())}" in err


def test_hold_gets_the_cost_guard(hold, tmp_path, capsys):
    policy_cost_guard("hold", {}, TRACK, force=False)  # 1 MiB: allowed
    with pytest.raises(ConfigError, match=r"^hold\.size_gib = 1000000\.0: needs about "
                                          r"976\.6 TiB of memory"):
        policy_cost_guard("hold", {"size_gib": 1e6}, TRACK, force=False)
    policy_cost_guard("hold", {"size_gib": 1e6}, TRACK, force=True)
    out = tmp_path / "mc"
    rc = main(["montecarlo", "--n", "1", "--strategists", "hold",
               "--set", "hold.size_gib=1000000.0", "--out", str(out)])
    assert rc == 2 and "hold.size_gib = 1000000.0: needs about" in capsys.readouterr().err
    assert not out.exists()  # refused before any work


def test_hold_is_in_the_default_study_sets(hold):
    shipped = {"montecarlo": ["aecms", "dp_policy", "sdp"],
               "regulations": ["baseline", "aecms", "dp_policy", "sdp"]}
    for study, names in shipped.items():  # registry order, the new one last
        got = registry.default_set(study)
        assert got[-1] == "hold" and [n for n in got if n in names] == names
    names, opts = strategist_options(None, ["hold.reserve_kwh=1.5"], None, TRACK)
    assert names == registry.default_set("montecarlo") and opts == {
        "hold": {"reserve_kwh": 1.5}}


def test_regulations_study_runs_the_default_set(monkeypatch):
    from fe_strategy_ros.core.regulations import PRESETS
    from fe_strategy_ros.studies import regulations as study

    monkeypatch.setattr(registry, "BUILDERS", {"baseline": registry.BUILDERS["baseline"],
                                               "hold": f"{__name__}:BUILDER"})
    rep = study.run_preset(TRACK, PRESETS["s6"], [Scenario(30.0, ((10, 3),))], grid="coarse")
    assert list(rep["summary"]) == ["baseline", "hold"]
    assert rep["warnings"] == {"baseline": [], "hold": ["hold: a test strategist"]}
    assert rep["races"][0]["hold"]["feasible"] and rep["races"][0]["hold"]["laps"] == 34


def test_race_strategist_runs_hold_on_the_generic_node(hold, tmp_path):
    from fe_strategy_ros.cli.main import build_parser
    from fe_strategy_ros.cli.race import config_from_args

    args = build_parser().parse_args(["race", "--strategist", "hold",
                                      "--record", str(tmp_path / "r.mcap")])
    _track, track_file, plans = launch_config.validate(config_from_args(args))
    assert plans[0].strategist_node == launch_config.GENERIC_STRATEGIST
    assert plans[0].strategist_params["strategy"] == "hold"
    assert "strategy_params" not in plans[0].strategist_params  # hold ships no params file


def test_unknown_race_strategist_is_refused(tmp_path):
    with pytest.raises(ConfigError, match=r"^strategist = 'hold': expected one of "
                                          + ", ".join(registry.names()) + "$"):
        launch_config.validate(launch_config.RaceConfig(strategist="hold",
                                                        record=str(tmp_path / "r.mcap")))


@pytest.mark.ros
def test_generic_node_declares_and_runs_hold(hold):
    pytest.importorskip("rclpy")
    from rclpy.parameter import Parameter
    from ros_helpers import private_rclpy

    from fe_strategy_ros.nodes import common as c
    from fe_strategy_ros.nodes.rosenv import fresh_domain_id
    from fe_strategy_ros.nodes.strategist import StrategistNode

    with private_rclpy(fresh_domain_id()) as ctx:
        node = StrategistNode(context=ctx, parameter_overrides=[
            Parameter("strategy", value="hold"), Parameter("reserve_kwh", value=2.0)])
        try:
            assert node.label == "hold" and isinstance(node.strategy.inner, Hold)  # learns the car
            assert node.strategy.inner.reserve_kwh == 2.0
            assert node.get_parameter("size_gib").value == 0.001
            from fe_strategy_ros.core import plant

            st = plant.initial_state(TRACK, 30.0)
            obs = c.msg_to_observation(TRACK, c.state_to_msg(TRACK, st, stamp_ns=1,
                                                             sc_next=False))
            why = node._reason(obs, node.strategy.decide(TRACK, obs))
            assert why["sc_reserve_kwh"] == pytest.approx(np.array([2.0]))
        finally:
            node.destroy_node()
