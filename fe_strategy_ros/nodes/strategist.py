"""A generic strategist node: wraps any core Strategy (``decide(track, obs) -> Command``).

Subscribes ``car_state`` (latched), publishes ``strategy_command`` for lap ``lap_completed + 1``
with ``decision_time_s`` measured from the CarState callback to the publish call, and
``/diagnostics`` (last lap decided, decision time last / max, commands held back, states from
another track; foreign publishers of car_state, see :mod:`~fe_strategy_ros.nodes.trust`). With
``use_sim_time`` its clock follows its plant's ``/clock`` only.
Everything the strategy sees is rebuilt from the CarState (:func:`common.msg_to_observation`):
no hidden race history, so a restarted strategist takes over from the next lap. Finished races
are ignored.

A strategist's options are declared once, with its builder (strategies/options.py); this node
turns each into a ROS parameter. A node for one strategist is a subclass setting ``STRATEGY``
(see ``aecms_strategist.py``). Run as is,
``python -m fe_strategy_ros.nodes.strategist --ros-args -p strategy:=baseline`` drives any
name registered in :mod:`fe_strategy_ros.strategies.registry`.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from fe_strategy_msgs.msg import CarState, StrategyCommand
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter

from fe_strategy_ros.core import resources
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.nodes import common as c
from fe_strategy_ros.nodes.trust import guard_sim_time, make_guard
from fe_strategy_ros.strategies import registry
from fe_strategy_ros.strategies.car_learner import car_warning

#: option kind -> ROS parameter type when the option has no default
_ROS_TYPES = {"float": Parameter.Type.DOUBLE, "int": Parameter.Type.INTEGER,
              "bool": Parameter.Type.BOOL, "str": Parameter.Type.STRING,
              "float_list": Parameter.Type.DOUBLE_ARRAY}


class StrategistNode(Node):
    """A strategist node: parameter ``strategy`` names a registered strategist, and every option
    of that strategist (:mod:`fe_strategy_ros.strategies.options`) is a ROS parameter. The
    strategy is made by ``registry.make_strategy``, exactly as offline; parameter changes
    rebuild it (validated first, used from the next decision)."""

    #: fixed strategist of a subclass (None: read the ``strategy`` parameter, whose default is
    #: the node's in config/race_params.yaml)
    STRATEGY: str | None = None

    def __init__(self, node_name: str = "strategist", **kwargs):
        super().__init__(node_name, **kwargs)
        shipped = c.Shipped(node_name)  # config/race_params.yaml; a node without a section
        wait = shipped.get("min_command_subscribers")  # of its own: the generic node's
        if wait is None:
            wait = c.Shipped("strategist")["min_command_subscribers"]
        self.track_file = c.declare(self, "track_file", resources.DEFAULT_TRACK,
                                    "track YAML the strategy plans for", read_only=True)
        c.declare(self, "min_command_subscribers", wait,
                  "hold the first command until strategy_command has this many subscribers "
                  "(plant + recorder)", 0, 100)
        name = c.declare(self, "strategy", self.STRATEGY or shipped["strategy"],
                         f"registered strategist ({', '.join(registry.names())})",
                         read_only=True)
        if self.STRATEGY is not None and name != self.STRATEGY:
            raise ConfigError(f"strategy = {name!r}: this node runs {self.STRATEGY!r} only")
        self.builder = registry.builder(name)
        c.declare(self, "strategy_params", "", "parameter file handed to the strategist as "
                  "its 'params' option (empty: none)", read_only=True)
        for opt in self.builder.all_options:
            default = _ROS_TYPES[opt.kind] if opt.default is None else opt.default
            ranged = opt.kind in ("float", "int") and None not in (opt.lo, opt.hi)
            c.declare(self, opt.name, default, f"{opt.description} ({opt.allowed()})",
                      opt.lo if ranged else None, opt.hi if ranged else None)
        self.track = load_track(self.track_file)
        self.strategy = self.build_strategy(self.strategy_values())
        for warning in self.strategy.warnings:
            self.get_logger().warning(warning)
        self._next_strategy = None
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._post_set)
        self._last_key = None
        self._pending = None
        self._ready_once = False
        self.decision_times: list[float] = []
        self.last_lap = 0
        self.wrong_track_states = 0
        self.pub = self.create_publisher(StrategyCommand, c.STRATEGY_COMMAND, c.COMMAND_QOS)
        self.pub_diag = self.create_publisher(c.DiagnosticArray, c.DIAGNOSTICS, c.DIAGNOSTICS_QOS)
        self.guard = make_guard(self, self.pub_diag)  # states of its plant only
        self.guard.subscribe(CarState, c.CAR_STATE, self.on_state, c.LATCHED_QOS)
        guard_sim_time(self, self.guard)  # use_sim_time: the clock of its plant only
        # Wall-clock timers: with use_sim_time the sim clock stands still between laps.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.005, self._flush_pending, clock=steady)
        self.create_timer(1.0, self.publish_diagnostics, clock=steady)
        self.get_logger().info(f"strategist '{self.label}' ready on {self.track.name}")

    # -- strategy and its parameters --------------------------------------------------------
    @property
    def label(self) -> str:
        return str(self.strategy.name)

    def strategy_values(self, overrides: dict | None = None) -> dict:
        """The strategist's options from the current parameters, with ``overrides`` applied
        (an option whose parameter is unset is left to the strategist's default)."""
        values = {}
        for opt in self.builder.all_options:
            try:
                value = self.get_parameter(opt.name).value
            except ParameterUninitializedException:  # typed, no default, not in the file
                value = None
            if hasattr(value, "tolist"):
                value = value.tolist()
            elif isinstance(value, tuple):
                value = list(value)
            values[opt.name] = value
        values.update(overrides or {})
        extra = self.get_parameter("strategy_params").value
        if extra and "params" in values and not values["params"]:
            values["params"] = extra
        return {k: v for k, v in values.items() if v is not None}

    def build_strategy(self, values: dict):
        """The core strategy for these option values (ConfigError if invalid), made as offline:
        under the track's regulations (in its planning frame where the distance is not fixed)."""
        return registry.make_strategy(self.builder.name, self.track, **values)

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        names = {o.name for o in self.builder.all_options}
        changed = {p.name: p.value for p in params if p.name in names}
        if not changed:
            return SetParametersResult(successful=True)
        try:
            self._next_strategy = self.build_strategy(self.strategy_values(changed))
        except (ConfigError, ValueError, TypeError) as exc:
            self.get_logger().warning(f"parameters rejected: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _post_set(self, params: list[Parameter]) -> None:
        if self._next_strategy is not None:
            carry = getattr(self._next_strategy, "continue_race", None)
            if carry is not None:  # mid-race: what was learnt of the car is kept
                carry(self.track, self.strategy)
            self.strategy, self._next_strategy = self._next_strategy, None
            self.get_logger().info("new strategy parameters: used from the next decision")

    # -- decisions --------------------------------------------------------------------------
    def on_state(self, msg: CarState) -> None:
        t_start = time.perf_counter()
        if msg.race_finished or msg.lap_completed >= msg.total_laps:
            return
        key = (msg.lap_completed, msg.header.stamp.sec, msg.header.stamp.nanosec)
        if key == self._last_key:  # the plant's republished grid state
            return
        self._last_key = key
        why = c.state_mismatch(self.track, msg)
        if why:
            self.get_logger().error(f"{why}: wrong track?")
            self.wrong_track_states += 1
        obs = c.msg_to_observation(self.track, msg)
        cmd = self.strategy.decide(self.track, obs)
        dt = time.perf_counter() - t_start
        self.decision_times.append(dt)
        reason = self._reason(obs, cmd)  # after the timing: not part of the decision
        out = c.command_to_msg(cmd, obs.lap, self.label, dt, self.get_clock().now().nanoseconds,
                               reason)
        self._pending = out
        self.last_lap = obs.lap
        self._flush_pending()
        self.publish_diagnostics()

    def publish_diagnostics(self) -> None:
        dts = self.decision_times
        values = {"lap": self.last_lap, "strategy": self.label, "decisions": len(dts),
                  "decision_time_s": dts[-1] if dts else float("nan"),
                  "max_decision_time_s": max(dts, default=float("nan")),
                  "command_held": self._pending is not None,
                  "wrong_track_states": self.wrong_track_states}
        learnt = self.strategy.learnt()  # what it learnt of the real car (None: trusts the model)
        car = car_warning(learnt)
        values.update({k: float(np.asarray(v).reshape(-1)[0]) for k, v in (learnt or {}).items()})
        level = "warn" if self.wrong_track_states or car else "ok"
        text = f"{self.label}: decided lap {self.last_lap}" + (f"; {car}" if car else "")
        self.pub_diag.publish(c.diagnostics_msg(self, "strategy", level, text, values))

    def _reason(self, obs, cmd) -> dict | None:
        """The strategy's ``explain``; a failing explanation never holds a command."""
        try:
            return self.strategy.explain(self.track, obs, cmd)
        except Exception as exc:  # noqa: BLE001 (the command matters more than its reason)
            self.get_logger().warning(f"no reason for lap {obs.lap}: {exc}")
            return None

    def _flush_pending(self) -> None:
        if self._pending is None:
            return
        if not self._ready_once:
            want = self.get_parameter("min_command_subscribers").value
            if self.pub.get_subscription_count() < want:
                return
            self._ready_once = True
        msg, self._pending = self._pending, None
        self.pub.publish(msg)


def main(args=None) -> int:
    return c.run_node("strategist", StrategistNode, args)


if __name__ == "__main__":
    sys.exit(main())
