"""The Q-network on ONNX Runtime for batch-1 decisions (the policy node's path): float32, or int8 dense
layers by dynamic quantization, each checked against the float32 network's greedy actions on this CPU.
"""
from __future__ import annotations

import copy
import ctypes
import ctypes.util
import io
import logging
import tempfile
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, cast

import numpy as np

if TYPE_CHECKING:
    from torch import nn


LOGGER = logging.getLogger(__name__)


#: Precisions of :class:`CpuPolicy`: float32 as trained, int8 weights in every dense layer, int8
#: weights (per output channel) in the first dense layer only, or int8 weights of the first dense layer in
#: blocks of :data:`INT8_BLOCK_SIZE` inputs with its activations quantized per block too.
PRECISIONS = ("fp32", "int8", "int8_first", "int8_block")


#: What a policy node decides with unless told otherwise (``uav-harvest bench policy`` measures all):
#: ``int8_block``, as fast as ``int8_first`` (about twice as fast as fp32), and on the probe of each shipped
#: policy it takes the float32 network's greedy action for 99.7 % of decisions (manhattan32 and urban50, this
#: AVX-512 VNNI CPU), where ``int8_first`` (per-tensor activations) does so for 99.0 % and 99.6 % and ``int8``
#: (all dense layers) for far fewer.
DEFAULT_PRECISION = "int8_block"


#: Inputs per block of ``int8_block`` (ONNX Runtime's MatMulNBits, 8 bits, ``accuracy_level`` 4: int8
#: products of the block's int8 weights and its int8 activations, summed in int32, scaled per block). On the
#: shipped policies' probes blocks of 16, 32, 64 and 128 kept 99.4-99.7 % of the float32 actions; 128 kept the
#: most on both maps.
INT8_BLOCK_SIZE = 128


#: ONNX operator set of the exported network (any the pinned onnxruntime runs will do).
ONNX_OPSET = 17


#: Least share of probe decisions (:class:`CpuPolicy` ``probe``) in which a reduced precision must take
#: the float32 network's greedy action; below it the policy decides in fp32 instead (issue #19).
MIN_ACTION_AGREEMENT = 0.995


@dataclass(frozen=True)
class CpuFeatures:
    """The x86-64 extensions that pick ONNX Runtime's int8 kernels; ``known`` False where the flags
    could not be read (not Linux, not x86-64)."""

    known: bool
    avx2: bool = False
    avx512: bool = False
    vnni: bool = False

    def describe(self) -> str:
        if not self.known:
            return "CPU features unknown (no x86 flags in /proc/cpuinfo)"
        return ", ".join(f"{name} {'yes' if flag else 'no'}"
                         for name, flag in (("AVX2", self.avx2), ("AVX-512", self.avx512), ("VNNI", self.vnni)))


def read_cpu_features(cpuinfo: str | Path = "/proc/cpuinfo") -> CpuFeatures:
    """The ``flags`` line of a Linux ``/proc/cpuinfo`` (AVX-512: ``avx512f``; VNNI: ``avx512_vnni`` or
    ``avx_vnni``); unknown where there is none."""
    try:
        text = Path(cpuinfo).read_text(errors="replace")
    except OSError:
        return CpuFeatures(known=False)
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() == "flags":
            flags = set(value.split())
            return CpuFeatures(True, "avx2" in flags, "avx512f" in flags, bool(flags & {"avx512_vnni", "avx_vnni"}))
    return CpuFeatures(known=False)


@lru_cache(maxsize=1)
def cpu_features() -> CpuFeatures:
    """This machine's :func:`read_cpu_features` (read once)."""
    return read_cpu_features()


def int8_reduce_range(features: CpuFeatures | None = None) -> bool:
    """Whether int8 weights take 7 bits (ONNX Runtime's ``reduce_range``) on a CPU with ``features``
    (default: this one): everywhere but where VNNI is known to be present.

    Without VNNI, ONNX Runtime's u8s8 kernels (SSE4.1, AVX2, AVX-512BW) add pairs of uint8 x int8
    products in int16 with saturation (``vpmaddubsw``): 2 x 255 x 127 overflows 32767, so the sums are
    clipped where large activations meet large weights. Weights within [-64, 64] keep every pair
    within 2 x 255 x 64 = 32640, exact; VNNI (``vpdpbusd``) adds in int32 and needs no such care. On
    the AMD EPYC (AVX2, no VNNI) of issue #19 the 7-bit weights are as fast as 8-bit ones and make
    ``int8`` compute the quantized network exactly (its Q-values were off by 4 % of their largest
    magnitude before, random weights); u8u8 weights, the other remedy, are 15 % slower.
    """
    features = cpu_features() if features is None else features
    return not features.vnni


class CpuPolicy:
    """Greedy decisions of a Q-network for a few agents at a time on the CPU (a UAV's policy node).

    The network is exported to ONNX (``torch.onnx``, batch size left free) and run by ONNX Runtime
    on one thread, sequentially: a batch-1 decision is some 15 tiny operators, and PyTorch's
    per-operator dispatch cost about as much as their arithmetic (``uav-harvest bench policy``
    times both against the eager module). Building takes some 0.1 s, so it is done once per set of
    weights: the weights are copied, later changes to ``network`` are not seen (a policy node
    builds a new one for every learner version).

    ``precision`` ``fp32`` gives the network's Q-values to float32 rounding. The quantized ones use
    ONNX Runtime dynamic quantization (int8 weights; the activations quantized per call, per tensor;
    convolutions stay float32, their int8 kernels are slower here). A batch-1 decision is bound by
    reading the first dense layer's 1.0 M of the 1.2 M weights from memory, so quantizing that layer
    halves the decision time. ``int8_first`` quantizes only it, per output channel, and keeps the
    small later layers in float32: trained Q-values reach magnitudes of 100 while the best two
    actions of 5 % of agents differ by under 0.06, and int8 weights in those later layers flip such near ties.
    ``int8`` quantizes every dense layer, per tensor: as fast, but on trained weights the greedy
    action then flips for 3-36 % of agents (random weights: hardly any). ``uav-harvest bench policy
    --policy ...`` reports how often each precision agrees with the float32 network.
    ``reduce_range`` (default: :func:`int8_reduce_range` of this CPU) gives the int8 weights 7 bits.

    ``probe``: inputs of the network [P, ...] (e.g. :func:`uav_harvest.policy.probe_inputs`) on
    which a reduced precision is checked, one agent per call as in a node: ``agreement`` is the share
    of them in which it takes the eager float32 network's greedy action, and below ``min_agreement``
    (default :data:`MIN_ACTION_AGREEMENT`) the policy decides in fp32 instead, said once through the
    ``logging`` warning of this module with the CPU's features. ``precision`` is the precision in
    use, ``requested_precision`` the one asked for; ``agreement`` is None where nothing was checked.

    Inputs are the network's, as float32 numpy arrays (``Observation.to_numpy()``) or tensors.
    ``threads``: ONNX Runtime threads of one call (a policy node uses 1). ``probe_actions``: the float32
    network's greedy actions on ``probe`` where the caller has them (it flew the probe with them).
    """

    def __init__(self, network: nn.Module | bytes, precision: str = "fp32", threads: int = 1, *,
                 reduce_range: bool | None = None, probe: Sequence[np.ndarray] | None = None,
                 min_agreement: float | None = None, probe_actions: np.ndarray | None = None) -> None:
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
        if threads < 1:
            raise ValueError(f"threads must be >= 1, got {threads}")
        self.requested_precision = self.precision = precision
        self.reduce_range = int8_reduce_range() if reduce_range is None else bool(reduce_range)
        self.threads = int(threads)
        self.agreement: float | None = None
        self.probe_size = 0
        self.min_agreement = MIN_ACTION_AGREEMENT if min_agreement is None else float(min_agreement)
        # An ONNX model as it is (a drone's node: no torch), or a torch network exported here.
        model = bytes(network) if isinstance(network, bytes | bytearray) else export_onnx(network)
        if precision == "fp32":
            self._open(model)
            return
        if precision == "int8_block":
            self._open(quantize_first_dense_blockwise(model))
        else:
            self._open(quantize_dense_layers(model, first_only=precision == "int8_first",
                                             reduce_range=self.reduce_range))
        if probe is None:
            return
        self.probe_size = len(probe[0])
        probe = [_float32_array(x) for x in probe]
        if probe_actions is not None:  # the float32 model's greedy actions, known to the caller
            self.agreement = self._agreement_with_actions(np.asarray(probe_actions), probe)
        elif isinstance(network, bytes | bytearray):
            self.agreement = self._agreement_with_model(model, probe)
        else:
            self.agreement = self._agreement(network, probe)
        if self.agreement < self.min_agreement:
            LOGGER.warning(f"precision {precision} takes the float32 network's greedy action in only "
                           f"{100 * self.agreement:.2f} % of {self.probe_size} probe decisions on this CPU "
                           f"({cpu_features().describe()}; {self._weights()}), under the "
                           f"{100 * self.min_agreement:.1f} % needed: deciding in fp32")
            self.precision = "fp32"
            self._open(model)

    def _open(self, model: bytes) -> None:
        import onnxruntime  # deferred: onnxruntime

        options = onnxruntime.SessionOptions()
        # One UAV per process and several processes per computer: by default one thread, no pool to wake.
        options.intra_op_num_threads = self.threads
        options.inter_op_num_threads = 1
        options.execution_mode = onnxruntime.ExecutionMode.ORT_SEQUENTIAL
        options.graph_optimization_level = onnxruntime.GraphOptimizationLevel.ORT_ENABLE_ALL
        options.log_severity_level = 3  # errors only: it would print to the node's terminal
        # No arena: a batch-1 decision allocates little, and an arena keeps what the largest call took (a
        # drone's node: some 10 MB less resident, no slower here; uav-harvest bench policy, node_rss_mb).
        options.enable_cpu_mem_arena = False
        self.session = onnxruntime.InferenceSession(model, options, providers=["CPUExecutionProvider"])
        self.input_names = [node.name for node in self.session.get_inputs()]
        self.output_names = [node.name for node in self.session.get_outputs()]

    def _agreement(self, network: nn.Module, probe: list[np.ndarray]) -> float:
        """Share of the probe's agents whose greedy action, decided one per call, is the eager float32 network's."""
        import torch  # deferred: torch

        network = copy.deepcopy(network).cpu().eval()
        with torch.inference_mode():
            reference = network(*(torch.from_numpy(x) for x in probe)).argmax(dim=1).numpy()
        actions = [int(self(*(x[index:index + 1] for x in probe))[0]) for index in range(len(reference))]
        return float(np.mean(np.asarray(actions) == reference)) if len(reference) else 1.0

    def _agreement_with_model(self, model: bytes, probe: list[np.ndarray]) -> float:
        """:meth:`_agreement` against the float32 ONNX model's greedy actions (ONNX Runtime, all of the
        probe in one call), where there is no torch network to compare with."""
        reduced = self.session
        self._open(model)
        reference = self.q_values(*probe).argmax(axis=1)
        self.session = reduced
        return self._agreement_with_actions(reference, probe)

    def _agreement_with_actions(self, reference: np.ndarray, probe: list[np.ndarray]) -> float:
        """Share of the probe's agents, decided one per call, whose greedy action is ``reference``'s."""
        actions = [int(self(*(x[index:index + 1] for x in probe))[0]) for index in range(len(reference))]
        return float(np.mean(np.asarray(actions) == reference)) if len(reference) else 1.0

    def _weights(self) -> str:
        if self.requested_precision == "int8_block":
            return f"int8 weights and activations in blocks of {INT8_BLOCK_SIZE} inputs"
        return "int8 weights in 7 bits (reduce_range)" if self.reduce_range else "int8 weights in 8 bits"

    def summary(self) -> str:
        """One line for humans: the precision in use, why, and the check it passed or failed."""
        if self.requested_precision == "fp32":
            return "precision fp32 (as trained)"
        checked = ("not checked" if self.agreement is None else
                   f"the float32 network's greedy action in {100 * self.agreement:.2f} % of {self.probe_size} "
                   f"probe decisions, {100 * self.min_agreement:.1f} % needed")
        if self.precision == "fp32":
            return f"precision fp32 ({self.requested_precision} requested: {checked}; {cpu_features().describe()})"
        return f"precision {self.precision} ({checked}; {cpu_features().describe()}; {self._weights()})"

    def q_values(self, *inputs) -> np.ndarray:
        """Q-values float32 [A, 6] of the network's inputs (float32 [A, ...] each)."""
        feeds = {name: _float32_array(value) for name, value in zip(self.input_names, inputs, strict=True)}
        return self.session.run(self.output_names, feeds)[0]

    def __call__(self, *inputs) -> np.ndarray:
        """Greedy actions, int64 [A] (paper §V-D, Eq. (44))."""
        return self.q_values(*inputs).argmax(axis=1)


def _float32_array(value) -> np.ndarray:
    # A tensor only comes from a caller that has torch: never import it here (a drone's node has none).
    if type(value).__module__.startswith("torch"):
        value = value.detach().cpu().numpy()
    return np.ascontiguousarray(value, dtype=np.float32)


def export_onnx(network: nn.Module) -> bytes:
    """``network`` (with ``example_inputs``) as a serialized ONNX model, float32, any batch size."""
    import torch  # deferred: torch

    # A copy: eval() and cpu() act in place, and the network may be a learner's live one.
    network = copy.deepcopy(network).cpu().eval()
    example_inputs = cast("Callable[[int], tuple[torch.Tensor, ...]]", network.example_inputs)
    inputs = example_inputs(1)
    names = [f"input{index}" for index in range(len(inputs))]
    buffer = io.BytesIO()
    # The TorchScript-based exporter: the default (dynamo) one needs onnxscript and is slower to run.
    # Both warn about deprecations of torch that do not concern an export of plain convolutions.
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")
        torch.onnx.export(network, inputs, buffer, dynamo=False,  # type: ignore[arg-type]  # it writes to file objects too opset_version=ONNX_OPSET,
                          input_names=names, output_names=["q_values"],
                          dynamic_axes={name: {0: "agents"} for name in (*names, "q_values")})
    return buffer.getvalue()


def quantize_dense_layers(model: bytes, first_only: bool = False, reduce_range: bool = False) -> bytes:
    """An ONNX model with the weights of its dense layers quantized to int8: per tensor in every one,
    or with ``first_only`` per output channel in the first one (the others stay float32); with
    ``reduce_range`` in 7 bits, [-64, 64] (:func:`int8_reduce_range`)."""

    import onnx  # deferred: onnx
    from onnxruntime.quantization import QuantType, quantize_dynamic  # deferred: onnxruntime
    from onnxruntime.quantization.onnx_model import ONNXModel  # deferred: onnxruntime
    from onnxruntime.quantization.quant_utils import add_pre_process_metadata  # deferred: onnxruntime

    graph = ONNXModel(onnx.load_from_string(model))
    # The tool does this rewrite itself, under names of its own; done here, the MatMul names are known.
    graph.replace_gemm_with_matmul()
    proto = graph.model
    dense = [node.name for node in proto.graph.node if node.op_type == "MatMul"]
    # The tool's optional pre-processing is shape inference and graph fusions, which the session does
    # on loading anyway; the tag only keeps it from logging a warning through the root logger.
    add_pre_process_metadata(proto)
    with tempfile.TemporaryDirectory(prefix="uav_harvest_int8_") as folder:
        target = Path(folder) / "int8.onnx"
        quantize_dynamic(proto, target, weight_type=QuantType.QInt8, op_types_to_quantize=["MatMul"],
                         per_channel=first_only, reduce_range=reduce_range,
                         nodes_to_quantize=dense[:1] if first_only else dense)
        return target.read_bytes()


def quantize_first_dense_blockwise(model: bytes, block_size: int = INT8_BLOCK_SIZE) -> bytes:
    """An ONNX model whose first dense layer is ONNX Runtime's ``MatMulNBits`` (contrib domain): its weights
    in int8, symmetric, one float32 scale per output and block of ``block_size`` inputs, and
    ``accuracy_level`` 4, so the activations are quantized to int8 per block as well and the products summed in
    int32. The other layers stay float32. Weights only: no calibration data (the probe checks the result)."""
    import onnx  # deferred: onnx
    from onnx import helper, numpy_helper  # deferred: onnx

    proto = onnx.load_from_string(model)
    initializers = {tensor.name: tensor for tensor in proto.graph.initializer}
    # torch.onnx writes a linear layer as Gemm(A, W [N, K], bias, transB=1); a MatMul [K, N] also does.
    dense = next(node for node in proto.graph.node
                 if node.op_type in ("Gemm", "MatMul") and node.input[1] in initializers)
    attributes = {a.name: helper.get_attribute_value(a) for a in dense.attribute}
    if dense.op_type == "Gemm" and (attributes.get("transA", 0) or attributes.get("alpha", 1.0) != 1.0
                                    or attributes.get("beta", 1.0) != 1.0):
        raise ValueError(f"int8_block: the first dense layer {dense.name} is a Gemm with transA/alpha/beta")
    weights = numpy_helper.to_array(initializers[dense.input[1]]).astype(np.float32)
    if dense.op_type == "Gemm" and attributes.get("transB", 0):
        weights = weights.T  # [K, N]
    inputs, outputs = weights.shape
    blocks = -(-inputs // block_size)
    padded = np.zeros((blocks * block_size, outputs), dtype=np.float32)
    padded[:inputs] = weights
    per_block = padded.T.reshape(outputs, blocks, block_size)
    scales = np.abs(per_block).max(axis=2) / 127.0
    scales[scales == 0.0] = 1.0
    # Symmetric int8 stored as uint8 around the op's default zero point of 128.
    quantized = (np.clip(np.rint(per_block / scales[..., None]), -127, 127) + 128).astype(np.uint8)
    name = dense.input[1]
    packed = numpy_helper.from_array(quantized, f"{name}_int8_blocks")
    scale = numpy_helper.from_array(scales.reshape(-1).astype(np.float32), f"{name}_block_scales")
    bias = dense.input[2] if dense.op_type == "Gemm" and len(dense.input) > 2 and dense.input[2] else ""
    product = f"{dense.output[0]}_int8_blocks" if bias else dense.output[0]
    replacement = [helper.make_node("MatMulNBits", [dense.input[0], packed.name, scale.name], [product],
                                    name=f"{dense.name}_int8_blocks", domain="com.microsoft", K=inputs, N=outputs,
                                    bits=8, block_size=block_size, accuracy_level=4)]
    if bias:
        replacement.append(helper.make_node("Add", [product, bias], [dense.output[0]], name=f"{dense.name}_bias"))
    position = list(proto.graph.node).index(dense)
    proto.graph.node.remove(dense)
    for offset, node in enumerate(replacement):
        proto.graph.node.insert(position + offset, node)
    proto.graph.initializer.remove(initializers[name])
    proto.graph.initializer.extend([packed, scale])
    if not any(opset.domain == "com.microsoft" for opset in proto.opset_import):
        proto.opset_import.append(helper.make_opsetid("com.microsoft", 1))
    return proto.SerializeToString()


def release_freed_memory() -> None:
    """Give the C heap's freed pages back to the system (glibc ``malloc_trim``; nothing elsewhere): loading a
    policy checks it on the probe and quantizes it, tens of MB that are freed at once but would stay resident
    in the heap of a long-running node."""
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else None
        trim = getattr(libc, "malloc_trim", None)
    except OSError:
        trim = None
    if trim is not None:
        trim(0)
