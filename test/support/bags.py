"""Helpers of the bag tests: a small test map, in-process mission bags, the shipped sample bag."""
from __future__ import annotations

from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
SAMPLE_DIR = REPO / "bags" / "sample"

#: A 10 x 10 test city: landing zone in the north-west corner, two tall buildings, an NFZ, small buildings.
SMALL_MAP_TEXT = """\
LL........
LL........
..........
...TT.....
...TT..b..
..........
.....N....
..........
.b........
..........
"""
#: 1 UAV, 1-2 devices; observation sizes that fit a 10 x 10 map (19 x 19 centered: pool 2 -> 9 x 9).
SMALL_MAP_YAML = """\
name: small10
layout: small10.txt
scenario:
  uavs: [1, 1]
  devices: [1, 2]
  data: [5.0, 10.0]
  flight_time: [25, 35]
observation:
  global_pool: 2
  local_size: 9
"""


def write_small_map(directory: Path):
    """Write the 10 x 10 test map (YAML + layout) into ``directory`` and load it."""
    from uav_harvest.sim.maps import load_map

    directory.mkdir(parents=True, exist_ok=True)
    (directory / "small10.txt").write_text(SMALL_MAP_TEXT)
    (directory / "small10.yaml").write_text(SMALL_MAP_YAML)
    return load_map(directory / "small10.yaml")


def greedy_decider(grid_map):
    from uav_harvest.planners.greedy import GreedyBaseline

    return GreedyBaseline(grid_map).act


def random_decider(seed: int = 0):
    rng = np.random.default_rng(seed)

    def decide(state):
        return rng.integers(0, 6, size=state.uav_mask.shape).astype(np.int8)
    return decide


def other_rounding_world(grid_map, seed: int = 0):
    """A core World whose slot rates are one ulp off in a random 70 % of the entries: what numpy's
    float64 log2/power give on a CPU with another SIMD path (AVX-512 against AVX2), made on any CPU."""
    from uav_harvest.sim.world import World

    world = World(grid_map)
    rng = np.random.default_rng(seed)
    slot_rates = world.channel.slot_rates

    def off_by_an_ulp(*args):
        rates = slot_rates(*args)
        direction = np.where(rng.random(rates.shape) < 0.5, -np.inf, np.inf)
        return np.where((rng.random(rates.shape) < 0.7) & (rates > 0), np.nextafter(rates, direction), rates)
    world.channel.slot_rates = off_by_an_ulp
    return world


def simulated_bag(path: Path, grid_map, scenario, decide, **kwargs) -> Path:
    from uav_harvest.bags.simulated import write_simulated_mission

    return write_simulated_mission(path, grid_map, scenario, decide, **kwargs)


def sample_bag() -> Path:
    """The shipped sample mission bag (a rosbag2 directory under bags/sample/)."""
    bags = sorted(p for p in SAMPLE_DIR.iterdir() if (p / "metadata.yaml").is_file())
    assert len(bags) == 1, f"expected one sample bag under {SAMPLE_DIR}, found {bags}"
    return bags[0]
