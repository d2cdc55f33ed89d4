"""The policy node's kinds (uav_harvest.policy.per_uav, as the node builds them), without ROS processes."""
from __future__ import annotations

import math

import numpy as np
import pytest
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.errors import UserInputError  # noqa: E402
from uav_harvest.learning.config import ObservationConfig  # noqa: E402
from uav_harvest.nodes.policy import BACKENDS  # noqa: E402
from uav_harvest.nodes.runtime import uav_id_from_namespace  # noqa: E402
from uav_harvest.planners.greedy import GreedyBaseline  # noqa: E402
from uav_harvest.policy import dqn_policy_from_network  # noqa: E402
from uav_harvest.policy.per_uav import UAV_POLICIES, DqnUavPolicy, mission_rng, random_action  # noqa: E402
from uav_harvest.ros import convert  # noqa: E402
from uav_harvest.ros.weights import onnx_weights_from_msg, onnx_weights_to_msg, weights_to_msg  # noqa: E402
from uav_harvest.sim.maps import load_map  # noqa: E402
from uav_harvest.sim.scenario import ScenarioSpec, batch_from_scenarios, sample_scenario  # noqa: E402
from uav_harvest.sim.types import NUM_ACTIONS  # noqa: E402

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


def test_dqn_flies_the_shipped_policy_and_is_refused_clearly_on_a_map_without_one(unshipped_map):
    policy = BACKENDS["dqn"](seed=0, checkpoint="")  # manhattan32, the default map: its shipped policy
    assert (policy.kind, policy.ready, policy.grid_map.name) == ("dqn", True, "manhattan32")
    with pytest.raises(UserInputError, match="no policy is shipped for map 'my-city'"):
        BACKENDS["dqn"](seed=0, checkpoint="", map=str(unshipped_map))


@pytest.mark.parametrize("namespace, uav", [("/uav3", 3), ("/sim1/uav12", 12), ("/", None), ("/uavx", None)])
def test_uav_id_from_namespace(namespace, uav):
    assert uav_id_from_namespace(namespace) == uav


def test_the_node_builds_every_kind_of_the_policy_layer():
    assert set(BACKENDS) == set(UAV_POLICIES)
    for kind in ("random", "greedy", "adversarial"):
        policy = BACKENDS[kind](seed=1)
        assert (policy.kind, policy.version, policy.ready) == (kind, 0, True)


@pytest.fixture()
def torch_settings():
    """A dqn policy sets torch's threads and oneDNN for its process: put them back for the other tests."""
    torch = pytest.importorskip("torch")
    threads, mkldnn = torch.get_num_threads(), torch.backends.mkldnn.enabled
    yield torch
    torch.set_num_threads(threads)
    torch.backends.mkldnn.enabled = mkldnn


def learner_weights(torch, seed: int, version: int, updates: int):
    from uav_harvest.learning.model import QNetwork
    from uav_harvest.learning.observation import ObservationBuilder

    builder = ObservationBuilder(MAP, ObservationConfig())
    torch.manual_seed(seed)
    network = QNetwork(builder.global_shape, builder.local_size)
    message = onnx_weights_to_msg(weights_to_msg(network, MAP, ObservationConfig(), version=version, updates=updates))
    return network, onnx_weights_from_msg(message, MAP)


class Log:
    def __init__(self) -> None:
        self.lines: list[str] = []

    def info(self, text: str) -> None:
        self.lines.append(text)

    warning = error = info


def test_dqn_waits_for_weights_swaps_versions_and_decides_like_the_batched_policy(torch_settings):
    scenario, message = description(8)
    state = batch_from_scenarios([scenario])
    log = Log()
    policy = DqnUavPolicy(map=MAP.name, wait_for_weights=True, logger=log)
    policy.start_mission(message)
    assert not policy.ready and policy.version == 0
    first_network, first = learner_weights(torch_settings, seed=1, version=3, updates=30)
    assert policy.wants(3, 30)
    assert policy.swap_in(first.policy, first.version, first.updates) is True
    assert policy.ready and policy.version == 3 and not policy.wants(3, 30)
    # The same network as the evaluator's batched policy: the same greedy action and Q-values per UAV.
    actions, q_values = dqn_policy_from_network(first_network, MAP, ObservationConfig()).act_with_q_values(state)
    for uav in range(scenario.num_uavs):
        action, q = policy.decide(state, uav)
        assert action == actions[0, uav]
        np.testing.assert_allclose(q, q_values[0, uav], rtol=1e-5, atol=1e-6)
    _, second = learner_weights(torch_settings, seed=2, version=4, updates=40)
    assert policy.swap_in(second.policy, 4, 40) is False  # not the first: no retry needed
    assert policy.version == 4
    policy.refuse(5, 50, UserInputError("weights for another map"))
    assert not policy.wants(5, 50)
    assert log.lines == ["policy version 3 (30 updates)", "policy version 4 (40 updates)",
                         "weights refused: weights for another map"]


def test_dqn_softmax_exploration_is_keyed_like_the_random_kind(torch_settings):
    from uav_harvest.learning.ddqn import sample_categorical, softmax_policy

    scenario, message = description(9)
    state = batch_from_scenarios([scenario])
    state.step[:] = 5
    _, weights = learner_weights(torch_settings, seed=3, version=0, updates=0)
    draws = []
    for _ in range(2):
        policy = DqnUavPolicy(map=MAP.name, wait_for_weights=True, softmax_temperature=2.0, seed=11)
        policy.start_mission(message)
        policy.swap_in(weights.policy, 0, 0)
        draws.append([policy.decide(state, uav)[0] for uav in range(scenario.num_uavs)])
    assert draws[0] == draws[1]
    for uav in range(scenario.num_uavs):
        _, q = policy.decide(state, uav)
        probabilities = softmax_policy(torch_settings.from_numpy(q[None]), 2.0).numpy()
        expected = sample_categorical(probabilities, mission_rng(11, scenario.seed, uav, 5))[0]
        assert draws[0][uav] == expected


def test_dqn_refuses_a_mission_on_another_map(torch_settings):
    policy = DqnUavPolicy(map=MAP.name, wait_for_weights=True)
    urban = load_map("urban50")
    scenario = sample_scenario(urban, ScenarioSpec(num_uavs=2), 1)
    with pytest.raises(UserInputError, match="set parameter map"):
        policy.start_mission(convert.mission_description_to_msg(urban, "u1", scenario))
