"""The shipped policies (issue bar): on 100 seeded scenarios each beats greedy on collection ratio and
landed and lands at least 98 % of the time; its metadata describes the file. A policy trained with the
low-battery return flies with it, as every command flies it by default; greedy flies as in the paper."""
from __future__ import annotations

import pytest

from uav_harvest.evaluation.montecarlo import evaluate_policy
from uav_harvest.policy import (
    MAX_SHIPPED_BYTES,
    baseline_policy,
    flown_return_reserve,
    load_policy_spec,
    shipped_policy_metadata,
    shipped_policy_path,
)
from uav_harvest.sim.maps import load_map
from uav_harvest.sim.world import WorldConfig

EPISODES, SEED = 100, 12_345


@pytest.mark.parametrize("map_name", ["manhattan32", "urban50"])
def test_the_shipped_policy_beats_greedy_and_lands(map_name):
    grid_map = load_map(map_name)
    path = shipped_policy_path(grid_map)
    if path is None:
        pytest.skip(f"no policy is shipped for {map_name} yet (missions fly greedy, and say so)")
    assert path.stat().st_size <= MAX_SHIPPED_BYTES
    metadata = shipped_policy_metadata(grid_map)
    assert metadata is not None and metadata["map_hash"] == grid_map.content_hash
    assert metadata["size_bytes"] == path.stat().st_size
    policy = load_policy_spec(str(path), grid_map)
    reserve = flown_return_reserve(policy, None)
    assert metadata.get("return_reserve") == reserve
    ours = evaluate_policy(grid_map, policy, EPISODES, seed=SEED,
                           world_config=WorldConfig(return_reserve=reserve)).summary()
    greedy = evaluate_policy(grid_map, baseline_policy("greedy", grid_map), EPISODES, seed=SEED).summary()
    assert ours["successful_landing"] >= 0.98, ours
    assert ours["cral"] > greedy["cral"], (ours, greedy)
