"""The small maps the tests share: random maps for the learner, the 14 x 14 "tiny" map that policy files and
checkpoints are trained on, and open side x side maps that a short training can learn."""
from __future__ import annotations

import numpy as np

from uav_harvest.sim.maps import GridMap, ScenarioRanges


def random_grid_map(rng: np.random.Generator, width: int = 16, height: int = 16, name: str = "random",
                    global_pool: int = 3, local_size: int = 17) -> GridMap:
    kind = rng.choice(5, size=(width, height), p=[0.6, 0.1, 0.1, 0.1, 0.1])
    return GridMap(name=name, cell_size=10.0, cell_edge_snr_db=-25.0, nfz=kind == 1, tall=kind == 2,
                   small=kind == 3, landing=kind == 4, global_pool=global_pool, local_size=local_size)


def tiny_map() -> GridMap:
    """The 14 x 14 random map named "tiny" (seed 1, 9-cell local view): small enough for a network in a test."""
    return random_grid_map(np.random.default_rng(1), 14, 14, name="tiny", global_pool=3, local_size=9)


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


def resume_map() -> GridMap:
    """The 8 x 8 open map with two tall cells that the resume and run-folder tests train on."""
    return small_map(8, uavs=(1, 2), devices=(1, 3), tall_cells=[(4, 4), (5, 4)])


#: The 8 x 8 map "tiny8" as the files a user writes (layout and map YAML) for the CLI training tests.
TINY8_LAYOUT = """\
........
........
...T....
...T....
........
........
LL......
LL......
"""
TINY8_MAP_YAML = """\
name: tiny8
cell_size: 10.0
cell_edge_snr_db: -10.0   # a small map needs a stronger link budget (see support.maps.small_map)
layout: tiny8.txt
scenario:
  uavs: [1, 2]
  devices: [1, 3]
  data: [5.0, 15.0]
  flight_time: [8, 12]
observation:
  global_pool: 1
  local_size: 9
"""
