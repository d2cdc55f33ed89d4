"""The Q-network: exact parameter counts of the paper, shapes, the Table 2 FLOP counting, and its
ONNX Runtime policy in every precision (checked, on any CPU)."""
from __future__ import annotations

import logging

import numpy as np
import pytest
import torch
from support.learning import all_agents, random_batch

from uav_harvest.learning.model import (
    QNetwork,
    ScalarQNetwork,
    SingleMapQNetwork,
    count_parameters,
    global_map_shape,
    inference_flops,
    q_network_for_map,
    table2_variants,
)
from uav_harvest.learning.observation import ObservationBuilder
from uav_harvest.policy import probe_inputs
from uav_harvest.policy.onnx_runtime import (
    MIN_ACTION_AGREEMENT,
    CpuFeatures,
    CpuPolicy,
    cpu_features,
    int8_reduce_range,
    read_cpu_features,
)
from uav_harvest.sim.maps import load_map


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


def exactly_quantized_q_values(network: QNetwork, inputs, first_only: bool, reduce_range: bool) -> np.ndarray:
    """Q-values of ``network`` with ONNX Runtime's dynamic quantization of its dense layers, computed in
    float64 from the quantized operands (no CPU kernel involved): symmetric int8 weights, step max|W| / 127
    (per tensor; ``first_only``: per output channel, first layer only), / 64 with ``reduce_range``; the
    activations uint8 per call over the whole batch, step (max - min) / 255 of the range with 0."""
    with torch.inference_mode():
        x = torch.cat([network.global_branch(torch.from_numpy(inputs[0])),
                       network.local_branch(torch.from_numpy(inputs[1])), torch.from_numpy(inputs[2])], 1)
    x = x.double().numpy()
    layers = [module for module in network.head if isinstance(module, torch.nn.Linear)]
    top = 64 if reduce_range else 127
    for index, layer in enumerate(layers):
        weight, bias = (p.detach().double().numpy() for p in (layer.weight, layer.bias))
        if index == 0 or not first_only:
            absmax = np.abs(weight).max(axis=1, keepdims=True) if first_only else np.abs(weight).max()
            weight_step = np.float32(absmax / top).astype(np.float64)
            weight = np.clip(np.round(weight / weight_step), -top, top) * weight_step
            low, high = min(0.0, x.min()), max(0.0, x.max())
            step = float(np.float32((high - low) / 255))
            zero = np.clip(np.round(-low / step), 0, 255)
            x = (np.clip(np.round(x / step) + zero, 0, 255) - zero) * step
        x = x @ weight.T + bias
        if index < len(layers) - 1:
            x = np.maximum(x, 0.0)
    return x


@pytest.mark.parametrize("precision", ["int8", "int8_first"])
def test_quantized_cpu_policy_computes_the_quantized_network_exactly_on_any_cpu(precision):
    """Issue #19: on CPUs without VNNI, ONNX Runtime's u8s8 kernels add pairs of products in int16 with
    saturation: with 8-bit weights int8's largest error here (AVX2, no VNNI) was 4 % of max|Q|, not 0.5 %.
    With the weights CpuPolicy picks for the CPU (int8_reduce_range) the integer arithmetic is exact on
    any x86-64 CPU, so its Q-values are those computed from the quantized operands (above, in numpy), whose error is
    a property of the quantization steps alone: the same on every machine."""
    torch.manual_seed(0)
    network = q_network_for_map((32, 32), 3)
    inputs = tuple(torch.rand_like(x).numpy() for x in network.example_inputs(64))
    policy = CpuPolicy(network, precision=precision)
    assert policy.reduce_range == int8_reduce_range() and policy.precision == precision
    with torch.inference_mode():
        expected = network(*(torch.from_numpy(x) for x in inputs)).numpy()
    exact = exactly_quantized_q_values(network, inputs, precision == "int8_first", policy.reduce_range)
    q = policy.q_values(*inputs)
    scale = np.abs(expected).max()
    # float32 rounding (convolutions, scales) can put an activation on the other side of a rounding
    # boundary: one quantization step for an agent or two, some 0.2 % of max|Q| at most. Saturated sums
    # miss for every agent, by up to 3 % of max|Q| (8-bit weights on this AVX2 CPU).
    deviation = np.abs(q - exact).max(axis=1)
    assert (deviation <= 1e-5 * scale).mean() >= 0.9 and deviation.max() <= 0.005 * scale
    # The quantization error itself (numpy float64, the same on every CPU): 0.1-0.6 % of max|Q| here.
    assert 0 < np.abs(exact - expected).max() <= 0.01 * scale
    assert (policy(*inputs) == expected.argmax(axis=1)).mean() >= 0.9


def test_cpu_policy_copies_the_weights_and_refuses_bad_settings():
    torch.manual_seed(0)
    network = q_network_for_map((32, 32), 3)
    inputs = tuple(torch.rand_like(x).numpy() for x in network.example_inputs(4))
    int8 = CpuPolicy(network, precision="int8")
    q = int8.q_values(*inputs)
    with torch.no_grad():
        for parameter in network.parameters():
            parameter.zero_()
    np.testing.assert_array_equal(int8.q_values(*inputs), q)  # a copy: later changes are not seen
    with pytest.raises(ValueError, match="precision"):
        CpuPolicy(network, precision="fp16")
    with pytest.raises(ValueError, match="threads"):
        CpuPolicy(network, threads=0)


def test_cpu_features_come_from_the_cpuinfo_flags_and_pick_the_int8_weights(tmp_path):
    def features(text: str) -> CpuFeatures:
        (tmp_path / "cpuinfo").write_text(text)
        return read_cpu_features(tmp_path / "cpuinfo")

    epyc = features("processor\t: 0\nflags\t\t: fpu sse4_2 avx fma avx2 bmi2\n")
    assert epyc == CpuFeatures(known=True, avx2=True) and epyc.describe() == "AVX2 yes, AVX-512 no, VNNI no"
    assert int8_reduce_range(epyc)  # no VNNI: 7-bit weights, or the u8s8 sums saturate
    cascade_lake = features("flags : avx2 avx512f avx512bw avx512_vnni\n")
    assert cascade_lake == CpuFeatures(True, True, True, True) and not int8_reduce_range(cascade_lake)
    assert features("flags : avx2 avx_vnni\n").vnni  # AVX-VNNI without AVX-512 (Alder Lake)
    skylake_x = features("flags : avx2 avx512f avx512bw\n")
    assert skylake_x.avx512 and not skylake_x.vnni and int8_reduce_range(skylake_x)
    for unknown in (features("Features\t: fp asimd asimddp\n"), read_cpu_features(tmp_path / "missing")):
        assert not unknown.known and "unknown" in unknown.describe()
        assert int8_reduce_range(unknown)  # the safe choice where nothing is known
    assert cpu_features() is cpu_features()  # read once


def test_int8_quantizes_the_dense_layers_only():
    import onnx

    from uav_harvest.policy.onnx_runtime import export_onnx, quantize_dense_layers

    network = q_network_for_map((32, 32), 3)
    float_ops = [node.op_type for node in onnx.load_from_string(export_onnx(network)).graph.node]
    int8_ops = [node.op_type for node in onnx.load_from_string(quantize_dense_layers(export_onnx(network))).graph.node]
    assert float_ops.count("Conv") == 4 and float_ops.count("Gemm") == 4
    assert int8_ops.count("Conv") == 4 and int8_ops.count("MatMulInteger") == 4 and "Gemm" not in int8_ops


def test_int8_first_quantizes_the_first_dense_layer_only():
    import onnx

    from uav_harvest.policy.onnx_runtime import export_onnx, quantize_dense_layers

    network = q_network_for_map((32, 32), 3)
    quantized = quantize_dense_layers(export_onnx(network), first_only=True)
    ops = [node.op_type for node in onnx.load_from_string(quantized).graph.node]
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


def advantages(q: np.ndarray) -> np.ndarray:
    return q - q.mean(axis=1, keepdims=True)


def test_int8_first_keeps_the_greedy_actions_of_a_trained_like_network_where_int8_may_not():
    """int8's per-tensor weights in the last layer move the advantages (what the greedy action depends
    on) by more than the smallest gap between the best two actions: they can flip near ties; whether they
    do depends on the rounding (8-bit weights flip 97 % here, the 7-bit ones of a CPU without VNNI none).
    int8_first moves them by under half the smallest gap: no greedy action can change."""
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
    ordered = np.sort(expected, axis=1)
    smallest_gap = (ordered[:, -1] - ordered[:, -2]).min()
    assert np.abs(advantages(first) - advantages(expected)).max() < smallest_gap / 2
    np.testing.assert_array_equal(first.argmax(axis=1), expected.argmax(axis=1))
    assert np.abs(advantages(every) - advantages(expected)).max() > smallest_gap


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
    from uav_harvest.policy import DqnPolicy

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


def test_a_reduced_precision_is_checked_on_probe_decisions_of_its_map():
    grid_map = load_map("manhattan32")
    builder = ObservationBuilder(grid_map)
    torch.manual_seed(2)
    network = QNetwork(builder.global_shape, builder.local_size).eval()
    probe = probe_inputs(network, builder, grid_map)
    assert 200 <= len(probe[0]) <= 1000 and [x.shape[1:] for x in probe] == [(6, 21, 21), (6, 17, 17), (1,)]
    for again, first in zip(probe_inputs(network, builder, grid_map), probe, strict=True):
        np.testing.assert_array_equal(again, first)  # deterministic: seeded scenarios, greedy flights
    for precision in ("int8", "int8_first"):
        policy = CpuPolicy(network, precision=precision, probe=probe)
        assert policy.requested_precision == precision and policy.probe_size == len(probe[0])
        assert 0.0 <= policy.agreement <= 1.0 and policy.min_agreement == MIN_ACTION_AGREEMENT
        # The contract, not this CPU's rounding: the reduced precision stays exactly where it agrees enough.
        assert (policy.precision == precision) == (policy.agreement >= MIN_ACTION_AGREEMENT)
        assert f"{100 * policy.agreement:.2f} % of {len(probe[0])} probe decisions" in policy.summary()
        assert cpu_features().describe() in policy.summary()
    unchecked = CpuPolicy(network, precision="int8_first")
    assert unchecked.agreement is None and unchecked.precision == "int8_first"
    assert CpuPolicy(network, probe=probe).agreement is None  # fp32 is the reference: nothing to check


def test_a_precision_that_fails_its_check_falls_back_to_fp32_and_says_so_once(caplog):
    grid_map = load_map("manhattan32")
    builder = ObservationBuilder(grid_map)
    torch.manual_seed(2)
    network = QNetwork(builder.global_shape, builder.local_size).eval()
    probe = probe_inputs(network, builder, grid_map)
    with caplog.at_level(logging.WARNING, logger="uav_harvest.policy.onnx_runtime"):
        policy = CpuPolicy(network, precision="int8_first", probe=probe, min_agreement=1.01)  # unreachable
        for index in range(5):
            policy(*(x[index : index + 1] for x in probe))
    assert policy.precision == "fp32" and policy.requested_precision == "int8_first"
    assert policy.agreement is not None and policy.agreement < 1.01
    with torch.inference_mode():
        expected = network(*(torch.from_numpy(x) for x in probe)).numpy()
    np.testing.assert_allclose(policy.q_values(*probe), expected, rtol=1e-4, atol=1e-5)  # float32 now
    [record] = [r for r in caplog.records if r.name == "uav_harvest.policy.onnx_runtime"]
    message = record.getMessage()
    assert record.levelno == logging.WARNING and "deciding in fp32" in message
    assert cpu_features().describe() in message and f"{100 * policy.agreement:.2f} %" in message
    if cpu_features().known:
        assert all(name in message for name in ("AVX2", "AVX-512", "VNNI"))
    assert policy.summary().startswith("precision fp32 (int8_first requested")
