"""Recorded transitions become exactly the replay transitions training stores, and a policy learns from them."""
from __future__ import annotations

import numpy as np
import pytest
from support.bags import greedy_decider, simulated_bag, write_small_map
from support.flight import fly_in_process
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.bags.experience import add_bag_experience, bag_experience, directory_experience, find_bags
from uav_harvest.errors import UserInputError
from uav_harvest.sim.maps import load_map
from uav_harvest.sim.scenario import ScenarioSpec, sample_scenario
from uav_harvest.sim.world import World

MANHATTAN = load_map("manhattan32")


def test_each_recorded_step_is_the_transition_of_every_flying_uav(tmp_path):
    scenario = sample_scenario(MANHATTAN, ScenarioSpec(num_uavs=3, num_devices=5, flight_time=40), 12)
    bag = simulated_bag(tmp_path / "m", MANHATTAN, scenario, greedy_decider(MANHATTAN))
    expected = fly_in_process(MANHATTAN, scenario, greedy_decider(MANHATTAN))
    experience = list(bag_experience(bag))
    assert len(experience) == len(expected)
    for (state, agents, actions, rewards, next_state, terminal), (before, requested, result) in zip(
        experience, expected
    ):
        flying = np.flatnonzero(before.uav_active[0])
        assert agents.tolist() == [[0, uav] for uav in flying]
        assert actions.tolist() == requested[0, flying].tolist()
        assert rewards.tolist() == result.rewards[0, flying].astype(np.float32).tolist()
        assert terminal.tolist() == result.terminal[0, flying].tolist()
        for name in ("uav_cell", "flight_time_left", "uav_status", "device_cell", "device_data_left", "step"):
            assert np.array_equal(getattr(state, name), getattr(before, name)), name
            assert np.array_equal(getattr(next_state, name), getattr(result.state, name)), name


def test_bags_of_another_map_are_skipped_and_an_empty_directory_is_refused(tmp_path):
    small = write_small_map(tmp_path / "maps")
    bags = tmp_path / "bags"
    bags.mkdir()
    simulated_bag(bags / "a-small", small, sample_scenario(small, ScenarioSpec(), 1), greedy_decider(small))
    simulated_bag(
        bags / "b-manhattan",
        MANHATTAN,
        sample_scenario(MANHATTAN, ScenarioSpec(num_uavs=1, num_devices=3), 2),
        greedy_decider(MANHATTAN),
    )
    assert [p.name for p in find_bags(bags)] == ["a-small", "b-manhattan"]
    assert len(list(directory_experience(bags))) > 0

    class Replay:  # the two things add_bag_experience needs from a Trainer, to count what it adds
        max_uavs, max_devices = 1, 2

    class Recorder:
        grid_map, replay, added = small, Replay(), []

        def add_transitions(self, *transition, keys=None):
            self.added.append(transition)

    trainer = Recorder()
    counts = add_bag_experience(trainer, bags)
    assert counts.bags == 1 and counts.missions == 1 and counts.transitions == len(trainer.added) > 0
    assert (
        list(counts.skipped) == [str(bags / "b-manhattan")]
        and "another map" in counts.skipped[str(bags / "b-manhattan")]
    )
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserInputError, match="no bags"):
        add_bag_experience(trainer, tmp_path / "empty")
    with pytest.raises(UserInputError, match="none of its 1 bags"):
        add_bag_experience(trainer, _only(bags / "b-manhattan", tmp_path / "only"))


def _only(bag, directory):
    import shutil

    directory.mkdir()
    shutil.copytree(bag, directory / bag.name)
    return directory


def test_training_only_from_bags_of_greedy_missions_beats_random(tmp_path):
    """Offline learning from demonstrations: 30 recorded greedy missions and nothing else.

    The bags go into the demonstration memory (``train --from-bags DIR --demonstrations``), so the
    large-margin loss of DQfD ranks the recorded action first. Plain offline DDQN on the same bags
    never learns to land (greedy missions never crash, so the value of the actions greedy never took
    is extrapolated); with the margin the policy lands and beats random on collection ratio and landed.
    """
    import torch

    from uav_harvest.evaluation.montecarlo import evaluate_policy
    from uav_harvest.learning.config import DemonstrationConfig, LearningConfig, ObservationConfig
    from uav_harvest.planners.greedy import RandomBaseline
    from uav_harvest.policy import BaselinePolicy
    from uav_harvest.training.trainer import Trainer

    torch.set_num_threads(1)
    small = write_small_map(tmp_path / "maps")
    bags = tmp_path / "bags"
    bags.mkdir()
    world = World(small)
    for k in range(30):
        scenario = sample_scenario(small, ScenarioSpec(), 100 + k)
        simulated_bag(bags / f"small10-{k:02d}", small, scenario, greedy_decider(small), policy="greedy", world=world)

    config = LearningConfig(
        batch_size=32,
        loss="huber",
        learning_rate=1e-3,
        target_update_tau=0.01,
        discount=0.9,
        replay_capacity=5_000,
        replay_prefill=0,
        observation=ObservationConfig(flight_time_divisor=10.0),
        demonstrations=DemonstrationConfig(transitions=5_000),
    )
    trainer = Trainer(small, config, seed=0, progress=False, tensorboard=False)
    counts = add_bag_experience(trainer, bags, demonstrations=True)
    assert counts.bags == 30 and counts.missions == 30 and counts.transitions == len(trainer.demonstrations) > 300
    trainer.learn(1_500, demonstrations_only=True)
    assert len(trainer.replay) == 0  # nothing but the bags: offline
    learned = evaluate_policy(small, trainer.greedy_policy(), 100, seed=5_000, world=world).summary()
    random = evaluate_policy(
        small, BaselinePolicy("random", "random", RandomBaseline(1)), 100, seed=5_000, world=world
    ).summary()
    assert learned["successful_landing"] >= 0.8, learned
    assert learned["cral"] > random["cral"] + 0.2, (learned, random)
