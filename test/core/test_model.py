"""The Q-network: exact parameter counts of the paper, shapes, and the Table 2 FLOP counting."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from learning_helpers import all_agents, random_batch

from uav_harvest.core.maps import load_map
from uav_harvest.core.model import (
    CpuPolicy,
    QNetwork,
    ScalarQNetwork,
    SingleMapQNetwork,
    count_parameters,
    global_map_shape,
    inference_flops,
    q_network_for_map,
    table2_variants,
)
from uav_harvest.core.observation import ObservationBuilder


@pytest.mark.parametrize(("name", "expected"), [("manhattan32", 1_175_302), ("urban50", 978_694)])
def test_parameter_count_is_the_papers(name, expected):
    grid_map = load_map(name)
    network = q_network_for_map((grid_map.width, grid_map.height), grid_map.global_pool, grid_map.local_size)
    assert count_parameters(network) == expected


def test_global_map_shape_is_floor_of_centered_over_pool():
    assert global_map_shape((32, 32), 3) == (21, 21)
    assert global_map_shape((50, 50), 5) == (19, 19)


def test_forward_on_built_observations():
    grid_map = load_map("manhattan32")
    builder = ObservationBuilder(grid_map)
    batch = random_batch(np.random.default_rng(0), grid_map, num_missions=3)
    observation = builder.build(batch, all_agents(batch))
    network = QNetwork(builder.global_shape, builder.local_size)
    q = network(*observation.to_torch())
    assert q.shape == (len(observation), 6) and q.dtype == torch.float32


def test_flops_follow_two_per_multiply_add():
    """A lone Linear(4 -> 3) on one input is 12 multiply-adds = 24 FLOPs."""
    layer = torch.nn.Linear(4, 3)
    assert inference_flops(layer, (torch.zeros(1, 4),)) == 24


def test_table2_variants_shapes_and_ordering():
    variants = table2_variants((32, 32), 3)
    assert isinstance(variants["none"], SingleMapQNetwork) and variants["none"].map_shape == (32, 32)
    assert variants["centered"].map_shape == (63, 63)
    flops = {name: inference_flops(module, module.example_inputs()) for name, module in variants.items()}
    # Centering costs most, global-local least (the paper's Table 2 ordering).
    assert flops["centered"] > flops["none"] > flops["global_local"]


def test_scalar_network_outputs_six_q_values():
    network = ScalarQNetwork(45)
    assert network(*network.example_inputs(5)).shape == (5, 6)


def test_too_small_map_is_refused():
    with pytest.raises(ValueError, match="too small"):
        QNetwork((8, 8), 17)


def test_cpu_policy_matches_the_network():
    network = q_network_for_map((32, 32), 3)
    inputs = tuple(torch.rand_like(x) for x in network.example_inputs(4))
    policy = CpuPolicy(network)
    with torch.inference_mode():
        expected = network(*inputs)
    torch.testing.assert_close(policy.q_values(*inputs), expected, rtol=1e-4, atol=1e-5)
    assert torch.equal(policy(*inputs), expected.argmax(dim=1))
    assert torch.backends.mkldnn.enabled  # the switch is restored after the call


def test_int8_cpu_policy_stays_close_to_float32_and_copies_the_weights():
    torch.manual_seed(0)
    network = q_network_for_map((32, 32), 3)
    inputs = tuple(torch.rand_like(x) for x in network.example_inputs(64))
    int8 = CpuPolicy(network, precision="int8")
    with torch.inference_mode():
        expected = network(*inputs)
    q = int8.q_values(*inputs)
    scale = expected.abs().max().item()
    assert (q - expected).abs().max().item() <= 0.02 * scale
    assert (int8(*inputs) == expected.argmax(dim=1)).float().mean().item() >= 0.9
    with torch.no_grad():
        for parameter in network.parameters():
            parameter.zero_()
    torch.testing.assert_close(int8.q_values(*inputs), q)  # a frozen copy: later changes are not seen
    with pytest.raises(ValueError, match="precision"):
        CpuPolicy(network, precision="fp16")


def test_a_dqn_policy_with_a_precision_decides_small_batches_through_its_cpu_policy():
    from uav_harvest.core.policies import DqnPolicy

    grid_map = load_map("manhattan32")
    builder = ObservationBuilder(grid_map)
    torch.manual_seed(1)
    network = QNetwork(builder.global_shape, builder.local_size).eval()
    state = random_batch(np.random.default_rng(0), grid_map, 2)
    agents = all_agents(state)[:3]
    eager = DqnPolicy(network, builder).q_values_of(state, agents)
    frozen = DqnPolicy(network, builder, precision="fp32")
    assert frozen.small_batch is not None and frozen.small_batch.precision == "fp32"
    np.testing.assert_allclose(frozen.q_values_of(state, agents), eager, rtol=1e-4, atol=1e-5)
