"""Mission time and TF through the real graph, and one viewer frame per step in its bag.

The graph of :mod:`uav_harvest.ros.graph` (separate processes over DDS, every node with
``use_sim_time:=true``) flies one lockstep mission with a non-default ``step_duration_s`` and a live
marker limit that lets almost nothing through; the recorder's bag is read back with mcap_ros2, which
decodes every message from the schema text in the bag (not with this package's message classes).
"""
from __future__ import annotations

import time
from collections import defaultdict
from pathlib import Path

import pytest
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.ros.graph import GraphConfig, MissionGraph

pytestmark = pytest.mark.ros

STEP_S = 0.5
STEP_NS = int(STEP_S * 1e9)


def _ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _read(bag: Path) -> dict[str, list]:
    """topic -> [(log time, decoded message)] in log-time order."""
    from mcap_ros2.reader import read_ros2_messages

    [file] = bag.glob("*.mcap")
    messages: dict[str, list] = defaultdict(list)
    for message in read_ros2_messages(str(file)):
        messages[message.channel.topic].append((message.log_time_ns, message.ros_msg))
    return messages


@pytest.fixture(scope="module")
def mission_bag(tmp_path_factory) -> dict[str, list]:
    bags = tmp_path_factory.mktemp("mission_time") / "bags"
    config = GraphConfig(uavs=2, devices=3, flight_time=16, seed=7, policy="greedy", bag_dir=bags,
                         world_parameters={"step_duration_s": STEP_S, "markers_max_hz": 1e-6})
    with MissionGraph(config) as graph:
        graph.start()
        outcome = graph.wait_done(timeout_s=120.0, stall_s=60.0)
    return _read(outcome.bag)


def test_clock_and_every_stamp_are_mission_time(mission_bag):
    states = [state for _, state in mission_bag["/world_state"]]
    steps = [int(state.step) for state in states]
    assert steps == list(range(len(states))) and len(states) > 5 and states[-1].done
    # /clock: 0, then one step_duration_s further per step; the bag's timeline is the clock's.
    clock = sorted({_ns(message.clock) for _, message in mission_bag["/clock"]})
    assert clock == [step * STEP_NS for step in steps]
    assert all(log == _ns(message.clock) for log, message in mission_bag["/clock"])
    for log, state in mission_bag["/world_state"]:
        assert _ns(state.header.stamp) == log == state.step * STEP_NS
    for log, transition in mission_bag["/transition"]:
        assert _ns(transition.header.stamp) == log == (transition.step + 1) * STEP_NS
    # The nodes that read /clock (use_sim_time) stamp their replies with the step's mission time.
    for log, decisions in mission_bag["/safety_decisions"]:
        assert _ns(decisions.header.stamp) == log == decisions.step * STEP_NS
    requests = [item for uav in range(2) for item in mission_bag[f"/uav{uav}/action_request"]]
    assert requests and all(_ns(r.header.stamp) == log == r.step * STEP_NS for log, r in requests)
    [(log, metrics)] = mission_bag["/mission_metrics"]
    assert _ns(metrics.header.stamp) == log == steps[-1] * STEP_NS
    [(log, description)] = mission_bag["/mission"]
    assert _ns(description.header.stamp) == log == 0


def test_tf_carries_every_uav_at_its_position_each_step(mission_bag):
    tf = {log: message for log, message in mission_bag["/tf"]}
    assert len(tf) == len(mission_bag["/world_state"])
    for log, state in mission_bag["/world_state"]:
        transforms = tf[log].transforms
        assert [(t.header.frame_id, t.child_frame_id) for t in transforms] == [
            ("map", f"uav{uav.id}/base_link") for uav in state.uavs]
        for transform, uav in zip(transforms, state.uavs):
            assert _ns(transform.header.stamp) == log
            position = transform.transform.translation
            assert (position.x, position.y, position.z) == (uav.position.x, uav.position.y, uav.position.z)
            assert transform.transform.rotation.w == 1.0
    [(_, static)] = mission_bag["/tf_static"]
    first = mission_bag["/world_state"][0][1]
    assert [(t.child_frame_id, t.transform.translation.x, t.transform.translation.y) for t in static.transforms] == [
        (f"device{d.id}", d.position.x, d.position.y) for d in first.devices]


def test_the_bag_holds_one_viewer_frame_per_step_whatever_the_live_limit(mission_bag):
    markers = mission_bag["/markers"]
    assert markers[0][1].markers[0].action == 3  # DELETEALL: a fresh picture at the mission's start
    frames = markers[1:]
    states = mission_bag["/world_state"]
    assert len(frames) == len(states)  # the live limit (1e-6 Hz) sent only the first and final ones
    for (log, frame), (state_log, state) in zip(frames, states):
        assert log == state_log and all(_ns(m.header.stamp) == log for m in frame.markers)
        spheres = [m for m in frame.markers if m.ns == "uavs"]
        assert [(m.pose.position.x, m.pose.position.y) for m in spheres] == [
            (u.position.x, u.position.y) for u in state.uavs]


def test_realtime_mission_time_follows_the_wall_and_lockstep_the_steps():
    from uav_harvest.ros.clock import MissionClock

    lockstep = MissionClock(2.0, realtime=False)
    lockstep.start()
    assert [lockstep.at_step(step) for step in (0, 1, 5)] == [0, 2_000_000_000, 10_000_000_000]
    assert lockstep.now() == 10_000_000_000 and lockstep.start() == 0
    realtime = MissionClock(2.0, realtime=True)
    before = time.monotonic()
    realtime.start()
    time.sleep(0.05)
    stamp = realtime.at_step(1)
    assert 50_000_000 <= stamp <= (time.monotonic() - before) * 1e9 and realtime.now() >= stamp
