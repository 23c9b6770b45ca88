"""One builder per strategist: the node, the CLI and the studies make the same strategy.

Every registered strategist is made with non-default options offline (``make_strategy``) and
inside its ROS node (options as ROS parameters); both must decide the same commands for the same
states. A-ECMS tables carry their track: other tracks are refused unless explicitly allowed.
"""

import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from ros_helpers import private_rclpy, spin_until

from fe_strategy_ros.core import plant
from fe_strategy_ros.core.race import simulate
from fe_strategy_ros.core.scenarios import Scenario, ScenarioBatch
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.nodes import common as c
from fe_strategy_ros.nodes.aecms_strategist import AecmsStrategist
from fe_strategy_ros.nodes.dp_strategist import DpPolicyStrategist
from fe_strategy_ros.nodes.strategist import StrategistNode
from fe_strategy_ros.strategies import registry

TRACK = load_track("marrakesh")
#: strategist -> (node class, non-default options)
CASES = {
    "baseline": (StrategistNode, {"reserve_kwh": 1.5}),
    "aecms": (AecmsStrategist, {"safety_sc_reserve_laps": 3, "candidate_be_points": 10,
                                "candidate_tm_points": 7}),
    "dp_policy": (DpPolicyStrategist, {"grid": "coarse", "reserve_sc_laps": 4.0,
                                       "t_ref_c": 24.0}),
    "sdp": (DpPolicyStrategist, {"grid": "coarse", "penalty_s": 400.0, "t_ref_c": 28.0}),
}


def test_every_registered_strategist_has_a_case():
    assert set(CASES) == set(registry.names())


def test_non_default_options_change_the_decisions():
    """The options are not ignored offline (else the node comparison below proves nothing)."""
    scen = [Scenario(26.0, ((28, 4),))]
    batch = ScenarioBatch.from_scenarios(scen, TRACK.laps)
    for name, (_node, opts) in CASES.items():
        default = simulate(TRACK, batch, registry.make_strategy(
            name, TRACK, **({"grid": "coarse"} if "grid" in opts else {})))
        changed = simulate(TRACK, batch, registry.make_strategy(name, TRACK, **opts))
        same = all(np.array_equal(getattr(default, k), getattr(changed, k))
                   for k in ("be_lap_kwh", "thermal_mode", "attack_mode"))
        assert not same, name


def states():
    """A few mid-race states (from a baseline race with an SC)."""
    log = simulate(TRACK, ScenarioBatch.from_scenarios([Scenario(27.0, ((9, 3),))], TRACK.laps),
                   registry.make_strategy("baseline", TRACK))
    out = []
    state = plant.initial_state(TRACK, 27.0)
    for k in range(TRACK.laps - 1):
        cmd = plant.Command(log.be_lap_kwh[:, k], log.thermal_mode[:, k], log.attack_mode[:, k])
        state = plant.lap_step(TRACK, state, cmd, log.safety_car[:, k]).state
        if k in (0, 7, 8, 15, 30):
            out.append(c.state_to_msg(TRACK, state, stamp_ns=10**9 + k,
                                      sc_next=bool(log.safety_car[0, k + 1])))
    return out


@pytest.mark.ros
@pytest.mark.parametrize("name", sorted(CASES))
def test_node_and_offline_decide_the_same(name):
    from fe_strategy_msgs.msg import CarState, StrategyCommand
    from rclpy.node import Node

    from fe_strategy_ros.nodes.rosenv import fresh_domain_id

    node_cls, opts = CASES[name]
    offline = registry.make_strategy(name, TRACK, **opts)
    overrides = [Parameter(k, value=v) for k, v in opts.items()]
    if node_cls is not AecmsStrategist:
        overrides.append(Parameter("strategy", value=name))
    with private_rclpy(fresh_domain_id()) as ctx:
        node = node_cls(context=ctx, parameter_overrides=overrides)
        probe = Node("probe", context=ctx)
        pub = probe.create_publisher(CarState, c.CAR_STATE, c.LATCHED_QOS)
        got = []
        probe.create_subscription(StrategyCommand, c.STRATEGY_COMMAND, got.append,
                                  c.COMMAND_SUB_QOS)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        ex.add_node(probe)
        for msg in states():
            n = len(got)
            pub.publish(msg)
            spin_until(ex, lambda n=n: len(got) > n, 20, f"{name} command for lap "
                       f"{msg.lap_completed + 1}")
            want = offline.decide(TRACK, c.msg_to_observation(TRACK, msg))
            cmd = got[-1]
            assert (cmd.be_lap_kwh, cmd.thermal_mode, cmd.attack_mode) == (
                float(want.be_lap_kwh[0]), float(want.thermal_mode[0]),
                int(want.attack_mode[0])), (name, msg.lap_completed)
        ex.shutdown()
        node.destroy_node()
        probe.destroy_node()


def test_unknown_and_bad_options_are_refused_naming_the_option():
    with pytest.raises(ConfigError, match=r"sdp\.nosuch: unknown option"):
        registry.make_strategy("sdp", TRACK, nosuch=1)
    with pytest.raises(ConfigError, match=r"baseline\.reserve_kwh = -1"):
        registry.make_strategy("baseline", TRACK, reserve_kwh=-1.0)
    with pytest.raises(ConfigError, match=r"aecms\.safety_layer = 'yes'"):
        registry.make_strategy("aecms", TRACK, safety_layer="yes")
    with pytest.raises(ConfigError, match=r"strategy = 'greedy': unknown strategist"):
        registry.make_strategy("greedy", TRACK)


def test_tables_are_bound_to_their_track():
    other = load_track("synthetic_street")
    registry.make_strategy("aecms", TRACK)  # the shipped tables are for Marrakesh
    with pytest.raises(ConfigError, match="calibrated for track 'marrakesh'.*"
                                          "fe-strategy calibrate --track synthetic_street"):
        registry.make_strategy("aecms", other)
    allowed = registry.make_strategy("aecms", other, allow_track_mismatch=True)
    assert any("mismatch" in w for w in allowed.warnings)


@pytest.mark.ros
def test_the_node_refuses_tables_of_another_track():
    from fe_strategy_ros.nodes.rosenv import fresh_domain_id

    with private_rclpy(fresh_domain_id()) as ctx, pytest.raises(ConfigError, match="marrakesh"):
        AecmsStrategist(context=ctx, parameter_overrides=[
            Parameter("track_file", value="synthetic_street")])
