"""Per-UAV rewards (paper §III-C): shared data term plus individual safety, crash and movement terms.

Observation timing differs from the reference on purpose. The reference steps the UAVs one after
another and each observes the world just before its own action, so its data term is the drop in the
team's remaining data since that UAV's previous action. Here every UAV observes the state at the start
of step t at once (the policies run as separate ROS processes), so the data term of every UAV is the
team's collection during step t, from the start of t to the start of t + 1.

The movement term follows the reference: -0.1 for every step after which the UAV is not landed, so
the step in which a UAV lands carries no movement penalty (a crash step still does).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RewardConfig:
    """Reward weights as added to the reward (penalties negative); defaults are the reference
    implementation's values for the paper's §III-C terms."""

    data_multiplier: float = 1.0  # alpha, per data unit collected by the whole team in the step
    safety_penalty: float = -1.0  # beta, when a safety rule replaced the requested action
    crash_penalty: float = -250.0  # gamma, when the flight time reaches 0 while airborne
    movement_penalty: float = -0.1  # epsilon, every step the UAV acts and is not landed at its end


def step_rewards(
    config: RewardConfig,
    team_collected: np.ndarray,
    acted: np.ndarray,
    rejected: np.ndarray,
    crashed: np.ndarray,
    landed: np.ndarray | None = None,
) -> np.ndarray:
    """Rewards float64 [N, I] for one step.

    ``team_collected`` [N] is the data collected by all UAVs of each mission in the step; ``acted``
    [N, I] marks the UAVs that were active at the start of the step (only they get a reward);
    ``rejected`` [N, I] where a safety rule replaced the action; ``crashed`` [N, I] where the flight
    time ran out in this step while airborne; ``landed`` [N, I] where the UAV landed in this step (no
    movement penalty then, as in the reference; None: nobody landed).
    """
    moving = np.ones_like(np.asarray(acted), dtype=np.float64)
    if landed is not None:
        moving = moving - np.asarray(landed, dtype=np.float64)
    reward = (
        config.data_multiplier * np.asarray(team_collected, dtype=np.float64)[:, None]
        + config.safety_penalty * np.asarray(rejected, dtype=np.float64)
        + config.crash_penalty * np.asarray(crashed, dtype=np.float64)
        + config.movement_penalty * moving
    )
    return np.where(acted, reward, 0.0)
