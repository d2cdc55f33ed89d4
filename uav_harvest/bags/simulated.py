"""Fly a mission in-process (core World) and write the bag the node graph would record for it.

The messages are the ones world_sim and the safety controller publish (MissionDescription, one
WorldState per step plus the final one, SafetyDecisions, Transition, MissionMetrics), built with the
same converters, with synthetic receive times ``start_ns + step * step_ns``. Used to make training
data and test bags without starting ROS processes; a real recording comes from ``uav-harvest mission``.
"""
from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

import uav_harvest
from uav_harvest.bags.metadata import METADATA_NAME, mission_metadata
from uav_harvest.sim.maps import GridMap
from uav_harvest.sim.safety import rejected_by_rules
from uav_harvest.sim.scenario import Scenario
from uav_harvest.sim.state import MissionBatch
from uav_harvest.sim.types import Action
from uav_harvest.sim.world import World


def write_simulated_mission(path: str | Path, grid_map: GridMap, scenario: Scenario,
                            decide: Callable[[MissionBatch], np.ndarray], *, mission_id: str | None = None,
                            policy: str = "", los_table: np.ndarray | None = None, directory_layout: bool = True,
                            start_ns: int = 1_700_000_000_000_000_000, step_ns: int = 10_000_000,
                            world=None) -> Path:
    """Fly ``scenario`` with ``decide(state) -> requested actions [1, I]`` and write it to ``path``.

    ``path`` becomes a rosbag2 bag directory (``directory_layout``) or a bare .mcap file. Returns it.
    """
    from uav_harvest.bags.mcap_writer import McapBagWriter, Rosbag2BagWriter  # deferred: mcap
    from uav_harvest.ros import convert, topics  # deferred: uav_harvest_msgs

    mission_id = mission_id or f"{grid_map.name}-{scenario.seed}-simulated"
    if world is None:
        world = World(grid_map, los_table=los_table)
    world.reset([scenario])
    altitude = world.config.channel.uav_altitude_m

    def stamp(ns: int):
        from builtin_interfaces.msg import Time  # deferred: builtin_interfaces

        return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    description = convert.mission_description_to_msg(grid_map, mission_id, scenario, altitude=altitude, policy=policy,
                                                      package_version=uav_harvest.__version__, stamp=stamp(start_ns))
    metadata = mission_metadata(description)
    path = Path(path)
    writer = Rosbag2BagWriter(path, custom_data=metadata) if directory_layout else McapBagWriter(path)
    qos = {spec.name: spec.qos_spec.rosbag2_yaml() for spec in topics.TOPICS}
    with writer:
        writer.add_metadata(METADATA_NAME, metadata)
        writer.write(topics.MISSION.name, description, start_ns, qos[topics.MISSION.name])
        data_per_uav = np.zeros(scenario.num_uavs)
        replacements = np.zeros(scenario.num_uavs, dtype=np.int64)
        now = start_ns
        state_msg = convert.world_state_to_msg(world.state, 0, mission_id, grid_map.cell_size, altitude=altitude,
                                               stamp=stamp(now))
        writer.write(topics.WORLD_STATE.name, state_msg, now, qos[topics.WORLD_STATE.name])
        while not world.state.done[0]:
            state = world.state
            requested = np.where(state.uav_active, np.asarray(decide(state)), Action.HOVER).astype(np.int8)
            result = world.step(requested)
            now += step_ns
            writer.write(topics.SAFETY_DECISIONS.name, convert.safety_decisions_to_msg(
                mission_id, int(state.step[0]), result.requested_actions[0], result.executed_actions[0],
                result.reasons[0], stamp(now)), now - step_ns // 2, qos[topics.SAFETY_DECISIONS.name])
            data_per_uav += result.collected[0]
            replacements += rejected_by_rules(result.reasons[0]) & result.acted[0]
            before = state_msg
            state_msg = convert.world_state_to_msg(result.state, 0, mission_id, grid_map.cell_size, altitude=altitude,
                                                   done=bool(result.done[0]), stamp=stamp(now))
            writer.write(topics.WORLD_STATE.name, state_msg, now, qos[topics.WORLD_STATE.name])
            writer.write(topics.TRANSITION.name, convert.transition_to_msg(
                result, 0, mission_id, int(state.step[0]), before, state_msg, stamp(now)), now + 1,
                qos[topics.TRANSITION.name])
        metrics = convert.metrics_to_msg(world.state, 0, mission_id, data_per_uav, replacements, stamp(now))
        writer.write(topics.MISSION_METRICS.name, metrics, now + 2, qos[topics.MISSION_METRICS.name])
    return path
