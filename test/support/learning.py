"""Random mission states for the learner tests (observation, replay, DDQN, checkpoint) and the smallest
observation the network takes; the maps they run on are in support.maps."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from uav_harvest.learning.config import ObservationConfig
from uav_harvest.sim.maps import GridMap
from uav_harvest.sim.state import MissionBatch
from uav_harvest.sim.types import UavStatus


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


#: The learning config the CLI training tests run on tiny8 (support.maps).
TINY8_LEARNING_YAML = """\
learning_rate: 1.0e-3
batch_size: 16
replay_capacity: 300
replay_prefill: 100
eval_episodes: 4
observation:
  local_size: 9
  global_pool: 1
"""


@pytest.fixture(autouse=True)
def restore_torch_threads():
    """Imported by a test module, it puts back the torch thread count that a `--threads` command changed."""
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)
