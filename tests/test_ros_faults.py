"""Faults in the race graph: dead strategist, bad commands, bad parameter and track files."""

import math

import numpy as np
import pytest
import yaml
from fe_strategy_msgs.msg import CarState, StrategyCommand
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from ros_helpers import (
    AECMS,
    GENERIC,
    PLANT,
    RECORDER,
    Graph,
    aecms_params_file,
    private_rclpy,
    settle,
    spin_until,
    wait_for,
)

from fe_strategy_ros.core.track import load_track, resolve_track_path
from fe_strategy_ros.io.bag import race_from_mcap
from fe_strategy_ros.nodes import common as c

pytestmark = pytest.mark.ros

F = CarState


def plant_params(**over):
    p = {"track_file": "marrakesh", "t0_c": 30.0, "pacing": "lockstep",
         "command_timeout_s": 0.5, "startup_timeout_s": 20.0, "fallback_policy": "baseline"}
    p.update(over)
    return p


class Watcher(Node):
    """Test-side node: keeps the CarStates it sees; optionally answers with scripted commands."""

    def __init__(self, context, script=None):
        super().__init__("test_watcher", context=context)
        self.states: dict[int, CarState] = {}
        self.script = script or {}
        self.track = load_track("marrakesh")
        # a publisher only when it commands: the plant takes commands from one publisher
        self.pub = self.create_publisher(StrategyCommand, c.STRATEGY_COMMAND,
                                         c.COMMAND_QOS) if self.script else None
        self.create_subscription(CarState, c.CAR_STATE, self.on_state, c.LATCHED_QOS)
        self.answered: set[int] = set()

    def on_state(self, msg):
        self.states[msg.lap_completed] = msg
        if msg.race_finished or not self.script or msg.lap_completed in self.answered:
            return
        self.answered.add(msg.lap_completed)
        lap = msg.lap_completed + 1
        cmd = StrategyCommand(lap=lap, be_lap_kwh=1.45, thermal_mode=2.9, attack_mode=0,
                              strategist="test")
        for key, value in self.script.get(lap, {}).items():
            setattr(cmd, key, value)
        self.pub.publish(cmd)

    @property
    def last_lap(self) -> int:
        return max(self.states, default=-1)


def test_strategist_killed_mid_race_fallback_then_takeover(tmp_path):
    g = Graph(tmp_path)
    rec = tmp_path / "race.mcap"
    # min_subscribers 3: strategist, recorder and this test's watcher, all in before lap 1.
    pf = g.params("p.yaml", {
        "plant_simulator": plant_params(pacing="timed", time_scale=1600.0, min_subscribers=3,
                                        min_safety_car_subscribers=1),
        "strategist": {"strategy": "baseline", "min_command_subscribers": 2},
        "mcap_recorder": {"output": str(rec), "stop_on_race_result": True},
    })
    try:
        recorder = g.start(RECORDER, pf)
        strat = g.start(GENERIC, pf)
        plant = g.start(PLANT, pf)
        with private_rclpy(g.domain_id) as ctx:
            ex = SingleThreadedExecutor(context=ctx)
            w = Watcher(ctx)
            ex.add_node(w)
            # killed late: each lap after it waits ~0.5 s on the dead reader's acks (until
            # its lease ends), so fewer laps after it are a shorter test; 15 laps (~1 s each
            # while no strategist runs) leave the restarted one ample time to take over
            spin_until(ex, lambda: w.last_lap >= 20, 30, "lap 20")
            g.kill(strat)
            killed_at = w.last_lap
            spin_until(ex, lambda: any(s.command_flags & F.FLAG_FALLBACK
                                       for s in w.states.values()), 10, "a fallback lap")
            spin_until(ex, lambda: w.last_lap >= killed_at + 3, 10, "more fallback laps")
            g.start(GENERIC, pf, name="strategist_restarted")
            spin_until(ex, lambda: plant.poll() is not None, 60, "the plant to finish")
            assert wait_for(lambda: recorder.poll() is not None, 10, "recorder exit") is not None
            settle(w, ("plant_simulator", "mcap_recorder"))
            ex.shutdown()
            w.destroy_node()
        assert plant.returncode == 0, g.log(plant)
        assert recorder.returncode == 0, g.log(recorder)
        race = race_from_mcap(rec)
        fb = race["fallback_laps"]
        assert fb, "no fallback laps"
        assert fb == list(range(fb[0], fb[-1] + 1)), f"fallback laps not contiguous: {fb}"
        assert killed_at <= fb[0] <= killed_at + 2
        assert len(fb) >= 2 and fb[-1] < 35, fb
        for k, flags in enumerate(race["command_flags"], start=1):
            assert bool(flags & F.FLAG_FALLBACK) == (k in fb), (k, flags)
        after = range(fb[-1] + 1, 36)
        assert all(race["decision_time_s"][k - 1] is not None for k in after)
        assert race["feasible"], race["infeasible_reason"]
        assert all("fallback" in race["command_note"][k - 1] for k in fb)
    finally:
        g.close()


def test_bad_commands_are_clamped_flagged_and_noted(tmp_path):
    g = Graph(tmp_path)
    script = {1: {"be_lap_kwh": math.nan}, 2: {"be_lap_kwh": 5.0}, 3: {"thermal_mode": -1.0},
              4: {"lap": 9}, 5: {"attack_mode": 2}, 6: {"attack_mode": 7},
              7: {"attack_mode": 1}, 8: {"attack_mode": 0}}
    pf = g.params("p.yaml", {"plant_simulator": plant_params(min_subscribers=1)})
    try:
        plant = g.start(PLANT, pf)
        with private_rclpy(g.domain_id) as ctx:
            ex = SingleThreadedExecutor(context=ctx)
            w = Watcher(ctx, script)
            ex.add_node(w)
            spin_until(ex, lambda: w.last_lap >= 35, 40, "the race to finish")
            assert wait_for(lambda: plant.poll() is not None, 10, "plant exit") is not None
            settle(w, ("plant_simulator",))
            ex.shutdown()
            w.destroy_node()
        assert plant.returncode == 0, g.log(plant)
        s = w.states
        assert s[1].command_flags & F.FLAG_NAN_REPLACED and "non-finite" in s[1].command_note
        assert s[1].last_be_lap_kwh == 1.2
        assert s[2].command_flags & F.FLAG_BE_CLAMPED and "clamped to 2" in s[2].command_note
        assert s[3].command_flags & F.FLAG_TM_CLAMPED and s[3].last_thermal_mode == 0.0
        assert s[4].command_flags & F.FLAG_WRONG_LAP and s[4].command_flags & F.FLAG_FALLBACK
        assert "lap 9" in s[4].command_note and "fallback" in s[4].command_note
        assert s[5].command_flags & F.FLAG_AM_CORRECTED and s[5].am_state == 0
        assert s[6].command_flags & F.FLAG_AM_CORRECTED and "attack_mode 7" in s[6].command_note
        assert not s[7].command_flags and s[7].am_state == 1  # a legal activation
        assert s[8].command_flags & F.FLAG_AM_CORRECTED and s[8].am_state == 2  # must attack
        assert not any(s[k].command_flags for k in range(9, 36))
        assert np.isfinite([s[k].soc for k in s]).all()
    finally:
        g.close()


def _bad_track(tmp_path):
    doc = yaml.safe_load((resolve_track_path("marrakesh")).read_text())
    del doc["battery_kwh"]
    path = tmp_path / "bad_track.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.parametrize(("node", "section", "params", "field"), [
    (PLANT, "plant_simulator", {"t0_c": "hot"}, "t0_c"),
    (PLANT, "plant_simulator", {"t0_c": 95.0}, "t0_c"),
    (PLANT, "plant_simulator", {"sc_periods": [15, 3, 20]}, "sc_periods"),
    (PLANT, "plant_simulator", {"pacing": "warp"}, "pacing"),
    (PLANT, "plant_simulator", {"track_file": "BAD_TRACK"}, "battery_kwh"),
    (AECMS, "aecms_strategist", {"s_soc": [0.5] * 124}, "s_soc"),
    (AECMS, "aecms_strategist", {"lap_breakpoints": [1.0, 9.0, 5.0, 20.0, 35.0]},
     "lap_breakpoints"),
], ids=["type", "range", "sc_odd", "pacing", "track", "s_soc_len", "breakpoints"])
def test_bad_params_or_track_exit_nonzero_naming_the_field(tmp_path, node, section, params,
                                                           field):
    g = Graph(tmp_path)
    files = []
    if node is AECMS:
        files.append(aecms_params_file(tmp_path / "aecms.yaml"))
    params = {k: (str(_bad_track(tmp_path)) if v == "BAD_TRACK" else v)
              for k, v in params.items()}
    files.append(g.params("bad.yaml", {section: params}))
    try:
        proc = g.start(node, *files, capture=True)
        _out, err = proc.communicate(timeout=30)
        assert proc.returncode not in (0, None)
        assert field in err.decode(), err.decode()
    finally:
        g.close()


def test_malformed_params_yaml_exits_nonzero(tmp_path):
    g = Graph(tmp_path)
    bad = tmp_path / "broken.yaml"
    bad.write_text("plant_simulator:\n  ros__parameters:\n    t0_c: [30.0\n")
    try:
        proc = g.start(PLANT, bad, capture=True)
        _out, err = proc.communicate(timeout=30)
        assert proc.returncode not in (0, None)
        assert "broken.yaml" in err.decode() or "yaml" in err.decode().lower(), err.decode()
    finally:
        g.close()
