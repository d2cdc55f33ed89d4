"""DDQN learner: target, loss and soft update (paper §V-B, Eqs. (43), (42), (41)), policies."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from support.learning import all_agents, random_batch
from support.maps import random_grid_map

from uav_harvest.learning.config import LearningConfig
from uav_harvest.learning.ddqn import DDQNAgent, TrainingBatch, adam_optimizer, sample_categorical, softmax_policy
from uav_harvest.learning.model import QNetwork
from uav_harvest.learning.observation import ObservationBuilder
from uav_harvest.learning.replay import ReplayMemory


def small_setup(seed=0, config=None, transitions_rounds=4):
    """A 14 x 14 map (global 9 x 9, local 9 x 9) keeps the network small and the tests fast."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    grid_map = random_grid_map(rng, 14, 14, global_pool=3, local_size=9)
    builder = ObservationBuilder(grid_map)
    memory = ReplayMemory(500, 3, 10)
    for _ in range(transitions_rounds):
        state, next_state = random_batch(rng, grid_map, 8), random_batch(rng, grid_map, 8)
        agents = all_agents(state)
        memory.add(state, agents, rng.integers(0, 6, len(agents)), rng.normal(size=len(agents)), next_state,
                   rng.random(len(agents)) < 0.3)
    agent = DDQNAgent(QNetwork(builder.global_shape, builder.local_size), config or LearningConfig())
    return agent, builder, memory, rng


def test_updates_decrease_the_loss_on_a_fixed_batch():
    agent, builder, memory, rng = small_setup(config=LearningConfig(learning_rate=1e-3))
    batch = TrainingBatch.from_sample(memory.sample(64, rng), builder)
    first = agent.loss(batch)[0].item()
    for _ in range(30):
        agent.update(batch)
    assert agent.loss(batch)[0].item() < 0.5 * first
    assert agent.updates == 30


def test_update_reports_the_loss_and_mean_q_before_the_step():
    agent, builder, memory, rng = small_setup()
    batch = TrainingBatch.from_sample(memory.sample(32, rng), builder)
    loss, q_taken, _ = agent.loss(batch)
    report = agent.update(batch)
    assert report["loss"] == pytest.approx(loss.item(), rel=1e-5)
    assert report["q_mean"] == pytest.approx(q_taken.mean().item(), rel=1e-5, abs=1e-7)


@pytest.mark.parametrize("double_dqn", [True, False])
def test_target_and_loss_follow_the_equations(double_dqn):
    agent, builder, memory, rng = small_setup(config=LearningConfig(double_dqn=double_dqn, discount=0.9))
    # Make online and target differ so the two targets differ.
    with torch.no_grad():
        for p in agent.target.parameters():
            p.add_(0.05 * torch.randn_like(p))
    batch = TrainingBatch.from_sample(memory.sample(32, rng), builder)
    with torch.no_grad():
        q_online_next = agent.online(*batch.next_observation).numpy()
        q_target_next = agent.target(*batch.next_observation).numpy()
        q_online = agent.online(*batch.observation).numpy()
    reward, terminal, action = batch.reward.numpy(), batch.terminal.numpy(), batch.action.numpy()
    rows = np.arange(len(reward))
    chosen = q_online_next.argmax(1) if double_dqn else q_target_next.argmax(1)
    expected_target = reward + 0.9 * (1 - terminal) * q_target_next[rows, chosen]
    np.testing.assert_allclose(agent.td_target(batch).numpy(), expected_target, rtol=1e-5, atol=1e-6)
    expected_loss = np.mean((q_online[rows, action] - expected_target) ** 2)
    assert agent.loss(batch)[0].item() == pytest.approx(expected_loss, rel=1e-5)


def test_soft_update_mixes_with_tau():
    agent, *_ = small_setup(config=LearningConfig(target_update_tau=0.25))
    online = [p.detach().clone() for p in agent.online.parameters()]
    with torch.no_grad():
        for p in agent.target.parameters():
            p.copy_(torch.randn_like(p))
    before = [p.detach().clone() for p in agent.target.parameters()]
    agent.soft_update_target()
    for new, old, theta in zip(agent.target.parameters(), before, online):
        torch.testing.assert_close(new, 0.75 * old + 0.25 * theta)


def test_target_starts_as_a_copy_and_has_no_gradients():
    agent, *_ = small_setup()
    for target, online in zip(agent.target.parameters(), agent.online.parameters()):
        assert torch.equal(target, online) and not target.requires_grad


def test_softmax_policy_at_temperature():
    q = torch.tensor([[1.0, 1.1, 0.9, 0.0, 1.0, 0.5]], dtype=torch.float64)
    probabilities = softmax_policy(q, 0.1).numpy()[0]
    expected = np.exp(q.numpy()[0] / 0.1) / np.exp(q.numpy()[0] / 0.1).sum()
    np.testing.assert_allclose(probabilities, expected, rtol=1e-12)
    draws = sample_categorical(np.repeat(probabilities[None], 40_000, axis=0), np.random.default_rng(0))
    frequencies = np.bincount(draws, minlength=6) / len(draws)
    np.testing.assert_allclose(frequencies, probabilities, atol=0.01)


def test_act_greedy_is_argmax_and_softmax_is_reproducible():
    agent, builder, memory, rng = small_setup()
    sample = memory.sample(16, rng)
    observation, _ = sample.observations(builder)
    greedy = agent.act(observation, greedy=True, rng=np.random.default_rng(0))
    np.testing.assert_array_equal(greedy, agent.q_values(observation).argmax(1).numpy())
    first = agent.act(observation, greedy=False, rng=np.random.default_rng(1))
    second = agent.act(observation, greedy=False, rng=np.random.default_rng(1))
    np.testing.assert_array_equal(first, second)
    assert first.shape == (16,) and ((0 <= first) & (first < 6)).all()


def test_the_margin_loss_on_demonstrations_is_dqfds():
    """J_E = max_a [Q(s, a) + l(a_E, a)] - Q(s, a_E) on the demonstrated rows only, weighted by lambda."""
    from uav_harvest.learning.config import DemonstrationConfig

    config = LearningConfig(demonstrations=DemonstrationConfig(margin=0.5, margin_weight=2.0))
    agent, builder, memory, rng = small_setup(config=config)
    plain = TrainingBatch.from_sample(memory.sample(16, rng, combined=False), builder)
    batch = TrainingBatch.from_sample(memory.gather(np.arange(16)), builder, demonstrations=6)
    assert batch.demonstration.tolist() == [0.0] * 10 + [1.0] * 6
    loss, q_taken, margin_loss = agent.loss(batch)
    with torch.no_grad():
        q = agent.online(*batch.observation).numpy().astype(np.float64)
    actions = batch.action.numpy()
    bonus = np.full_like(q, 0.5)
    bonus[np.arange(16), actions] = 0.0
    violation = (q + bonus).max(axis=1) - q[np.arange(16), actions]
    assert (violation >= 0).all()
    assert margin_loss.item() == pytest.approx(violation[10:].mean(), rel=1e-5)
    td_only = torch.nn.functional.mse_loss(q_taken, agent.td_target(batch)).item()
    assert loss.item() == pytest.approx(td_only + 2.0 * violation[10:].mean(), rel=1e-5)
    assert agent.loss(plain)[2] is None  # no demonstrations, no margin term


def test_the_margin_loss_makes_the_demonstrated_action_greedy():
    from uav_harvest.learning.config import DemonstrationConfig

    config = LearningConfig(learning_rate=1e-3, demonstrations=DemonstrationConfig(margin_weight=10.0))
    agent, builder, memory, rng = small_setup(config=config)
    batch = TrainingBatch.from_sample(memory.gather(np.arange(32)), builder, demonstrations=32)
    for _ in range(150):
        agent.update(batch)
    with torch.no_grad():
        chosen = agent.online(*batch.observation).argmax(dim=1)
    assert (chosen == batch.action).float().mean().item() >= 0.9


def test_the_margin_loss_accepts_any_action_shown_as_equally_good():
    """With E the demonstrated action and those shown as equally good: J_E = max_a [Q + l] - max_E Q,
    l = 0 on E; for E = {a_E} it is DQfD's, and a larger E never raises it."""
    from uav_harvest.learning.config import DemonstrationConfig

    config = LearningConfig(demonstrations=DemonstrationConfig(margin=0.5))
    agent, builder, memory, rng = small_setup(config=config)
    sample = memory.gather(np.arange(16))
    single = agent.loss(TrainingBatch.from_sample(sample, builder, demonstrations=16))[2]
    with torch.no_grad():
        q = agent.online(*TrainingBatch.from_sample(sample, builder).observation).numpy().astype(np.float64)
    best = q.argmax(axis=1)
    sample.equal_actions = (1 << best.astype(np.uint8)).astype(np.uint8)  # each row: its best action is as good
    batch = TrainingBatch.from_sample(sample, builder, demonstrations=16)
    expert = batch.expert_actions.numpy()
    assert expert[np.arange(16), sample.action].all() and expert[np.arange(16), best].all()
    margin_loss = agent.loss(batch)[2].item()
    bonus = np.where(expert, 0.0, 0.5)
    expected = (q + bonus).max(axis=1) - np.where(expert, q, -np.inf).max(axis=1)
    assert margin_loss == pytest.approx(expected.mean(), rel=1e-5)
    assert margin_loss <= single.item() + 1e-6
    assert expected.max() <= 0.5 + 1e-9  # the best action is acceptable: only the margin can remain


@pytest.mark.parametrize("amsgrad", [True, False])
def test_the_fused_adam_makes_the_per_tensor_loops_update(amsgrad):
    torch.manual_seed(0)
    config = LearningConfig(learning_rate=1e-3, amsgrad=amsgrad)
    fused_net, loop_net = QNetwork((9, 9), 9), QNetwork((9, 9), 9)
    loop_net.load_state_dict(fused_net.state_dict())
    fused = adam_optimizer(fused_net.parameters(), config)
    loop = adam_optimizer(loop_net.parameters(), config, fused=False)
    assert fused.defaults["fused"] and not loop.defaults["fused"]
    for _ in range(5):
        gradients = [torch.randn_like(parameter) for parameter in fused_net.parameters()]
        for network, optimizer in ((fused_net, fused), (loop_net, loop)):
            for parameter, gradient in zip(network.parameters(), gradients):
                parameter.grad = gradient.clone()
            optimizer.step()
    for a, b in zip(fused_net.parameters(), loop_net.parameters()):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


def test_a_checkpoint_of_the_per_tensor_adam_resumes_into_the_fused_one():
    torch.manual_seed(1)
    config = LearningConfig(learning_rate=1e-3)
    old = DDQNAgent(QNetwork((9, 9), 9), config)
    old.optimizer = adam_optimizer(old.online.parameters(), config, fused=False)  # as older versions built it
    for parameter in old.online.parameters():
        parameter.grad = torch.randn_like(parameter)
    old.optimizer.step()
    new = DDQNAgent(QNetwork((9, 9), 9), config)
    new.load_state_dict(old.state_dict())
    assert new.optimizer.param_groups[0]["fused"]
    first = next(iter(new.optimizer.state.values()))
    torch.testing.assert_close(first["exp_avg"], next(iter(old.optimizer.state.values()))["exp_avg"])
    for parameter in new.online.parameters():
        parameter.grad = torch.randn_like(parameter)
    new.optimizer.step()  # the fused step accepts the per-tensor loop's state
    assert int(first["step"]) == 2
