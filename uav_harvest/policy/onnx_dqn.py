"""The learned policy from an ONNX policy file, on ONNX Runtime alone: what a drone's policy node flies.

:class:`OnnxDqnPolicy` is a :class:`~uav_harvest.policy.dqn.DqnPolicy` without torch: the same greedy
actions on the Q-values (paper §V-D, Eq. (44)) of the same observations (the numpy
:func:`~uav_harvest.learning.observation.observation_encoder`), from an
:class:`~uav_harvest.policy.onnx_file.OnnxPolicy`. A reduced precision is checked against the float32 ONNX
model's greedy actions on the probe decisions of its map (:func:`~uav_harvest.policy.dqn.probe_inputs_of`,
flown by that float32 model) and falls back to fp32 below ``MIN_ACTION_AGREEMENT``, as the torch path does.
"""
from __future__ import annotations

from typing import cast

import numpy as np

from uav_harvest.learning.observation import observation_encoder
from uav_harvest.policy.dqn import SMALL_BATCH_AGENTS, GreedyOnQValues, probe_inputs_of
from uav_harvest.policy.onnx_file import OnnxPolicy
from uav_harvest.policy.onnx_runtime import CpuPolicy
from uav_harvest.sim.maps import GridMap
from uav_harvest.sim.state import MissionBatch
from uav_harvest.sim.types import NUM_ACTIONS


class OnnxDqnPolicy(GreedyOnQValues):
    """Greedy actions of an ONNX policy on its map (``precision`` for batches of up to
    ``SMALL_BATCH_AGENTS`` agents, float32 for larger ones, or ``precision`` for all without
    ``large_batches``); ``builder`` may be given to share an encoder's per-map tables between versions."""

    name = "dqn"

    def __init__(self, policy: OnnxPolicy, grid_map: GridMap, precision: str = "fp32", description: str = "",
                 builder=None, threads: int = 1, large_batches: bool = True) -> None:
        info = policy.info
        self.info = info
        self.onnx_sha256 = policy.sha256
        self.return_reserve = info.return_reserve
        self.builder = builder if builder is not None else observation_encoder(grid_map, info.observation,
                                                                               info.max_uavs, info.max_devices)
        self.description = (description or "ONNX policy") + (
            "" if info.return_reserve is None else
            f", trained with the low-battery return (reserve {info.return_reserve})")
        self.precision = precision
        self._threads = int(threads)
        fp32 = CpuPolicy(policy.model, "fp32", threads)  # the reference of a reduced precision, too
        if precision == "fp32":
            self.small_batch = fp32
        else:
            greedy: list = []
            probe = probe_inputs_of(lambda observation: fp32.q_values(*observation.to_numpy()), self.builder,
                                    grid_map, greedy=greedy)
            self.small_batch = CpuPolicy(policy.model, precision, threads, probe=probe,
                                         probe_actions=np.concatenate(greedy))
            if self.small_batch.precision == "fp32":
                self.small_batch = fp32  # failed its check: one fp32 session, not two
        self._large_batch = fp32 if self.small_batch is fp32 else None
        # Without large_batches (a node: one agent per call) every batch goes through the small-batch session and
        # the model's bytes are not kept for a float32 one.
        if not large_batches and self._large_batch is None:
            self._large_batch = self.small_batch
        self._model = None if self._large_batch is not None else policy.model

    @property
    def precision_in_use(self) -> str:
        return self.small_batch.precision

    @property
    def agreement(self) -> float | None:
        return self.small_batch.agreement

    def q_values_of(self, state: MissionBatch, agents: np.ndarray) -> np.ndarray:
        """Q-values float32 [A, 6] of ``agents`` (int [A, 2] of (mission, uav))."""
        if not len(agents):
            return np.zeros((0, NUM_ACTIONS), dtype=np.float32)
        observation = self.builder.build(state, agents)
        if len(agents) <= SMALL_BATCH_AGENTS:
            return self.small_batch.q_values(*observation.to_numpy())
        if self._large_batch is None:  # built on first use: a node (one agent) never needs it
            self._large_batch = CpuPolicy(cast(bytes, self._model), "fp32", self._threads)  # kept until now
            self._model = None
        return self._large_batch.q_values(*observation.to_numpy())
