"""The policy node's pluggable backends, without ROS processes."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ros_support import msgs  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.planners.greedy import GreedyBaseline  # noqa: E402
from uav_harvest.sim.maps import load_map  # noqa: E402
from uav_harvest.sim.scenario import ScenarioSpec, batch_from_scenarios, sample_scenario  # noqa: E402
from uav_harvest.sim.types import NUM_ACTIONS  # noqa: E402
from uav_harvest.errors import UserInputError  # noqa: E402
from uav_harvest.nodes.policy import BACKENDS, random_action, uav_id_from_namespace  # noqa: E402
from uav_harvest.ros import convert  # noqa: E402

MAP = load_map("manhattan32")


def description(seed: int, num_uavs: int = 3):
    scenario = sample_scenario(MAP, ScenarioSpec(num_uavs=num_uavs), seed)
    return scenario, convert.mission_description_to_msg(MAP, f"m{seed}", scenario)


def test_random_actions_are_a_function_of_seed_mission_uav_and_step():
    draws = [random_action(1, 2, 0, step) for step in range(600)]
    assert draws == [random_action(1, 2, 0, step) for step in range(600)]
    counts = np.bincount(draws, minlength=NUM_ACTIONS)
    assert counts.size == NUM_ACTIONS and (counts > 60).all()  # every action, roughly uniform
    for other in ((9, 2, 0), (1, 9, 0), (1, 2, 1)):
        assert [random_action(*other, step) for step in range(600)] != draws


def test_random_backend_uses_the_mission_seed():
    scenario, message = description(5)
    backend = BACKENDS["random"](seed=4)
    backend.start_mission(message)
    state = batch_from_scenarios([scenario])
    state.step[:] = 7
    action, q_values = backend.decide(state, 2)
    assert action == random_action(4, scenario.seed, 2, 7)
    assert q_values.shape == (6,) and all(math.isnan(v) for v in q_values)
    assert (backend.kind, backend.version) == ("random", 0)


def test_greedy_backend_sends_its_uavs_share_of_the_team_plan():
    scenario, message = description(6)
    backend = BACKENDS["greedy"]()
    backend.start_mission(message)
    state = batch_from_scenarios([scenario])
    plan = GreedyBaseline(MAP).act(state)
    assert [backend.decide(state, uav)[0] for uav in range(scenario.num_uavs)] == plan[0].tolist()


def test_dqn_is_refused_clearly_until_it_exists():
    with pytest.raises(UserInputError, match="dqn"):
        BACKENDS["dqn"](seed=0, checkpoint="")


@pytest.mark.parametrize("namespace, uav", [("/uav3", 3), ("/sim1/uav12", 12), ("/", None), ("/uavx", None)])
def test_uav_id_from_namespace(namespace, uav):
    assert uav_id_from_namespace(namespace) == uav
