"""One policy interface: baselines by name, learned policies from policy files, checkpoints and run folders."""
from __future__ import annotations

import logging

import numpy as np
import pytest
import torch
from support.learning import random_batch
from support.maps import random_grid_map, tiny_map

from uav_harvest.errors import UserInputError
from uav_harvest.learning.checkpoint import save_checkpoint, save_policy
from uav_harvest.learning.config import LearningConfig, ObservationConfig
from uav_harvest.learning.ddqn import DDQNAgent
from uav_harvest.learning.model import QNetwork
from uav_harvest.learning.observation import ObservationBuilder
from uav_harvest.policy import (
    BASELINE_POLICIES,
    DqnPolicy,
    Policy,
    flown_return_reserve,
    load_policy_spec,
    onnx_runtime,
    shipped_policy_path,
)
from uav_harvest.policy.onnx_runtime import MIN_ACTION_AGREEMENT
from uav_harvest.sim.types import Action

OBSERVATION = ObservationConfig(local_size=9, global_pool=3)


@pytest.fixture()
def grid_map():
    return tiny_map()


def make_network(seed: int = 0) -> QNetwork:
    torch.manual_seed(seed)
    return QNetwork((9, 9), 9)


def reference_actions(network, grid_map, state):
    builder = ObservationBuilder(grid_map, OBSERVATION)
    agents = np.argwhere(state.uav_active)
    with torch.no_grad():
        q = network(*builder.build(state, agents).to_torch()).numpy()
    expected = np.full(state.uav_mask.shape, Action.HOVER, dtype=np.int8)
    expected[agents[:, 0], agents[:, 1]] = q.argmax(axis=1)
    return expected, q, agents


@pytest.mark.parametrize("name", sorted(BASELINE_POLICIES))
def test_baselines_by_name_act_on_every_mission(grid_map, name):
    policy = load_policy_spec(name, grid_map, seed=3)
    assert isinstance(policy, Policy) and policy.name == name and policy.description == BASELINE_POLICIES[name]
    state = random_batch(np.random.default_rng(2), grid_map, num_missions=6)
    actions = policy.act(state)
    assert actions.dtype == np.int8 and actions.shape == state.uav_mask.shape
    assert ((actions >= 0) & (actions < len(Action))).all()
    assert (actions[~state.uav_active] == Action.HOVER).all()


def test_oracle_greedy_is_named_as_such(grid_map):
    assert load_policy_spec("greedy-los", grid_map).description == "oracle greedy (knows LoS map)"


def test_random_policy_is_reproducible_by_seed(grid_map):
    state = random_batch(np.random.default_rng(2), grid_map, num_missions=20)
    first = load_policy_spec("random", grid_map, seed=5).act(state)
    np.testing.assert_array_equal(first, load_policy_spec("random", grid_map, seed=5).act(state))
    assert not np.array_equal(first, load_policy_spec("random", grid_map, seed=6).act(state))


def test_policy_file_acts_greedily_with_q_values(grid_map, tmp_path):
    network = make_network()
    path = tmp_path / "policy.safetensors"
    save_policy(path, network, grid_map, OBSERVATION)
    policy = load_policy_spec(str(path), grid_map)
    assert isinstance(policy, DqnPolicy) and policy.name == "dqn" and str(path) in policy.description
    state = random_batch(np.random.default_rng(4), grid_map, num_missions=8)
    actions, q_values = policy.act_with_q_values(state)
    expected, q, agents = reference_actions(network, grid_map, state)
    np.testing.assert_array_equal(actions, expected)
    np.testing.assert_allclose(q_values[agents[:, 0], agents[:, 1]], q, rtol=1e-6, atol=1e-6)
    assert np.isnan(q_values[~state.uav_active]).all()
    np.testing.assert_array_equal(policy.act(state), expected)


@pytest.mark.parametrize("name", sorted(set(BASELINE_POLICIES) - {"random"}))
def test_a_baseline_decides_for_one_uav_as_it_acts_for_the_team(grid_map, name):
    """``decide`` (what a policy node asks) is ``act`` for one UAV of one mission, with no Q-values."""
    state = random_batch(np.random.default_rng(7), grid_map, num_missions=5)
    policy = load_policy_spec(name, grid_map)
    actions = policy.act(state)
    for mission, uav in np.argwhere(state.uav_active):
        action, q_values = policy.decide(state, int(uav), int(mission))
        assert action == actions[mission, uav] and q_values.shape == (6,) and np.isnan(q_values).all()


def test_a_q_network_decides_for_one_uav_as_it_acts_for_the_team(grid_map, tmp_path):
    path = tmp_path / "policy.safetensors"
    save_policy(path, make_network(seed=2), grid_map, OBSERVATION)
    policy = load_policy_spec(str(path), grid_map)
    state = random_batch(np.random.default_rng(8), grid_map, num_missions=5)
    actions, q_values = policy.act_with_q_values(state)
    for mission, uav in np.argwhere(state.uav_active):
        action, q = policy.decide(state, int(uav), int(mission))
        assert action == actions[mission, uav] and q.dtype == np.float32
        np.testing.assert_allclose(q, q_values[mission, uav], rtol=1e-5, atol=1e-6)


def test_checkpoint_and_run_folder_load_the_online_network(grid_map, tmp_path):
    network = make_network(seed=1)
    config = LearningConfig(observation=OBSERVATION)
    agent = DDQNAgent(network, config)
    save_checkpoint(tmp_path / "checkpoint_last.pt", agent=agent, config=config, grid_map=grid_map, step=7)
    state = random_batch(np.random.default_rng(5), grid_map, num_missions=5)
    expected, *_ = reference_actions(network, grid_map, state)
    from_checkpoint = load_policy_spec(str(tmp_path / "checkpoint_last.pt"), grid_map)
    assert "step 7" in from_checkpoint.description
    np.testing.assert_array_equal(from_checkpoint.act(state), expected)
    # A run folder: its best policy file wins over its checkpoint.
    best = make_network(seed=2)
    save_policy(tmp_path / "policy_best.safetensors", best, grid_map, OBSERVATION)
    from_folder = load_policy_spec(str(tmp_path), grid_map)
    np.testing.assert_array_equal(from_folder.act(state), reference_actions(best, grid_map, state)[0])


def test_a_policy_trained_with_the_low_battery_return_flies_with_it_unless_told_otherwise(grid_map, tmp_path):
    config = LearningConfig(observation=OBSERVATION, return_reserve=1)
    save_checkpoint(tmp_path / "checkpoint_last.pt", agent=DDQNAgent(make_network(), config), config=config,
                    grid_map=grid_map, step=3)
    save_policy(tmp_path / "file.safetensors", make_network(), grid_map, OBSERVATION, return_reserve=2)
    from_checkpoint = load_policy_spec(str(tmp_path / "checkpoint_last.pt"), grid_map)
    from_file = load_policy_spec(str(tmp_path / "file.safetensors"), grid_map)
    assert from_checkpoint.return_reserve == 1 and from_file.return_reserve == 2
    assert "trained with the low-battery return (reserve 2)" in from_file.description
    assert flown_return_reserve(from_file, None) == 2  # its own by default
    assert flown_return_reserve(from_file, 0) == 0 and flown_return_reserve(from_file, -1) is None
    greedy = load_policy_spec("greedy", grid_map)
    assert flown_return_reserve(greedy, None) is None and flown_return_reserve(greedy, 3) == 3
    with pytest.raises(UserInputError, match="--return-reserve"):
        flown_return_reserve(from_file, -2)


def test_bad_specs_are_refused_with_the_valid_names(grid_map, tmp_path):
    with pytest.raises(UserInputError, match="not one of greedy, greedy-los, greedy-rollout, random"):
        load_policy_spec("gredy", grid_map)
    with pytest.raises(UserInputError, match="folder holds no policy"):
        load_policy_spec(str(tmp_path), grid_map)
    path = tmp_path / "policy.safetensors"
    save_policy(path, make_network(), grid_map, OBSERVATION)
    other = random_grid_map(np.random.default_rng(9), 14, 14, name="other", global_pool=3, local_size=9)
    with pytest.raises(UserInputError, match="trained on map 'tiny'"):
        load_policy_spec(str(path), other)


def test_no_shipped_policy_for_an_unknown_map(grid_map):
    assert shipped_policy_path(grid_map) is None


@pytest.mark.parametrize("precision", ["fp32", "int8", "int8_first"])
def test_a_policy_file_with_a_precision_decides_one_uav_at_a_time_like_the_network(grid_map, tmp_path, precision):
    """What a policy node does: one flying UAV per call through the ONNX Runtime path, in the precision
    that passed its check at loading (test_model: the quantized arithmetic is exact on any CPU)."""
    network = make_network(seed=3)
    save_policy(tmp_path / "policy.safetensors", network, grid_map, OBSERVATION)
    policy = load_policy_spec(str(tmp_path / "policy.safetensors"), grid_map, precision=precision)
    assert policy.small_batch is not None and policy.small_batch.requested_precision == precision
    if precision == "fp32":
        assert policy.agreement is None and policy.precision_in_use == "fp32"
    else:
        assert 0.0 <= policy.agreement <= 1.0 and policy.small_batch.probe_size > 0
        assert (policy.precision_in_use == precision) == (policy.agreement >= MIN_ACTION_AGREEMENT)
    state = random_batch(np.random.default_rng(6), grid_map, num_missions=12)
    expected, q, agents = reference_actions(network, grid_map, state)
    single = np.concatenate([policy.q_values_of(state, agents[a : a + 1]) for a in range(len(agents))])
    same = (single.argmax(axis=1) == expected[agents[:, 0], agents[:, 1]]).mean()
    if policy.precision_in_use == "fp32":
        np.testing.assert_allclose(single, q, rtol=0, atol=1e-5)
        assert same == 1.0
    else:
        # The error of 8- or 7-bit steps alone (no saturated sums on any CPU): about 0.5 % of max|Q| here.
        np.testing.assert_allclose(single, q, rtol=0, atol=0.02 * float(np.abs(q).max()))
        assert same >= 0.9


def test_a_policy_file_whose_precision_fails_its_check_decides_in_fp32(grid_map, tmp_path, monkeypatch, caplog):
    network = make_network(seed=3)
    save_policy(tmp_path / "policy.safetensors", network, grid_map, OBSERVATION)
    monkeypatch.setattr(onnx_runtime, "MIN_ACTION_AGREEMENT", 1.01)  # no precision can agree that much
    with caplog.at_level(logging.WARNING, logger=onnx_runtime.__name__):
        policy = load_policy_spec(str(tmp_path / "policy.safetensors"), grid_map, precision="int8_first")
        state = random_batch(np.random.default_rng(6), grid_map, num_missions=12)
        expected, q, agents = reference_actions(network, grid_map, state)
        single = np.concatenate([policy.q_values_of(state, agents[a : a + 1]) for a in range(len(agents))])
    assert policy.precision_in_use == "fp32" and policy.precision == "int8_first" and policy.agreement <= 1.0
    np.testing.assert_allclose(single, q, rtol=0, atol=1e-5)
    [warning] = [r for r in caplog.records if r.name == onnx_runtime.__name__]  # once, at loading
    assert "deciding in fp32" in warning.getMessage() and onnx_runtime.cpu_features().describe() in warning.getMessage()
    with pytest.raises(ValueError, match="grid_map"):
        DqnPolicy(network, ObservationBuilder(grid_map, OBSERVATION), precision="int8")
