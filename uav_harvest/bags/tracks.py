"""A recorded mission's UAV trajectories as telemetry to replay (``uav-harvest mission --telemetry bag:PATH``).

The poses are the recorded world states' UAV positions (ENU metres, the map frame; landed and
crashed UAVs on the ground), one per mission step, read with the independent rosbags reader.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uav_harvest.bags.reader import DESCRIPTION, WORLD_STATE, mission_description, read_mission_bag, select_mission
from uav_harvest.errors import UserInputError
from uav_harvest.sim.scenario import Scenario
from uav_harvest.sim.types import UavStatus
from uav_harvest.vehicle.fake_vehicle import RecordedTrack


@dataclass
class RecordedMission:
    mission_id: str
    map_name: str
    scenario: Scenario
    tracks: list[RecordedTrack]  # one per UAV


def recorded_mission(path: str | Path, mission_id: str | None = None) -> RecordedMission:
    """The scenario and the per-UAV tracks of one mission of a bag (the last one by default)."""
    from uav_harvest.ros.convert import scenario_from_msg  # deferred: uav_harvest_msgs

    bag = read_mission_bag(path, types={WORLD_STATE, DESCRIPTION})
    mission_id = select_mission(bag, mission_id)
    description = mission_description(bag, mission_id)
    try:
        scenario = scenario_from_msg(description.scenario)
    except ValueError as error:
        raise UserInputError(f"{path}: mission {mission_id}: {error}") from None
    by_step = {int(state.step): state for _, state in bag.of_type(WORLD_STATE) if state.mission_id == mission_id}
    states = [by_step[step] for step in sorted(by_step)]
    if any(len(state.uavs) != scenario.num_uavs for state in states):
        raise UserInputError(f"{path}: mission {mission_id}: world states disagree with the scenario's "
                             f"{scenario.num_uavs} UAVs")
    tracks = []
    for uav in range(scenario.num_uavs):
        positions = np.array([[s.uavs[uav].position.x, s.uavs[uav].position.y, s.uavs[uav].position.z] for s in states],
                             dtype=np.float64).reshape(-1, 3)
        landed = np.array([s.uavs[uav].status != UavStatus.FLYING for s in states], dtype=bool)
        tracks.append(RecordedTrack(positions=positions, landed=landed))
    return RecordedMission(mission_id=mission_id, map_name=str(description.map_name), scenario=scenario, tracks=tracks)
