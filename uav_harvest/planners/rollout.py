"""Rollout over the greedy planner: one step of policy improvement by simulation (an oracle reference).

How much better than greedy can a policy be? Rollout (Bertsekas, "Rollout, Policy Iteration, and
Distributed Reinforcement Learning", 2020) gives a lower bound: at every step each UAV, in id
order, tries each of the 6 actions (teammates take the actions already chosen, or greedy's), lets
greedy fly the rest of the mission in a copy of the world and keeps the action whose copies end with
the best mean collection-ratio-and-landed. Greedy's own action is kept unless another one is strictly
better, so with an exact model the result is never worse than greedy (the policy improvement
theorem); the margin it finds is room greedy leaves, which a learned policy would need to close and
exceed to beat greedy.

It is an oracle, like ``greedy-los``: its copies use the hidden LoS table of the real channel (a
learner never sees it). Only the fading of the real mission is unknown to it: each copy draws its own
(``samples`` draws per action, the same draws for every action of a UAV's decision, common random
numbers, so that the actions are compared on equal luck). Slow by design (6 x ``samples`` simulated
missions per UAV decision): for evaluations of a few hundred scenarios, not for flying.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uav_harvest.planners.greedy import GreedyBaseline
from uav_harvest.sim.maps import GridMap
from uav_harvest.sim.state import MissionBatch
from uav_harvest.sim.types import NUM_ACTIONS
from uav_harvest.sim.world import World, WorldConfig, mission_metrics

#: Mission seeds of the simulated copies start here: far from any scenario seed, so a copy never
#: draws the fading of a real mission it stands in for.
COPY_SEEDS = np.uint64(3 << 40)


@dataclass(frozen=True)
class RolloutConfig:
    samples: int = 4  # fading draws per candidate action
    max_copies: int = 6000  # simulated missions at once (bounds the memory)


class GreedyRollout:
    """Greedy improved by one step of rollout (module docstring); ``act`` as the baselines."""

    name = "greedy-rollout"
    description = "rollout over greedy (simulates every action with the LoS map: an oracle reference)"

    def __init__(self, grid_map: GridMap, los_table: np.ndarray | None = None, config: RolloutConfig | None = None,
                 world_config: WorldConfig | None = None) -> None:
        self.config = config or RolloutConfig()
        if self.config.samples < 1:
            raise ValueError(f"samples must be >= 1, got {self.config.samples}")
        self.greedy = GreedyBaseline(grid_map)
        # The copies fly under the rules of the real missions (e.g. without the low-battery return).
        self.world = World(grid_map, world_config, los_table)

    def act(self, state: MissionBatch) -> np.ndarray:
        chosen = self.greedy.act(state)
        for uav in range(state.uav_mask.shape[1]):
            deciding = np.flatnonzero(state.uav_active[:, uav])
            per_round = max(1, self.config.max_copies // (NUM_ACTIONS * self.config.samples))
            for start in range(0, len(deciding), per_round):
                missions = deciding[start:start + per_round]
                chosen[missions, uav] = self._best_actions(state, chosen, missions, uav)
        return chosen

    def action_values(self, state: MissionBatch, chosen: np.ndarray, missions: np.ndarray, uav: int) -> np.ndarray:
        """Mean final collection-ratio-and-landed, float [len(missions), 6], of ``uav`` taking each action
        now (the others ``chosen``) and greedy flying every UAV afterwards."""
        samples = self.config.samples
        copies = np.repeat(missions, NUM_ACTIONS * samples)
        first = chosen[copies].copy()
        first[:, uav] = np.tile(np.repeat(np.arange(NUM_ACTIONS), samples), len(missions))
        draw = np.tile(np.arange(samples, dtype=np.uint64), len(missions) * NUM_ACTIONS)
        # Common random numbers: a copy's fading depends on its draw and its mission, not on the action.
        self.world.set_state(state.select(copies), COPY_SEEDS + draw * np.uint64(1 << 20) + copies.astype(np.uint64))
        self.world.step(first)
        while not self.world.state.done.all():
            self.world.step(self.greedy.act(self.world.state))
        final = mission_metrics(self.world.state).collection_ratio_and_landed
        return final.reshape(len(missions), NUM_ACTIONS, samples).mean(axis=2)

    def _best_actions(self, state: MissionBatch, chosen: np.ndarray, missions: np.ndarray, uav: int) -> np.ndarray:
        values = self.action_values(state, chosen, missions, uav)
        rows = np.arange(len(missions))
        kept = chosen[missions, uav].astype(np.int64)
        best = values.argmax(axis=1)
        better = values[rows, best] > values[rows, kept] + 1e-9  # greedy's action unless strictly beaten
        return np.where(better, best, kept).astype(np.int8)
