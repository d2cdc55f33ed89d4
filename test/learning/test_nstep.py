"""n-step returns: each UAV's transitions are extended in place, stay valid while incomplete, and end at terminal."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from support.learning import random_batch
from support.maps import random_grid_map

from uav_harvest.learning.nstep import NStepReturns
from uav_harvest.learning.replay import ReplayMemory

GAMMA = 0.9


@pytest.fixture()
def grid_map():
    return random_grid_map(np.random.default_rng(1), 14, 14, global_pool=3, local_size=9)


def one_agent_episode(rng, grid_map, length: int):
    """States s_0..s_length of one mission row and one UAV, rewards r_0..r_{length-1}; the last step is terminal."""
    states = [random_batch(rng, grid_map, 1, 2, 4) for _ in range(length + 1)]
    rewards = rng.normal(size=length)
    return states, rewards


def test_a_transition_sums_n_discounted_rewards_and_bootstraps_from_n_steps_later(grid_map):
    rng = np.random.default_rng(5)
    states, rewards = one_agent_episode(rng, grid_map, 6)
    memory = ReplayMemory(100, max_uavs=2, max_devices=4)
    writer = NStepReturns(memory, steps=3, discount=GAMMA)
    agents = np.array([[0, 1]])
    for t in range(6):
        writer.add(states[t], agents, [t % 6], [rewards[t]], states[t + 1], [t == 5], keys=[("m", 1)])
        # At every moment the first transition is a valid k-step one, k = min(t + 1, 3).
        first = memory.gather(np.array([0]))
        k = min(t + 1, 3)
        assert first.steps[0] == k
        assert first.reward[0] == pytest.approx(sum(GAMMA ** i * rewards[i] for i in range(k)))
        np.testing.assert_array_equal(first.next_state.flight_time_left, states[k].flight_time_left)
    sample = memory.gather(np.arange(6))
    assert sample.steps.tolist() == [3, 3, 3, 3, 2, 1]  # the last two reach the episode's end
    assert sample.terminal.tolist() == [False, False, False, True, True, True]
    for t in range(6):
        k = int(sample.steps[t])
        assert sample.reward[t] == pytest.approx(sum(GAMMA ** i * rewards[t + i] for i in range(k)))
        np.testing.assert_array_equal(sample.next_state.uav_cell[t], states[t + k].uav_cell[0])
        np.testing.assert_array_equal(sample.state.uav_cell[t], states[t].uav_cell[0])
    assert sample.action.tolist() == [0, 1, 2, 3, 4, 5] and (sample.uav_index == 1).all()
    assert not writer.pending  # the stream ended at the terminal step


def test_streams_of_different_agents_do_not_mix_and_n_1_is_the_paper(grid_map):
    rng = np.random.default_rng(6)
    batches = [random_batch(rng, grid_map, 2, 2, 4) for _ in range(4)]
    agents = np.array([[0, 0], [1, 1]])
    chained = ReplayMemory(50, max_uavs=2, max_devices=4)
    plain = ReplayMemory(50, max_uavs=2, max_devices=4)
    rewards = rng.normal(size=(3, 2))
    for t in range(3):
        NStepReturns(plain, 1, GAMMA).add(batches[t], agents, [0, 1], rewards[t], batches[t + 1], [False, False],
                                          keys=[(0, 0), (1, 1)])
    writer = NStepReturns(chained, 2, GAMMA)
    for t in range(3):
        writer.add(batches[t], agents, [0, 1], rewards[t], batches[t + 1], [False, False], keys=[(0, 0), (1, 1)])
    first_two = chained.gather(np.array([0, 1]))  # step 0 of agent (0, 0) and of agent (1, 1)
    np.testing.assert_allclose(first_two.reward, rewards[0] + GAMMA * rewards[1])
    np.testing.assert_array_equal(first_two.next_state.uav_cell, batches[2].uav_cell[[0, 1]])
    assert (plain.gather(np.arange(6)).steps == 1).all()
    np.testing.assert_array_equal(plain.gather(np.arange(6)).reward, rewards.reshape(-1))


def test_an_overwritten_transition_is_never_extended(grid_map):
    rng = np.random.default_rng(7)
    states, rewards = one_agent_episode(rng, grid_map, 4)
    memory = ReplayMemory(2, max_uavs=2, max_devices=4)
    writer = NStepReturns(memory, steps=4, discount=GAMMA)
    for t in range(4):
        writer.add(states[t], np.array([[0, 0]]), [0], [rewards[t]], states[t + 1], [False], keys=["uav"])
    # Slots now hold steps 2 and 3; step 2 got step 3's reward, nothing landed on a reused slot wrongly.
    held = memory.gather(np.array([0, 1]))
    by_steps = dict(zip(held.steps.tolist(), held.reward.tolist()))
    assert by_steps == {2: pytest.approx(rewards[2] + GAMMA * rewards[3]), 1: pytest.approx(rewards[3])}


def test_the_td_target_bootstraps_k_step_rows_with_gamma_to_the_k():
    from uav_harvest.learning.config import LearningConfig
    from uav_harvest.learning.ddqn import DDQNAgent, TrainingBatch

    network = torch.nn.Sequential(torch.nn.Flatten(), torch.nn.Linear(4, 6))
    agent = DDQNAgent(network, LearningConfig(discount=GAMMA))
    observation = (torch.randn(3, 4),)
    next_observation = (torch.randn(3, 4),)
    batch = TrainingBatch(observation=observation, action=torch.zeros(3, dtype=torch.int64),
                          reward=torch.tensor([1.0, 2.0, 3.0]), next_observation=next_observation,
                          terminal=torch.tensor([0.0, 0.0, 1.0]),
                          bootstrap_discount=torch.tensor([GAMMA, GAMMA ** 3, GAMMA ** 2]))
    with torch.no_grad():
        online_next = agent.online(*next_observation)
        value = agent.target(*next_observation).gather(1, online_next.argmax(1, keepdim=True)).squeeze(1)
    expected = torch.tensor([1.0 + GAMMA * value[0], 2.0 + GAMMA ** 3 * value[1], 3.0])
    torch.testing.assert_close(agent.td_target(batch), expected)
