"""The minibatch of one update, ROS-free: the agent's own experience mixed with demonstrations (DQfD).

:func:`mixed_minibatch` draws ``batch_size`` rows: without demonstrations all from the replay memory
(combined experience replay); with them ``demonstrations.batch_fraction`` of the rows from the
demonstration memory, the rest from the replay memory; all from the demonstrations for pre-training
or while the replay memory is empty. :class:`MarginWeights` weighs the large-margin loss per action.
"""
from __future__ import annotations

import numpy as np

from uav_harvest.learning.config import LearningConfig
from uav_harvest.learning.replay import ReplayMemory, ReplaySample
from uav_harvest.sim.types import NUM_ACTIONS


def mixed_minibatch(replay: ReplayMemory, demonstrations: ReplayMemory, config: LearningConfig,
                    rng: np.random.Generator, demonstrations_only: bool = False) -> tuple[ReplaySample, int]:
    """A minibatch and how many of its rows (the last ones) are demonstrations (see the module docstring)."""
    size = config.batch_size
    fraction = config.demonstrations.batch_fraction
    demonstrated = 0
    if len(demonstrations) and fraction > 0:
        demonstrated = (
            size if demonstrations_only or not len(replay) else min(size - 1, int(round(size * fraction)))
        )
    if demonstrated == size:
        return demonstrations.sample(size, rng, combined=False), size
    own = replay.sample(size - demonstrated, rng, combined=config.combined_experience_replay)
    if not demonstrated:
        return own, 0
    shown = demonstrations.sample(demonstrated, rng, combined=False)
    return ReplaySample.concatenate([own, shown]), demonstrated


class MarginWeights:
    """Margin-loss weight per action, (share of the action among the demonstrations)^-balance, normalized
    to mean 1 over the demonstrations; recounted only when the demonstration memory changed."""

    def __init__(self) -> None:
        self._weights: np.ndarray | None = None
        self._counted_at = -1  # demonstrations.added when they were counted

    def of(self, demonstrations: ReplayMemory, balance: float) -> np.ndarray | None:
        """The weights (float32 [NUM_ACTIONS]); None when not balanced or nothing is demonstrated."""
        if balance == 0 or not len(demonstrations):
            return None
        if self._counted_at != demonstrations.added:
            actions = demonstrations.actions()
            share = np.bincount(actions, minlength=NUM_ACTIONS) / len(actions)
            weights = np.where(share > 0, np.maximum(share, 1e-12) ** -balance, 0.0)
            self._weights = (weights / (share * weights).sum()).astype(np.float32)
            self._counted_at = demonstrations.added
        return self._weights
