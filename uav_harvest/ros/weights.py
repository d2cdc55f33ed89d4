"""PolicyWeights messages <-> Q-networks (the learner publishes them, dqn policy nodes load them).

The payload is a complete policy file, exactly what :func:`uav_harvest.learning.checkpoint.save_policy`
writes (safetensors: the network's tensors plus, in its metadata, the map hash, the observation
config and the low-battery return it is trained with), so a message can be saved as a
``.safetensors`` file and a policy node rebuilds the network and its observations from the message
alone. The one file format stays defined in the core: both
directions go through a file in a RAM-backed temporary folder (``/dev/shm`` where it exists), which
costs some 25 ms to encode and 10 ms to decode the 4.7 MB of the manhattan32 network.

Each version also goes out as an ONNX policy file (:func:`onnx_weights_to_msg`, ``format`` ``onnx``, on
``/learner/policy_weights_onnx``): the same weights exported in float32 with the policy file's metadata
(:mod:`uav_harvest.policy.onnx_file`), which a policy node reads with ONNX Runtime alone
(:func:`onnx_weights_from_msg`, no torch).

``version`` counts the learner's publications (0 = its initial network), ``updates`` its gradient
updates so far; ``map_hash`` repeats the payload's map hash so a reader can refuse another map's
weights before decoding anything.
"""
from __future__ import annotations

import array
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from uav_harvest.errors import UserInputError
from uav_harvest.policy.onnx_file import onnx_policy_bytes, read_onnx_policy
from uav_harvest.ros.topics import FRAME_ID
from uav_harvest.sim.maps import GridMap

#: ``PolicyWeights.format`` of a safetensors policy file payload, and of an ONNX policy file payload.
PAYLOAD_FORMAT = "safetensors"
ONNX_PAYLOAD_FORMAT = "onnx"
_RAM_FOLDER = Path("/dev/shm")


def _scratch_folder():
    """A temporary folder, in RAM where possible (the policy file is written and read once)."""
    ram = _RAM_FOLDER if _RAM_FOLDER.is_dir() and os.access(_RAM_FOLDER, os.W_OK) else None
    return tempfile.TemporaryDirectory(prefix="uav_harvest_weights_", dir=ram)


def policy_file_bytes(network, grid_map: GridMap, observation, return_reserve: int | None = None) -> bytes:
    """The bytes of the policy file :func:`~uav_harvest.learning.checkpoint.save_policy` writes for ``network``
    (``return_reserve``: the low-battery return it is trained with, recorded in the file)."""
    from uav_harvest.learning.checkpoint import save_policy  # deferred: torch

    with _scratch_folder() as folder:
        path = Path(folder) / "policy.safetensors"
        save_policy(path, network, grid_map, observation, return_reserve=return_reserve)
        return path.read_bytes()


def weights_to_msg(network, grid_map: GridMap, observation, *, version: int, updates: int, stamp=None,
                   return_reserve: int | None = None):
    """A PolicyWeights message holding ``network`` (a QNetwork trained on ``grid_map``, with the
    low-battery return of ``return_reserve`` spare steps, None: without)."""
    from uav_harvest_msgs.msg import PolicyWeights  # deferred: uav_harvest_msgs

    message = PolicyWeights(version=int(version), updates=int(updates), map_hash=grid_map.content_hash,
                            format=PAYLOAD_FORMAT)
    # array('B', bytes) copies the buffer at once (a list of ints would cost seconds for 4.7 MB).
    message.payload = array.array("B", policy_file_bytes(network, grid_map, observation, return_reserve))
    message.header.frame_id = FRAME_ID
    if stamp is not None:
        message.header.stamp = stamp
    return message


@dataclass(frozen=True)
class ReceivedWeights:
    """A decoded PolicyWeights message: the rebuilt network (eval mode) and what the file said."""

    version: int
    updates: int
    network: Any  # QNetwork
    info: Any  # uav_harvest.learning.checkpoint.PolicyInfo


def weights_from_msg(message, grid_map: GridMap) -> ReceivedWeights:
    """Rebuild the network of a PolicyWeights message; UserInputError if it is for another map or broken."""
    from uav_harvest.learning.checkpoint import load_policy  # deferred: torch

    where = f"PolicyWeights version {message.version}"
    if message.format != PAYLOAD_FORMAT:
        raise UserInputError(f"{where}: payload format {message.format!r} is not {PAYLOAD_FORMAT!r}")
    if message.map_hash != grid_map.content_hash:
        raise UserInputError(f"{where}: weights for map hash {message.map_hash[:12]}, this node flies map "
                             f"'{grid_map.name}' (hash {grid_map.content_hash[:12]})")
    payload = message.payload
    data = payload.tobytes() if hasattr(payload, "tobytes") else bytes(payload)
    with _scratch_folder() as folder:
        path = Path(folder) / f"policy_weights_v{message.version}.safetensors"
        path.write_bytes(data)
        try:
            network, info = load_policy(path, grid_map)
        except UserInputError as error:
            # The temporary path means nothing to the reader: name the message instead.
            raise UserInputError(str(error).replace(str(path), where)) from None
    return ReceivedWeights(version=int(message.version), updates=int(message.updates), network=network, info=info)


def onnx_weights_to_msg(safetensors_message):
    """The ONNX twin of a safetensors PolicyWeights message (same version, updates, map hash and stamp): the
    network exported in float32 with the policy file's metadata (the learner has torch; readers need not)."""
    from uav_harvest_msgs.msg import PolicyWeights  # deferred: uav_harvest_msgs

    payload = safetensors_message.payload
    data = payload.tobytes() if hasattr(payload, "tobytes") else bytes(payload)
    message = PolicyWeights(version=safetensors_message.version, updates=safetensors_message.updates,
                            map_hash=safetensors_message.map_hash, format=ONNX_PAYLOAD_FORMAT)
    message.payload = array.array("B", onnx_policy_bytes(data))
    message.header = safetensors_message.header
    return message


@dataclass(frozen=True)
class ReceivedOnnxWeights:
    """A decoded ONNX PolicyWeights message (no torch): the ONNX policy and its version."""

    version: int
    updates: int
    policy: Any  # uav_harvest.policy.onnx_file.OnnxPolicy


def onnx_weights_from_msg(message, grid_map: GridMap) -> ReceivedOnnxWeights:
    """The ONNX policy of a PolicyWeights message of format ``onnx``; UserInputError for another format, another
    map or a broken payload."""
    where = f"PolicyWeights version {message.version}"
    if message.format != ONNX_PAYLOAD_FORMAT:
        raise UserInputError(f"{where}: payload format {message.format!r} is not {ONNX_PAYLOAD_FORMAT!r} (a policy "
                             "node decides with ONNX Runtime, without torch)")
    if message.map_hash != grid_map.content_hash:
        raise UserInputError(f"{where}: weights for map hash {message.map_hash[:12]}, this node flies map "
                             f"'{grid_map.name}' (hash {grid_map.content_hash[:12]})")
    payload = message.payload
    data = payload.tobytes() if hasattr(payload, "tobytes") else bytes(payload)
    return ReceivedOnnxWeights(version=int(message.version), updates=int(message.updates),
                               policy=read_onnx_policy(data, where, grid_map))
