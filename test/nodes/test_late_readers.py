"""Readers that join late: the held start of world_sim and telemetry_bridge waits for them.

The world node and the recorder are up first; a safety controller and a policy join 3 s later. The start
gate (:mod:`uav_harvest.ros.start_gate`) must hold step 0 until both have matched: then step 0's action
request is in the bag and no decision of the mission is the safety controller's timeout. A gate that
opened on its first match (the recorder's) would start the mission without them, and step 0 would time out.
"""
from __future__ import annotations

import time
from pathlib import Path

import pytest
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.ros.graph import GraphConfig
from uav_harvest.ros.params_file import config_path
from uav_harvest.ros.processes import ProcessGroup

pytestmark = pytest.mark.ros

START_TIMEOUT_S = 60.0
MISSION_TIMEOUT_S = 120.0
LATE_S = 3.0
SCENARIO = {"seed": 3, "uavs": 1, "devices": 2, "flight_time": 12}
#: The readers step 0 waits for: the policy, the safety controller and the recorder.
READERS = 3
#: The readers of the policy's requests: the safety controller and the recorder.
REQUEST_READERS = 2


def bag_messages(bags: Path, suffix: str) -> list:
    """Every message of a topic ending in ``suffix`` in the bags under ``bags`` (rosbags)."""
    from rosbags.highlevel import AnyReader

    found = []
    for metadata in sorted(bags.rglob("metadata.yaml")):
        with AnyReader([metadata.parent]) as reader:
            connections = [c for c in reader.connections if c.topic.endswith(suffix)]
            for connection, _, raw in reader.messages(connections=connections):
                found.append(reader.deserialize(raw, connection.msgtype))
    return found


def join_late(group: ProcessGroup, params_file: Path, world) -> tuple:
    """After LATE_S, start a safety controller and a greedy policy; the world must not have started meanwhile."""
    time.sleep(LATE_S)
    assert "started" not in "\n".join(line for line in world.lines() if "mission" in line), world.output()[-2000:]
    safety = group.start("safety_controller", params_file=params_file, parameters={"timeout_s": 2.0})
    policy = group.start("policy", params_file=params_file, namespace="/uav0",
                         parameters={"kind": "greedy", "request_readers": REQUEST_READERS})
    return safety, policy


def check_bag(bags: Path, safety) -> None:
    requests = bag_messages(bags, "/action_request")
    assert any(request.step == 0 for request in requests), sorted({r.step for r in requests})
    decisions = [d for message in bag_messages(bags, "/safety_decisions") for d in message.decisions]
    assert decisions and not [d for d in decisions if d.reason == "timeout"]
    assert "hovering" not in safety.output()


def test_world_sim_holds_step_0_for_a_safety_controller_and_a_policy_that_join_3_s_late(tmp_path):
    params_file = config_path("manhattan32")
    bags = tmp_path / "bags"
    with ProcessGroup() as group:
        recorder = group.start("recorder", params_file=params_file,
                               parameters={"path": str(bags), "viewer_frames": False})
        recorder.wait_for(r"is up", START_TIMEOUT_S)
        world = group.start("world_sim", params_file=params_file, parameters={
            **SCENARIO, "policy": "greedy", "publish_viewer": False, "autostart": True,
            "start_after_readers": READERS, "start_wait_s": 60.0})
        world.wait_for(r"world_sim is up", START_TIMEOUT_S)
        safety, _ = join_late(group, params_file, world)
        world.wait_for(r"mission \S+ done", MISSION_TIMEOUT_S)
        recorder.wait_for(r"bag \S+ closed", 30.0)
        assert "starting after" not in world.output()
    check_bag(bags, safety)


def test_telemetry_bridge_holds_step_0_for_a_safety_controller_and_a_policy_that_join_3_s_late(tmp_path):
    params_file = config_path("manhattan32")
    bags = tmp_path / "bags"
    config = GraphConfig(**SCENARIO, policy="greedy", bag_dir=bags, telemetry="fake", publish_viewer=False)
    grid_map, scenario = config.flown_scenario()
    with ProcessGroup() as group:
        recorder = group.start("recorder", params_file=params_file,
                               parameters={"path": str(bags), "viewer_frames": False})
        vehicle = group.start("fake_vehicle", params_file=params_file, namespace="/uav0",
                              parameters=config.fake_vehicle_parameters(0, grid_map, scenario))
        for node in (recorder, vehicle):
            node.wait_for(r"is up", START_TIMEOUT_S)
        bridge = group.start("telemetry_bridge", params_file=params_file, parameters={
            **config.telemetry_bridge_parameters(), "start_after_readers": READERS, "start_wait_s": 60.0,
            "step_timeout_s": 10.0})
        bridge.wait_for(r"is up", START_TIMEOUT_S)
        safety, _ = join_late(group, params_file, bridge)
        bridge.wait_for(r"mission \S+ done", MISSION_TIMEOUT_S)
        recorder.wait_for(r"bag \S+ closed", 30.0)
        assert "starting after" not in bridge.output()
    check_bag(bags, safety)
