"""Random maps and mission states for the learner tests (observation, replay, DDQN, checkpoint)."""
from __future__ import annotations

import numpy as np

from uav_harvest.learning.config import ObservationConfig
from uav_harvest.sim.maps import GridMap, ScenarioRanges
from uav_harvest.sim.state import MissionBatch
from uav_harvest.sim.types import UavStatus


def random_grid_map(rng: np.random.Generator, width: int = 16, height: int = 16, name: str = "random",
                    global_pool: int = 3, local_size: int = 17) -> GridMap:
    kind = rng.choice(5, size=(width, height), p=[0.6, 0.1, 0.1, 0.1, 0.1])
    return GridMap(name=name, cell_size=10.0, cell_edge_snr_db=-25.0, nfz=kind == 1, tall=kind == 2,
                   small=kind == 3, landing=kind == 4, global_pool=global_pool, local_size=local_size)


def random_batch(rng: np.random.Generator, grid_map: GridMap, num_missions: int = 4, max_uavs: int = 3,
                 max_devices: int = 10, distinct_uav_cells: bool = True) -> MissionBatch:
    """Random states: every status, padded slots, UAVs on distinct cells (unless told otherwise)."""
    width, height = grid_map.width, grid_map.height
    cells = np.stack(np.meshgrid(np.arange(width), np.arange(height), indexing="ij"), axis=-1).reshape(-1, 2)
    uav_cell = np.zeros((num_missions, max_uavs, 2), dtype=np.int32)
    device_cell = np.zeros((num_missions, max_devices, 2), dtype=np.int32)
    for n in range(num_missions):
        if distinct_uav_cells:
            uav_cell[n] = cells[rng.choice(len(cells), size=max_uavs, replace=False)]
        else:
            uav_cell[n] = cells[rng.integers(0, len(cells), size=max_uavs)]
        device_cell[n] = cells[rng.choice(len(cells), size=max_devices, replace=False)]
    uav_mask = rng.random((num_missions, max_uavs)) < 0.8
    uav_mask[:, 0] = True
    status = rng.choice([UavStatus.FLYING, UavStatus.FLYING, UavStatus.LANDED, UavStatus.CRASHED],
                        size=(num_missions, max_uavs)).astype(np.int8)
    flight_time = rng.integers(0, 201, size=(num_missions, max_uavs)).astype(np.int32)
    flight_time[status == UavStatus.CRASHED] = 0
    device_mask = rng.random((num_missions, max_devices)) < 0.7
    data_initial = rng.uniform(5.0, 20.0, size=(num_missions, max_devices))
    data_left = data_initial * rng.choice([0.0, 0.3, 1.0], size=(num_missions, max_devices))
    return MissionBatch(
        uav_cell=uav_cell, flight_time_left=flight_time, uav_status=status, uav_mask=uav_mask,
        device_cell=device_cell, device_data_initial=data_initial, device_data_left=data_left,
        device_mask=device_mask, step=rng.integers(0, 100, size=num_missions).astype(np.int32))


def all_agents(batch: MissionBatch) -> np.ndarray:
    """Every existing UAV (flying or not) as (mission, uav) pairs."""
    return np.argwhere(batch.uav_mask)


#: The smallest observation the network takes: two valid 5 x 5 convolutions need 9 cells.
SMALL_OBSERVATION = ObservationConfig(local_size=9, global_pool=1)


def small_map(side: int, uavs=(1, 1), devices=(1, 1), flight_time=(8, 12), tall_cells=()) -> GridMap:
    """An open side x side map, landing zone in the south-west 2 x 2 corner.

    The cell-edge SNR is raised from the benchmark maps' -25 dB to -10 dB: K is fixed at the
    distance sqrt(2) * M / 2 cells, so on a map this small -25 dB would leave about 0.35 data units per
    slot right above a device instead of the benchmark maps' 2.25, and the task would be data-starved.
    """
    empty = np.zeros((side, side), dtype=bool)
    landing = empty.copy()
    landing[:2, :2] = True
    tall = empty.copy()
    for cell in tall_cells:
        tall[cell] = True
    return GridMap(
        f"open{side}",
        10.0,
        -10.0,
        empty,
        tall,
        empty,
        landing,
        scenario_ranges=ScenarioRanges(uavs=uavs, devices=devices, data=(5.0, 15.0), flight_time=flight_time),
    )
