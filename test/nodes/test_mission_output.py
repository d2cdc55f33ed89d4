"""What the world node publishes for viewers: /markers limited by wall clock, first and final state always."""
from __future__ import annotations

import pytest
from support.ros import Peer, msgs  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.sim.maps import load_map
from uav_harvest.sim.scenario import ScenarioSpec, sample_scenario
from uav_harvest.sim.world import World

pytestmark = pytest.mark.ros

MAP = load_map("manhattan32")
STATES = 12


def _publish_mission(markers_max_hz: float) -> tuple[list, list]:
    """One mission of STATES world states (the last one done) on a fresh topic set; the /markers and
    /map_grid messages a reader of the same graph receives."""
    from uav_harvest.ros import topics
    from uav_harvest.ros.mission_output import MissionOutput

    peer = Peer("mission_output_test")
    try:
        markers, grids = [], []
        peer.node.create_subscription(topics.MARKERS.msg_type, topics.MARKERS.topic(), markers.append,
                                      topics.MARKERS.qos(depth=100))
        peer.node.create_subscription(topics.MAP_GRID.msg_type, topics.MAP_GRID.topic(), grids.append,
                                      topics.MAP_GRID.qos())
        output = MissionOutput(peer.node, "", True, markers_max_hz=markers_max_hz)
        scenario = sample_scenario(MAP, ScenarioSpec(num_uavs=2, num_devices=3, flight_time=20), 4)
        world = World(MAP)
        world.reset([scenario])
        output.publish_mission(MAP, "m-1", scenario, altitude=10.0, policy="greedy", package_version="test")
        for step in range(STATES):
            output.publish_state(world.state, "m-1", MAP.cell_size, altitude=10.0, done=step == STATES - 1)
        expected = 1 + (STATES if markers_max_hz == 0 else 2)  # DELETEALL first, then the states' markers
        peer.spin_until(lambda: len(markers) >= expected and grids, timeout=30.0)
        peer.spin_for(0.3)  # nothing more may come
        return markers, grids
    finally:
        peer.close()


def test_every_state_gets_markers_without_a_rate_limit():
    markers, grids = _publish_mission(markers_max_hz=0.0)
    assert len(markers) == 1 + STATES
    assert markers[0].markers[0].action == markers[0].markers[0].DELETEALL
    assert grids[0].info.width == MAP.width


def test_a_rate_limit_keeps_the_first_and_the_final_state():
    # One message per 10^6 s: within this test only the first state and the done state get markers.
    markers, _ = _publish_mission(markers_max_hz=1e-6)
    assert len(markers) == 3
    uav_spheres = [[m for m in array.markers if m.ns == "uavs"] for array in markers[1:]]
    assert all(len(spheres) == 2 for spheres in uav_spheres)
