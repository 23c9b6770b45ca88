"""``plant_simulator``: drives the race lap by lap through the plant core and publishes the state.

Topics (relative names): publishes ``car_state`` (CarState, latched: what the car reports),
``car_truth`` (CarState, latched, a real car only: the truth), ``safety_car`` (Bool, latched: SC
for the coming lap), ``race_result`` (latched), ``/diagnostics`` and, with ``pacing: timed``,
``/clock``; subscribes ``strategy_command``. Each lap: wait for the command for lap ``k`` (up to
``command_timeout_s``; before lap 1 ``startup_timeout_s``), step the race session (the core
clamps and flags bad commands), publish the new CarState with the flags and a note. A command
for another lap is flagged FLAG_WRONG_LAP; no valid command in time: the fallback policy drives
(FLAG_FALLBACK). After the last lap: RaceResult (and the race JSON written from what was
published), exit 0. Every timer runs on the steady clock. Commands come only from the
strategist (:mod:`fe_strategy_ros.nodes.trust`); any other node on its clock is reported. See
docs/ros_graph.md.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from fe_strategy_msgs.msg import CarState, RaceResult, StrategyCommand
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Bool

from fe_strategy_ros.core import plant, resources
from fe_strategy_ros.core.plant import CommandFlag
from fe_strategy_ros.core.race import Observation
from fe_strategy_ros.core.race_session import RaceSession
from fe_strategy_ros.core.scenarios import SC_LAWS, T0_RANGE_C
from fe_strategy_ros.core.track import load_track
from fe_strategy_ros.core.validation import ConfigError
from fe_strategy_ros.io.files import write_json
from fe_strategy_ros.nodes import common as c
from fe_strategy_ros.nodes.common import run_node
from fe_strategy_ros.nodes.plant_result import race_dict, result_msg
from fe_strategy_ros.nodes.trust import make_guard

PACINGS = ("lockstep", "timed")
#: Share of ack_timeout_s waited for live readers while a dead one is matched (docs/ros_graph.md)
DEAD_READER_WAIT = 0.5


class PlantSimulator(Node):
    """Thin wrapper of :func:`plant.lap_step` for one race (batch of one)."""

    def __init__(self, **kwargs):
        super().__init__("plant_simulator", **kwargs)
        p = self._declare_parameters()
        self.track = load_track(p["track_file"])
        self.scenario, self.sc_draw = c.plant_scenario(p, self.track.laps)
        self.car, self.car_info = c.race_car(self.track, p["car_profile"], p["car_set"],
                                             p["seed"])
        self.session = RaceSession(self.track, self.scenario, self.car)  # rules, real car
        self.pacing = p["pacing"]
        self.state = plant.initial_state(self.track, self.scenario.t0_c)
        self.epoch_ns = time.time_ns()  # sim time = epoch + race time (header stamps, /clock)
        self.finished = Future()
        self.lap_times: list[float] = []
        self.fallback_laps: list[int] = []
        self.pending_notes: list[str] = []
        self.pending_flags = 0
        self.driving = None  # timed pacing: (CarState args, wall start, wall duration, lap s)
        self.got_first_command = False
        self._held = None  # a first command that came before min_subscribers
        self._ack_skip: dict[str, int] = {}
        self.published: dict[int, CarState] = {}  # lap -> the CarState sent after it
        self.applied_commands: dict[int, StrategyCommand] = {}
        self.counts = {"wrong_lap_commands": 0, "late_commands": 0, "ack_timeouts": 0}

        self.pub_state = self.create_publisher(CarState, c.CAR_STATE, c.LATCHED_QOS)
        self.pub_truth = self.create_publisher(CarState, c.GROUND_TRUTH, c.LATCHED_QOS)
        self.truths: dict[int, CarState] = {}
        self.pub_sc = self.create_publisher(Bool, c.SAFETY_CAR, c.LATCHED_QOS)
        self.pub_result = self.create_publisher(RaceResult, c.RACE_RESULT, c.LATCHED_QOS)
        self.pub_clock = (self.create_publisher(Clock, c.CLOCK, c.CLOCK_QOS)
                          if self.pacing == "timed" and p["publish_clock"] else None)
        self.pub_diag = self.create_publisher(c.DiagnosticArray, c.DIAGNOSTICS, c.DIAGNOSTICS_QOS)
        self.guard = make_guard(self, self.pub_diag)  # commands of its strategist only
        self.guard.subscribe(StrategyCommand, c.STRATEGY_COMMAND, self.on_command,
                             c.COMMAND_SUB_QOS)
        self.guard.watch(self.resolve_topic_name(c.CLOCK), {self.get_fully_qualified_name()})
        self.get_logger().info(
            f"{self.track.name}: {self.track.laps} laps, {self.scenario.label()}, pacing "
            f"{self.pacing}, timeout {p['command_timeout_s']:g} s, fallback "
            f"{p['fallback_policy']}")
        self._publish_state(self.state)
        self.last_publish = time.monotonic()
        self.wait_since = time.monotonic()
        period = p["clock_period_s"] if self.pacing == "timed" else 0.01
        steady = RosClock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(period, self.on_tick, clock=steady)
        self.create_timer(1.0, self.publish_diagnostics, clock=steady)

    @property
    def interrupted_exit_code(self) -> int:
        """Exit code after SIGINT/SIGTERM: 0 once the race is finished, else 130."""
        return 0 if self.finished.done() else 130

    def _declare_parameters(self) -> dict:
        d, s = c.declare, c.Shipped("plant_simulator")

        def shipped(name, *args, **kwargs):  # its default from config/race_params.yaml
            return d(self, name, s[name], *args, **kwargs)

        p = {
            "track_file": d(self, "track_file", resources.DEFAULT_TRACK,
                            "track YAML (config/tracks/*.yaml)", read_only=True),
            "t0_c": shipped("t0_c", "battery temperature at the start T0 [C]", *T0_RANGE_C,
                            read_only=True),
            "sc_periods": d(self, "sc_periods", Parameter.Type.INTEGER_ARRAY,
                            "safety-car periods as a flat list [start_lap, laps, start_lap, "
                            "laps, ...] (1-based; empty = no SC)", read_only=True),
            "random_sc": shipped("random_sc", "draw the SC periods from the random scenario "
                                 "model (seeded by 'seed') instead of sc_periods",
                                 read_only=True),
            "sc_law": shipped("sc_law", "the SC law random_sc draws from: "
                              + " | ".join(SC_LAWS) + " (mc: the Monte Carlo's)",
                              read_only=True),
            "seed": shipped("seed", "seed of the random SC draw and of the car's draws", 0,
                            2**31 - 1, read_only=True),
            **c.declare_car(self),
            "pacing": shipped("pacing", "lockstep: next lap as soon as its command arrives; "
                              "timed: each lap takes lap_time / time_scale wall seconds and "
                              "/clock is published", read_only=True),
            "time_scale": shipped("time_scale", "timed pacing: sim seconds per wall second",
                                  0.01, 100000.0),
            "clock_period_s": shipped("clock_period_s", "timed pacing: wall period of /clock "
                                      "messages [s]", 0.001, 1.0, read_only=True),
            "command_timeout_s": shipped("command_timeout_s", "wall time to wait for a lap's "
                                         "command before the fallback drives it [s]", 0.01,
                                         3600.0),
            "startup_timeout_s": shipped("startup_timeout_s", "wall time to wait for the first "
                                         "command (and min_subscribers) [s]", 0.01, 3600.0),
            "fallback_policy": shipped("fallback_policy", "policy when no valid command came "
                                       "in time: baseline (even energy spread) or safe (BE "
                                       "min, TM max, AM 0)"),
            "min_subscribers": shipped("min_subscribers", "do not start lap 1 before car_state "
                                       "has this many subscribers (e.g. strategist + "
                                       "recorder)", 0, 100, read_only=True),
            "min_safety_car_subscribers": shipped("min_safety_car_subscribers", "likewise for "
                                                  "safety_car (e.g. the recorder)", 0, 100,
                                                  read_only=True),
            "ack_timeout_s": d(self, "ack_timeout_s", 0.5, "wait at most this long for "
                               "subscribers to acknowledge a state before the next [s]", 0.0,
                               60.0),
            "republish_period_s": shipped("republish_period_s", "republish the grid state "
                                          "this often until the first command [s]", 0.01,
                                          60.0, read_only=True),
            "publish_clock": d(self, "publish_clock", True, "timed pacing: publish /clock "
                               "(one plant per domain or remapped /clock)", read_only=True),
            "result_file": d(self, "result_file", "", "write the race JSON here at the end "
                             "(empty: none)", read_only=True),
        }
        for name in ("pacing", "fallback_policy"):
            self._check_choice(name, p[name])
        self.add_on_set_parameters_callback(self._on_set)
        return p

    @staticmethod
    def _check_choice(name: str, value) -> None:
        choices = PACINGS if name == "pacing" else c.FALLBACK_POLICIES
        if value not in choices:
            raise ConfigError(f"{name} = {value!r}: expected one of {', '.join(choices)}")

    def _on_set(self, params):
        from rcl_interfaces.msg import SetParametersResult

        for prm in params:
            if prm.name == "fallback_policy":
                try:
                    self._check_choice(prm.name, prm.value)
                except ConfigError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def param(self, name: str):
        return self.get_parameter(name).value

    @property
    def next_lap(self) -> int:
        return self.state.lap + 1

    def _publish_state(self, state, lap=None, note=""):
        """CarState after ``state.lap`` laps; ``lap``: the record's lap series of the lap just
        driven (RaceSession.last_lap, with the node's own command flags)."""
        k = state.lap
        done = self.session.finished(k)
        sc_next = self.session.neutral_lap(k + 1) and not done
        stamp = self.epoch_ns + int(round(float(state.race_time_s[0]) * 1e9))
        common = dict(stamp_ns=stamp, sc_next=sc_next, lap=lap, note=note,
                      total_laps=self.session.total_laps(k),
                      energy_deducted_kwh=self.session.deducted_kwh)
        msg = c.state_to_msg(self.track, self.session.reported(state), **common)  # the car's
        if self.car is not None:  # the truth, for the recording and the viewer only
            self.truths[k] = c.publish_truth(self.pub_truth, self.track, state, common, done)
        msg.race_finished = done
        self._last_msg = msg
        # Depth-1 latched: every matched reader acks the previous sample first (a slow recorder
        # would miss a lap); one that does not is taken as dead: then wait DEAD_READER_WAIT x.
        for pub in (self.pub_sc, self.pub_state):
            n = pub.get_subscription_count()
            if self._ack_skip.get(pub.topic_name) == n:
                pub.wait_for_all_acked(Duration(seconds=self.param("ack_timeout_s")
                                                   * DEAD_READER_WAIT))
                continue
            if pub.wait_for_all_acked(Duration(seconds=self.param("ack_timeout_s"))):
                self._ack_skip.pop(pub.topic_name, None)
            else:
                self._ack_skip[pub.topic_name] = n
                self.counts["ack_timeouts"] += 1
                self.get_logger().warning(f"{pub.topic_name}: a subscriber did not acknowledge "
                                          f"lap {k - 1} in time; taken as dead")
        self.pub_sc.publish(Bool(data=sc_next))
        self.pub_state.publish(msg)
        self.published[k] = msg
        self.publish_diagnostics()

    def on_command(self, msg: StrategyCommand) -> None:
        if self.finished.done():
            return
        driven = self.state.lap  # with timed pacing, the lap being driven counts as driven
        lap = driven + 1
        if msg.lap <= driven:  # stale: a repeat, or late after the fallback drove that lap
            log = self.get_logger().warning if msg.lap in self.fallback_laps else \
                self.get_logger().debug
            log(f"late command for lap {msg.lap} (already driven) from '{msg.strategist}' "
                f"ignored")
            self.counts["late_commands"] += msg.lap in self.fallback_laps
            return
        if self.driving is not None or msg.lap != lap:
            why = f"command for lap {msg.lap} from '{msg.strategist}' ignored (expected {lap})"
            self.get_logger().warning(why)
            self.pending_flags |= CommandFlag.WRONG_LAP
            self.pending_notes.append(why)
            self.counts["wrong_lap_commands"] += 1
            return
        if not self._graph_ready():
            self.get_logger().info("first command held: waiting for min_subscribers")
            self._held = msg
            return
        self._apply(c.msg_to_command(msg), from_strategist=True, msg=msg)

    def _graph_ready(self) -> bool:
        if self.got_first_command or self.state.lap > 0:
            return True
        want = (self.param("min_subscribers"), self.param("min_safety_car_subscribers"))
        have = (self.pub_state.get_subscription_count(), self.pub_sc.get_subscription_count())
        # Matched from our side is not enough (the reader may not know us yet): wait until
        # every matched reader has acknowledged the grid state.
        ready = have[0] >= want[0] and have[1] >= want[1] and all(
            pub.wait_for_all_acked(Duration(seconds=0.005)) for pub in (self.pub_state,
                                                                        self.pub_sc))
        late = time.monotonic() - self.wait_since > self.param("startup_timeout_s")
        if late and not ready:
            self.get_logger().warning(f"subscribers (car_state, safety_car) {have} < {want} "
                                      f"after the startup timeout: starting anyway")
        return ready or late

    def _apply(self, cmd, from_strategist: bool, msg=None) -> None:
        k = self.next_lap
        flags = self.pending_flags
        notes = list(self.pending_notes)
        if from_strategist:
            self.got_first_command = True
            self.applied_commands[k] = msg
        else:
            flags |= CommandFlag.FALLBACK
            policy = self.param("fallback_policy")
            notes.append(f"no valid command for lap {k} in time: fallback '{policy}'")
            self.fallback_laps.append(k)
            self.get_logger().warning(notes[-1])
        res = self.session.step(self.state, cmd)
        flags |= int(res.flags[0])
        note = c.flag_note(flags, k, cmd, res.applied, notes)
        if flags and from_strategist and note:
            self.get_logger().warning(f"lap {k}: {note}")
        self.pending_flags, self.pending_notes = 0, []
        self.state = res.state
        lap_time = float(res.lap_time_s[0])
        self.lap_times.append(lap_time)
        args = (self.state, {**self.session.last_lap, "command_flags": flags}, note)
        if self.pacing == "timed":
            self.driving = (args, time.monotonic(), lap_time / self.param("time_scale"),
                            lap_time)
        else:
            self._end_lap(args)

    def _end_lap(self, args) -> None:
        self.driving = None
        self._publish_state(*args)
        self.wait_since = time.monotonic()
        if self.session.finished(self.state.lap):
            self._finish()

    def on_tick(self) -> None:
        if self.finished.done():
            return
        now = time.monotonic()
        if self.driving is not None:
            args, start, duration, lap_time = self.driving
            elapsed = min(now - start, duration) * self.param("time_scale")
            self._publish_clock(float(self.state.race_time_s[0]) - lap_time + elapsed)
            if now - start >= duration:
                self._end_lap(args)
            return
        if self.pub_clock is not None:
            self._publish_clock(float(self.state.race_time_s[0]))
        held = self._held
        if held is not None and self._graph_ready():
            self._held = None
            self._apply(c.msg_to_command(held), from_strategist=True, msg=held)
            return
        first = not self.got_first_command and self.state.lap == 0
        if first and now - self.last_publish >= self.param("republish_period_s"):
            self.pub_state.publish(self._last_msg)  # identical copy for late joiners
            self.last_publish = now
        timeout = self.param("startup_timeout_s" if first else "command_timeout_s")
        if now - self.wait_since >= timeout:
            k = self.next_lap
            obs = Observation(k, self.session.total_laps(k - 1), self.state,
                              np.array([self.session.neutral_lap(k)]))
            self._apply(c.fallback_command(self.track, obs, self.param("fallback_policy")),
                        from_strategist=False)

    def _publish_clock(self, race_time_s: float) -> None:
        ns = self.epoch_ns + int(round(race_time_s * 1e9))
        self.pub_clock.publish(Clock(clock=c.stamp_from_ns(ns)))

    def _finish(self) -> None:
        msg = result_msg(self.track, self.state, self._last_msg.header.stamp,
                         self.fallback_laps, self.lap_times)
        self.pub_result.publish(msg)
        self.get_logger().info(
            f"race finished: {msg.race_time_s:.3f} s, final SOC {msg.final_soc:.4f}, "
            f"T {msg.final_battery_temp_c:.2f} C, "
            f"{'feasible' if msg.feasible else 'INFEASIBLE: ' + msg.infeasible_reason}, "
            f"fallback laps {list(msg.fallback_laps)}")
        self.result = msg
        self.guard.flush_unnamed()  # a writer the graph had no name for yet: foreign, said so
        self.publish_diagnostics()
        if self.param("result_file"):
            write_json(self.param("result_file"), self.race_dict())
        for pub in (self.pub_state, self.pub_sc, self.pub_result):  # a dead reader: not long
            dead = self._ack_skip.get(pub.topic_name) == pub.get_subscription_count()
            pub.wait_for_all_acked(Duration(seconds=0.2 if dead else 2.0))
        self.finished.set_result(msg)

    def race_dict(self) -> dict:
        """The race as published (:func:`plant_result.race_dict`)."""
        race = race_dict(self.published, self.applied_commands, self.result, self.guard,
                         self.truths, self.car_info)
        return {**race, "random_sc": self.sc_draw} if self.sc_draw else race

    def publish_diagnostics(self) -> None:
        """/diagnostics: WARN once a lap was driven on fallback or a command was refused."""
        n_fb = len(self.fallback_laps)
        bad = n_fb or self.counts["wrong_lap_commands"]
        done = self.session.finished(self.state.lap)
        values = {"lap": self.state.lap, "total_laps": self.session.total_laps(self.state.lap),
                  "race_time_s": float(self.state.race_time_s[0]), "fallback_laps": n_fb,
                  "fallback_lap_list": self.fallback_laps, **self.counts,
                  "last_decision_time_s": self._last_decision_s(),
                  "pacing": self.pacing, "finished": done}
        message = (f"lap {self.state.lap}/{values['total_laps']}" + (" finished" if done else "")
                   + (f", {n_fb} fallback laps" if n_fb else ""))
        self.pub_diag.publish(c.diagnostics_msg(self, "race", "warn" if bad else "ok", message,
                                                values, self._last_msg_stamp()))

    def _last_decision_s(self) -> float:
        cmds = [m for m in self.applied_commands.values() if m is not None]
        return float(cmds[-1].decision_time_s) if cmds else float("nan")

    def _last_msg_stamp(self) -> int:
        last = getattr(self, "_last_msg", None)
        return self.epoch_ns if last is None else c.stamp_to_ns(last.header.stamp)


def main(args=None) -> int:
    return run_node("plant_simulator", PlantSimulator, args)


if __name__ == "__main__":
    sys.exit(main())
