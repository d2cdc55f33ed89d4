"""The live view speaks the Foxglove WebSocket protocol under both of its names: ``foxglove.sdk.v1`` (the
current Foxglove app, foxglove-sdk) and ``foxglove.websocket.v1`` (earlier Lichtblick releases, Foxglove Studio 1.x).
A real WebSocket client of each name connects to a real bridge in this test's DDS domain, receives the server
info and the advertisement of a topic a peer node publishes, subscribes, and receives its messages."""
from __future__ import annotations

import asyncio
import json
import struct
import time

import pytest
from support.ros import Peer, msgs  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.bags.schema import full_definition
from uav_harvest.ros.foxglove_front import SUBPROTOCOLS
from uav_harvest.ros.foxglove_live import FoxgloveLive, LiveOptions

websockets = pytest.importorskip("websockets")
pytestmark = pytest.mark.ros

TOPIC = "/subprotocol_probe"


@pytest.fixture()
def bridge_and_talker():
    from std_msgs.msg import String

    peer = Peer("subprotocol_talker")
    publisher = peer.node.create_publisher(String, TOPIC, 10)
    peer.node.create_timer(0.05, lambda: publisher.publish(String(data="hello")))
    bridge = FoxgloveLive(LiveOptions(port=0, poll_s=0.2), full_definition, log=lambda _line: None)
    bridge.start()
    try:
        yield bridge, peer
    finally:
        bridge.stop()
        peer.close()


async def read_a_message(url: str, subprotocol: str, peer: Peer, deadline: float) -> tuple[str, dict, bytes]:
    """Connect offering only ``subprotocol``; return (negotiated name, serverInfo, the first payload of TOPIC)."""
    async with websockets.connect(url, subprotocols=[subprotocol], proxy=None, max_size=None) as ws:
        info = json.loads(await ws.recv())
        while time.monotonic() < deadline:
            peer.executor.spin_once(timeout_sec=0.0)
            try:
                frame = await asyncio.wait_for(ws.recv(), 0.1)
            except TimeoutError:
                continue
            if isinstance(frame, bytes):
                opcode, _subscription, _log_time = struct.unpack_from("<BIQ", frame)
                assert opcode == 0x01
                return ws.subprotocol, info, frame[13:]
            message = json.loads(frame)
            if message["op"] == "advertise":
                for channel in message["channels"]:
                    if channel["topic"] == TOPIC:
                        await asyncio.sleep(0.05)  # as the app does (see test_foxglove_live.Client)
                        await ws.send(json.dumps({"op": "subscribe",
                                                  "subscriptions": [{"id": 1, "channelId": channel["id"]}]}))
    raise AssertionError(f"no message of {TOPIC} over {subprotocol}")


@pytest.mark.parametrize("subprotocol", SUBPROTOCOLS)
def test_a_client_of_each_subprotocol_name_is_served(bridge_and_talker, subprotocol):
    bridge, peer = bridge_and_talker
    negotiated, info, payload = asyncio.run(read_a_message(bridge.url, subprotocol, peer, time.monotonic() + 30))
    assert negotiated == subprotocol
    assert info["op"] == "serverInfo" and info["name"] == "uav_harvest"
    assert payload.endswith(b"hello\x00") or b"hello" in payload  # the CDR of std_msgs/String "hello"


def test_a_client_offering_neither_name_is_refused_in_the_handshake(bridge_and_talker):
    bridge, _peer = bridge_and_talker

    async def connect() -> None:
        async with websockets.connect(bridge.url, subprotocols=["ros.bridge.v2"], proxy=None):
            pass

    with pytest.raises(websockets.exceptions.InvalidStatus) as refused:
        asyncio.run(connect())
    assert refused.value.response.status_code == 400
