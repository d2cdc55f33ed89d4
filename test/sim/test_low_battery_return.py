"""The optional low-battery return: a UAV left with just enough flight time to get home is flown home."""
from __future__ import annotations

import numpy as np
import pytest

from uav_harvest.evaluation.montecarlo import evaluate_policy
from uav_harvest.sim.maps import load_map
from uav_harvest.sim.rewards import RewardConfig
from uav_harvest.sim.safety import ReturnPlanner, SafetyReason, low_battery_overrides
from uav_harvest.sim.scenario import ScenarioSpec, batch_from_scenarios, sample_scenario
from uav_harvest.sim.types import Action, UavStatus
from uav_harvest.sim.world import World, WorldConfig

MAP = load_map("manhattan32")
PLANNER = ReturnPlanner(MAP)


class Hovering:
    """A policy that never turns back: without the return it crashes every mission."""

    def act(self, state):
        return np.full(state.uav_mask.shape, Action.HOVER, dtype=np.int8)


def a_cell_steps_from_home(steps: int) -> tuple[int, int]:
    cells = np.argwhere(MAP.flyable & (PLANNER.landing_distance == steps))
    return tuple(int(v) for v in cells[0])


@pytest.mark.parametrize("reserve", [0, 2])
def test_the_return_starts_exactly_when_the_flight_time_left_is_the_way_home_plus_landing_plus_reserve(reserve):
    cell = a_cell_steps_from_home(7)
    cells = np.array([[cell, cell]])
    active = np.array([[True, True]])
    requested = np.array([[Action.HOVER, Action.HOVER]], dtype=np.int8)
    just_enough = 7 + 1 + reserve
    flight_time_left = np.array([[just_enough, just_enough + 1]])
    actions, overridden = low_battery_overrides(PLANNER, cells, active, flight_time_left, requested, reserve)
    assert overridden.tolist() == [[True, False]]
    assert actions[0, 0] == PLANNER.action(cell) and actions[0, 0] != Action.HOVER
    assert actions[0, 1] == Action.HOVER


def test_inactive_uavs_are_left_alone_and_a_negative_reserve_is_refused():
    cell = a_cell_steps_from_home(3)
    actions, overridden = low_battery_overrides(PLANNER, np.array([[cell]]), np.array([[False]]), np.array([[1]]),
                                                np.array([[Action.HOVER]], dtype=np.int8), 0)
    assert not overridden.any() and actions[0, 0] == Action.HOVER
    with pytest.raises(ValueError, match="reserve"):
        low_battery_overrides(PLANNER, np.array([[cell]]), np.array([[True]]), np.array([[1]]),
                              np.array([[Action.HOVER]], dtype=np.int8), -1)


def test_a_policy_that_never_turns_back_lands_every_uav_with_the_return_and_none_without():
    plain = evaluate_policy(MAP, Hovering(), 20, seed=3).summary()
    guarded = evaluate_policy(MAP, Hovering(), 20, seed=3,
                              world_config=WorldConfig(return_reserve=0)).summary()
    assert plain["successful_landing"] == 0.0
    assert guarded["successful_landing"] == 1.0


def test_the_world_reports_the_return_as_its_own_reason_without_the_safety_penalty():
    cell = a_cell_steps_from_home(4)
    batch = batch_from_scenarios([sample_scenario(MAP, ScenarioSpec(num_uavs=1), 5)])
    batch.uav_cell[0, 0] = cell
    batch.flight_time_left[0, 0] = 4 + 1 + 1 + 1  # the way home, the landing, the reserve and one more
    world = World(MAP, WorldConfig(return_reserve=1))
    world.set_state(batch, np.array([5], dtype=np.uint64))
    reasons, rewards = [], []
    while not world.state.done.all():
        result = world.step(np.full((1, 1), Action.HOVER, dtype=np.int8))
        reasons.append(SafetyReason(int(result.reasons[0, 0])))
        rewards.append(float(result.rewards[0, 0]))
    assert world.state.uav_status[0, 0] == UavStatus.LANDED
    assert reasons[0] == SafetyReason.ACCEPTED  # one step more than the return needs: its own
    assert reasons[1:] == [SafetyReason.LOW_BATTERY] * 5  # 4 moves home and the landing
    # Not a rule rejection: no safety penalty, only the movement cost (and any data collected).
    assert all(reward >= RewardConfig().movement_penalty - 1e-9 for reward in rewards)
