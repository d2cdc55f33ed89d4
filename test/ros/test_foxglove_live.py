"""`uav-harvest mission --live`: the mission over the Foxglove WebSocket protocol, read by real WebSocket clients.

The clients speak the protocol as the Foxglove app does (foxglove/ws-protocol, docs/spec.md): subprotocol
``foxglove.sdk.v1`` (what foxglove-sdk serves; the app offers it beside the older ``foxglove.websocket.v1``),
``serverInfo`` then ``advertise`` JSON messages, ``subscribe``, and binary Message Data frames (opcode 0x01,
subscription id u32, receive time u64, little-endian, then the payload). Payloads are decoded with rosbags
from the schema text the channel advertised and nothing else, as Foxglove itself has to.
"""
from __future__ import annotations

import asyncio
import json
import re
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

websockets = pytest.importorskip("websockets")
pytestmark = pytest.mark.ros

CLI = [sys.executable, "-m", "uav_harvest.cli"]
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
URL = re.compile(r"live view: open (ws://\S+) ")


def decode(channel: dict, payload: bytes):
    """A CDR payload decoded with rosbags from the channel's advertised ros2msg schema alone."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    sections = channel["schema"].split("=" * 80 + "\n")
    types = dict(get_types_from_msg(sections[0], channel["schemaName"]))
    for section in sections[1:]:
        header, _, text = section.partition("\n")
        types.update(get_types_from_msg(text, header.removeprefix("MSG: ").strip()))
    store = get_typestore(Stores.EMPTY)
    store.register(types)
    return store.deserialize_cdr(payload, channel["schemaName"])


class Client:
    """One Foxglove WebSocket client: subscribes to the topics ``wanted`` accepts, keeps what arrives."""

    def __init__(self, url: str, wanted: Callable[[str], bool]) -> None:
        self.url, self.wanted = url, wanted
        self.info: dict = {}
        self.channels: dict[str, dict] = {}  # topic -> advertised channel
        self.received: dict[str, list[tuple[int, bytes]]] = {}  # topic -> [(log time, payload)]

    def decoded(self, topic: str) -> list:
        return [decode(self.channels[topic], payload) for _, payload in self.received.get(topic, [])]

    async def run(self, done: Callable[[Client], bool], until: float) -> None:
        """Read until ``done(self)`` or the deadline.

        Like the Foxglove app, it subscribes a moment after an advertisement, not in the same millisecond:
        foxglove-sdk 0.30.3 answers a subscribe that overtakes its own registration of a channel just
        advertised to a connected client with the status "Unknown channel ID" (also without the bridge,
        for any channel created while a client is connected); such a subscription is sent again.
        """
        by_id: dict[int, str] = {}
        tasks = []
        async with websockets.connect(self.url, subprotocols=SUBPROTOCOLS, proxy=None, max_size=None) as ws:
            assert ws.subprotocol == "foxglove.sdk.v1"
            self.info = json.loads(await ws.recv())

            async def subscribe(ids: list[int]) -> None:
                await asyncio.sleep(0.05)
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": i, "channelId": i} for i in ids]}))

            while time.monotonic() < until and not done(self):
                try:
                    frame = await asyncio.wait_for(ws.recv(), max(0.1, until - time.monotonic()))
                except TimeoutError:
                    break
                if isinstance(frame, bytes):
                    opcode, subscription, log_time = struct.unpack_from("<BIQ", frame)
                    assert opcode == 0x01
                    self.received.setdefault(by_id[subscription], []).append((log_time, frame[13:]))
                    continue
                message, ids = json.loads(frame), []
                if message["op"] == "advertise":
                    for channel in message["channels"]:
                        if self.wanted(channel["topic"]):
                            self.channels[channel["topic"]] = channel
                            by_id[channel["id"]] = channel["topic"]
                            ids.append(channel["id"])
                elif message["op"] == "status":
                    unknown = re.search(r"Unknown channel ID: (\d+)", message["message"])
                    ids = [int(unknown.group(1))] if unknown and int(unknown.group(1)) in by_id else []
                if ids:
                    tasks.append(asyncio.ensure_future(subscribe(ids)))
            for task in tasks:
                task.cancel()


def _steps_seen(client: Client) -> int:
    return len(client.received.get("/world_state", []))


async def two_clients(url: str, deadline: float) -> tuple[Client, Client]:
    """One client from the start to the metrics; a second that joins mid-mission, for the latched topics."""
    first = Client(url, lambda t: t in {"/markers", "/map_markers", "/world_state", "/mission_metrics"}
                   or t.endswith("/action_request"))
    late = Client(url, lambda t: t in {"/map_markers", "/mission"})
    watching = asyncio.ensure_future(first.run(lambda c: "/mission_metrics" in c.received, deadline))
    while _steps_seen(first) < 5 and not watching.done() and time.monotonic() < deadline:
        await asyncio.sleep(0.05)
    await late.run(lambda c: {"/map_markers", "/mission"} <= set(c.received), min(deadline, time.monotonic() + 20))
    await watching
    return first, late


def listening_addresses(port: int) -> set[str]:
    """The local addresses (hex, as /proc/net/tcp{,6} write them) of the sockets listening on ``port``."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            address, _, hex_port = local.partition(":")
            if state == "0A" and int(hex_port, 16) == port:
                found.add(address)
    return found


def test_live_mission_is_served_and_decodes_like_a_bag(tmp_path):
    # Greedy: a mission of many steps whatever the learned policy does (manhattan32's shipped one lands this
    # scenario, seed 3, at step 1: an early landing).
    process = subprocess.Popen([*CLI, "mission", "--uavs", "1", "--devices", "3", "--seed", "3", "--rate", "15",
                                "--policy", "greedy", "--live", "0", "--bag", str(tmp_path / "bags")],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    found = threading.Event()

    def read() -> None:
        for line in process.stdout:
            lines.append(line)
            if URL.search(line):
                found.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert found.wait(60), "".join(lines)[-3000:]
        url = next(URL.search(line).group(1) for line in lines if URL.search(line))
        assert url.startswith("ws://127.0.0.1:")  # loopback unless --live-host says otherwise
        assert listening_addresses(int(url.rsplit(":", 1)[1])) == {"0100007F"}  # bound to 127.0.0.1 only
        first, late = asyncio.run(two_clients(url, time.monotonic() + 120))
        assert process.wait(timeout=120) == 0, "".join(lines)[-3000:]
    finally:
        if process.poll() is None:
            process.terminate()
            process.wait(timeout=30)
        reader.join(timeout=10)

    assert first.info["op"] == "serverInfo"
    for topic, channel in first.channels.items():
        assert channel["encoding"] == "cdr" and channel["schemaEncoding"] == "ros2msg", topic
    assert first.channels["/markers"]["schemaName"] == "visualization_msgs/msg/MarkerArray"
    assert "MSG: visualization_msgs/Marker" in first.channels["/markers"]["schema"]
    # The scene: the static map and the per-step markers with the UAVs, in frame map.
    map_markers = first.decoded("/map_markers")[-1].markers
    assert {"tall_buildings", "landing_zone"} <= {m.ns for m in map_markers}
    assert all(m.header.frame_id == "map" for m in map_markers)
    scenes = first.decoded("/markers")
    assert len(scenes) >= 2 and any(m.ns == "uavs" for m in scenes[-1].markers)
    # One UAV's data: its state over the steps (flight time counts down) and its own action requests.
    states = first.decoded("/world_state")
    steps = [s.step for s in states]
    assert steps == sorted(steps) and len(set(steps)) >= 5
    flight_times = [s.uavs[0].flight_time_left for s in states]
    assert flight_times[0] > flight_times[-1] >= 0
    requests = first.decoded("/uav0/action_request")
    assert requests and {r.uav_id for r in requests} == {0}
    metrics = first.decoded("/mission_metrics")[-1]
    assert metrics.mission_id == states[-1].mission_id and len(metrics.data_per_uav) == 1
    times = [t for t, _ in first.received["/world_state"]]  # receive times (ns), in order
    assert times == sorted(times) and abs(times[-1] / 1e9 - time.time()) < 600
    # A client that joins mid-mission still gets what was published once at the start (latched).
    assert late.decoded("/mission")[-1].mission_id == metrics.mission_id
    assert {m.ns for m in late.decoded("/map_markers")[-1].markers} == {m.ns for m in map_markers}


def test_a_port_in_use_is_refused_before_any_node_starts(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = subprocess.run([*CLI, "mission", "--uavs", "1", "--devices", "2", "--live", str(port),
                                 "--bag", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2, result.stdout + result.stderr
    errors = result.stderr.strip().splitlines()
    assert len(errors) == 1 and f"127.0.0.1:{port}" in errors[0] and "in use" in errors[0], result.stderr
    assert "Traceback" not in result.stderr and "started " not in result.stdout


def _field_type(store, type_name: str, path: str) -> str:
    """The type a Foxglove message path (``.uavs[0].flight_time_left``) ends on in ``type_name``, checked
    against the installed definition; AssertionError naming the step that does not exist."""
    current = type_name
    for step in re.findall(r"\.(\w+)(\[\d+\])?", path):
        name, index = step
        fields = dict(store.fielddefs[current][1])
        assert name in fields, f"{type_name} has no field {name!r} (path {path})"
        kind, detail = int(fields[name][0]), fields[name][1]
        if index:
            assert kind in (3, 4), f"{type_name}{path}: {name} is not an array"
            kind, detail = int(detail[0][0]), detail[0][1]
        current = detail if kind == 2 else str(detail[0])
    return current


def test_the_foxglove_layout_names_real_topics_frames_and_fields():
    from uav_harvest.bags.reader import installed_typestore
    from uav_harvest.ros import topics

    layout = json.loads((Path(__file__).resolve().parents[2] / "config" / "foxglove-layout.json").read_text())
    panels = layout["configById"]
    ids = set(re.findall(r'"(\w+![\w-]+)"', json.dumps(layout["layout"])))
    assert ids == set(panels), "the layout tree and configById list different panels"
    known = {spec.name: spec.type_name for spec in topics.TOPICS}
    three_d = panels["3D!mission"]
    assert three_d["followTf"] == topics.FRAME_ID and three_d["layers"]["grid"]["frameId"] == topics.FRAME_ID
    assert three_d["layers"]["grid"]["layerId"] == "foxglove.Grid" and three_d["layers"]["grid"]["visible"]
    assert {"/markers", "/map_markers"} <= set(three_d["topics"]) <= set(known)
    assert three_d["scene"]["transforms"]["showLabel"]  # TF frames (map, uav<i>/base_link) drawn and named
    store = installed_typestore(set(known.values()))
    plotted = {}
    for panel_id in ("Plot!data", "Plot!flight"):
        for series in panels[panel_id]["paths"]:
            topic, _, path = series["value"].partition(".")
            assert topic in known, series["value"]
            plotted[series["value"]] = _field_type(store, known[topic], "." + path)
    assert plotted == {**{f"/transition.data_collected[{i}]": "float32" for i in range(3)},
                       **{f"/world_state.uavs[{i}].flight_time_left": "int32" for i in range(3)}}
    assert panels["RawMessages!metrics"]["topicPath"] in known


def test_replay_live_serves_every_recorded_topic_of_the_sample_bag():
    from support.bags import sample_bag

    process = subprocess.Popen([*CLI, "replay", str(sample_bag()), "--rate", "50", "--linger", "3", "--live", "0"],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        for line in process.stdout:
            if URL.search(line):
                break
        client = Client(URL.search(line).group(1), lambda topic: True)
        asyncio.run(client.run(lambda c: "/mission_metrics" in c.received, time.monotonic() + 60))
        output = process.communicate(timeout=60)[0]
    finally:
        if process.poll() is None:
            process.terminate()
            process.wait(timeout=30)
    assert process.returncode == 0, output
    from uav_harvest.bags.layout import locate_bag

    information = locate_bag(sample_bag()).information
    recorded = {entry["topic_metadata"]["name"] for entry in information["topics_with_message_count"]}
    assert {"/markers", "/map_markers", "/world_state", "/mission_metrics"} <= recorded <= set(client.channels)
    for topic in recorded:  # each with the type and full definition the bag has
        channel = client.channels[topic]
        assert channel["encoding"] == "cdr" and channel["schemaEncoding"] == "ros2msg", topic
    assert client.decoded("/mission_metrics")[-1].mission_id == sample_bag().name
    assert any(m.ns == "uavs" for m in client.decoded("/markers")[-1].markers)


def test_live_does_not_go_with_the_bag_analyses():
    from support.bags import sample_bag

    result = subprocess.run([*CLI, "replay", str(sample_bag()), "--resim", "--live"], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 2 and "--live serves the bag republished on DDS" in result.stderr, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
