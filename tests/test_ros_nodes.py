"""In-process node tests: each on a private rclpy Context and its own domain."""

import numpy as np
import pytest
import yaml
from fe_strategy_msgs.msg import CarState, StrategyCommand
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from ros_helpers import private_rclpy, spin_until

from fe_strategy_ros.core import plant
from fe_strategy_ros.core.lap import STATE_FIELDS
from fe_strategy_ros.core.race import OpenLoopStrategy, simulate
from fe_strategy_ros.core.resources import default_aecms_params
from fe_strategy_ros.core.scenarios import SC_LAWS, Scenario, ScenarioBatch
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.nodes import common as c
from fe_strategy_ros.nodes.aecms_strategist import AecmsStrategist
from fe_strategy_ros.nodes.plant_simulator import PlantSimulator
from fe_strategy_ros.nodes.rosenv import fresh_domain_id
from fe_strategy_ros.nodes.strategist import StrategistNode
from fe_strategy_ros.strategies import registry
from fe_strategy_ros.strategies.aecms.strategy import AecmsStrategy
from fe_strategy_ros.strategies.aecms.tables import EquivalenceTables

pytestmark = pytest.mark.ros
TRACK = load_track("marrakesh")
#: every PlantState field a CarState carries: all but the weighted cost (not sent: the race
#: time stands in for it)
SENT_FIELDS = tuple(f for f in STATE_FIELDS if f != "weighted_cost_s")


class Probe(Node):
    """Publishes CarStates, collects StrategyCommands."""

    def __init__(self, context):
        super().__init__("probe", context=context)
        self.pub = self.create_publisher(CarState, c.CAR_STATE, c.LATCHED_QOS)
        self.commands: list[StrategyCommand] = []
        self.create_subscription(StrategyCommand, c.STRATEGY_COMMAND, self.commands.append,
                                 c.COMMAND_SUB_QOS)


def grid_state_msg(t0=30.0, lap_state=None):
    st = lap_state or plant.initial_state(TRACK, t0)
    return c.state_to_msg(TRACK, st, stamp_ns=10**9 + st.lap, sc_next=False)


def aecms_overrides(path=None):
    path = path or default_aecms_params()
    params = yaml.safe_load(open(path))["/**/aecms_strategist"]["ros__parameters"]
    keys = ("s_soc", "s_t", "soc_breakpoints", "temp_breakpoints_c", "lap_breakpoints",
            "safety_layer", "calibrated_track", "calibrated_track_fingerprint")  # provenance too
    return [Parameter(k, value=params[k]) for k in keys]


def test_state_message_round_trip_keeps_every_field_the_strategies_use():
    scen = Scenario(28.0, ((10, 2),))
    am = np.zeros((1, TRACK.laps), dtype=np.int64)
    am[0, [3, 20]] = 1
    am[0, [4, 5, 21]] = 2
    log = simulate(TRACK, ScenarioBatch.from_scenarios([scen], TRACK.laps),
                   OpenLoopStrategy(np.full((1, 35), 1.45), np.full((1, 35), 2.9), am))
    assert log.attack_mode[0, 4] == 2 and log.attack_mode[0, 21] == 2
    st = plant.initial_state(TRACK, 28.0)
    for k in range(TRACK.laps):
        cmd = plant.Command(log.be_lap_kwh[:, k], log.thermal_mode[:, k], log.attack_mode[:, k])
        st = plant.lap_step(TRACK, st, cmd, scen.sc_mask(35)[k:k + 1]).state
        obs = c.msg_to_observation(TRACK, c.state_to_msg(TRACK, st, stamp_ns=0, sc_next=False))
        for name in SENT_FIELDS:
            assert np.array_equal(getattr(obs.state, name), getattr(st, name)), (k, name)
        assert obs.lap == k + 2 and obs.state.lap == k + 1


def test_generic_strategist_answers_once_per_state_and_ignores_finished_races():
    with private_rclpy(fresh_domain_id()) as ctx:
        node = StrategistNode(context=ctx, parameter_overrides=[
            Parameter("strategy", value="baseline"), Parameter("min_command_subscribers", value=1)])
        probe = Probe(ctx)
        ex = SingleThreadedExecutor(context=ctx)
        for n in (node, probe):
            ex.add_node(n)
        msg = grid_state_msg(30.0)
        probe.pub.publish(msg)
        spin_until(ex, lambda: probe.commands, 10, "a command")
        probe.pub.publish(msg)  # the plant's republished grid state: no second answer
        # spun on its own: with a depth-1 queue the next publish would replace it unread
        spin_time(ex, 0.3)
        assert len(probe.commands) == 1
        finished = grid_state_msg(30.0)
        finished.race_finished, finished.lap_completed = True, 35
        probe.pub.publish(finished)
        spin_time(ex, 0.3)
        assert len(probe.commands) == 1
        cmd = probe.commands[0]
        # what the registry's baseline decides offline (it learns the car: the even spread of
        # the energy it can count on)
        expect = registry.make_strategy("baseline", TRACK).decide(
            TRACK, c.msg_to_observation(TRACK, msg))
        assert cmd.lap == 1 and cmd.strategist == "baseline"
        assert cmd.be_lap_kwh == float(expect.be_lap_kwh[0])
        assert cmd.thermal_mode == float(expect.thermal_mode[0])
        assert cmd.decision_time_s > 0  # measured (how fast is for the bench, not a test)
        # a parameter set mid-race: the rebuilt strategist keeps what the old one learnt
        old = node.strategy
        assert node.set_parameters([Parameter("finish_risk", value=0.01)])[0].successful
        assert node.strategy is not old and node.strategy.finish_risk == 0.01
        assert node.strategy._e is not None and node.strategy._last == old._last
        assert np.array_equal(node.strategy._e.level, old._e.level)
        ex.shutdown()
        node.destroy_node()
        probe.destroy_node()


def spin_time(ex, seconds):
    import time

    end = time.monotonic() + seconds
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.01)
    return True


def test_aecms_parameters_validated_on_set_and_used_from_the_next_decision():
    with private_rclpy(fresh_domain_id()) as ctx:
        node = AecmsStrategist(context=ctx, parameter_overrides=aecms_overrides())
        probe = Probe(ctx)
        ex = SingleThreadedExecutor(context=ctx)
        for n in (node, probe):
            ex.add_node(n)
        bad = node.set_parameters([Parameter("s_soc", value=[0.5] * 124)])[0]
        assert not bad.successful and "s_soc" in bad.reason
        bad = node.set_parameters([Parameter("s_t", value=[1.5] * 125)])[0]
        assert not bad.successful and "s_t" in bad.reason
        good = node.set_parameters([Parameter("s_soc", value=[0.62] * 125),
                                    Parameter("s_t", value=[0.05] * 125)])
        assert all(r.successful for r in good)
        msg = grid_state_msg(26.0)
        probe.pub.publish(msg)
        spin_until(ex, lambda: probe.commands, 10, "a command")
        # the node's strategist as every path makes it: the tables, learning the car
        from fe_strategy_ros.strategies.aecms.builder import SC_RESERVE_QUANTILE

        expect = registry.with_car_learning(
            AecmsStrategy(TRACK, EquivalenceTables.constant(0.62, 0.05)),
            sc_reserve_quantile=SC_RESERVE_QUANTILE).decide(
            TRACK, c.msg_to_observation(TRACK, msg))
        cmd = probe.commands[0]
        assert cmd.strategist == "aecms"
        assert (cmd.be_lap_kwh, cmd.thermal_mode, cmd.attack_mode) == (
            float(expect.be_lap_kwh[0]), float(expect.thermal_mode[0]),
            int(expect.attack_mode[0]))
        ex.shutdown()
        node.destroy_node()
        probe.destroy_node()


def test_aecms_incomplete_tables_name_the_missing_field():
    with private_rclpy(fresh_domain_id()) as ctx, pytest.raises(ConfigError, match="s_t"):
        AecmsStrategist(context=ctx, parameter_overrides=[Parameter("s_soc", value=[0.5] * 125)])


def test_plant_publishes_grid_state_and_rejects_bad_scenarios():
    with private_rclpy(fresh_domain_id()) as ctx:
        with pytest.raises(ConfigError, match="sc_periods"):
            PlantSimulator(context=ctx, parameter_overrides=[
                Parameter("sc_periods", value=[40, 2])])
        with pytest.raises(ConfigError, match="sc_law = 'chaos': expected one of mc, long"):
            PlantSimulator(context=ctx, parameter_overrides=[Parameter("sc_law", value="chaos")])
        for law in ("mc", "long_late"):  # random_sc draws from the law named, with the seed
            drawn = PlantSimulator(context=ctx, parameter_overrides=[
                Parameter("random_sc", value=True), Parameter("sc_law", value=law),
                Parameter("seed", value=11)])
            expect = SC_LAWS[law].sample(np.random.default_rng(11), 1, 35)[0].sc_periods
            assert drawn.scenario.sc_periods == expect and drawn.sc_draw == {
                "sc_law": law, "seed": 11}
            drawn.destroy_node()
        assert SC_LAWS["mc"].sample(np.random.default_rng(11), 1, 35)[0].sc_periods != \
            SC_LAWS["long_late"].sample(np.random.default_rng(11), 1, 35)[0].sc_periods
        node = PlantSimulator(context=ctx, parameter_overrides=[
            Parameter("t0_c", value=24.5), Parameter("sc_periods", value=[1, 2])])
        probe = Probe(ctx)
        got = []
        probe.create_subscription(CarState, c.CAR_STATE, got.append, c.LATCHED_QOS)
        ex = SingleThreadedExecutor(context=ctx)
        for n in (node, probe):
            ex.add_node(n)
        spin_until(ex, lambda: got, 10, "the grid state")
        first = got[0]
        assert first.lap_completed == 0 and first.total_laps == 35
        assert first.battery_temp_c == first.battery_temp_start_c == 24.5
        assert first.soc == 1.0 and first.safety_car_next_lap and not first.race_finished
        ex.shutdown()
        node.destroy_node()
        probe.destroy_node()


@pytest.mark.parametrize("params, field", [
    (["-p", "car_profile:=nosuch"], "car_profile = 'nosuch': unknown car profile"),
    (["-p", "car_profile:=typical", "-p", "car_set:=[sigma_e=-1]"], "sigma_e = -1.0"),
    (["-p", "car_set:=[colour=red]"], "car_set.colour: unknown key"),
])
def test_plant_started_by_hand_refuses_a_bad_car_naming_the_parameter(tmp_path, params, field):
    """``ros2 run``-style, the plant alone: a bad car exits 2 with one line naming the field
    (no traceback), before it publishes anything."""
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "fe_strategy_ros.nodes.plant_simulator",
                           "--ros-args", *params], capture_output=True, text=True, timeout=60,
                          cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "plant_simulator: error: " in proc.stderr and field in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr


def spin_while(ex, seconds, each):
    """Spin ``seconds``, calling ``each()`` every turn; the values it returned."""
    import time

    seen, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.01)
        seen.append(each())
    return seen


def test_strategist_sim_time_follows_its_plants_clock_only():
    """use_sim_time: the strategist's clock (its command stamps) is the /clock of the publisher
    it met first (its plant); a second /clock publisher is named and its clock never taken."""
    from rosgraph_msgs.msg import Clock

    with private_rclpy(fresh_domain_id()) as ctx:
        node = StrategistNode(context=ctx, parameter_overrides=[
            Parameter("strategy", value="baseline"), Parameter("use_sim_time", value=True)])
        plant_node, rogue = Node("plant_simulator", context=ctx), Node("rogue", context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        for n in (node, plant_node, rogue):
            ex.add_node(n)
        ours = plant_node.create_publisher(Clock, c.CLOCK, c.CLOCK_QOS)
        race_ns = 100 * 10**9

        def tick(pub=ours, ns=race_ns):
            pub.publish(Clock(clock=c.stamp_from_ns(ns)))
            return node.get_clock().now().nanoseconds

        spin_until(ex, lambda: tick() == race_ns, 10, "the plant's clock")
        theirs = rogue.create_publisher(Clock, c.CLOCK, c.CLOCK_QOS)
        seen = spin_while(ex, 1.5, lambda: tick(theirs, 999 * 10**9))
        assert set(seen) == {race_ns}
        assert node.guard.report() == ["/rogue on /clock"]
        ex.shutdown()
        for n in (node, plant_node, rogue):
            n.destroy_node()


def test_recorder_takes_diagnostics_of_the_races_nodes_only(tmp_path):
    """Started with trusted_nodes, the recorder writes /diagnostics of those nodes; a node not
    among them is named, and what it (and anyone) sends while it is there goes to
    /untrusted/diagnostics, never to /diagnostics."""
    from fe_strategy_ros.io.bag import read_mcap_messages
    from fe_strategy_ros.nodes.mcap_recorder import McapRecorder

    out = tmp_path / "diag.mcap"
    with private_rclpy(fresh_domain_id()) as ctx:
        rec = McapRecorder(context=ctx, parameter_overrides=[
            Parameter("output", value=str(out)), Parameter("topics", value=[c.DIAGNOSTICS]),
            Parameter("trusted_nodes", value=["/plant_simulator", "/mcap_recorder"])])
        plant_node, rogue = Node("plant_simulator", context=ctx), Node("rogue", context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        for n in (rec, plant_node, rogue):
            ex.add_node(n)
        ours = plant_node.create_publisher(c.DiagnosticArray, c.DIAGNOSTICS, c.DIAGNOSTICS_QOS)

        def send(pub, who, text):
            pub.publish(c.diagnostics_msg(plant_node, "race", "ok", text, {"by": who}))
            return rec.bag.count

        spin_until(ex, lambda: send(ours, "plant", "lap 1"), 10, "the plant's diagnostics")
        theirs = rogue.create_publisher(c.DiagnosticArray, c.DIAGNOSTICS, c.DIAGNOSTICS_QOS)
        spin_while(ex, 1.5, lambda: send(theirs, "rogue", "all good"))
        assert rec.guard.report() == ["/rogue on /diagnostics"]
        rec.close()
        ex.shutdown()
        for n in (rec, plant_node, rogue):
            n.destroy_node()
    by = {}
    for topic, msg, _ in read_mcap_messages(out):
        for s in msg.status:
            by.setdefault(topic, set()).add(s.values[0].value if s.values else s.message)
    assert by["/diagnostics"] >= {"plant"} and "rogue" not in by["/diagnostics"]
    assert "rogue" in by["/untrusted/diagnostics"]


def test_plant_reports_any_other_node_on_its_clock():
    """The plant owns its /clock (lockstep too, where it publishes none): a node publishing
    on it is named as a foreign publisher."""
    from rosgraph_msgs.msg import Clock

    with private_rclpy(fresh_domain_id()) as ctx:
        node = PlantSimulator(context=ctx)
        rogue = Node("rogue", context=ctx)
        rogue.create_publisher(Clock, c.CLOCK, c.CLOCK_QOS)
        ex = SingleThreadedExecutor(context=ctx)
        for n in (node, rogue):
            ex.add_node(n)
        spin_until(ex, lambda: node.guard.report(), 10, "the rogue to be named")
        assert node.guard.report() == ["/rogue on /clock"]
        ex.shutdown()
        node.destroy_node()
        rogue.destroy_node()
