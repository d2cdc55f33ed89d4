"""Rollout over greedy: its action values are simulated outcomes, and with an exact model (no fading) it
never ends a mission worse than greedy (the policy improvement theorem)."""
from __future__ import annotations

import numpy as np
import pytest

from uav_harvest.planners.greedy import GreedyBaseline
from uav_harvest.planners.rollout import GreedyRollout, RolloutConfig
from uav_harvest.sim.channel import ChannelConfig
from uav_harvest.sim.maps import load_map
from uav_harvest.sim.scenario import ScenarioSpec, sample_scenarios
from uav_harvest.sim.shadowing import los_table
from uav_harvest.sim.world import World, WorldConfig, mission_metrics

MAP = load_map("manhattan32")
EXACT = WorldConfig(channel=ChannelConfig(fading=False))  # the copies then know the real outcome


@pytest.fixture(scope="module")
def table():
    return los_table(MAP)


def fly(policy, scenarios, table, config=EXACT) -> np.ndarray:
    """Final collection-ratio-and-landed per mission."""
    world = World(MAP, config, table)
    world.reset(scenarios)
    while not world.state.done.all():
        world.step(policy.act(world.state))
    return mission_metrics(world.state).collection_ratio_and_landed


def test_the_value_of_greedys_own_action_is_greedys_outcome(table):
    scenarios = sample_scenarios(MAP, ScenarioSpec(num_uavs=1, num_devices=5, flight_time=60), range(4))
    rollout = GreedyRollout(MAP, table, RolloutConfig(samples=2), EXACT)
    world = World(MAP, EXACT, table)
    state = world.reset(scenarios)
    greedy_actions = rollout.greedy.act(state)
    values = rollout.action_values(state, greedy_actions, np.arange(len(scenarios)), uav=0)
    assert values.shape == (len(scenarios), 6)
    assert ((values >= 0) & (values <= 1)).all()
    own = values[np.arange(len(scenarios)), greedy_actions[:, 0]]
    np.testing.assert_allclose(own, fly(GreedyBaseline(MAP), scenarios, table), atol=1e-12)


@pytest.mark.parametrize("uavs", [1, 2])
def test_with_an_exact_model_rollout_is_never_worse_than_greedy(table, uavs):
    # Short flights and many devices: greedy cannot collect everything, so there is room to improve.
    scenarios = sample_scenarios(MAP, ScenarioSpec(num_uavs=uavs, num_devices=8, flight_time=45), range(6))
    greedy = fly(GreedyBaseline(MAP), scenarios, table)
    improved = fly(GreedyRollout(MAP, table, RolloutConfig(samples=1), EXACT), scenarios, table)
    assert (improved >= greedy - 1e-9).all(), (improved, greedy)
    assert improved.sum() > greedy.sum()  # these scenarios do leave room


def test_the_real_fading_stays_hidden_from_the_copies(table):
    """With fading on, the copies draw their own: flying the same state twice decides the same way
    (a function of the state), whatever the real mission's seeds are."""
    scenarios = sample_scenarios(MAP, ScenarioSpec(num_uavs=2, num_devices=6, flight_time=50), range(3))
    rollout = GreedyRollout(MAP, table, RolloutConfig(samples=2))
    first, second = World(MAP, None, table), World(MAP, None, table)
    first.reset(scenarios)
    second.set_state(first.state.copy(), first.seeds + np.uint64(777))
    np.testing.assert_array_equal(rollout.act(first.state), rollout.act(second.state))


def test_samples_must_be_positive(table):
    with pytest.raises(ValueError, match="samples"):
        GreedyRollout(MAP, table, RolloutConfig(samples=0))
