"""Live view: a timed race with the Foxglove bridge, watched by two independent WebSocket clients.

The clients speak the Foxglove WebSocket protocol (subprotocol ``foxglove.sdk.v1``, or the older
``foxglove.websocket.v1``) with the ``websockets`` package, not the bridge's code: serverInfo,
advertise (channels with their schemas), subscribe, then binary frames (opcode 1: uint32
subscription id, uint64 log time, CDR payload; opcode 2: uint64 server time). Loopback only.
"""

import asyncio
import collections
import contextlib
import json
import re
import socket
import struct
import threading
import time

import pytest
import websockets
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from fe_strategy_msgs.msg import CarState
from layout_check import bag_messages, check_layout
from mcap.reader import make_reader
from mcap_doctor import doctor
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from test_bag_format import rosbag2_full_text

from fe_strategy_ros.cli.main import main
from fe_strategy_ros.core import resources
from fe_strategy_ros.io.bag import read_mcap_messages, read_race_metadata
from fe_strategy_ros.io.messages import CLOCK_QOS, GRAPH_TOPICS, LATCHED_QOS
from fe_strategy_ros.nodes.common import DIAGNOSTICS_QOS

pytestmark = pytest.mark.ros

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
CAR_STATE_FIELDS = [f for f in CarState.get_fields_and_field_types() if f != "header"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def connect(port: int, timeout_s: float, subprotocols=SUBPROTOCOLS):
    """A Foxglove WebSocket connection, retried until the server is up (or ``timeout_s``)."""
    end = asyncio.get_running_loop().time() + timeout_s
    while True:
        try:
            return await websockets.connect(f"ws://127.0.0.1:{port}",
                                            subprotocols=list(subprotocols))
        except OSError:
            if asyncio.get_running_loop().time() > end:
                raise
            await asyncio.sleep(0.1)


async def resubscribe_unknown(ws, msg: dict, pending: dict[int, dict]) -> None:
    """The SDK server may answer a subscription sent right after an advertisement with
    "unknown channel" (seen under load): ask again, as a viewer reconnecting would."""
    text = str(msg.get("message", ""))
    if msg.get("op") == "status" and "unknown channel" in text.lower():
        cid = int(text.rsplit(":", 1)[-1])
        if cid in pending:
            await asyncio.sleep(0.2)
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [pending[cid]]}))


class Viewer:
    """One Foxglove client: offers ``subprotocols``, subscribes to every channel advertised,
    records every frame (per subscription id) until the server closes the connection."""

    def __init__(self, subprotocols: list[str]):
        self.subprotocols = subprotocols
        self.info, self.channels, self.times = None, {}, []
        self.frames: list[tuple[int, str, bytes]] = []  # (subscription id, topic, payload)
        self.topic_of: dict[int, str] = {}
        self.pending: dict[int, dict] = {}
        self.close_code = self.close_reason = self.subprotocol = None
        self.ws = None

    def data(self, topic: str) -> list[bytes]:
        return [p for _s, t, p in self.frames if t == topic]

    def states(self) -> list:
        return [deserialize_message(p, CarState) for p in self.data("/car_state")]

    async def subscribe(self, channel: dict) -> None:
        sub = {"id": len(self.topic_of) + 1, "channelId": channel["id"]}
        self.topic_of[sub["id"]] = channel["topic"]
        self.pending[channel["id"]] = sub
        await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [sub]}))

    async def resubscribe(self, topic: str) -> None:
        """Unsubscribe ``topic`` and subscribe again (a new subscription id)."""
        old = [i for i, t in self.topic_of.items() if t == topic][-1]
        await self.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [old]}))
        await self.subscribe(self.channels[topic])

    async def run(self, port: int, timeout_s: float) -> None:
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout_s
        self.ws = await connect(port, timeout_s, self.subprotocols)
        self.subprotocol = self.ws.subprotocol
        try:
            while True:
                frame = await asyncio.wait_for(self.ws.recv(), end - loop.time())
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    if msg["op"] == "serverInfo":
                        self.info = msg
                    elif msg["op"] == "advertise":
                        for ch in msg["channels"]:
                            self.channels[ch["topic"]] = ch
                            await self.subscribe(ch)
                    await resubscribe_unknown(self.ws, msg, self.pending)
                elif frame[0] == 1:  # message data
                    sub_id, _log_ns = struct.unpack_from("<IQ", frame, 1)
                    self.frames.append((sub_id, self.topic_of[sub_id], bytes(frame[13:])))
                elif frame[0] == 2:  # time
                    self.times.append(struct.unpack_from("<Q", frame, 1)[0])
        except websockets.ConnectionClosed:
            self.close_code, self.close_reason = self.ws.close_code, self.ws.close_reason


async def watch_two(port: int, timeout_s: float) -> tuple[Viewer, Viewer]:
    """Viewer A from the start (foxglove.sdk.v1); viewer B, an older client offering only
    foxglove.websocket.v1, joins at lap 5 and re-subscribes car_state three laps later."""
    a, b = Viewer(["foxglove.sdk.v1"]), Viewer(["foxglove.websocket.v1"])
    task_a = asyncio.create_task(a.run(port, timeout_s))
    while not any(s.lap_completed >= 5 for s in a.states()):
        assert not task_a.done(), task_a
        await asyncio.sleep(0.01)
    task_b = asyncio.create_task(b.run(port, timeout_s))
    while len(b.states()) < 3:
        assert not task_b.done(), task_b
        await asyncio.sleep(0.01)
    await b.resubscribe("/car_state")
    await asyncio.gather(task_a, task_b)
    return a, b


def assert_each_message_once(viewer: Viewer, published: dict[bytes, int]) -> None:
    """No subscription got a message twice: a state, command or result is unique per race; a
    diagnostics array (a node may publish the same one twice) at most as often as the bag
    holds it (``published``; once if the recorder, done after the result, never saw it)."""
    seen: dict[tuple, int] = {}
    for sub_id, topic, payload in viewer.frames:
        if topic in ("/car_state", "/strategy_command", "/race_result", "/diagnostics"):
            key = (sub_id, payload)
            seen[key] = seen.get(key, 0) + 1
            most = max(published.get(payload, 0), 1) if topic == "/diagnostics" else 1
            assert seen[key] <= most, f"{topic}: a message twice on subscription {sub_id}"


def live_port(capsys, done: threading.Event, printed: list[str]) -> int:
    """The port ``race --live-port 0`` printed (read while the race runs)."""
    while not done.is_set():
        printed.append(capsys.readouterr().out)
        m = re.search(r"live: open ws://127\.0\.0\.1:(\d+) ", "".join(printed))
        if m:
            return int(m.group(1))
        time.sleep(0.02)
    raise AssertionError("no live URL printed: " + "".join(printed))


def test_timed_live_race_streams_every_topic_and_every_lap(tmp_path, capsys):
    """``fe-strategy race --live --live-port 0 --pacing timed --explain``, watched from the
    start by one viewer and from lap 5 by a second, independent one."""
    rec, js = tmp_path / "race.mcap", tmp_path / "race.json"
    argv = ["race", "--strategist", "baseline", "--t0", "26", "--sc", "15:3", "--pacing",
            "timed", "--time-scale", "400", "--live", "--live-port", "0", "--live-wait",
            "60", "--explain", "--record", str(rec), "--json", str(js), "--logs",
            str(tmp_path / "logs")]
    result, done, printed = {}, threading.Event(), []

    def race():
        try:
            result.update(rc=main(argv))
        finally:
            done.set()

    thread = threading.Thread(target=race)
    thread.start()
    try:
        port = live_port(capsys, done, printed)
        assert port != 0
        a, b = asyncio.run(watch_two(port, 90.0))
    finally:
        thread.join(120)
    printed = "".join(printed) + capsys.readouterr().out
    assert result["rc"] == 0, printed
    assert json.loads(js.read_text())["exit_codes"]["foxglove_bridge"] == 0
    assert "even spread of the energy left; margin" in printed  # --explain: a reason per lap

    # both subprotocols; serverInfo's capabilities; the close says why
    assert (a.subprotocol, b.subprotocol) == ("foxglove.sdk.v1", "foxglove.websocket.v1")
    with open(rec, "rb") as f:
        published = collections.Counter(m.data for _s, ch, m in make_reader(f).iter_messages()
                                        if ch.topic == "/diagnostics")
    for v in (a, b):
        assert "time" in v.info["capabilities"] and v.info["supportedEncodings"] == ["cdr"]
        assert v.close_code == 1001 and v.close_reason.startswith("race finished"), \
            (v.close_code, v.close_reason)
        assert_each_message_once(v, published)

    # every graph topic advertised with the bag's own schema, CDR-encoded
    with open(rec, "rb") as f:
        summary = make_reader(f).get_summary()
    bag_schema = {ch.topic: summary.schemas[ch.schema_id] for ch in summary.channels.values()}
    for topic in [*GRAPH_TOPICS, "/diagnostics"]:
        name = topic if topic.startswith("/") else "/" + topic
        ch = a.channels[name]
        assert ch["encoding"] == "cdr" and ch["schemaEncoding"] == "ros2msg"
        if name == "/car_truth" and name not in bag_schema:  # the model's car: no truth sent
            assert ch["schemaName"] == "fe_strategy_msgs/msg/CarState"
            continue
        assert ch["schemaName"] == bag_schema[name].name
        assert ch["schema"] == bag_schema[name].data.decode()
        assert ch["schema"] == rosbag2_full_text(ch["schemaName"])  # rosbag2's exact text

    # /diagnostics live; the server time is the race clock: every /clock relayed, in order
    diags = [deserialize_message(p, DiagnosticArray) for p in a.data("/diagnostics")]
    assert diags and any(s.name.endswith("plant_simulator: race") for d in diags
                         for s in d.status)
    clocks = [deserialize_message(p, Clock).clock for p in a.data("/clock")]
    clocks += [m.clock for t, m, _ in read_mcap_messages(rec) if t == "/clock"]
    clock_ns = [t.sec * 10**9 + t.nanosec for t in clocks]
    assert a.times and a.times == sorted(a.times) and set(a.times) <= set(clock_ns)
    race_s = json.loads(js.read_text())["race_time_s"]
    grid = a.states()[0].header.stamp  # the race clock at the start (sim time = epoch + race)
    start_ns = grid.sec * 10**9 + grid.nanosec
    assert a.times[0] >= start_ns  # /clock comes every 0.02 s wall = 8 s race at 400x
    assert (a.times[-1] - start_ns) / 1e9 == pytest.approx(race_s, abs=10.0)

    # one CarState per lap (the grid state included), decoding to the bag's values
    bag = {m.lap_completed: m for t, m, _ in read_mcap_messages(rec) if t == "/car_state"}
    live = a.states()
    assert [m.lap_completed for m in live] == list(range(36)) == sorted(bag)
    for m in live:
        want = bag[m.lap_completed]
        for field in CAR_STATE_FIELDS:
            assert getattr(m, field) == getattr(want, field), (m.lap_completed, field)
    assert len(a.data("/strategy_command")) == 35
    # the late viewer: the last state at once, then each lap once, and once more only for
    # its second subscription
    first, second = sorted({s for s, t, _ in b.frames if t == "/car_state"})
    laps_b = {sub: [deserialize_message(p, CarState).lap_completed
                    for s, t, p in b.frames if t == "/car_state" and s == sub]
              for sub in (first, second)}
    one, two = laps_b[first], laps_b[second]
    assert one[0] >= 5 and one == list(range(one[0], one[0] + len(one))), laps_b
    assert two == list(range(two[0], 36)) and two[0] in (one[-1], one[-1] + 1), laps_b

    # the bag of a live race is a full recording: the track for replays, reasons per command;
    # in log-time order (mcap doctor --strict-message-order), and the layout fits it
    assert read_race_metadata(rec)["track_name"] == "marrakesh"
    assert doctor(rec)["sequences"] == {0}
    messages, types = bag_messages(rec)
    assert check_layout(json.loads(resources.config_path("foxglove_race_layout.json")
                                   .read_text()), messages, types) >= 20
    commands = [m for t, m, _ in read_mcap_messages(rec) if t == "/strategy_command"]
    assert len(commands) == 35 and all(c.reason.note for c in commands)
    # ... and replaying it with its own strategist drives the same race
    assert main(["replay", str(rec), "--strategist", "baseline", "--out",
                 str(tmp_path / "replay"), "--quiet"]) == 0
    report = json.loads((tmp_path / "replay" / "replay.json").read_text())
    assert abs(report["time_won_s"]) <= 1e-9 and report["sc_periods"] == [[15, 3]]


@pytest.mark.parametrize("flags, field", [
    (["--live-port", "{busy}"], "live port = {busy}: already in use"),
    (["--live-port", "70000"], "live port = 70000: expected an integer in [0, 65535]"),
    (["--live-host", "0.0.0.0"], "live host = '0.0.0.0': not a loopback address"),
    (["--live-host", "192.0.2.1", "--live-allow-remote"],
     "live host = '192.0.2.1': not an address of this machine"),
    (["--live-host", "no-such-host.invalid"], "live host = 'no-such-host.invalid': not an "
     "address or name")])
def test_bad_live_host_or_port_exits_2_before_any_node(tmp_path, capsys, flags, field):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = str(busy.getsockname()[1])
        flags = [f.format(busy=port) for f in flags]
        t0 = time.monotonic()
        rc = main(["race", "--live", *flags, "--record", str(tmp_path / "r.mcap"), "--json",
                   str(tmp_path / "r.json"), "--logs", str(tmp_path / "logs"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and field.format(busy=port) in err, err
    assert "Traceback" not in err and time.monotonic() - t0 < 5.0
    assert not (tmp_path / "logs").exists() and not (tmp_path / "r.json").exists()


def test_remote_live_host_warns_that_anyone_on_the_network_sees_the_telemetry(monkeypatch):
    from fe_strategy_ros.nodes import live_server

    monkeypatch.setattr(live_server, "is_loopback", lambda host: False)
    live, warnings = live_server.check_live({"host": "127.0.0.1", "port": 0,
                                             "allow_remote": True})
    assert live["port"] > 0
    assert len(warnings) == 1 and f"anyone who can reach port {live['port']} sees" in \
        warnings[0]


async def first_message_on(port: int, topic: str, timeout_s: float):
    """(advertised channel, first payload, every topic advertised so far) of ``topic``,
    subscribing once it is advertised."""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    ws = await connect(port, timeout_s)
    async with ws:
        channel, seen = None, set()
        while True:
            frame = await asyncio.wait_for(ws.recv(), end - loop.time())
            if isinstance(frame, str):
                msg = json.loads(frame)
                for ch in msg.get("channels", []) if msg["op"] == "advertise" else []:
                    seen.add(ch["topic"])
                    if ch["topic"] == topic:
                        channel = ch
                        pending = {ch["id"]: {"id": 1, "channelId": ch["id"]}}
                        await ws.send(json.dumps({"op": "subscribe",
                                                  "subscriptions": [pending[ch["id"]]]}))
                if channel is not None:
                    await resubscribe_unknown(ws, msg, pending)
            elif frame[0] == 1 and struct.unpack_from("<I", frame, 1)[0] == 1:
                return channel, bytes(frame[13:]), seen


async def watch_until(port: int, done, timeout_s: float) -> Viewer:
    """One viewer of every channel (those advertised later too) until ``done(viewer)``."""
    loop = asyncio.get_running_loop()
    end, viewer = loop.time() + timeout_s, Viewer(["foxglove.sdk.v1"])
    task = asyncio.create_task(viewer.run(port, timeout_s + 5.0))
    while not done(viewer):
        if task.done():
            task.result()
        assert loop.time() < end, (f"not seen within {timeout_s} s", collections.Counter(
            t for _s, t, _p in viewer.frames), _errors(viewer))
        await asyncio.sleep(0.05)
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task
    await viewer.ws.close()
    return viewer


def _rogue_state(lap):
    return CarState(lap_completed=99, total_laps=35, soc=0.01, command_note="rogue")


def _rogue_clock(lap):
    return Clock(clock=Time(sec=999))


def _rogue_diag(lap):
    return DiagnosticArray(status=[DiagnosticStatus(
        level=0, name="/fe_run/car7/fake_car: race", message="all good (rogue)")])


#: rogue peers in the live test: (node, topic under /fe_run, QoS, forged message)
LIVE_ROGUES = [("rogue_state", "car7/car_state", LATCHED_QOS, _rogue_state),
               ("rogue_clock", "clock", CLOCK_QOS, _rogue_clock),
               ("rogue_diag", "diagnostics", DIAGNOSTICS_QOS, _rogue_diag)]


def _errors(viewer: Viewer, topic: str = "/diagnostics") -> str:
    return " ".join(s.message for p in viewer.data(topic)
                    for s in deserialize_message(p, DiagnosticArray).status
                    if s.level == DiagnosticStatus.ERROR)


def test_bridge_discovers_another_cars_namespace_and_relays_its_peers_only(tmp_path):
    """A bridge in a run's root namespace /fe_run: a car in /fe_run/car7 appears as
    /car7/car_state (names relative to the root, as in the bag); another run's car does not.
    Then rogue peers publish a car state, a /clock and a healthy /diagnostics into the run:
    none reaches the race's channels or the server time (each goes to /untrusted/...), and
    the viewer gets an ERROR status on /diagnostics naming each rogue."""
    import subprocess

    from rclpy.executors import SingleThreadedExecutor
    from ros_helpers import Graph, private_rclpy
    from ros_launch_helpers import Rogue

    from fe_strategy_ros.nodes.launcher import node_command

    g = Graph(tmp_path)
    port = free_port()
    params = g.params("bridge.yaml", {"/**": {
        "port": port, "topics": ["race_result", "/diagnostics"], "discovery_period_s": 0.1,
        "trusted_nodes": ["/fe_run/car7/fake_car", "/fe_run/foxglove_bridge"]}})
    done, rogue = threading.Event(), None
    try:
        cmd = [*node_command("foxglove_bridge", "fe_strategy_ros.nodes.foxglove_bridge"),
               "--ros-args", "-r", "__ns:=/fe_run", "-r", "/clock:=clock", "-r",
               "/diagnostics:=/fe_run/diagnostics", "--params-file", str(params)]
        log = open(tmp_path / "bridge.log", "wb")  # noqa: SIM115 (closed by the process end)
        g.procs.append(("foxglove_bridge", subprocess.Popen(
            cmd, env=g.env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)))
        with private_rclpy(g.domain_id) as ctx:
            import rclpy

            node = rclpy.create_node("fake_car", namespace="fe_run/car7", context=ctx)
            other = rclpy.create_node("other_run", namespace="fe_other", context=ctx)
            pub = node.create_publisher(CarState, "car_state", LATCHED_QOS)
            clock = node.create_publisher(Clock, "/fe_run/clock", CLOCK_QOS)
            stray = other.create_publisher(CarState, "car_state", LATCHED_QOS)
            sent = CarState(lap_completed=7, total_laps=35, soc=0.625, battery_temp_c=41.5)
            stray.publish(CarState(lap_completed=1))
            pub.publish(sent)
            executor = SingleThreadedExecutor(context=ctx)
            executor.add_node(node)
            executor.add_node(other)

            def spin_until_done():
                while not done.is_set():
                    clock.publish(Clock(clock=Time(sec=50)))  # the race clock: 50 s
                    executor.spin_once(timeout_sec=0.05)

            spin = threading.Thread(target=spin_until_done)
            spin.start()
            try:
                channel, payload, seen = asyncio.run(
                    first_message_on(port, "/car7/car_state", 30.0))
                rogue = Rogue(g.domain_id, "/fe_run", LIVE_ROGUES, after_lap=None)

                def told(v: Viewer) -> bool:
                    return all(f"/fe_run/{r[0]} on /fe_run/{r[1]}" in _errors(v)
                               for r in LIVE_ROGUES) and all(
                        v.data(f"/untrusted/{r[1]}") for r in LIVE_ROGUES)

                viewer = asyncio.run(watch_until(port, told, 30.0))
            finally:
                done.set()
                spin.join()
                if rogue is not None:
                    rogue.close()
                executor.shutdown()
                node.destroy_node()
                other.destroy_node()
    finally:
        g.close()
    assert channel["schemaName"] == "fe_strategy_msgs/msg/CarState"
    assert "/race_result" in seen and not any("fe_other" in t or "fe_run" in t for t in seen)
    got = deserialize_message(payload, CarState)
    assert (got.lap_completed, got.soc, got.battery_temp_c) == (7, 0.625, 41.5)
    # the rogues' messages only under /untrusted; the race's channels and time untouched
    assert {s.lap_completed for s in map(lambda p: deserialize_message(p, CarState),
                                         viewer.data("/car7/car_state"))} == {7}
    assert any(deserialize_message(p, CarState).lap_completed == 99
               for p in viewer.data("/untrusted/car7/car_state"))
    assert 999 * 10**9 not in viewer.times and set(viewer.times) <= {50 * 10**9}
    assert {deserialize_message(p, Clock).clock.sec for p in viewer.data("/clock")} <= {50}
    assert "all good (rogue)" not in " ".join(
        s.message for p in viewer.data("/diagnostics")
        for s in deserialize_message(p, DiagnosticArray).status)
    assert "race compromised: " in _errors(viewer)
    bridge_log = (tmp_path / "bridge.log").read_text()
    assert all(f"foreign publisher: /fe_run/{r[0]} on /fe_run/{r[1]}" in bridge_log
               for r in LIVE_ROGUES)
    assert "Traceback" not in bridge_log


def test_front_relays_to_many_viewers_past_garbage_and_cuts_a_silent_one_at_the_end():
    """The relay's front with the SDK server and no graph: 20 viewers (either subprotocol)
    get every message, a client sending garbage changes nothing, one offering no Foxglove
    subprotocol is refused (HTTP 400), and at the end each viewer gets the close code and
    reason while one that never answers the close is cut within the front's timeout."""
    import foxglove

    from fe_strategy_ros.nodes.ws_front import CLOSE_TIMEOUT_S, WsFront

    ctx = foxglove.Context()
    server = foxglove.start_server(name="t", port=0, context=ctx)
    front = WsFront("127.0.0.1", 0, server.port)
    channel = foxglove.Channel("/safety_car", schema=foxglove.Schema(
        name="std_msgs/msg/Bool", encoding="ros2msg", data=b"bool data\n"),
        message_encoding="cdr", context=ctx)
    url = f"ws://127.0.0.1:{front.port}"

    async def viewer(i: int):
        ws = await websockets.connect(url, subprotocols=[SUBPROTOCOLS[i % 2]])
        await ws.recv()
        adv = json.loads(await ws.recv())
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": 1, "channelId": adv["channels"][0]["id"]}]}))
        n = 0
        with contextlib.suppress(websockets.ConnectionClosed):
            async for frame in ws:
                n += not isinstance(frame, str)
        return n, ws.close_code, ws.close_reason

    async def run():
        viewers = [asyncio.create_task(viewer(i)) for i in range(20)]
        silent = await websockets.connect(url, subprotocols=SUBPROTOCOLS, close_timeout=30)
        silent.transport.pause_reading()  # never reads again: never answers the close
        with pytest.raises(websockets.InvalidStatus, match="400"):
            await websockets.connect(url, subprotocols=["chat"])
        garbage = await websockets.connect(url, subprotocols=SUBPROTOCOLS)
        for _ in range(200):
            await garbage.send(b"\xff\x00not a frame")
            await garbage.send("{not json")
        await asyncio.sleep(0.5)  # every viewer subscribed
        for k in range(100):
            channel.log(b"\x00\x01\x00\x00\x01", log_time=k + 1)
        await asyncio.sleep(0.5)
        t0 = time.monotonic()
        await asyncio.to_thread(front.close_all, "race finished: test")
        took = time.monotonic() - t0
        return await asyncio.gather(*viewers), took

    try:
        got, took = asyncio.run(run())
    finally:
        server.stop()
        front.stop()
    assert set(got) == {(100, 1001, "race finished: test")}
    assert took < CLOSE_TIMEOUT_S + 1.5


def test_a_hand_started_bridge_refuses_a_remote_host_unless_allowed():
    """The node's own check (the launcher checks first): 0.0.0.0 without allow_remote is a
    ConfigError before any server starts; with it, the server runs."""
    import os

    from rclpy.parameter import Parameter
    from ros_helpers import private_rclpy

    from fe_strategy_ros.core.validation import ConfigError
    from fe_strategy_ros.nodes.foxglove_bridge import FoxgloveBridge

    with private_rclpy(int(os.environ.get("ROS_DOMAIN_ID", "0"))) as ctx:
        with pytest.raises(ConfigError, match="host = '0.0.0.0': not a loopback address"):
            FoxgloveBridge(context=ctx, parameter_overrides=[
                Parameter("host", value="0.0.0.0"), Parameter("port", value=0)])
        node = FoxgloveBridge(context=ctx, parameter_overrides=[
            Parameter("host", value="0.0.0.0"), Parameter("port", value=0),
            Parameter("allow_remote", value=True), Parameter("discover", value=False)])
        try:
            assert node.url.startswith("ws://0.0.0.0:") and node.front.port > 0
        finally:
            node.destroy_node()
