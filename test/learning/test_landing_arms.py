"""The learning options of the landing ablations (issue 32): battery inputs, the return as a blocker that
teaches, greedy's labels on the agent's own states, and learning configs that name a base."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from support.learning import SMALL_OBSERVATION, random_batch
from support.maps import small_map

from uav_harvest.errors import UserInputError
from uav_harvest.learning.checkpoint import load_policy, save_policy
from uav_harvest.learning.config import GreedyLabelConfig, LearningConfig, load_learning_config
from uav_harvest.learning.ddqn import TrainingBatch
from uav_harvest.learning.observation import ObservationBuilder
from uav_harvest.planners.greedy import GreedyBaseline
from uav_harvest.sim.safety import ReturnPlanner, SafetyReason
from uav_harvest.sim.types import NUM_ACTIONS, Action
from uav_harvest.training.trainer import Trainer, stored_transitions

BATTERY = dataclasses.replace(SMALL_OBSERVATION, battery_inputs=True)
#: A tiny run: small memory and minibatches, two missions at a time.
RESUME_CONFIG = LearningConfig(learning_rate=1e-3, batch_size=16, replay_capacity=300, replay_prefill=100, eval_every=0,
                               eval_episodes=4, checkpoint_every=1000, parallel_missions=2,
                               observation=SMALL_OBSERVATION)


def test_a_learning_config_inherits_its_base_and_changes_only_what_it_names(tmp_path):
    (tmp_path / "base.yaml").write_text("discount: 0.9\nn_step: 4\nobservation: {data_divisor: 5.0}\n")
    (tmp_path / "arm.yaml").write_text("base: base.yaml\nn_step: 2\nobservation: {battery_inputs: true}\n")
    config = load_learning_config(tmp_path / "arm.yaml")
    assert (config.discount, config.n_step) == (0.9, 2)
    assert config.observation.data_divisor == 5.0 and config.observation.battery_inputs


@pytest.mark.parametrize("text, message", [
    ("base: loop.yaml\n", "includes itself"),
    ("base: missing.yaml\n", "no such file"),
    ("base: 3\n", "expected the path of another learning config"),
])
def test_a_bad_base_is_one_clear_error(tmp_path, text, message):
    (tmp_path / "loop.yaml").write_text(text)
    with pytest.raises(UserInputError, match=message) as error:
        load_learning_config(tmp_path / "loop.yaml")
    assert "\n" not in str(error.value)


def test_the_bundled_ablation_arms_load():
    from uav_harvest.resources import share_path

    arms = sorted(share_path("config").joinpath("ablations").glob("*.yaml"))
    assert len(arms) >= 6
    for arm in arms:
        config = load_learning_config(arm)
        assert config.demonstrations.policy == "greedy" and config.demonstrations.pretrain_updates == 0


def test_battery_inputs_are_flight_time_spare_steps_and_steps_home():
    grid_map = small_map(9)
    rng = np.random.default_rng(3)
    batch = random_batch(rng, grid_map, num_missions=6)
    agents = np.argwhere(batch.uav_active)
    plain = ObservationBuilder(grid_map, SMALL_OBSERVATION).build(batch, agents)
    builder = ObservationBuilder(grid_map, BATTERY)
    built = builder.build(batch, agents)
    assert built.flight_time.shape == (len(agents), 3) and builder.scalar_inputs == 3
    home = ReturnPlanner(grid_map).landing_distance[tuple(batch.uav_cell[agents[:, 0], agents[:, 1]].T)]
    flight_time = batch.flight_time_left[agents[:, 0], agents[:, 1]]
    divisor = BATTERY.flight_time_divisor
    np.testing.assert_allclose(built.flight_time[:, 0], plain.flight_time)
    np.testing.assert_allclose(built.flight_time[:, 1], (flight_time - home - 1) / divisor, rtol=1e-6)
    np.testing.assert_allclose(built.flight_time[:, 2], home / divisor, rtol=1e-6)
    np.testing.assert_array_equal(built.global_map, plain.global_map)
    q = builder.network()(*built.to_torch())
    assert q.shape == (len(agents), NUM_ACTIONS)


def test_a_policy_file_with_battery_inputs_loads_its_three_input_network(tmp_path):
    grid_map = small_map(9)
    network = ObservationBuilder(grid_map, BATTERY).network()
    save_policy(tmp_path / "p.safetensors", network, grid_map, BATTERY)
    loaded, info = load_policy(tmp_path / "p.safetensors", grid_map)
    assert info.observation.battery_inputs and loaded.scalar_inputs == 3


def test_a_run_with_battery_inputs_starts_from_a_policy_without_them_with_the_same_q_values(tmp_path):
    grid_map = small_map(9)
    plain = Trainer(grid_map, RESUME_CONFIG, seed=0, out_dir=tmp_path / "plain", progress=False, tensorboard=False)
    plain.train(4)
    widened = Trainer(grid_map, RESUME_CONFIG.replace(observation=BATTERY), seed=1, progress=False)
    widened.initialize_from(tmp_path / "plain" / "policy_last.safetensors")
    state = widened.world.state
    agents = np.argwhere(state.uav_active)
    with torch.no_grad():
        before = plain.agent.online(*plain.builder.build(state, agents).to_torch())
        after = widened.agent.online(*widened.builder.build(state, agents).to_torch())
    torch.testing.assert_close(after, before)


def test_the_teaching_blocker_stores_the_request_and_a_penalty_where_the_return_replaced_it():
    requested = np.array([[Action.NORTH, Action.SOUTH, Action.HOVER]], dtype=np.int8)
    executed = np.array([[Action.WEST, Action.SOUTH, Action.HOVER]], dtype=np.int8)
    reasons = np.array([[SafetyReason.LOW_BATTERY, SafetyReason.LOW_BATTERY, SafetyReason.ACCEPTED]], dtype=np.int8)
    rewards = np.array([[0.5, -0.1, -0.1]])
    executed_config = LearningConfig(return_reserve=1)
    actions, stored = stored_transitions(executed_config, requested, executed, reasons, rewards)
    np.testing.assert_array_equal(actions, executed)  # the return's own move where it flew home
    np.testing.assert_array_equal(stored, rewards)
    teaching = LearningConfig(return_reserve=1, return_transitions="requested", return_penalty=-5.0)
    actions, stored = stored_transitions(teaching, requested, executed, reasons, rewards)
    np.testing.assert_array_equal(actions, requested)
    np.testing.assert_allclose(stored, [[-4.5, -0.1, -0.1]])  # only where the return changed the move


def test_training_with_the_teaching_blocker_stores_the_networks_requests_and_never_crashes():
    grid_map = small_map(8, uavs=(2, 2), devices=(2, 2), flight_time=(10, 14))
    config = RESUME_CONFIG.replace(return_reserve=2, return_transitions="requested", return_penalty=-5.0)
    trainer = Trainer(grid_map, config, seed=4, progress=False)
    trainer.train(80)
    sample = trainer.replay.gather(np.arange(config.replay_prefill, len(trainer.replay)))
    rows = np.arange(len(sample))
    status = sample.next_state.uav_status[rows, sample.uav_index]
    assert not (status == 3).any()  # UavStatus.CRASHED: the blocker still flies them home
    assert (sample.reward <= -4.0).any()  # some request was replaced and paid for


def test_greedy_labels_decay_and_label_the_agents_own_rows_with_greedys_moves():
    labels = GreedyLabelConfig(weight=2.0, decay_steps=100)
    assert (labels.weight_at(0), labels.weight_at(50), labels.weight_at(100), labels.weight_at(500)) == (2, 1, 0, 0)
    assert GreedyLabelConfig(weight=0.5).weight_at(10**6) == 0.5
    grid_map = small_map(8, uavs=(1, 2), devices=(1, 3))
    config = RESUME_CONFIG.replace(greedy_labels=GreedyLabelConfig(weight=1.0))
    trainer = Trainer(grid_map, config, seed=2, progress=False)
    trainer.train(20)
    sample = trainer.replay.sample(16, trainer.rng)
    batch = TrainingBatch.from_sample(sample, trainer.builder)
    trainer._label_with_greedy(batch, sample, own_rows=len(sample))
    _, equals = GreedyBaseline(grid_map).act_with_equals(sample.state)
    expected = equals[np.arange(len(sample)), sample.uav_index]
    shown = (batch.guide_actions.numpy() * (1 << np.arange(NUM_ACTIONS))).sum(axis=1)
    np.testing.assert_array_equal(shown, expected)
    labelled, _, _ = trainer.agent.loss(batch)
    batch.guide_weight = 0.0
    unlabelled, _, _ = trainer.agent.loss(batch)
    assert labelled.item() >= unlabelled.item()


@pytest.mark.parametrize("map_name", ["manhattan32", "urban50"])
def test_the_landing_recipe_loads_with_the_battery_inputs_and_the_teaching_blocker(map_name):
    from uav_harvest.training.recipe import load_recipe

    recipe = load_recipe("landing", map_name)
    config = load_learning_config(recipe.config)
    assert config.observation.battery_inputs and config.return_transitions == "requested"
    assert [phase.return_reserve for phase in recipe.phases] == [None, 1, None]
    assert recipe.phases[1].init_from == "dqfd/policy_best.safetensors" and recipe.average_run == "blocker"
