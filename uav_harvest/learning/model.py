"""The Q-network (paper §V-D, Fig. 3; parameter counts verified in test/learning/test_model.py).

Each map branch: Conv2d(6 -> 16, 5 x 5, valid) ReLU, Conv2d(16 -> 16, 5 x 5, valid) ReLU, flatten.
Head: concat(global, local, scalar flight time) -> 3 x (Dense 256, ReLU) -> Dense 6 (Q-values).
Parameters: 1,175,302 on manhattan32 (global 21 x 21), 978,694 on urban50 (global 19 x 19).

:class:`SingleMapQNetwork` is the same stack on one map only: the paper's Table 2 variants "no map
processing" (the M x M map) and "centering" ((2M-1) x (2M-1)), used for FLOP counting.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from uav_harvest.sim.types import NUM_ACTIONS

NUM_MAP_CHANNELS = 6
#: The paper's Table 2 (MFLOPs of one inference, TensorFlow graph profiler).
PAPER_MFLOPS = {
    "manhattan32": {"none": 15.0, "centered": 80.0, "global_local": 7.7},
    "urban50": {"none": 45.0, "centered": 217.0, "global_local": 6.5},
}


def conv_branch(channels: int = NUM_MAP_CHANNELS, kernels: int = 16, kernel_size: int = 5,
                layers: int = 2) -> nn.Sequential:
    modules: list[nn.Module] = []
    for index in range(layers):
        modules += [nn.Conv2d(channels if index == 0 else kernels, kernels, kernel_size), nn.ReLU()]
    return nn.Sequential(*modules, nn.Flatten())


def branch_output_size(shape: Sequence[int], kernels: int = 16, kernel_size: int = 5, layers: int = 2) -> int:
    """Flattened size after ``layers`` valid convolutions."""
    sides = [side - layers * (kernel_size - 1) for side in shape]
    if min(sides) < 1:
        raise ValueError(
            f"a {tuple(shape)} map is too small for {layers} valid {kernel_size}x{kernel_size} convolutions"
        )
    return kernels * sides[0] * sides[1]


def dense_head(inputs: int, hidden: int = 256, layers: int = 3, outputs: int = NUM_ACTIONS) -> nn.Sequential:
    modules: list[nn.Module] = []
    for index in range(layers):
        modules += [nn.Linear(inputs if index == 0 else hidden, hidden), nn.ReLU()]
    return nn.Sequential(*modules, nn.Linear(hidden, outputs))


class QNetwork(nn.Module):
    """Q(o, .) from a global map [B, 6, Gx, Gy], a local map [B, 6, l, l] and the flight time [B, 1]
    (or [B, 3] with the battery inputs: flight time, spare steps, steps home)."""

    def __init__(
        self,
        global_shape: Sequence[int],
        local_size: int = 17,
        kernels: int = 16,
        kernel_size: int = 5,
        conv_layers: int = 2,
        hidden: int = 256,
        hidden_layers: int = 3,
        scalar_inputs: int = 1,
    ) -> None:
        super().__init__()
        self.scalar_inputs = int(scalar_inputs)  # 1: the paper's flight time; 3: with the battery inputs
        self.global_shape = tuple(int(s) for s in global_shape)
        self.local_size = int(local_size)
        self.global_branch = conv_branch(NUM_MAP_CHANNELS, kernels, kernel_size, conv_layers)
        self.local_branch = conv_branch(NUM_MAP_CHANNELS, kernels, kernel_size, conv_layers)
        features = (
            branch_output_size(self.global_shape, kernels, kernel_size, conv_layers)
            + branch_output_size((local_size, local_size), kernels, kernel_size, conv_layers)
            + self.scalar_inputs
        )
        self.head = dense_head(features, hidden, hidden_layers)

    def forward(self, global_map: torch.Tensor, local_map: torch.Tensor, flight_time: torch.Tensor) -> torch.Tensor:
        features = torch.cat([self.global_branch(global_map), self.local_branch(local_map), flight_time], dim=1)
        return self.head(features)

    def example_inputs(self, batch: int = 1) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return (
            torch.zeros(batch, NUM_MAP_CHANNELS, *self.global_shape),
            torch.zeros(batch, NUM_MAP_CHANNELS, self.local_size, self.local_size),
            torch.zeros(batch, self.scalar_inputs),
        )


class SingleMapQNetwork(nn.Module):
    """The same conv stack and head on one map [B, 6, X, Y] plus the flight time (Table 2 baselines)."""

    def __init__(
        self,
        map_shape: Sequence[int],
        kernels: int = 16,
        kernel_size: int = 5,
        conv_layers: int = 2,
        hidden: int = 256,
        hidden_layers: int = 3,
    ) -> None:
        super().__init__()
        self.map_shape = tuple(int(s) for s in map_shape)
        self.branch = conv_branch(NUM_MAP_CHANNELS, kernels, kernel_size, conv_layers)
        self.head = dense_head(
            branch_output_size(self.map_shape, kernels, kernel_size, conv_layers) + 1, hidden, hidden_layers
        )

    def forward(self, full_map: torch.Tensor, flight_time: torch.Tensor) -> torch.Tensor:
        return self.head(torch.cat([self.branch(full_map), flight_time], dim=1))

    def example_inputs(self, batch: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
        return torch.zeros(batch, NUM_MAP_CHANNELS, *self.map_shape), torch.zeros(batch, 1)


class ScalarQNetwork(nn.Module):
    """Dense-only Q-network on the concatenated scalar observation (paper's map-vs-scalar comparison)."""

    def __init__(self, inputs: int, hidden: int = 256, hidden_layers: int = 3) -> None:
        super().__init__()
        self.inputs = int(inputs)
        self.head = dense_head(self.inputs, hidden, hidden_layers)

    def forward(self, scalars: torch.Tensor) -> torch.Tensor:
        return self.head(scalars)

    def example_inputs(self, batch: int = 1) -> tuple[torch.Tensor]:
        return (torch.zeros(batch, self.inputs),)


def global_map_shape(map_shape: Sequence[int], global_pool: int) -> tuple[int, int]:
    """floor((2M - 1) / g) per side (paper f_global)."""
    return tuple((2 * int(side) - 1) // int(global_pool) for side in map_shape)  # type: ignore[return-value]


def q_network_for_map(map_shape: Sequence[int], global_pool: int, local_size: int = 17) -> QNetwork:
    """The paper's network for a map of ``map_shape`` cells (width, height)."""
    return QNetwork(global_map_shape(map_shape, global_pool), local_size)


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


def inference_flops(module: nn.Module, inputs: Sequence[torch.Tensor]) -> int:
    """FLOPs of one forward pass as counted by ``torch.utils.flop_counter.FlopCounterMode``.

    It counts 2 FLOPs per multiply-add of convolutions and matrix products and nothing for bias,
    ReLU or pooling (the paper's Table 2 numbers match this 2-per-MAC convention).
    """
    from torch.utils.flop_counter import FlopCounterMode  # deferred: torch

    counter = FlopCounterMode(display=False)
    with torch.inference_mode(), counter:
        module(*inputs)
    return int(counter.get_total_flops())


def table2_variants(
    map_shape: Sequence[int], global_pool: int, local_size: int = 17
) -> dict[str, QNetwork | SingleMapQNetwork]:
    """The three map-processing variants of the paper's Table 2, keyed none / centered / global_local."""
    centered = tuple(2 * int(side) - 1 for side in map_shape)
    return {
        "none": SingleMapQNetwork(map_shape),
        "centered": SingleMapQNetwork(centered),
        "global_local": q_network_for_map(map_shape, global_pool, local_size),
    }
