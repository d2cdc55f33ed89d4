"""Training checkpoints (exact resume) and weights-only policy files.

A checkpoint (``torch.save``) holds the online and target networks, the optimizer, the step counter,
the RNG states (numpy Generator, python ``random``, torch), the learning config, the map's name and
content hash, optionally the replay memory, and a format marker and version. Everything in it is a
tensor or a plain dict / list / tuple / int / float / str, so it loads with
``torch.load(weights_only=True)``: opening a checkpoint never runs code from the file.

A policy file (safetensors) holds only the network weights and, in its metadata, what is needed to
rebuild the network and its observations (map hash, observation kind and config; local size and
global pool for a map-based network, the UAV and device slots for a scalar-input one) and, for a
policy trained with the low-battery return, its reserve: the policy expects the safety controller to
fly it home.

Both are written atomically (:func:`uav_harvest.files.atomic_write`), so an
interrupted save leaves the previous file intact. A file that is not ours, is damaged, or belongs
to another map is refused with a :class:`~uav_harvest.errors.UserInputError`.
"""
from __future__ import annotations

import json
import random
import re
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch

from uav_harvest.errors import UserInputError
from uav_harvest.files import atomic_write
from uav_harvest.learning.config import LearningConfig, ObservationConfig, learning_config_from_dict
from uav_harvest.learning.fit import state_dict_mismatch
from uav_harvest.learning.observation import map_global_pool, scalar_observation_size
from uav_harvest.sim.maps import GridMap

CHECKPOINT_FORMAT = "uav_harvest.checkpoint"
POLICY_FORMAT = "uav_harvest.policy"
FORMAT_VERSION = 1


@dataclass
class Checkpoint:
    agent: dict  # DDQNAgent.state_dict()
    step: int
    config: LearningConfig
    map_name: str
    map_hash: str
    rng_states: dict
    replay: dict | None = None  # ReplayMemory.state_dict()
    extra: dict = field(default_factory=dict)


def capture_rng_states(numpy_rng: np.random.Generator | None = None) -> dict:
    """RNG states as plain values: numpy Generator state dict, python ``random`` tuple, torch tensor."""
    return {
        "numpy": numpy_rng.bit_generator.state if numpy_rng is not None else None,
        "python": random.getstate(),
        "torch": torch.get_rng_state(),
    }


def restore_rng_states(states: dict, numpy_rng: np.random.Generator | None = None) -> None:
    """Put back what :func:`capture_rng_states` took (``numpy_rng`` is set in place)."""
    if numpy_rng is not None and states.get("numpy") is not None:
        numpy_rng.bit_generator.state = states["numpy"]
    python_state = states["python"]
    random.setstate((python_state[0], tuple(python_state[1]), python_state[2]))
    torch.set_rng_state(states["torch"])


def save_checkpoint(path: str | Path, *, agent, config: LearningConfig, grid_map: GridMap, step: int,
                    numpy_rng: np.random.Generator | None = None, replay=None, extra: dict | None = None) -> None:
    """Write a training checkpoint atomically (``agent``: DDQNAgent, ``replay``: ReplayMemory or None)."""
    payload = {
        "format": CHECKPOINT_FORMAT,
        "format_version": FORMAT_VERSION,
        "agent": agent.state_dict(),
        "step": int(step),
        "config": config.to_dict(),
        "map_name": grid_map.name,
        "map_hash": grid_map.content_hash,
        "rng_states": capture_rng_states(numpy_rng),
        "replay": replay.state_dict() if replay is not None else None,
        "extra": dict(extra or {}),
    }
    atomic_write(path, lambda temporary: torch.save(payload, str(temporary)), parents=True)


def load_checkpoint(path: str | Path, grid_map: GridMap | None = None) -> Checkpoint:
    """Read a checkpoint; with ``grid_map`` also check it was trained on that map."""
    path = Path(path)
    payload = _torch_load(path, "checkpoint")
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise UserInputError(f"{path}: not a uav_harvest checkpoint (no '{CHECKPOINT_FORMAT}' marker)")
    if payload.get("format_version") != FORMAT_VERSION:
        raise UserInputError(f"{path}: checkpoint format version {payload.get('format_version')!r} is not "
                             f"supported (this version reads {FORMAT_VERSION})")
    try:
        checkpoint = Checkpoint(
            agent=payload["agent"],
            step=int(payload["step"]),
            config=learning_config_from_dict(payload["config"], source=f"{path} (stored config)"),
            map_name=str(payload["map_name"]),
            map_hash=str(payload["map_hash"]),
            rng_states=payload["rng_states"],
            replay=payload["replay"],
            extra=payload["extra"],
        )
    except (KeyError, TypeError, ValueError) as error:
        raise UserInputError(f"{path}: checkpoint is incomplete ({error!r})") from None
    if grid_map is not None:
        check_map(path, checkpoint.map_name, checkpoint.map_hash, grid_map)
    return checkpoint


def check_map(path: Path, map_name: str, map_hash: str, grid_map: GridMap) -> None:
    if map_hash != grid_map.content_hash:
        raise UserInputError(
            f"{path}: trained on map '{map_name}' (content hash {map_hash[:12]}), not on map "
            f"'{grid_map.name}' (content hash {grid_map.content_hash[:12]})")


# --- weights-only policy files (safetensors) ----------------------------------------------------


@dataclass(frozen=True)
class PolicyInfo:
    map_name: str
    map_hash: str
    global_shape: tuple[int, int] | None  # maps policies: the network's global map; None for scalar ones
    local_size: int | None  # maps policies: l; None for scalar ones
    observation: ObservationConfig  # its ``kind`` says which network the file holds
    max_uavs: int | None = None  # scalar policies: the UAV and device slots of the input
    max_devices: int | None = None
    return_reserve: int | None = None  # trained with the low-battery return of this reserve (None: without)
    averaged_from: tuple[str, ...] = ()  # uav-harvest model average: the files whose mean weights these are

    @property
    def kind(self) -> str:
        return self.observation.kind


#: What each observation kind's policy file holds, for messages.
_KIND_NAMES = {"maps": "map-based", "scalar": "scalar-input"}
_KIND_NETWORKS = {"maps": "global-local maps, QNetwork", "scalar": "concatenated scalars, ScalarQNetwork"}


def save_policy(path: str | Path, network: torch.nn.Module, grid_map: GridMap, observation: ObservationConfig,
                return_reserve: int | None = None, averaged_from: tuple[str, ...] = ()) -> None:
    """Write the weights of a Q-network as safetensors, atomically: a
    :class:`~uav_harvest.learning.model.QNetwork` for ``observation.kind`` maps, a
    :class:`~uav_harvest.learning.model.ScalarQNetwork` (slots of the map's largest scenario) for scalar.
    ``return_reserve``: the low-battery return the network was trained with (recorded so that whoever
    flies it turns the same return on); ``averaged_from``: the policy files it is the mean of."""

    from safetensors.torch import save_file  # deferred: safetensors

    from uav_harvest.learning.model import QNetwork, ScalarQNetwork  # deferred: torch

    observation_dict = asdict(observation)
    metadata = {
        "format": POLICY_FORMAT,
        "format_version": str(FORMAT_VERSION),
        "map_name": grid_map.name,
        "map_hash": grid_map.content_hash,
        "kind": observation.kind,
    }
    if return_reserve is not None:
        if int(return_reserve) < 0:
            raise ValueError(f"return_reserve must be >= 0 or None, got {return_reserve}")
        metadata["return_reserve"] = str(int(return_reserve))
    if averaged_from:
        metadata["averaged_from"] = json.dumps([str(name) for name in averaged_from])
    is_scalar = isinstance(network, ScalarQNetwork)
    if is_scalar != (observation.kind == "scalar"):
        raise ValueError(f"a {type(network).__name__} does not go with observation kind {observation.kind!r}")
    if is_scalar:
        ranges = grid_map.scenario_ranges
        max_uavs, max_devices = int(ranges.uavs[1]), int(ranges.devices[1])
        if network.inputs != scalar_observation_size(max_uavs, max_devices):
            raise ValueError(f"a ScalarQNetwork of {network.inputs} inputs does not fit map '{grid_map.name}' "
                             f"({max_uavs} UAVs, {max_devices} devices)")
        metadata.update({"max_uavs": str(max_uavs), "max_devices": str(max_devices),
                         "scalar_inputs": str(network.inputs)})
    else:
        # Resolved against the map, so the file stands on its own.
        maps_network = cast(QNetwork, network)
        observation_dict["global_pool"] = map_global_pool(grid_map, observation)
        observation_dict["local_size"] = int(maps_network.local_size)
        metadata.update({"global_shape": json.dumps(list(maps_network.global_shape)),
                         "local_size": str(maps_network.local_size)})
    metadata["observation"] = json.dumps(observation_dict)
    tensors = {name: tensor.detach().cpu().contiguous() for name, tensor in network.state_dict().items()}
    atomic_write(path, lambda temporary: save_file(tensors, str(temporary), metadata=metadata), parents=True)


def load_policy(path: str | Path, grid_map: GridMap | None = None, kind: str | None = None):
    """Rebuild the Q-network of a policy file: ``(network, PolicyInfo)``; checks the map when given
    and, with ``kind`` (maps / scalar), that the file holds a policy of that observation kind."""
    from safetensors import SafetensorError  # deferred: safetensors
    from safetensors.torch import load_file  # deferred: safetensors

    from uav_harvest.learning.model import QNetwork, ScalarQNetwork  # deferred: torch

    path = Path(path)
    if not path.is_file():
        raise UserInputError(f"{path}: no such policy file")
    try:
        from safetensors import safe_open  # deferred: safetensors

        with safe_open(str(path), framework="pt") as handle:
            metadata = handle.metadata() or {}
        tensors = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as error:
        raise UserInputError(f"{path}: not a readable safetensors policy file ({error})") from None
    if metadata.get("format") != POLICY_FORMAT:
        raise UserInputError(f"{path}: not a uav_harvest policy file (no '{POLICY_FORMAT}' marker)")
    if metadata.get("format_version") != str(FORMAT_VERSION):
        raise UserInputError(f"{path}: policy format version {metadata.get('format_version')!r} is not supported")
    file_kind = metadata.get("kind", "maps")  # files written before the scalar kind existed are maps policies
    if file_kind not in _KIND_NAMES:
        raise UserInputError(f"{path}: unknown policy kind {file_kind!r} (known: {', '.join(_KIND_NAMES)})")
    check_kind(path, file_kind, kind)
    try:
        observation = ObservationConfig(**json.loads(metadata["observation"]))
        if observation.kind != file_kind:
            raise ValueError(f"kind {file_kind!r} but observation kind {observation.kind!r}")
        return_reserve = int(metadata["return_reserve"]) if "return_reserve" in metadata else None
        averaged_from = tuple(str(name) for name in json.loads(metadata.get("averaged_from", "[]")))
        if return_reserve is not None and return_reserve < 0:
            raise ValueError(f"return_reserve {return_reserve} is negative")
        if file_kind == "scalar":
            info = PolicyInfo(map_name=metadata["map_name"], map_hash=metadata["map_hash"], global_shape=None,
                              local_size=None, observation=observation, max_uavs=int(metadata["max_uavs"]),
                              max_devices=int(metadata["max_devices"]), return_reserve=return_reserve,
                              averaged_from=averaged_from)
            network: torch.nn.Module = ScalarQNetwork(int(metadata["scalar_inputs"]), observation.scalar_hidden,
                                                      observation.scalar_hidden_layers)
        else:
            global_shape, local_size = tuple(json.loads(metadata["global_shape"])), int(metadata["local_size"])
            info = PolicyInfo(map_name=metadata["map_name"], map_hash=metadata["map_hash"],
                              global_shape=global_shape, local_size=local_size, observation=observation,
                              return_reserve=return_reserve, averaged_from=averaged_from)
            network = QNetwork(global_shape, local_size, scalar_inputs=3 if observation.battery_inputs else 1)
        network.load_state_dict(tensors)
    except (KeyError, TypeError, ValueError, RuntimeError) as error:
        raise UserInputError(f"{path}: policy file is incomplete or does not fit the network "
                             f"({state_dict_mismatch(error)})") from None
    if grid_map is not None:
        check_map(path, info.map_name, info.map_hash, grid_map)
    network.eval()
    return network, info


def check_kind(path: Path, found: str, expected: str | None) -> None:
    """Refuse a policy of another observation kind than ``expected`` (None: any)."""
    if expected is not None and found != expected:
        raise UserInputError(
            f"{path}: holds a {_KIND_NAMES.get(found, found)} policy ({_KIND_NETWORKS.get(found, '?')}), "
            f"expected a {_KIND_NAMES.get(expected, expected)} one (observation.kind {expected})"
        )


# --- helpers -------------------------------------------------------------------------------------


def _torch_load(path: Path, what: str) -> Any:
    if not path.is_file():
        raise UserInputError(f"{path}: no such {what} file")
    try:
        with warnings.catch_warnings():  # torch warns about pickle protocols of foreign files: we refuse those anyway
            warnings.simplefilter("ignore", UserWarning)
            return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # zip, pickle, EOF errors and weights_only refusals all mean "not ours"
        first_line = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        if "Weights only load failed" in first_line:
            # torch's own text goes on to suggest weights_only=False, i.e. running the file's code: never.
            text = str(error)
            wanted = re.search(r"GLOBAL (\S+)", text)
            if wanted:
                raise UserInputError(
                    f"{path}: not a readable {what}: it asks to load the Python object "
                    f"{wanted.group(1)}, which is never loaded (it could run code)"
                ) from None
            detail = re.search(r"WeightsUnpickler error:\s*(\S[^\n]*)", text)
            raise UserInputError(
                f"{path}: not a readable {what}: not a torch checkpoint file"
                + (f" ({detail.group(1).strip()[:200]})" if detail else "")
            ) from None
        raise UserInputError(f"{path}: not a readable {what} ({type(error).__name__}: {first_line[:200]})") from None
