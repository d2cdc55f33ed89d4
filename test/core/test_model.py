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


def test_cpu_policy_matches_the_network_for_any_batch_and_leaves_it_as_it_was():
    network = q_network_for_map((32, 32), 3).train()
    policy = CpuPolicy(network)
    assert network.training  # exported from a copy: a learner's live network keeps its mode
    for batch in (1, 4):
        inputs = tuple(torch.rand_like(x) for x in network.example_inputs(batch))
        with torch.inference_mode():
            expected = network(*inputs).numpy()
        arrays = [x.numpy() for x in inputs]
        q = policy.q_values(*arrays)
        assert q.shape == (batch, 6) and q.dtype == np.float32
        np.testing.assert_allclose(q, expected, rtol=1e-4, atol=1e-5)
        np.testing.assert_array_equal(policy(*arrays), expected.argmax(axis=1))
        np.testing.assert_array_equal(policy.q_values(*inputs), q)  # tensors are taken too


def test_cpu_policy_runs_the_scalar_network():
    network = ScalarQNetwork(45).eval()
    values = torch.rand(3, 45)
    with torch.inference_mode():
        expected = network(values).numpy()
    np.testing.assert_allclose(CpuPolicy(network).q_values(values.numpy()), expected, rtol=1e-4, atol=1e-5)


def test_int8_cpu_policy_stays_close_to_float32_and_copies_the_weights():
    torch.manual_seed(0)
    network = q_network_for_map((32, 32), 3)
    inputs = tuple(torch.rand_like(x).numpy() for x in network.example_inputs(64))
    int8 = CpuPolicy(network, precision="int8")
    with torch.inference_mode():
        expected = network(*(torch.from_numpy(x) for x in inputs)).numpy()
    q = int8.q_values(*inputs)
    scale = np.abs(expected).max()
    assert 0 < np.abs(q - expected).max() <= 0.02 * scale  # quantized: close, not equal
    assert (int8(*inputs) == expected.argmax(axis=1)).mean() >= 0.9
    with torch.no_grad():
        for parameter in network.parameters():
            parameter.zero_()
    np.testing.assert_array_equal(int8.q_values(*inputs), q)  # a copy: later changes are not seen
    with pytest.raises(ValueError, match="precision"):
        CpuPolicy(network, precision="fp16")
    with pytest.raises(ValueError, match="threads"):
        CpuPolicy(network, threads=0)


def test_int8_quantizes_the_dense_layers_only():
    import onnx

    from uav_harvest.core.model import export_onnx, quantize_dense_layers

    network = q_network_for_map((32, 32), 3)
    float_ops = [node.op_type for node in onnx.load_from_string(export_onnx(network)).graph.node]
    int8_ops = [node.op_type for node in onnx.load_from_string(quantize_dense_layers(export_onnx(network))).graph.node]
    assert float_ops.count("Conv") == 4 and float_ops.count("Gemm") == 4
    assert int8_ops.count("Conv") == 4 and int8_ops.count("MatMulInteger") == 4 and "Gemm" not in int8_ops


def test_int8_first_quantizes_the_first_dense_layer_only():
    import onnx

    from uav_harvest.core.model import export_onnx, quantize_dense_layers

    network = q_network_for_map((32, 32), 3)
    ops = [node.op_type for node in onnx.load_from_string(quantize_dense_layers(export_onnx(network), first_only=True)).graph.node]
    assert ops.count("Conv") == 4 and ops.count("MatMulInteger") == 1 and ops.count("MatMul") == 3


def trained_like_network(builder: ObservationBuilder) -> QNetwork:
    """Random weights with the trait of trained Q-values that int8 weights in the later layers trip on: a
    large value shared by every action (one common row in the last layer) over small advantages."""
    torch.manual_seed(3)
    network = QNetwork(builder.global_shape, builder.local_size).eval()
    with torch.no_grad():
        last = network.head[-1]
        last.weight.add_(100 * last.weight.std() * torch.randn(1, last.in_features))
    return network


def test_int8_first_keeps_the_greedy_actions_of_a_trained_like_network_where_int8_does_not():
    grid_map = load_map("manhattan32")
    builder = ObservationBuilder(grid_map)
    network = trained_like_network(builder)
    state = random_batch(np.random.default_rng(0), grid_map, 100)
    inputs = builder.build(state, all_agents(state)).to_numpy()
    with torch.inference_mode():
        expected = network(*(torch.from_numpy(x) for x in inputs)).numpy()
    first, every = (CpuPolicy(network, precision=p).q_values(*inputs) for p in ("int8_first", "int8"))
    first_error, every_error = np.abs(first - expected).max(), np.abs(every - expected).max()
    assert 0 < first_error <= 0.02 * np.abs(expected).max() and first_error < every_error
    np.testing.assert_array_equal(first.argmax(axis=1), expected.argmax(axis=1))
    assert (every.argmax(axis=1) == expected.argmax(axis=1)).mean() < 0.5  # the near ties int8 flips


def test_int8_first_cpu_policy_stays_close_to_float32_for_any_batch():
    torch.manual_seed(0)
    network = q_network_for_map((32, 32), 3)
    for batch in (1, 64):
        inputs = tuple(torch.rand_like(x).numpy() for x in network.example_inputs(batch))
        with torch.inference_mode():
            expected = network(*(torch.from_numpy(x) for x in inputs)).numpy()
        policy = CpuPolicy(network, precision="int8_first")
        q = policy.q_values(*inputs)
        assert q.shape == (batch, 6) and q.dtype == np.float32
        assert 0 < np.abs(q - expected).max() <= 0.01 * np.abs(expected).max()
        assert (policy(*inputs) == expected.argmax(axis=1)).mean() >= 0.95


def test_a_dqn_policy_with_a_precision_decides_small_batches_through_its_cpu_policy():
    from uav_harvest.core.policies import DqnPolicy

    grid_map = load_map("manhattan32")
    builder = ObservationBuilder(grid_map)
    torch.manual_seed(1)
    network = QNetwork(builder.global_shape, builder.local_size).eval()
    state = random_batch(np.random.default_rng(0), grid_map, 2)
    agents = all_agents(state)[:3]
    eager = DqnPolicy(network, builder).q_values_of(state, agents)
    exported = DqnPolicy(network, builder, precision="fp32")
    assert exported.small_batch is not None and exported.small_batch.precision == "fp32"
    np.testing.assert_allclose(exported.q_values_of(state, agents), eager, rtol=1e-4, atol=1e-5)
    assert DqnPolicy(network, builder).small_batch is None  # without a precision: the network as is
