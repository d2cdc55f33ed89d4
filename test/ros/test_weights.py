"""PolicyWeights messages <-> Q-networks: the payload is the core's policy file, refused for another map."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.errors import UserInputError  # noqa: E402
from uav_harvest.learning.checkpoint import save_policy  # noqa: E402
from uav_harvest.learning.config import ObservationConfig  # noqa: E402
from uav_harvest.learning.model import QNetwork  # noqa: E402
from uav_harvest.learning.observation import ObservationBuilder  # noqa: E402
from uav_harvest.policy import load_policy_spec  # noqa: E402
from uav_harvest.ros import topics  # noqa: E402
from uav_harvest.ros.weights import PAYLOAD_FORMAT, weights_from_msg, weights_to_msg  # noqa: E402
from uav_harvest.sim.maps import load_map  # noqa: E402
from uav_harvest.sim.scenario import ScenarioSpec, batch_from_scenarios, sample_scenario  # noqa: E402

MAP = load_map("manhattan32")


def network_for(grid_map, observation: ObservationConfig, seed: int) -> QNetwork:
    builder = ObservationBuilder(grid_map, observation)
    torch.manual_seed(seed)
    return QNetwork(builder.global_shape, builder.local_size)


def test_round_trip_rebuilds_the_same_network_and_the_payload_is_a_policy_file(tmp_path):
    # A non-default observation config must travel with the weights.
    observation = ObservationConfig(data_divisor=10.0, flight_time_map="active")
    network = network_for(MAP, observation, seed=3)
    message = weights_to_msg(network, MAP, observation, version=5, updates=1234)
    assert (message.version, message.updates, message.map_hash, message.format) == (5, 1234, MAP.content_hash,
                                                                                     PAYLOAD_FORMAT)
    received = weights_from_msg(message, MAP)
    assert (received.version, received.updates) == (5, 1234)
    assert received.info.observation.data_divisor == 10.0 and received.info.observation.flight_time_map == "active"
    original, rebuilt = network.state_dict(), received.network.state_dict()
    assert original.keys() == rebuilt.keys()
    assert all(torch.equal(original[name], rebuilt[name]) for name in original)

    # The payload saved as a file is a policy file the core loads like any other.
    path = tmp_path / "from_message.safetensors"
    path.write_bytes(message.payload.tobytes())
    reference = tmp_path / "reference.safetensors"
    save_policy(reference, network, MAP, observation)
    state = batch_from_scenarios([sample_scenario(MAP, ScenarioSpec(num_uavs=3, num_devices=6), 11)])
    actions, q_values = load_policy_spec(str(path), MAP).act_with_q_values(state)
    expected_actions, expected_q = load_policy_spec(str(reference), MAP).act_with_q_values(state)
    assert np.array_equal(actions, expected_actions) and np.array_equal(q_values, expected_q, equal_nan=True)
    assert received.info.return_reserve is None


def test_the_weights_say_which_low_battery_return_they_are_trained_with():
    network = network_for(MAP, ObservationConfig(), seed=2)
    message = weights_to_msg(network, MAP, ObservationConfig(), version=1, updates=10, return_reserve=2)
    assert weights_from_msg(message, MAP).info.return_reserve == 2


def test_weights_for_another_map_or_in_another_format_are_refused():
    urban = load_map("urban50")
    message = weights_to_msg(network_for(urban, ObservationConfig(), seed=0), urban, ObservationConfig(),
                             version=2, updates=10)
    with pytest.raises(UserInputError, match=r"version 2: weights for map hash .* map 'manhattan32'"):
        weights_from_msg(message, MAP)
    # The same bytes claiming this map's hash: the policy file's own metadata still refuses them.
    message.map_hash = MAP.content_hash
    with pytest.raises(UserInputError, match=r"PolicyWeights version 2: trained on map 'urban50'") as error:
        weights_from_msg(message, MAP)
    assert "/tmp" not in str(error.value) and "shm" not in str(error.value)  # no temporary path in the message
    message.format = "pickle"
    with pytest.raises(UserInputError, match="format 'pickle'"):
        weights_from_msg(message, MAP)


def test_damaged_payload_is_refused_in_one_message():
    message = weights_to_msg(network_for(MAP, ObservationConfig(), seed=1), MAP, ObservationConfig(),
                             version=1, updates=1)
    message.payload = message.payload[: len(message.payload) // 2]
    with pytest.raises(UserInputError, match="PolicyWeights version 1: not a readable safetensors policy file"):
        weights_from_msg(message, MAP)


def test_the_weights_topic_is_one_latched_root_topic_for_every_sim():
    spec = topics.POLICY_WEIGHTS
    assert spec.topic() == spec.topic(sim_namespace="/sim3") == "/learner/policy_weights"
    assert spec.qos_spec.reliable and spec.qos_spec.transient_local and spec.qos_spec.depth == 1
    assert spec.msg_type is msgs.PolicyWeights
    assert spec not in topics.RECORDED  # megabytes per version: the run folder keeps the weights
    assert any(row["name"] == spec.name for row in topics.topic_table())
