"""One interface for every policy that can fly a mission: learned Q-networks and the baselines.

A :class:`Policy` maps a :class:`~uav_harvest.sim.state.MissionBatch` to requested actions int8
[N, I] (HOVER for UAVs that are not flying), ready for ``World.step``. :func:`load_policy_spec`
turns what a user types into one:

* ``greedy``: :class:`~uav_harvest.planners.greedy.GreedyBaseline`, the battery-aware greedy
  planner (shortest paths, no channel knowledge);
* ``greedy-los``: :class:`~uav_harvest.planners.greedy.LosGreedyBaseline`, "oracle greedy (knows
  LoS map)": the same planner reading the hidden LoS table;
* ``greedy-rollout``: :class:`~uav_harvest.planners.rollout.GreedyRollout`, greedy improved by one step
  of rollout (simulates every action; an oracle reference of the room greedy leaves, slow);
* ``random``: uniformly random actions;
* a path: a safetensors policy file (``save_policy``), its ONNX export (``.onnx``, ``uav-harvest model
  onnx``: ONNX Runtime only), a training checkpoint (``save_checkpoint``, its online network), or a training
  output folder (its ``policy_best.safetensors``, else its last
  checkpoint); map-based and scalar-input (``observation.kind``) networks alike.

Learned policies act greedily on their Q-values (paper §V-D, Eq. (44)); :meth:`DqnPolicy.act_with_q_values`
also returns the Q-values of every flying UAV. A learned policy trained with the low-battery return
(``return_reserve`` in its file or checkpoint) leaves the way home to the safety controller, so it
should fly with that return on: :func:`flown_return_reserve` decides which return a mission uses.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from uav_harvest.errors import UserInputError
from uav_harvest.learning.run_files import CHECKPOINT_BEST, CHECKPOINT_LAST, POLICY_BEST, POLICY_LAST
from uav_harvest.policy.base import BASELINE_POLICIES, Policy, baseline_policy
from uav_harvest.policy.dqn import load_policy_file
from uav_harvest.policy.onnx_dqn import OnnxDqnPolicy
from uav_harvest.policy.onnx_file import load_onnx_policy_file
from uav_harvest.sim.maps import GridMap

#: Files a training run writes into its output folder (``uav_harvest.training.run_folder``), in the order
#: a folder given as a policy is searched.
RUN_FOLDER_POLICIES = (POLICY_BEST, CHECKPOINT_BEST, POLICY_LAST, CHECKPOINT_LAST)


def load_policy_spec(spec: str, grid_map: GridMap, *, los_table: np.ndarray | None = None, seed: int = 0,
                     device: str = "cpu", precision: str | None = None, kind: str | None = None) -> Policy:
    """``greedy`` | ``greedy-los`` | ``greedy-rollout`` | ``random`` | PATH (policy file, checkpoint, training
    folder) -> Policy.

    ``los_table`` only serves the oracles ``greedy-los`` and ``greedy-rollout`` (computed when omitted);
    ``seed`` seeds ``random``;
    ``precision`` gives a learned policy its ONNX Runtime small-batch path (:class:`DqnPolicy`); ``kind``
    (maps / scalar) refuses a learned policy of the other observation kind.
    """
    if spec in BASELINE_POLICIES:
        return baseline_policy(spec, grid_map, los_table, seed)
    path = Path(spec)
    if path.is_dir():
        for name in RUN_FOLDER_POLICIES:
            if (path / name).is_file():
                return load_policy_file(path / name, grid_map, device, precision, kind)
        raise UserInputError(f"{path}: folder holds no policy ({', '.join(RUN_FOLDER_POLICIES)})")
    if path.is_file() and path.suffix == ".onnx":
        onnx_policy = load_onnx_policy_file(path, grid_map)
        if kind is not None and onnx_policy.info.kind != kind:
            raise UserInputError(f"{path}: holds a {onnx_policy.info.kind} policy, expected observation.kind {kind}")
        return OnnxDqnPolicy(onnx_policy, grid_map, precision or "fp32", f"ONNX policy file {path}")
    if path.is_file():
        return load_policy_file(path, grid_map, device, precision, kind)
    raise UserInputError(f"policy '{spec}': not one of {', '.join(BASELINE_POLICIES)} and no such file or folder")
