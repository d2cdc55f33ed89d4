"""The PettingZoo ParallelEnv wrapper: API conformance, observations in their space, seeding."""
from __future__ import annotations

import warnings

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from uav_harvest.envs.pettingzoo import MapObservation, UavHarvestParallelEnv
from uav_harvest.sim.maps import load_map
from uav_harvest.sim.scenario import ScenarioSpec
from uav_harvest.sim.shadowing import los_table


@pytest.fixture(scope="module")
def manhattan():
    grid_map = load_map("manhattan32")
    return grid_map, los_table(grid_map)


def test_parallel_api(manhattan):
    grid_map, table = manhattan
    env = UavHarvestParallelEnv(grid_map, ScenarioSpec(num_uavs=3), los_table=table)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the API test reports soft problems as warnings
        parallel_api_test(env, num_cycles=300)


def test_observations_lie_in_their_space_until_every_uav_is_done(manhattan):
    grid_map, table = manhattan
    env = UavHarvestParallelEnv(grid_map, ScenarioSpec(), los_table=table)
    assert env.possible_agents == ["uav_0", "uav_1", "uav_2"]
    observations, infos = env.reset(seed=4)
    rng = np.random.default_rng(0)
    steps = 0
    while env.agents:
        for agent, observation in observations.items():
            assert env.observation_space(agent).contains(observation), agent
        actions = {agent: int(rng.integers(0, 6)) for agent in env.agents}
        observations, rewards, terminations, truncations, infos = env.step(actions)
        assert set(rewards) == set(actions)
        steps += 1
    assert steps <= 150  # flight time bounds the mission
    assert "collection_ratio" in infos[next(iter(infos))]


def test_the_same_seed_gives_the_same_episode(manhattan):
    grid_map, table = manhattan

    def episode(seed: int) -> list[float]:
        env = UavHarvestParallelEnv(grid_map, ScenarioSpec(num_uavs=2), los_table=table)
        env.reset(seed=seed)
        total = []
        while env.agents:
            _, rewards, _, _, _ = env.step({agent: 1 + index % 4 for index, agent in enumerate(env.agents)})
            total.append(sum(rewards.values()))
        return total

    assert episode(9) == episode(9)
    assert episode(9) != episode(10)


def test_the_map_observation_can_be_plugged_in(manhattan):
    grid_map, table = manhattan
    observation = MapObservation(grid_map)
    env = UavHarvestParallelEnv(grid_map, ScenarioSpec(num_uavs=2), los_table=table, observation=observation)
    observations, _ = env.reset(seed=1)
    first = observations["uav_0"]
    assert first["local_map"].shape == (6, 17, 17) and first["global_map"].shape == (6, 21, 21)
    assert env.observation_space("uav_0").contains(first)


def test_parallel_env_factory_passes_pettingzoos_api_test():
    from pettingzoo.test import parallel_api_test

    from uav_harvest.envs import parallel_env

    env = parallel_env("manhattan32", uavs=2, devices=4, flight_time=40)
    parallel_api_test(env, num_cycles=50)
    observations, _ = env.reset(seed=3)
    assert sorted(observations) == ["uav_0", "uav_1"] == env.agents


def test_the_documented_example_runs():
    import contextlib
    import io
    import re
    from pathlib import Path

    guide = (Path(__file__).resolve().parents[2] / "docs" / "pettingzoo.md").read_text()
    example = re.search(r"```python\n(.*?)```", guide, re.S).group(1)
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        exec(compile(example, "docs/pettingzoo.md", "exec"), {})
    lines = printed.getvalue().splitlines()
    assert lines[0] == "['uav_0', 'uav_1'] (6, 17, 17)"
    assert set(eval(lines[1])) == {"uav_0", "uav_1"}  # the returns of both UAVs
