"""Live view (issue 11): a timed race with the Foxglove bridge, watched by a WebSocket client.

The client speaks the Foxglove WebSocket protocol as the foxglove-sdk server does (subprotocol
``foxglove.sdk.v1``): serverInfo, advertise (channels with their schemas), subscribe, then binary
message frames (opcode 1, uint32 subscription id, uint64 log time, CDR payload). Loopback only.
"""

import asyncio
import json
import socket
import struct
import threading

import pytest
import websockets
from fe_strategy_msgs.msg import CarState
from mcap.reader import make_reader
from rclpy.serialization import deserialize_message

from fe_strategy_ros.cli.main import main
from fe_strategy_ros.io.bag import read_mcap_messages, read_race_metadata
from fe_strategy_ros.io.messages import GRAPH_TOPICS

pytestmark = pytest.mark.ros

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
CAR_STATE_FIELDS = [f for f in CarState.get_fields_and_field_types() if f != "header"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def connect(port: int, timeout_s: float):
    """A Foxglove WebSocket connection, retried until the server is up (or ``timeout_s``)."""
    end = asyncio.get_running_loop().time() + timeout_s
    while True:
        try:
            return await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS)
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


async def watch(port: int, timeout_s: float) -> dict:
    """Connect (retrying until the server is up), subscribe to every channel advertised, and
    collect ``{topic: [payload, ...]}`` until the race result and the final state arrived."""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    ws = await connect(port, timeout_s)
    got = {"subprotocol": ws.subprotocol, "channels": {}, "data": {}}
    subs: dict[int, str] = {}
    pending: dict[int, dict] = {}
    async with ws:
        while loop.time() < end:
            frame = await asyncio.wait_for(ws.recv(), end - loop.time())
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg["op"] == "advertise":
                    new = []
                    for ch in msg["channels"]:
                        got["channels"][ch["topic"]] = ch
                        subs[len(subs) + 1] = ch["topic"]
                        new.append({"id": len(subs), "channelId": ch["id"]})
                        pending[ch["id"]] = new[-1]
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                await resubscribe_unknown(ws, msg, pending)
                continue
            assert frame[0] == 1  # message data
            sub_id, _log_ns = struct.unpack_from("<IQ", frame, 1)
            got["data"].setdefault(subs[sub_id], []).append(bytes(frame[13:]))
            states = got["data"].get("/car_state", [])
            if "/race_result" in got["data"] and states and \
                    deserialize_message(states[-1], CarState).race_finished:
                return got  # the result and the final state (in either order)
    raise TimeoutError(f"no race_result within {timeout_s} s; got {list(got['data'])}")


def test_timed_live_race_streams_every_topic_and_every_lap(tmp_path, capsys):
    """``fe-strategy race --live --pacing timed --explain``, watched from the start."""
    port = free_port()
    rec, js = tmp_path / "race.mcap", tmp_path / "race.json"
    argv = ["race", "--strategist", "baseline", "--t0", "26", "--sc", "15:3", "--pacing",
            "timed", "--time-scale", "400", "--live", "--live-port", str(port), "--live-wait",
            "60", "--explain", "--record", str(rec), "--json", str(js), "--logs",
            str(tmp_path / "logs")]
    result = {}
    thread = threading.Thread(target=lambda: result.update(rc=main(argv)))
    thread.start()
    try:
        got = asyncio.run(watch(port, 90.0))
    finally:
        thread.join(120)
    printed = capsys.readouterr().out
    assert result["rc"] == 0, printed
    assert f"ws://127.0.0.1:{port}" in printed
    assert json.loads(js.read_text())["exit_codes"]["foxglove_bridge"] == 0
    assert got["subprotocol"] in SUBPROTOCOLS
    assert "even spread of the energy left; margin" in printed  # --explain: a reason per lap

    # every graph topic advertised with the bag's own schema, CDR-encoded
    with open(rec, "rb") as f:
        summary = make_reader(f).get_summary()
    bag_schema = {ch.topic: summary.schemas[ch.schema_id] for ch in summary.channels.values()}
    for topic in GRAPH_TOPICS:
        name = topic if topic.startswith("/") else "/" + topic
        ch = got["channels"][name]
        assert ch["encoding"] == "cdr" and ch["schemaEncoding"] == "ros2msg"
        assert ch["schemaName"] == bag_schema[name].name
        assert ch["schema"] == bag_schema[name].data.decode()

    # one CarState per lap (the grid state included), decoding to the bag's values
    bag = {m.lap_completed: m for t, m, _ in read_mcap_messages(rec) if t == "/car_state"}
    live = [deserialize_message(p, CarState) for p in got["data"]["/car_state"]]
    assert sorted({m.lap_completed for m in live}) == list(range(36)) == sorted(bag)
    assert len(live) == 36
    for m in live:
        want = bag[m.lap_completed]
        for field in CAR_STATE_FIELDS:
            assert getattr(m, field) == getattr(want, field), (m.lap_completed, field)
    assert len(got["data"]["/strategy_command"]) == 35

    # the bag of a live race is a full recording: the track for replays, reasons per command
    assert read_race_metadata(rec)["track_name"] == "marrakesh"
    commands = [m for t, m, _ in read_mcap_messages(rec) if t == "/strategy_command"]
    assert len(commands) == 35 and all(c.reason.note for c in commands)
    # ... and replaying it with its own strategist drives the same race
    assert main(["replay", str(rec), "--strategist", "baseline", "--out",
                 str(tmp_path / "replay"), "--quiet"]) == 0
    report = json.loads((tmp_path / "replay" / "replay.json").read_text())
    assert abs(report["time_won_s"]) <= 1e-9 and report["sc_periods"] == [[15, 3]]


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


def test_bridge_discovers_another_cars_namespace(tmp_path):
    """A bridge in a run's root namespace /fe_run: a car in /fe_run/car7 appears as
    /car7/car_state (names relative to the root, as in the bag); another run's car does not."""
    import subprocess

    from rclpy.executors import SingleThreadedExecutor
    from ros_helpers import Graph, private_rclpy

    from fe_strategy_ros.io.messages import LATCHED_QOS
    from fe_strategy_ros.nodes.launcher import node_command

    g = Graph(tmp_path)
    port = free_port()
    params = g.params("bridge.yaml", {"/**": {
        "port": port, "topics": ["race_result"], "discovery_period_s": 0.1}})
    done = threading.Event()
    try:
        cmd = [*node_command("foxglove_bridge", "fe_strategy_ros.nodes.foxglove_bridge"),
               "--ros-args", "-r", "__ns:=/fe_run", "--params-file", str(params)]
        log = open(tmp_path / "bridge.log", "wb")  # noqa: SIM115 (closed by the process end)
        g.procs.append(("foxglove_bridge", subprocess.Popen(
            cmd, env=g.env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)))
        with private_rclpy(g.domain_id) as ctx:
            import rclpy

            node = rclpy.create_node("fake_car", namespace="fe_run/car7", context=ctx)
            other = rclpy.create_node("other_run", namespace="fe_other", context=ctx)
            pub = node.create_publisher(CarState, "car_state", LATCHED_QOS)
            stray = other.create_publisher(CarState, "car_state", LATCHED_QOS)
            sent = CarState(lap_completed=7, total_laps=35, soc=0.625, battery_temp_c=41.5)
            stray.publish(CarState(lap_completed=1))
            pub.publish(sent)
            executor = SingleThreadedExecutor(context=ctx)
            executor.add_node(node)
            executor.add_node(other)

            def spin_until_done():
                while not done.is_set():
                    executor.spin_once(timeout_sec=0.05)

            spin = threading.Thread(target=spin_until_done)
            spin.start()
            try:
                channel, payload, seen = asyncio.run(
                    first_message_on(port, "/car7/car_state", 30.0))
            finally:
                done.set()
                spin.join()
                executor.shutdown()
                node.destroy_node()
                other.destroy_node()
    finally:
        g.close()
    assert channel["schemaName"] == "fe_strategy_msgs/msg/CarState"
    assert "/race_result" in seen and not any("fe_other" in t or "fe_run" in t for t in seen)
    got = deserialize_message(payload, CarState)
    assert (got.lap_completed, got.soc, got.battery_temp_c) == (7, 0.625, 41.5)
