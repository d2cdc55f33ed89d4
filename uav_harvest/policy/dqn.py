"""A Q-network as a policy: greedy actions on its Q-values (paper §V-D, Eq. (44)), for many missions at once or
for one UAV through ONNX Runtime, and loading one from a policy file or a training checkpoint.
"""
from __future__ import annotations

from pathlib import Path
from typing import cast

import numpy as np

from uav_harvest.errors import UserInputError
from uav_harvest.learning.fit import state_dict_mismatch
from uav_harvest.learning.observation import ObservationBuilder, observation_encoder
from uav_harvest.policy.onnx_runtime import CpuPolicy
from uav_harvest.sim.maps import GridMap
from uav_harvest.sim.scenario import ScenarioSpec, sample_scenario
from uav_harvest.sim.state import MissionBatch
from uav_harvest.sim.types import NUM_ACTIONS, Action
from uav_harvest.sim.world import World

#: Agents per forward pass when acting for many missions at once (bounds the memory).
MAX_AGENTS_PER_FORWARD = 1024


#: Up to this many agents, a DqnPolicy with a ``precision`` decides through its CpuPolicy (ONNX Runtime).
SMALL_BATCH_AGENTS = 16


#: The probe a reduced precision is checked on (:func:`probe_inputs`): the observations of every flying
#: UAV at each of the first ``PROBE_STEPS`` steps of ``PROBE_MISSIONS`` scenarios of the map (seeds from
#: ``PROBE_SEED``) flown by the float32 network's greedy actions. Some 650-700 agents on manhattan32, so
#: that 99.5 % leaves room for 3 flipped near ties; flown in some 0.3 s, checked in 0.2 s more (one agent
#: per ONNX Runtime call, as in a node), twice that on a loaded 2-core machine.
PROBE_MISSIONS = 8


PROBE_STEPS = 40


PROBE_SEED = 19_000


class GreedyOnQValues:
    """The greedy acting (paper §V-D, Eq. (44)) of a learned policy from its ``q_values_of(state, agents)``
    (float32 [A, 6]): shared by the torch path (:class:`DqnPolicy`) and the torch-free one
    (:class:`~uav_harvest.policy.onnx_dqn.OnnxDqnPolicy`)."""

    def q_values_of(self, state: MissionBatch, agents: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def act_with_q_values(self, state: MissionBatch) -> tuple[np.ndarray, np.ndarray]:
        """(actions int8 [N, I], Q-values float32 [N, I, 6] with NaN where a UAV is not flying)."""
        agents = np.argwhere(state.uav_active)
        actions = np.full(state.uav_mask.shape, Action.HOVER, dtype=np.int8)
        q_values = np.full((*state.uav_mask.shape, NUM_ACTIONS), np.nan, dtype=np.float32)
        if len(agents):
            q = self.q_values_of(state, agents)
            q_values[agents[:, 0], agents[:, 1]] = q
            actions[agents[:, 0], agents[:, 1]] = q.argmax(axis=1)
        return actions, q_values

    def act(self, state: MissionBatch) -> np.ndarray:
        return self.act_with_q_values(state)[0]

    def decide(self, state: MissionBatch, uav_id: int, mission: int = 0) -> tuple[int, np.ndarray]:
        """(greedy action, Q-values float32 [6]) of one UAV, one agent per forward pass: what a policy node
        decides with."""
        q_values = self.q_values_of(state, np.array([[mission, uav_id]]))[0].astype(np.float32)
        return int(q_values.argmax()), q_values


class DqnPolicy(GreedyOnQValues):
    """Greedy actions of a Q-network on the observations of ``builder`` (one network for all UAVs):
    an :class:`~uav_harvest.learning.observation.ObservationBuilder` (maps) or a
    :class:`~uav_harvest.learning.observation.ScalarObservationBuilder` with its network.

    With a ``precision`` (one of ``uav_harvest.policy.onnx_runtime.PRECISIONS``, CPU only) batches of up to
    ``SMALL_BATCH_AGENTS`` agents (a policy node's one UAV) go through a
    :class:`~uav_harvest.policy.onnx_runtime.CpuPolicy` (the network exported to ONNX Runtime), a copy of the
    weights made here: give one only for weights that no longer change (new weights, new DqnPolicy).
    Larger batches, and every batch without a precision, call the network as is (e.g. the learner's
    live online network). A reduced precision (int8, int8_first) is checked on :func:`probe_inputs` of
    ``grid_map`` and falls back to fp32 where it takes the float32 network's greedy action too rarely
    on this CPU: ``precision_in_use`` and ``agreement`` say what came of it.
    """

    name = "dqn"

    def __init__(self, network, builder, description: str = "DDQN policy", device: str = "cpu",
                 precision: str | None = None, return_reserve: int | None = None, info=None,
                 grid_map: GridMap | None = None) -> None:
        self.network = network
        self.builder = builder
        self.return_reserve = return_reserve  # the low-battery return it was trained with (None: none)
        # What its policy file says (checkpoint.PolicyInfo: map, inputs, return, averaged_from); None for
        # a network that did not come from a policy file (a checkpoint, the learner's live network).
        self.info = info
        self.description = description + ("" if return_reserve is None else
                                          f", trained with the low-battery return (reserve {return_reserve})")
        self.device = device
        self.precision = precision
        self.small_batch = None
        if precision is not None and str(device) == "cpu":
            probe = None
            if precision != "fp32":
                if grid_map is None:
                    raise ValueError(f"precision {precision} is checked on decisions on its map: give grid_map")
                probe = probe_inputs(network, builder, grid_map)
            self.small_batch = CpuPolicy(network, precision=precision, probe=probe)

    @property
    def precision_in_use(self) -> str | None:
        """The precision small batches are decided in (fp32 where a reduced one failed its check), or None."""
        return None if self.small_batch is None else self.small_batch.precision

    @property
    def agreement(self) -> float | None:
        """Share of probe decisions in which the reduced precision took the float32 network's greedy action
        (None: no reduced precision)."""
        return None if self.small_batch is None else self.small_batch.agreement

    def q_values_of(self, state: MissionBatch, agents: np.ndarray) -> np.ndarray:
        """Q-values float32 [A, 6] of ``agents`` (int [A, 2] of (mission, uav)), in chunks."""
        import torch  # deferred: torch

        if self.small_batch is not None and 0 < len(agents) <= SMALL_BATCH_AGENTS:
            observation = self.builder.build(state, agents)
            return self.small_batch.q_values(*observation.to_numpy())
        parts = []
        with torch.inference_mode():
            for start in range(0, len(agents), MAX_AGENTS_PER_FORWARD):
                observation = self.builder.build(state, agents[start:start + MAX_AGENTS_PER_FORWARD])
                parts.append(self.network(*observation.to_torch(self.device)).float().cpu().numpy())
        return np.concatenate(parts) if parts else np.zeros((0, NUM_ACTIONS), dtype=np.float32)


def probe_inputs(network, builder, grid_map: GridMap, missions: int = PROBE_MISSIONS,
                 steps: int = PROBE_STEPS) -> tuple[np.ndarray, ...]:
    """The network's inputs (float32 arrays [P, ...]) of every flying UAV at each of the first ``steps``
    steps of ``missions`` seeded scenarios of ``grid_map`` flown by ``network``'s greedy actions (on the
    CPU, as built by ``builder``): the same arrays for the same weights."""
    import torch  # deferred: torch

    def q_of(observation) -> np.ndarray:
        with torch.inference_mode():
            return network(*observation.to_torch("cpu")).float().numpy()

    return probe_inputs_of(q_of, builder, grid_map, missions, steps)


def probe_inputs_of(q_of, builder, grid_map: GridMap, missions: int = PROBE_MISSIONS,
                    steps: int = PROBE_STEPS, greedy: list | None = None) -> tuple[np.ndarray, ...]:
    """:func:`probe_inputs` flown by the greedy actions of ``q_of(observation) -> Q-values [A, 6]`` (e.g. a
    float32 ONNX Runtime session, where there is no torch); ``greedy``, a list, gets those greedy actions of
    every probe row appended (int64 arrays in order), the reference a reduced precision is checked against."""
    world = World(grid_map)
    state = world.reset([sample_scenario(grid_map, ScenarioSpec(), PROBE_SEED + k) for k in range(missions)])
    parts: list[tuple[np.ndarray, ...]] = []
    for _ in range(steps):
        agents = np.argwhere(state.uav_active)
        if not len(agents):
            break
        observation = builder.build(state, agents)
        q = q_of(observation)
        if greedy is not None:
            greedy.append(np.asarray(q).argmax(axis=1))
        parts.append(tuple(observation.to_numpy()))
        actions = np.full(state.uav_mask.shape, Action.HOVER, dtype=np.int8)
        actions[agents[:, 0], agents[:, 1]] = q.argmax(axis=1)
        state = world.step(actions).state
    return tuple(np.concatenate(arrays).astype(np.float32, copy=False) for arrays in zip(*parts, strict=True))


def dqn_policy_from_network(network, grid_map: GridMap, observation_config, description: str = "DDQN policy",
                            device: str = "cpu") -> DqnPolicy:
    """Wrap a Q-network (e.g. the learner's online network, shared, not copied) as a policy; its
    observations are of ``observation_config.kind`` (maps or scalar)."""

    return DqnPolicy(network, observation_encoder(grid_map, observation_config), description, device)


def load_policy_file(path: str | Path, grid_map: GridMap, device: str = "cpu", precision: str | None = None,
                     kind: str | None = None) -> DqnPolicy:
    """A safetensors policy file or a training checkpoint as a :class:`DqnPolicy` (map checked);
    ``precision`` as in :class:`DqnPolicy`; ``kind`` (maps / scalar) refuses a policy of the other
    observation kind."""
    from uav_harvest.learning.checkpoint import check_kind  # deferred: torch

    path = Path(path)
    if path.suffix == ".safetensors":
        from uav_harvest.learning.checkpoint import load_policy  # deferred: torch

        network, info = load_policy(path, grid_map, kind=kind)
        builder = observation_encoder(grid_map, info.observation, info.max_uavs, info.max_devices)
        if info.kind == "maps":
            maps_builder = cast(ObservationBuilder, builder)  # observation_encoder's for kind maps
            if (tuple(maps_builder.global_shape) != tuple(info.global_shape or ())
                    or maps_builder.local_size != info.local_size):
                raise UserInputError(f"{path}: the network's inputs {info.global_shape}/{info.local_size} do not "
                                     f"fit map '{grid_map.name}' ({maps_builder.global_shape}/"
                                     f"{maps_builder.local_size})")
        from uav_harvest.learning.averaging import averaged_description  # deferred: torch

        what = "DDQN policy file" if info.kind == "maps" else "scalar-input DDQN policy file"
        averaged = averaged_description(info.averaged_from)
        description = f"{what} {path}" + (f", {averaged}" if averaged else "")
        return DqnPolicy(network.to(device), builder, description, device, precision, info.return_reserve, info,
                         grid_map=grid_map)

    from uav_harvest.learning.checkpoint import load_checkpoint  # deferred: torch

    checkpoint = load_checkpoint(path, grid_map)
    observation = checkpoint.config.observation
    check_kind(path, observation.kind, kind)
    builder = observation_encoder(grid_map, observation)
    network = builder.network()
    try:
        network.load_state_dict(checkpoint.agent["online"])
    except (KeyError, TypeError, RuntimeError) as error:
        raise UserInputError(f"{path}: checkpoint's network does not fit map '{grid_map.name}' "
                             f"({state_dict_mismatch(error)})") from None
    network.eval()
    what = "DDQN checkpoint" if observation.kind == "maps" else "scalar-input DDQN checkpoint"
    return DqnPolicy(network.to(device), builder, f"{what} {path} (step {checkpoint.step})", device, precision,
                     checkpoint.config.return_reserve, grid_map=grid_map)
