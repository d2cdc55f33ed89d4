"""Reward terms: shared data term, individual safety / crash / movement terms."""
from __future__ import annotations

import numpy as np
import pytest

from uav_harvest.sim.rewards import RewardConfig, step_rewards


def test_defaults_are_the_reference_values():
    config = RewardConfig()
    assert (config.data_multiplier, config.safety_penalty, config.crash_penalty, config.movement_penalty) == (
        1.0,
        -1.0,
        -250.0,
        -0.1,
    )


def test_each_term():
    config = RewardConfig()
    team = np.array([3.5, 0.0])
    acted = np.array([[True, True, False], [True, True, True]])
    rejected = np.array([[False, True, False], [False, False, False]])
    crashed = np.array([[False, False, False], [False, False, True]])
    rewards = step_rewards(config, team, acted, rejected, crashed)
    assert rewards[0].tolist() == pytest.approx([3.5 - 0.1, 3.5 - 1.0 - 0.1, 0.0])
    assert rewards[1].tolist() == pytest.approx([-0.1, -0.1, -250.1])


def test_weights_come_from_the_config():
    config = RewardConfig(data_multiplier=2.0, safety_penalty=-3.0, crash_penalty=-7.0, movement_penalty=0.0)
    rewards = step_rewards(config, np.array([1.0]), np.array([[True]]), np.array([[True]]), np.array([[True]]))
    assert rewards.tolist() == [[2.0 - 3.0 - 7.0]]


def test_uavs_that_did_not_act_get_nothing_even_if_the_team_collected():
    rewards = step_rewards(
        RewardConfig(), np.array([9.0]), np.array([[False]]), np.array([[False]]), np.array([[False]])
    )
    assert rewards.tolist() == [[0.0]]


def test_the_landing_step_has_no_movement_penalty_as_in_the_reference():
    config = RewardConfig()
    acted = np.array([[True, True, True]])
    landed = np.array([[True, False, False]])
    crashed = np.array([[False, False, True]])
    rewards = step_rewards(config, np.array([2.0]), acted, np.zeros_like(acted), crashed, landed)
    assert rewards[0].tolist() == pytest.approx([2.0, 2.0 - 0.1, 2.0 - 0.1 - 250.0])
