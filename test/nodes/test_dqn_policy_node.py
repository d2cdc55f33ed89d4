"""The dqn policy node as a real process: the same decisions as the core policy, learner weights swapped
in between decisions, another map's policy refused at start."""
from __future__ import annotations

import math
import os

import numpy as np
import pytest
import torch
from support.ros import Peer, msgs  # noqa: F401  (skips without the ROS wheels)
from support.torch_free import torch_free_environment  # noqa: E402

from uav_harvest.learning.checkpoint import save_policy  # noqa: E402
from uav_harvest.learning.config import ObservationConfig  # noqa: E402
from uav_harvest.learning.model import QNetwork  # noqa: E402
from uav_harvest.learning.observation import ObservationBuilder  # noqa: E402
from uav_harvest.policy import dqn_policy_from_network, load_policy_spec  # noqa: E402
from uav_harvest.policy.onnx_file import export_onnx_policy  # noqa: E402
from uav_harvest.ros import convert, topics  # noqa: E402
from uav_harvest.ros.processes import ProcessGroup  # noqa: E402
from uav_harvest.ros.weights import onnx_weights_to_msg, weights_to_msg  # noqa: E402
from uav_harvest.sim.maps import load_map  # noqa: E402
from uav_harvest.sim.scenario import ScenarioSpec, batch_from_scenarios, sample_scenario  # noqa: E402

pytestmark = pytest.mark.ros

MAP = load_map("manhattan32")
START_TIMEOUT_S = 60.0
ANSWER_TIMEOUT_S = 30.0


def network_for(grid_map, seed: int, observation: ObservationConfig | None = None) -> QNetwork:
    builder = ObservationBuilder(grid_map, observation or ObservationConfig())
    torch.manual_seed(seed)
    return QNetwork(builder.global_shape, builder.local_size)




@pytest.fixture()
def peer():
    node = Peer("dqn_test_peer")
    yield node
    node.close()


def mission(seed: int, steps: int = 1):
    """(description, [WorldState of steps 0.. with the UAVs moved], MissionBatch of each) of a 3-UAV mission."""
    scenario = sample_scenario(MAP, ScenarioSpec(num_uavs=3, num_devices=6), seed)
    mission_id = f"dqn-test-{seed}"
    description = convert.mission_description_to_msg(MAP, mission_id, scenario)
    batches, states = [], []
    for step in range(steps):
        batch = batch_from_scenarios([scenario])
        batch.step[:] = step
        batch.flight_time_left[:] -= step
        batches.append(batch)
        states.append(convert.world_state_to_msg(batch, 0, mission_id, MAP.cell_size))
    return description, states, batches


class Graph:
    """Publishers of what world_sim sends a policy, and the requests of one UAV."""

    def __init__(self, peer: Peer, uav: int) -> None:
        node = peer.node
        self.mission_pub = node.create_publisher(topics.MISSION.msg_type, topics.MISSION.topic(), topics.MISSION.qos())
        self.state_pub = node.create_publisher(topics.WORLD_STATE.msg_type, topics.WORLD_STATE.topic(),
                                               topics.WORLD_STATE.qos())
        onnx_spec = topics.POLICY_WEIGHTS_ONNX  # what a torch-free policy node reads
        self.weights_pub = node.create_publisher(onnx_spec.msg_type, onnx_spec.topic(), onnx_spec.qos())
        self.requests: list = []
        node.create_subscription(topics.ACTION_REQUEST.msg_type, topics.action_request_topic(uav),
                                 self.requests.append, topics.ACTION_REQUEST.qos())


@pytest.mark.parametrize("precision", ["fp32", "int8", "int8_first", "int8_block"])
def test_dqn_node_answers_like_the_core_policy_from_a_policy_file(tmp_path, peer, precision):
    """The node decides like the core policy of the same precision for its one UAV (the quantized
    precisions, int8_block the node's default, quantize dense weights: the same network in both)."""
    path = tmp_path / "policy.safetensors"
    save_policy(path, network_for(MAP, seed=4), MAP, ObservationConfig())
    export_onnx_policy(path)  # what the node flies: the policy.onnx beside it
    description, [state], [batch] = mission(seed=21)
    core = load_policy_spec(str(path.with_suffix(".onnx")), MAP, precision=precision)
    expected_q = core.q_values_of(batch, np.array([[0, 1]]))[0]
    graph = Graph(peer, uav=1)
    with ProcessGroup() as group:
        policy = group.start("policy", namespace="/uav1", parameters={
            "kind": "dqn", "checkpoint": str(path), "map": MAP.name, "precision": precision})
        policy.wait_for("is up", START_TIMEOUT_S)
        graph.mission_pub.publish(description)
        graph.state_pub.publish(state)
        assert peer.spin_until(lambda: graph.requests, ANSWER_TIMEOUT_S), policy.output()
        codes = group.terminate_all()
    assert set(codes.values()) == {0}, policy.output()
    [request] = graph.requests
    assert (request.mission_id, request.step, request.uav_id) == (description.mission_id, 0, 1)
    assert (request.policy_kind, request.policy_version) == ("dqn", 0)
    assert request.action == expected_q.argmax()
    # The node runs one agent per forward pass without oneDNN: the same network, float rounding apart.
    np.testing.assert_allclose(request.q_values, expected_q, rtol=1e-5, atol=1e-6)
    assert "policy version 0" in policy.output()
    # The precision checked at loading, as the core policy's (the same weights, probe and CPU).
    assert f"policy version 0 decides in {core.small_batch.summary()}" in policy.output()


def onnx_weights(network, grid_map, version: int, updates: int):
    """What the learner publishes on /learner/policy_weights_onnx for ``network``."""
    return onnx_weights_to_msg(weights_to_msg(network, grid_map, ObservationConfig(), version=version, updates=updates))


def test_dqn_node_waits_for_the_learner_and_swaps_versions_between_decisions(peer, tmp_path):
    """A node in which torch cannot be imported swaps the learner's ONNX versions in between decisions."""
    env = torch_free_environment(tmp_path / "no_torch")
    description, states, batches = mission(seed=22, steps=2)
    networks = {3: network_for(MAP, seed=5), 4: network_for(MAP, seed=6)}
    expected = {version: dqn_policy_from_network(network, MAP, ObservationConfig()).act_with_q_values(batch)
                for (version, network), batch in zip(networks.items(), batches)}
    graph = Graph(peer, uav=0)
    with ProcessGroup() as group:
        policy = group.start("policy", namespace="/uav0", env={**os.environ, **env}, parameters={
            "kind": "dqn", "wait_for_weights": True, "map": MAP.name})
        policy.wait_for("waiting for the learner's weights", START_TIMEOUT_S)
        policy.wait_for("is up", START_TIMEOUT_S)
        graph.mission_pub.publish(description)
        graph.state_pub.publish(states[0])
        peer.spin_for(1.5)
        assert graph.requests == []  # no network yet: no answer (the safety controller's timeout applies)

        # The first version arrives: the waiting state is answered with it.
        graph.weights_pub.publish(onnx_weights(networks[3], MAP, version=3, updates=30))
        assert peer.spin_until(lambda: graph.requests, ANSWER_TIMEOUT_S), policy.output()
        policy.wait_for(r"policy version 3 \(30 updates\)", ANSWER_TIMEOUT_S)

        # A new version, then the next step: decided by the new network only.
        graph.weights_pub.publish(onnx_weights(networks[4], MAP, version=4, updates=40))
        policy.wait_for(r"policy version 4 \(40 updates\)", ANSWER_TIMEOUT_S)
        graph.state_pub.publish(states[1])
        assert peer.spin_until(lambda: len(graph.requests) == 2, ANSWER_TIMEOUT_S), policy.output()
        # Weights for another map are refused with one line and change nothing.
        urban = load_map("urban50")
        graph.weights_pub.publish(onnx_weights(network_for(urban, seed=0), urban, version=5, updates=50))
        policy.wait_for("weights refused: PolicyWeights version 5: weights for map hash", ANSWER_TIMEOUT_S)
        codes = group.terminate_all()
    assert set(codes.values()) == {0}, policy.output()
    for request, (version, (actions, q_values)) in zip(graph.requests, expected.items()):
        assert (request.policy_kind, request.policy_version) == ("dqn", version)
        assert request.action == actions[0, 0]
        np.testing.assert_allclose(request.q_values, q_values[0, 0], rtol=1e-5, atol=1e-6)
        assert not any(math.isnan(v) for v in request.q_values)
    assert policy.output().count("policy version 3") == 1  # logged once per version


def test_a_policy_file_for_another_map_is_refused_at_start(tmp_path, unshipped_map):
    urban = load_map("urban50")
    path = tmp_path / "urban50.safetensors"
    save_policy(path, network_for(urban, seed=0), urban, ObservationConfig())
    export_onnx_policy(path)
    with ProcessGroup() as group:
        wrong_map = group.start("policy", namespace="/uav0", parameters={
            "kind": "dqn", "checkpoint": str(path), "map": MAP.name})
        no_policy = group.start("policy", namespace="/uav1", parameters={"kind": "dqn", "map": str(unshipped_map)})
        codes = [process.wait(timeout=START_TIMEOUT_S) for process in (wrong_map, no_policy)]
    assert codes == [2, 2]
    output = wrong_map.output()
    assert "trained on map 'urban50'" in output and "not on map 'manhattan32'" in output
    assert "no policy is shipped for map 'my-city'" in no_policy.output()
    assert "Traceback" not in output + no_policy.output()
