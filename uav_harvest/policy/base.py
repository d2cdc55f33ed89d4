"""The policy protocol (paper §V-D, Eq. (44) for learned ones) and the baselines behind it.

A :class:`Policy` maps a :class:`~uav_harvest.sim.state.MissionBatch` to requested actions int8 [N, I]
(HOVER for UAVs that are not flying), ready for ``World.step``; the adapters here and in
:mod:`uav_harvest.policy.dqn` also answer for one UAV (``decide``: what a policy node asks, through
:mod:`uav_harvest.policy.per_uav`). :func:`flown_return_reserve` decides which low-battery return a mission
flies a policy with.
"""
from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from uav_harvest.errors import UserInputError
from uav_harvest.planners.greedy import GreedyBaseline, LosGreedyBaseline, RandomBaseline
from uav_harvest.planners.rollout import GreedyRollout
from uav_harvest.sim.maps import GridMap
from uav_harvest.sim.state import MissionBatch
from uav_harvest.sim.types import NUM_ACTIONS, action_bits

#: Names :func:`load_policy_spec` accepts besides paths, with what they are.
BASELINE_POLICIES = {
    "greedy": "greedy planner (shortest paths, no channel knowledge)",
    "greedy-los": "oracle greedy (knows LoS map)",
    "greedy-rollout": "rollout over greedy (simulates every action with the LoS map: an oracle reference)",
    "random": "uniformly random actions",
}

#: The Q-values of a decision by a policy that has none (a baseline): NaN float32 [6].
NO_Q_VALUES = np.full(NUM_ACTIONS, np.nan, dtype=np.float32)


@runtime_checkable
class Policy(Protocol):
    name: str  # short name: greedy, greedy-los, random, dqn
    description: str  # one line for humans (what it is, where it came from)

    def act(self, state: MissionBatch) -> np.ndarray:
        """Requested actions int8 [N, I] for every mission of ``state``; HOVER where a UAV is not flying."""
        ...


class BaselinePolicy:
    """A non-learned baseline (greedy, oracle greedy, random) behind the :class:`Policy` interface."""

    def __init__(self, name: str, description: str, baseline) -> None:
        self.name, self.description, self.baseline = name, description, baseline

    def act(self, state: MissionBatch) -> np.ndarray:
        return self.baseline.act(state)

    def decide(self, state: MissionBatch, uav_id: int, mission: int = 0) -> tuple[int, np.ndarray]:
        """(action of ``uav_id`` in ``mission``, :data:`NO_Q_VALUES`): the same as ``act(state)[mission, uav_id]``,
        through the planner's one-UAV plan where it has one (greedy: the team up to that UAV)."""
        if hasattr(self.baseline, "act_for"):
            return int(self.baseline.act_for(state, uav_id, mission)), NO_Q_VALUES
        return int(self.baseline.act(state)[mission, uav_id]), NO_Q_VALUES

    def act_with_equals(self, state: MissionBatch) -> tuple[np.ndarray, np.ndarray]:
        """(actions, bit mask uint8 of the actions as good as each one): the planner's own ties
        where it reports them (greedy), else only the action taken."""
        if hasattr(self.baseline, "act_with_equals"):
            return self.baseline.act_with_equals(state)
        actions = self.baseline.act(state)
        return actions, action_bits(actions)


#: ``--return-reserve`` / ``return_reserve`` value that switches the low-battery return off.
RETURN_OFF = -1


def check_return_reserve(requested: int | None) -> None:
    """``--return-reserve`` is spare steps >= 0, or -1 for off (None: not given)."""
    if requested is not None and requested < RETURN_OFF:
        raise UserInputError(f"--return-reserve must be >= 0 steps (or {RETURN_OFF}: off), got {requested}")


def flown_return_reserve(policy, requested: int | None) -> int | None:
    """The low-battery return reserve a mission flies ``policy`` with (None: no return): ``requested``
    (-1: off) when given, else the one the policy was trained with (baselines, or no policy: none)."""
    check_return_reserve(requested)
    if requested is not None:
        return None if requested == RETURN_OFF else int(requested)
    return getattr(policy, "return_reserve", None)


def baseline_policy(name: str, grid_map: GridMap, los_table: np.ndarray | None = None, seed: int = 0) -> BaselinePolicy:
    """``greedy``, ``greedy-los``, ``greedy-rollout`` or ``random`` (seeded) as a :class:`Policy`."""

    baseline: GreedyBaseline | LosGreedyBaseline | GreedyRollout | RandomBaseline
    if name == "greedy":
        baseline = GreedyBaseline(grid_map)
    elif name == "greedy-los":
        baseline = LosGreedyBaseline(grid_map, los_table)
    elif name == "greedy-rollout":
        baseline = GreedyRollout(grid_map, los_table)
    elif name == "random":
        baseline = RandomBaseline(seed)
    else:
        raise UserInputError(f"unknown baseline policy '{name}' (known: {', '.join(BASELINE_POLICIES)})")
    return BaselinePolicy(name, BASELINE_POLICIES[name], baseline)
