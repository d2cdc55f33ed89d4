"""ONNX policy files (uav_harvest.policy.onnx_file): the shipped ones beside the shipped weights, the same
greedy actions as the torch network, a torch-free dqn kind that refuses a missing or mismatched file."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from uav_harvest.errors import UserInputError
from uav_harvest.learning.checkpoint import load_policy, save_policy
from uav_harvest.learning.config import ObservationConfig
from uav_harvest.learning.model import QNetwork
from uav_harvest.learning.observation import ObservationBuilder, observation_encoder
from uav_harvest.policy import load_policy_spec, probe_inputs, shipped_policy_metadata, shipped_policy_path
from uav_harvest.policy.dqn import probe_inputs_of
from uav_harvest.policy.onnx_file import (
    export_onnx_policy,
    file_sha256,
    load_onnx_policy_file,
    onnx_path_beside,
    read_onnx_policy,
)
from uav_harvest.policy.onnx_runtime import (
    INT8_BLOCK_SIZE,
    MIN_ACTION_AGREEMENT,
    CpuPolicy,
    quantize_first_dense_blockwise,
)
from uav_harvest.policy.per_uav import DqnUavPolicy, softmax_action
from uav_harvest.policy.shipped import shipped_onnx_path
from uav_harvest.sim.maps import load_map
from uav_harvest.sim.scenario import ScenarioSpec, batch_from_scenarios, sample_scenario

MAP = load_map("manhattan32")


def random_policy_file(tmp_path, seed: int, name: str = "policy.safetensors"):
    builder = ObservationBuilder(MAP, ObservationConfig())
    torch.manual_seed(seed)
    path = tmp_path / name
    save_policy(path, QNetwork(builder.global_shape, builder.local_size), MAP, ObservationConfig(), return_reserve=2)
    return path


@pytest.mark.parametrize("map_name", ["manhattan32", "urban50"])
def test_the_shipped_onnx_decides_like_the_shipped_weights_on_the_probe(map_name):
    """The ONNX file beside each shipped policy is its export (hash in <map>.json) and takes the torch
    network's greedy action on every probe decision a reduced precision is checked on."""
    grid_map = load_map(map_name)
    weights, onnx_path = shipped_policy_path(grid_map), shipped_onnx_path(grid_map)
    assert weights is not None and onnx_path is not None
    record = shipped_policy_metadata(grid_map)["onnx"]
    assert record["sha256"] == file_sha256(onnx_path) and record["size_bytes"] == onnx_path.stat().st_size
    assert record["weights_sha256"] == file_sha256(weights)
    onnx_policy = load_onnx_policy_file(onnx_path, grid_map)
    network, info = load_policy(weights, grid_map)
    assert (onnx_policy.info.observation, onnx_policy.info.return_reserve) == (info.observation, info.return_reserve)
    assert onnx_policy.info.weights_sha256 == record["weights_sha256"]
    probe = probe_inputs(network, observation_encoder(grid_map, info.observation), grid_map)
    with torch.inference_mode():
        expected = network(*(torch.from_numpy(x) for x in probe)).numpy()
    q_values = CpuPolicy(onnx_policy.model, "fp32").q_values(*probe)
    assert len(expected) > 500
    np.testing.assert_array_equal(q_values.argmax(axis=1), expected.argmax(axis=1))
    np.testing.assert_allclose(q_values, expected, rtol=1e-4, atol=1e-4)


def test_model_onnx_writes_the_export_beside_a_policy_file_and_the_dqn_kind_flies_it(tmp_path):
    path = random_policy_file(tmp_path, seed=3)
    with pytest.raises(UserInputError, match=r"no ONNX policy policy.onnx beside it .*uav-harvest model onnx"):
        DqnUavPolicy(checkpoint=str(path), map=MAP.name)
    out = export_onnx_policy(path)
    assert out == onnx_path_beside(path) and out.is_file()
    policy = DqnUavPolicy(checkpoint=str(path), map=MAP.name, precision="fp32")
    assert policy.current.policy.return_reserve == 2
    scenario = sample_scenario(MAP, ScenarioSpec(num_uavs=3), 4)
    state = batch_from_scenarios([scenario])
    torch_policy = load_policy_spec(str(path), MAP)
    _, q_values = torch_policy.act_with_q_values(state)
    for uav in range(3):
        action, q = policy.decide(state, uav)
        assert action == q_values[0, uav].argmax()
        np.testing.assert_allclose(q, q_values[0, uav], rtol=1e-5, atol=1e-5)
    # The .onnx itself, and the evaluator's spec of it, fly the same.
    assert DqnUavPolicy(checkpoint=str(out), map=MAP.name, precision="fp32").decide(state, 1)[0] == \
        q_values[0, 1].argmax()
    assert (load_policy_spec(str(out), MAP).act(state)[0, :3] == q_values[0, :3].argmax(axis=1)).all()


def test_an_onnx_file_of_other_weights_or_another_map_is_refused_with_one_line(tmp_path):
    path = random_policy_file(tmp_path, seed=3)
    export_onnx_policy(path)
    random_policy_file(tmp_path, seed=4)  # new weights, the old ONNX beside them
    with pytest.raises(UserInputError, match=r"policy.onnx: was exported from other weights than .*policy.safetensors"):
        DqnUavPolicy(checkpoint=str(path), map=MAP.name)
    urban = load_map("urban50")
    with pytest.raises(UserInputError, match=r"trained on map 'manhattan32' .* not on map 'urban50'"):
        DqnUavPolicy(checkpoint=str(onnx_path_beside(path)), map=urban.name)
    with pytest.raises(UserInputError, match="not a readable ONNX model"):
        read_onnx_policy(b"not a model", "x.onnx")
    with pytest.raises(UserInputError, match=r"\.pt file; for a training checkpoint"):
        (tmp_path / "checkpoint_last.pt").write_bytes(b"")
        DqnUavPolicy(checkpoint=str(tmp_path / "checkpoint_last.pt"), map=MAP.name)


def test_a_shipped_onnx_that_does_not_match_its_record_is_refused(tmp_path, monkeypatch):
    from uav_harvest.policy import shipped

    folder = tmp_path / "shipped"
    folder.mkdir()
    weights = random_policy_file(folder, seed=5, name="manhattan32.safetensors")
    (folder / "manhattan32.json").write_text(json.dumps({"map": "manhattan32", "file": str(weights)}))
    monkeypatch.setattr(shipped, "shipped_policies_folder", lambda: folder)
    with pytest.raises(UserInputError, match=r"ships .*manhattan32.safetensors but no manhattan32.onnx beside it"):
        DqnUavPolicy(map=MAP.name)
    export_onnx_policy(weights)
    assert DqnUavPolicy(map=MAP.name, precision="fp32").ready
    record = json.loads((folder / "manhattan32.json").read_text())
    record["onnx"]["sha256"] = "0" * 64
    (folder / "manhattan32.json").write_text(json.dumps(record))
    with pytest.raises(UserInputError, match="is not the 000000000000 its shipping record manhattan32.json names"):
        DqnUavPolicy(map=MAP.name)


def test_the_numpy_softmax_draw_is_the_learners():
    from uav_harvest.learning.ddqn import sample_categorical, softmax_policy

    rng = np.random.default_rng(0)
    for trial in range(200):
        q = rng.normal(0, 3, 6).astype(np.float32)
        probabilities = softmax_policy(torch.from_numpy(q[None]), 2.0).numpy()
        expected = sample_categorical(probabilities, np.random.default_rng([trial]))[0]
        assert softmax_action(q, 2.0, np.random.default_rng([trial])) == expected


@pytest.mark.parametrize("map_name", ["manhattan32", "urban50"])
def test_int8_blocks_keep_the_shipped_policies_greedy_actions_on_the_probe(map_name):
    """The node's default precision: int8 weights and activations of the first dense layer in blocks
    (MatMulNBits); its Q-values stay near float32's and it passes (or honestly fails) its probe check."""
    grid_map = load_map(map_name)
    onnx_policy = load_onnx_policy_file(shipped_onnx_path(grid_map), grid_map)
    fp32 = CpuPolicy(onnx_policy.model, "fp32")
    builder = observation_encoder(grid_map, onnx_policy.info.observation)
    probe = probe_inputs_of(lambda observation: fp32.q_values(*observation.to_numpy()), builder, grid_map)
    blocks = CpuPolicy(onnx_policy.model, "int8_block", probe=probe)
    reference = fp32.q_values(*probe)
    assert blocks.requested_precision == "int8_block" and blocks.probe_size == len(reference)
    # The same greedy action as float32 for nearly every probe decision (>= 99.5 % keeps int8_block in use).
    assert blocks.agreement >= 0.98
    assert blocks.precision == ("int8_block" if blocks.agreement >= MIN_ACTION_AGREEMENT else "fp32")
    if blocks.precision == "int8_block":
        q_values = blocks.q_values(*probe)
        assert np.abs(q_values - reference).max() <= 0.02 * np.abs(reference).max()
        assert "int8 weights and activations in blocks of 128 inputs" in blocks.summary()


def test_int8_blocks_replace_only_the_first_dense_layer(tmp_path):
    import onnx

    path = random_policy_file(tmp_path, seed=6)
    model = load_onnx_policy_file(export_onnx_policy(path), MAP).model
    exported = [node.op_type for node in onnx.load_model_from_string(model).graph.node]
    quantized = onnx.load_model_from_string(quantize_first_dense_blockwise(model))
    operators = [node.op_type for node in quantized.graph.node]
    # The first Gemm becomes MatMulNBits and its bias an Add; the later dense layers stay float32 Gemms.
    assert operators.count("MatMulNBits") == 1 and operators.count("Gemm") == exported.count("Gemm") - 1
    assert operators.index("MatMulNBits") < operators.index("Gemm") and "Add" in operators
    [node] = [node for node in quantized.graph.node if node.op_type == "MatMulNBits"]
    attributes = {a.name: onnx.helper.get_attribute_value(a) for a in node.attribute}
    assert attributes["bits"] == 8 and attributes["block_size"] == INT8_BLOCK_SIZE and attributes["accuracy_level"] == 4
