"""Replay memory: ring buffer, combined experience replay, exact observations, exact resume."""
from __future__ import annotations

import io

import numpy as np
import pytest
import torch
from support.learning import all_agents, random_batch
from support.maps import random_grid_map

from uav_harvest.errors import UserInputError
from uav_harvest.learning.observation import ObservationBuilder
from uav_harvest.learning.replay import ReplayMemory


def fill(memory, rng, grid_map, rounds, missions=4, max_uavs=3, max_devices=10):
    added = []
    for _ in range(rounds):
        state = random_batch(rng, grid_map, missions, max_uavs, max_devices)
        next_state = random_batch(rng, grid_map, missions, max_uavs, max_devices)
        agents = all_agents(state)
        actions = rng.integers(0, 6, size=len(agents))
        rewards = rng.normal(size=len(agents))
        terminal = rng.random(len(agents)) < 0.2
        memory.add(state, agents, actions, rewards, next_state, terminal)
        added.append((state, agents, actions, rewards, next_state, terminal))
    return added


@pytest.fixture()
def grid_map():
    return random_grid_map(np.random.default_rng(1), 14, 14, global_pool=3, local_size=9)


def test_combined_replay_puts_the_newest_first(grid_map):
    rng = np.random.default_rng(2)
    memory = ReplayMemory(50, max_uavs=3, max_devices=10)
    for _ in range(6):
        added = fill(memory, rng, grid_map, 1)
        state, agents, actions, rewards, next_state, terminal = added[-1]
        sample = memory.sample(16, rng)
        assert len(sample) == 16 and sample.index[0] == memory.newest
        # The newest is the last agent of the last add().
        assert sample.action[0] == actions[-1] and sample.reward[0] == rewards[-1]
        assert sample.uav_index[0] == agents[-1, 1]
    plain = memory.sample(16, rng, combined=False)
    assert len(plain) == 16 and (plain.index < len(memory)).all()


def test_ring_buffer_overwrites_the_oldest(grid_map):
    rng = np.random.default_rng(3)
    memory = ReplayMemory(10, max_uavs=3, max_devices=10)
    added = fill(memory, rng, grid_map, 8)
    total = sum(len(a[1]) for a in added)
    assert len(memory) == 10 and memory.added == total
    # The 10 newest rewards, in insertion order ending at `newest`.
    newest_rewards = np.concatenate([a[3] for a in added])[-10:]
    slots = (memory.newest - np.arange(9, -1, -1)) % 10
    np.testing.assert_array_equal(memory.gather(slots).reward, newest_rewards)


def test_rebuilt_observations_equal_the_original(grid_map):
    """Storing the compact state loses nothing: o and o' are bit-identical to building them directly."""
    rng = np.random.default_rng(4)
    memory = ReplayMemory(100, max_uavs=4, max_devices=12)  # wider than the batches: padding slots
    (state, agents, actions, rewards, next_state, terminal), = fill(memory, rng, grid_map, 1)
    builder = ObservationBuilder(grid_map)
    sample = memory.gather(np.arange(len(agents)))
    observation, next_observation = sample.observations(builder)
    direct, direct_next = builder.build(state, agents), builder.build(next_state, agents)
    for got, want in ((observation, direct), (next_observation, direct_next)):
        np.testing.assert_array_equal(got.global_map, want.global_map)
        np.testing.assert_array_equal(got.local_map, want.local_map)
        np.testing.assert_array_equal(got.flight_time, want.flight_time)
    np.testing.assert_array_equal(sample.action, actions)
    np.testing.assert_array_equal(sample.terminal, terminal)


def test_state_dict_round_trip_continues_identically(grid_map):
    rng = np.random.default_rng(5)
    memory = ReplayMemory(30, max_uavs=3, max_devices=10)
    fill(memory, rng, grid_map, 5)
    buffer = io.BytesIO()
    torch.save(memory.state_dict(), buffer)
    buffer.seek(0)
    restored = ReplayMemory(30, max_uavs=3, max_devices=10)
    restored.load_state_dict(torch.load(buffer, weights_only=True))
    assert (restored.size, restored.position, restored.added) == (memory.size, memory.position, memory.added)
    rng_a, rng_b = np.random.default_rng(9), np.random.default_rng(9)
    fill(memory, rng_a, grid_map, 2)
    fill(restored, rng_b, grid_map, 2)
    a, b = memory.sample(20, rng_a), restored.sample(20, rng_b)
    np.testing.assert_array_equal(a.index, b.index)
    np.testing.assert_array_equal(a.state.uav_cell, b.state.uav_cell)
    np.testing.assert_array_equal(a.next_state.device_data_left, b.next_state.device_data_left)
    np.testing.assert_array_equal(a.reward, b.reward)


def test_state_of_another_size_is_refused(grid_map):
    memory = ReplayMemory(30, max_uavs=3, max_devices=10)
    fill(memory, np.random.default_rng(6), grid_map, 1)
    other = ReplayMemory(40, max_uavs=3, max_devices=10)
    with pytest.raises(UserInputError, match="capacity"):
        other.load_state_dict(memory.state_dict())


def test_sampling_an_empty_memory_fails():
    with pytest.raises(IndexError):
        ReplayMemory(5, 1, 1).sample(4, np.random.default_rng(0))


def test_equally_good_actions_are_kept_with_the_action_and_survive_a_resume(grid_map):
    rng = np.random.default_rng(6)
    memory = ReplayMemory(40, max_uavs=3, max_devices=10)
    state, next_state = random_batch(rng, grid_map, 4), random_batch(rng, grid_map, 4)
    agents = all_agents(state)
    actions = np.full(len(agents), 1)  # east
    equals = np.where(np.arange(len(agents)) % 2 == 0, 0b00110, 0).astype(np.uint8)  # east or north on even rows
    memory.add(state, agents, actions, np.zeros(len(agents)), next_state, np.zeros(len(agents), bool), equals)
    memory.add(state, agents, np.full(len(agents), 5), np.zeros(len(agents)), next_state, np.zeros(len(agents), bool))
    sample = memory.gather(np.arange(2 * len(agents)))
    expected = np.concatenate(
        [np.where(np.arange(len(agents)) % 2 == 0, 0b00110, 0b00010), np.full(len(agents), 0b100000)]
    )
    np.testing.assert_array_equal(sample.equal_action_mask(), expected)

    saved = memory.state_dict()
    restored = ReplayMemory(40, max_uavs=3, max_devices=10)
    restored.load_state_dict(saved)
    np.testing.assert_array_equal(restored.gather(np.arange(2 * len(agents))).equal_action_mask(), expected)
    # A checkpoint from before equally good actions were kept: each transition's own action only.
    del saved["arrays"]["equal_actions"]
    older = ReplayMemory(40, max_uavs=3, max_devices=10)
    older.load_state_dict(saved)
    np.testing.assert_array_equal(
        older.gather(np.arange(2 * len(agents))).equal_action_mask(), 1 << sample.action.astype(np.uint8)
    )
