"""Checkpoints resume exactly; foreign, damaged and other-map files are refused with a clear message."""
from __future__ import annotations

import pickle
import random

import numpy as np
import pytest
import torch
from support.learning import all_agents, random_batch
from support.maps import random_grid_map, tiny_map

from uav_harvest.errors import UserInputError
from uav_harvest.learning.checkpoint import (
    load_checkpoint,
    load_policy,
    restore_rng_states,
    save_checkpoint,
    save_policy,
)
from uav_harvest.learning.config import LearningConfig
from uav_harvest.learning.ddqn import DDQNAgent, TrainingBatch
from uav_harvest.learning.model import QNetwork
from uav_harvest.learning.observation import ObservationBuilder
from uav_harvest.learning.replay import ReplayMemory

CONFIG = LearningConfig(learning_rate=1e-3, batch_size=16)


def make_run(grid_map, seed=0):
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    builder = ObservationBuilder(grid_map)
    memory = ReplayMemory(200, 3, 10)
    agent = DDQNAgent(QNetwork(builder.global_shape, builder.local_size), CONFIG)
    return agent, builder, memory, rng


def train_steps(agent, builder, memory, rng, grid_map, steps):
    """A stand-in training loop that uses every RNG a real one would: numpy, torch and python."""
    losses = []
    for _ in range(steps):
        state, next_state = random_batch(rng, grid_map, 2), random_batch(rng, grid_map, 2)
        agents = all_agents(state)
        memory.add(state, agents, rng.integers(0, 6, len(agents)), rng.normal(size=len(agents)), next_state,
                   rng.random(len(agents)) < 0.2)
        batch = TrainingBatch.from_sample(memory.sample(CONFIG.batch_size, rng), builder)
        batch.reward = batch.reward + 0.01 * torch.randn(len(batch.reward)) + 0.01 * random.random()
        losses.append(agent.update(batch)["loss"])
    return losses


@pytest.fixture()
def grid_map():
    return tiny_map()


def test_round_trip_gives_identical_subsequent_losses(grid_map, tmp_path):
    agent, builder, memory, rng = make_run(grid_map)
    train_steps(agent, builder, memory, rng, grid_map, 5)
    path = tmp_path / "run" / "checkpoint.pt"
    save_checkpoint(path, agent=agent, config=CONFIG, grid_map=grid_map, step=5, numpy_rng=rng, replay=memory,
                    extra={"episodes": 3})
    expected = train_steps(agent, builder, memory, rng, grid_map, 4)

    checkpoint = load_checkpoint(path, grid_map)
    assert checkpoint.step == 5 and checkpoint.config == CONFIG and checkpoint.extra == {"episodes": 3}
    fresh_agent, _, fresh_memory, fresh_rng = make_run(grid_map, seed=123)
    fresh_agent.load_state_dict(checkpoint.agent)
    fresh_memory.load_state_dict(checkpoint.replay)
    restore_rng_states(checkpoint.rng_states, fresh_rng)
    assert train_steps(fresh_agent, builder, fresh_memory, fresh_rng, grid_map, 4) == expected
    assert [p.name for p in path.parent.iterdir()] == ["checkpoint.pt"]  # no temporary left behind


def test_checkpoint_of_another_map_is_refused(grid_map, tmp_path):
    agent, *_ = make_run(grid_map)
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, agent=agent, config=CONFIG, grid_map=grid_map, step=0)
    other = random_grid_map(np.random.default_rng(2), 14, 14, name="other", global_pool=3, local_size=9)
    with pytest.raises(UserInputError, match=r"trained on map 'tiny'.*not on map 'other'"):
        load_checkpoint(path, other)


def test_damaged_checkpoint_is_refused(grid_map, tmp_path):
    agent, *_ = make_run(grid_map)
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, agent=agent, config=CONFIG, grid_map=grid_map, step=0)
    data = path.read_bytes()
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(UserInputError, match="truncated.pt: not a readable checkpoint"):
        load_checkpoint(truncated)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(UserInputError, match="not a readable checkpoint"):
        load_checkpoint(garbage)
    with pytest.raises(UserInputError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")


class NotAllowed:
    pass


def test_foreign_checkpoints_are_refused(tmp_path):
    plain = tmp_path / "plain.pt"
    torch.save({"state_dict": {"w": torch.zeros(2)}}, plain)
    with pytest.raises(UserInputError, match="not a uav_harvest checkpoint"):
        load_checkpoint(plain)
    # A pickle that would construct arbitrary objects is refused by weights_only loading.
    code = tmp_path / "code.pt"
    torch.save({"format": "uav_harvest.checkpoint", "object": NotAllowed()}, code)
    with pytest.raises(UserInputError, match="not a readable checkpoint"):
        load_checkpoint(code)
    raw_pickle = tmp_path / "raw.pkl"
    raw_pickle.write_bytes(pickle.dumps({"a": 1}))
    with pytest.raises(UserInputError, match="raw.pkl"):
        load_checkpoint(raw_pickle)


def test_other_format_version_is_refused(grid_map, tmp_path):
    agent, *_ = make_run(grid_map)
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, agent=agent, config=CONFIG, grid_map=grid_map, step=0)
    payload = torch.load(path, weights_only=True)
    payload["format_version"] = 99
    torch.save(payload, path)
    with pytest.raises(UserInputError, match="format version 99"):
        load_checkpoint(path)


def test_policy_file_round_trip_and_refusals(grid_map, tmp_path):
    agent, builder, *_ = make_run(grid_map)
    path = tmp_path / "policy.safetensors"
    save_policy(path, agent.online, grid_map, CONFIG.observation)
    network, info = load_policy(path, grid_map)
    assert info.global_shape == builder.global_shape and info.local_size == 9
    assert info.observation.global_pool == 3 and info.map_hash == grid_map.content_hash
    inputs = agent.online.example_inputs(3)
    inputs = tuple(torch.rand_like(x) for x in inputs)
    torch.testing.assert_close(network(*inputs), agent.online(*inputs), rtol=0, atol=0)

    other = random_grid_map(np.random.default_rng(2), 14, 14, name="other", global_pool=3, local_size=9)
    with pytest.raises(UserInputError, match="trained on map 'tiny'"):
        load_policy(path, other)
    from safetensors.torch import save_file

    foreign = tmp_path / "foreign.safetensors"
    save_file({"w": torch.zeros(3)}, str(foreign))
    with pytest.raises(UserInputError, match="not a uav_harvest policy file"):
        load_policy(foreign)
    damaged = tmp_path / "damaged.safetensors"
    damaged.write_bytes(path.read_bytes()[:100])
    with pytest.raises(UserInputError, match="damaged.safetensors: not a readable"):
        load_policy(damaged)


def test_a_policy_file_records_the_low_battery_return_it_was_trained_with(grid_map, tmp_path):
    agent, *_ = make_run(grid_map)
    plain, returning = tmp_path / "plain.safetensors", tmp_path / "returning.safetensors"
    save_policy(plain, agent.online, grid_map, CONFIG.observation)
    save_policy(returning, agent.online, grid_map, CONFIG.observation, return_reserve=2)
    assert load_policy(plain, grid_map)[1].return_reserve is None
    assert load_policy(returning, grid_map)[1].return_reserve == 2
    with pytest.raises(ValueError, match="return_reserve"):
        save_policy(returning, agent.online, grid_map, CONFIG.observation, return_reserve=-1)
