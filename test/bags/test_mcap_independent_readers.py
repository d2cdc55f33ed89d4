"""An MCAP written with the project's message definitions is read back by independent readers."""
from __future__ import annotations

import numpy as np
import pytest
from support.ros import msgs

from uav_harvest.bags.mcap_writer import McapBagWriter


def make_world_state(step: int):
    state = msgs.WorldState(mission_id="m-42", step=step, done=step == 2)
    state.header.frame_id = "map"
    state.header.stamp.sec = 100 + step
    state.uavs = [msgs.UavState(id=i, cell_x=3 + i, cell_y=5, flight_time_left=60 - step, status=i % 3,
                                healthy=True) for i in range(3)]
    for uav in state.uavs:
        uav.position.x, uav.position.y, uav.position.z = uav.cell_x * 10.0, uav.cell_y * 10.0, 10.0
    state.devices = [msgs.DeviceState(id=k, cell_x=k, cell_y=2 * k, data_initial=15.0, data_remaining=15.0 - step * k)
                     for k in range(4)]
    return state


@pytest.fixture()
def bag_path(tmp_path):
    path = tmp_path / "mission.mcap"
    with McapBagWriter(path) as writer:
        for step in range(3):
            writer.write("/world_state", make_world_state(step), log_time_ns=(step + 1) * 1_000_000_000)
            request = msgs.ActionRequest(mission_id="m-42", step=step, uav_id=1, action=msgs.ActionRequest.LAND,
                                         q_values=np.arange(6, dtype=np.float32) + step, policy_kind="dqn")
            writer.write("/uav1/action_request", request, log_time_ns=(step + 1) * 1_000_000_000 + 5)
    return path


def test_rosbags_anyreader_reads_every_message_with_correct_values(bag_path):
    from rosbags.highlevel import AnyReader

    with AnyReader([bag_path]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics == {"/world_state": "uav_harvest_msgs/msg/WorldState",
                          "/uav1/action_request": "uav_harvest_msgs/msg/ActionRequest"}
        states, requests = [], []
        for connection, timestamp, raw in reader.messages():
            message = reader.deserialize(raw, connection.msgtype)
            (states if connection.topic == "/world_state" else requests).append((timestamp, message))
    assert [t for t, _ in states] == [1_000_000_000, 2_000_000_000, 3_000_000_000]
    last = states[-1][1]
    assert last.mission_id == "m-42" and last.step == 2 and last.done
    assert last.header.frame_id == "map" and last.header.stamp.sec == 102
    assert [u.cell_x for u in last.uavs] == [3, 4, 5]
    assert [u.position.x for u in last.uavs] == [30.0, 40.0, 50.0]
    assert [u.status for u in last.uavs] == [0, 1, 2]
    assert [d.data_remaining for d in last.devices] == [15.0, 13.0, 11.0, 9.0]
    assert [r.action for _, r in requests] == [5, 5, 5]
    assert np.array_equal(requests[1][1].q_values, np.arange(6, dtype=np.float32) + 1)


def test_mcap_ros2_reader_decodes_the_same_messages(bag_path):
    from mcap_ros2.reader import read_ros2_messages

    decoded = list(read_ros2_messages(str(bag_path)))
    assert len(decoded) == 6
    world = [m.ros_msg for m in decoded if m.channel.topic == "/world_state"]
    assert [w.step for w in world] == [0, 1, 2]
    assert world[1].devices[3].data_remaining == 12.0
