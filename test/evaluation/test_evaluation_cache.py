"""The evaluation cache: an identical evaluation is read back, anything that changes the outcome misses."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from support.maps import tiny_map

from uav_harvest.evaluation.cache import EvaluationCache, policy_fingerprint
from uav_harvest.evaluation.montecarlo import evaluate_policy, sweep
from uav_harvest.learning.config import ObservationConfig
from uav_harvest.learning.model import QNetwork
from uav_harvest.policy import baseline_policy, dqn_policy_from_network
from uav_harvest.sim.world import WorldConfig

EPISODES = 6


@pytest.fixture(scope="module")
def grid_map():
    return tiny_map()


def dqn(grid_map, seed: int):
    torch.manual_seed(seed)
    return dqn_policy_from_network(QNetwork((9, 9), 9), grid_map, ObservationConfig(local_size=9, global_pool=3))


def same(a, b) -> bool:
    return all(np.array_equal(getattr(a, name), getattr(b, name)) for name in
               ("seeds", "successful_landing", "collection_ratio", "cral", "episode_return", "steps"))


def test_a_repeated_evaluation_is_read_back_identical(grid_map, tmp_path):
    cache = EvaluationCache(tmp_path)
    flown = evaluate_policy(grid_map, dqn(grid_map, 0), EPISODES, seed=3, cache=cache)
    read = evaluate_policy(grid_map, dqn(grid_map, 0), EPISODES, seed=3, cache=cache)
    assert (cache.misses, cache.hits) == (1, 1)
    assert same(flown, read) and read.info == flown.info
    assert same(read, evaluate_policy(grid_map, dqn(grid_map, 0), EPISODES, seed=3))  # as flown without a cache


@pytest.mark.parametrize("change", ["weights", "seed", "episodes", "world", "policy"])
def test_what_changes_the_outcome_misses(grid_map, tmp_path, change):
    cache = EvaluationCache(tmp_path)
    evaluate_policy(grid_map, dqn(grid_map, 0), EPISODES, seed=3, cache=cache)
    policy = {"weights": dqn(grid_map, 1), "policy": baseline_policy("greedy", grid_map)}.get(change, dqn(grid_map, 0))
    evaluate_policy(grid_map, policy, EPISODES + (change == "episodes"), seed=3 + (change == "seed"), cache=cache,
                    world_config=WorldConfig(return_reserve=1) if change == "world" else None)
    assert (cache.misses, cache.hits) == (2, 0)


def test_the_random_baseline_is_never_cached_and_a_broken_entry_is_flown_again(grid_map, tmp_path):
    cache = EvaluationCache(tmp_path)
    assert policy_fingerprint(baseline_policy("random", grid_map, seed=1)) is None
    evaluate_policy(grid_map, baseline_policy("random", grid_map, seed=1), EPISODES, cache=cache)
    assert (cache.misses, cache.hits) == (0, 0) and not list(tmp_path.iterdir())
    greedy = baseline_policy("greedy", grid_map)
    flown = evaluate_policy(grid_map, greedy, EPISODES, cache=cache)
    [entry] = tmp_path.iterdir()
    entry.write_bytes(b"not an npz")
    again = evaluate_policy(grid_map, greedy, EPISODES, cache=cache)
    assert cache.hits == 0 and same(flown, again)
    assert evaluate_policy(grid_map, greedy, EPISODES, cache=cache) is not None and cache.hits == 1


def test_sweeps_use_the_cache_point_by_point(grid_map, tmp_path):
    cache = EvaluationCache(tmp_path)
    greedy = baseline_policy("greedy", grid_map)
    first = sweep(grid_map, greedy, "uavs", [1, 2], EPISODES, cache=cache)
    second = sweep(grid_map, greedy, "uavs", [1, 2, 3], EPISODES, cache=cache)
    assert cache.hits == 2 and cache.misses == 3
    assert all(same(a.result, b.result) for a, b in zip(first, second))
    assert [point.result.info["uavs"] for point in second] == [1, 2, 3]


def test_the_code_key_names_modules_that_exist_and_refuses_a_missing_one(monkeypatch):
    import importlib.util

    from uav_harvest.evaluation import cache

    assert all(importlib.util.find_spec(module) is not None for module in cache.OUTCOME_MODULES)
    monkeypatch.setattr(cache, "_code_hash", None)
    assert len(cache.outcome_code_hash()) == 64
    monkeypatch.setattr(cache, "_code_hash", None)
    monkeypatch.setattr(cache, "OUTCOME_MODULES", (*cache.OUTCOME_MODULES, "uav_harvest.sim.no_such_module"))
    with pytest.raises(RuntimeError, match="no_such_module not found"):
        cache.outcome_code_hash()
