"""The recorder closes a mission's bag only once the mission's messages stop coming: what is still in
flight after the metrics (a lagging recorder's backlog) goes into that bag, not into the next one."""
from __future__ import annotations

from pathlib import Path

import pytest
from support.ros import Peer, msgs  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.nodes.recorder import CLOSE_QUIET_S, CLOSE_WAIT_MAX_S  # noqa: E402
from uav_harvest.ros.params_file import config_path  # noqa: E402
from uav_harvest.ros.processes import ProcessGroup  # noqa: E402

pytestmark = pytest.mark.ros

START_TIMEOUT_S = 30.0


def test_messages_after_the_metrics_go_into_the_bag_until_the_mission_is_quiet(tmp_path):
    from rosbags.highlevel import AnyReader

    from uav_harvest.ros import convert, topics
    from uav_harvest.sim.maps import load_map
    from uav_harvest.sim.scenario import ScenarioSpec, sample_scenario

    grid_map = load_map("manhattan32")
    scenario = sample_scenario(grid_map, ScenarioSpec(num_uavs=1), 5)
    mission_id = "close-test"
    # Requests keep coming for longer than the quiet time after the metrics, never pausing that long.
    before, after, gap_s = 5, 15, CLOSE_QUIET_S / 8
    assert after * gap_s > CLOSE_QUIET_S and after * gap_s < CLOSE_WAIT_MAX_S
    bags = tmp_path / "bags"
    with ProcessGroup() as group:
        recorder = group.start("recorder", params_file=config_path("manhattan32"), parameters={"path": str(bags)})
        recorder.wait_for(r"is up", START_TIMEOUT_S)
        peer = Peer("close_test_peer")
        try:
            node = peer.node
            mission_pub = node.create_publisher(topics.MISSION.msg_type, topics.MISSION.topic(), topics.MISSION.qos())
            metrics_pub = node.create_publisher(topics.MISSION_METRICS.msg_type, topics.MISSION_METRICS.topic(),
                                                topics.MISSION_METRICS.qos())
            request_pub = node.create_publisher(topics.ACTION_REQUEST.msg_type, topics.ACTION_REQUEST.topic(0),
                                                topics.ACTION_REQUEST.qos())
            mission_pub.publish(convert.mission_description_to_msg(grid_map, mission_id, scenario, policy="greedy",
                                                                   package_version="test"))
            recorder.wait_for(r"recording mission close-test", START_TIMEOUT_S)
            # Both readers matched before anything counted is sent.
            assert peer.spin_until(lambda: request_pub.get_subscription_count() > 0
                                   and metrics_pub.get_subscription_count() > 0, START_TIMEOUT_S)

            def request(step: int):
                return topics.ACTION_REQUEST.msg_type(mission_id=mission_id, step=step)

            for step in range(before):
                request_pub.publish(request(step))
            metrics_pub.publish(topics.MISSION_METRICS.msg_type(mission_id=mission_id, steps=before + after))
            for step in range(before, before + after):
                peer.spin_for(gap_s)
                request_pub.publish(request(step))
            closed_line = recorder.wait_for(r"bag \S+ closed", CLOSE_WAIT_MAX_S + START_TIMEOUT_S)
        finally:
            peer.close()
        group.terminate_all()

    bag = Path(closed_line.split("bag ", 1)[1].split(" closed", 1)[0])
    with AnyReader([bag]) as reader:
        connections = [c for c in reader.connections if c.topic == "/uav0/action_request"]
        steps = [reader.deserialize(raw, c.msgtype).step for c, _, raw in reader.messages(connections=connections)]
    assert steps == list(range(before + after))  # none cut off by a fixed delay after the metrics
