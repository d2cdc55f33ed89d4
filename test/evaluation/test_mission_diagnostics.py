"""Mission diagnostics: early landings, idle stretches, discounted returns of a policy's missions."""
from __future__ import annotations

import numpy as np
import pytest

from uav_harvest.evaluation.diagnostics import diagnose
from uav_harvest.evaluation.montecarlo import evaluate_policy
from uav_harvest.planners.greedy import GreedyBaseline
from uav_harvest.sim.maps import load_map
from uav_harvest.sim.scenario import ScenarioSpec, sample_scenario
from uav_harvest.sim.types import Action
from uav_harvest.sim.world import World, WorldConfig

MAP = load_map("manhattan32")
SPEC = ScenarioSpec(num_uavs=1, flight_time=60)


class Constant:
    """Every UAV requests the same action at every step."""

    name = "constant"

    def __init__(self, action: Action) -> None:
        self.action = action

    def act(self, state):
        return np.full(state.uav_mask.shape, self.action, dtype=np.int8)


def scenarios(count: int, spec: ScenarioSpec = SPEC):
    return [sample_scenario(MAP, spec, seed) for seed in range(count)]


def test_landing_at_once_is_an_early_landing_and_hovering_is_idle():
    landing = diagnose(World(MAP), Constant(Action.LAND), scenarios(4))
    assert landing.early_landing == 1.0 and landing.idle_stretch == 0.0 and landing.steps_airborne == 1.0
    # Hovering at the start cell: idle for good; with the low-battery return it is flown home (it is
    # already there, so it lands) instead of running dry, and that is no early landing.
    far = [list(max(np.argwhere(MAP.device_cells), key=lambda cell: cell[0] - cell[1]))]  # from L in the north-west
    out_of_reach = ScenarioSpec(num_uavs=1, flight_time=60, device_cells=far, device_data=10.0)
    hovering = diagnose(World(MAP, WorldConfig(return_reserve=1)), Constant(Action.HOVER), scenarios(4, out_of_reach))
    assert hovering.idle_stretch == 1.0 and hovering.flown_home == 1.0 and hovering.early_landing == 0.0
    assert hovering.steps_airborne == pytest.approx(60 - 2, abs=1)  # lands with 1 + reserve steps left


def test_undiscounted_return_and_collection_match_the_monte_carlo_evaluation():
    policy = GreedyBaseline(MAP)
    found = diagnose(World(MAP), policy, scenarios(6, ScenarioSpec(num_uavs=1)))
    evaluated = evaluate_policy(MAP, policy, 6, seed=0, spec=ScenarioSpec(num_uavs=1))
    assert found.discounted_return[1.0] == pytest.approx(evaluated.mean("episode_return"))
    assert found.collection_ratio == pytest.approx(evaluated.mean("collection_ratio"))
    # Rewards are mostly collected data (positive): discounting shrinks the sum.
    assert found.discounted_return[0.95] < found.discounted_return[0.99] < found.discounted_return[1.0]
    assert found.early_landing < 0.5 and found.missions == 6 and found.uavs == 6


def test_no_scenarios_is_an_error():
    with pytest.raises(ValueError, match="no scenarios"):
        diagnose(World(MAP), Constant(Action.HOVER), [])


def test_batches_give_the_same_numbers_as_one_batch():
    policy, chosen = GreedyBaseline(MAP), scenarios(5, ScenarioSpec())
    assert diagnose(World(MAP), policy, chosen, missions_per_batch=2) == diagnose(World(MAP), policy, chosen)
