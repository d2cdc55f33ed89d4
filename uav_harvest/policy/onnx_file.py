"""Policy files as ONNX: what a drone's policy node decides with, read without torch.

An ONNX policy file (``<name>.onnx``) is the float32 Q-network of a safetensors policy file
(:func:`uav_harvest.learning.checkpoint.save_policy`) exported by ``torch.onnx`` (batch size left free),
with the safetensors file's metadata copied into the model's ``metadata_props`` (map name and hash,
observation kind and config, input shapes or slots, low-battery return, averaged_from) plus
``onnx_format`` and the SHA-256 of the safetensors file it was exported from (``weights_sha256``). So a
node rebuilds the observations from the ONNX file alone, and a stale ONNX file beside newer weights is
recognised. Writing one needs torch (:func:`export_onnx_policy`, ``uav-harvest model onnx``); reading
one (:func:`read_onnx_policy`) needs only numpy, onnx and ONNX Runtime.

``model ship`` writes ``<map>.onnx`` beside ``<map>.safetensors`` and records its hash in ``<map>.json``
(``onnx``); the learner publishes every weight version as one (``PolicyWeights.format`` ``onnx``).
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from uav_harvest.errors import UserInputError
from uav_harvest.files import atomic_write
from uav_harvest.learning.config import ObservationConfig
from uav_harvest.policy.onnx_runtime import ONNX_OPSET, export_onnx
from uav_harvest.sim.maps import GridMap

#: ``onnx_format`` of an ONNX policy file, and its version.
ONNX_POLICY_FORMAT = "uav_harvest.policy.onnx"
ONNX_FORMAT_VERSION = "1"
#: The safetensors policy format whose metadata an ONNX policy file carries (checkpoint.POLICY_FORMAT).
_WEIGHTS_FORMAT = "uav_harvest.policy"
_WEIGHTS_FORMAT_VERSION = "1"


@dataclass(frozen=True)
class OnnxPolicyInfo:
    """What an ONNX policy file says about its network (the fields of checkpoint.PolicyInfo, read
    without torch) and where its weights came from."""

    map_name: str
    map_hash: str
    global_shape: tuple[int, int] | None  # maps policies: the network's global map; None for scalar ones
    local_size: int | None
    observation: ObservationConfig
    max_uavs: int | None = None  # scalar policies: the UAV and device slots of the input
    max_devices: int | None = None
    return_reserve: int | None = None
    averaged_from: tuple[str, ...] = ()
    weights_sha256: str = ""  # of the safetensors policy file it was exported from

    @property
    def kind(self) -> str:
        return self.observation.kind


@dataclass(frozen=True)
class OnnxPolicy:
    """A read ONNX policy: the serialized model, what it says, and the SHA-256 of the bytes."""

    model: bytes
    info: OnnxPolicyInfo
    sha256: str


def sha256_of(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def file_sha256(path: str | Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def onnx_path_beside(policy_file: str | Path) -> Path:
    """``<folder>/<stem>.onnx`` of a ``.safetensors`` policy file."""
    path = Path(policy_file)
    return path.with_suffix(".onnx")


# --- reading (no torch) ---------------------------------------------------------------------------------


def _parse_info(metadata: dict[str, str], where: str) -> OnnxPolicyInfo:
    if metadata.get("onnx_format") != ONNX_POLICY_FORMAT:
        raise UserInputError(f"{where}: not a uav_harvest ONNX policy (no '{ONNX_POLICY_FORMAT}' marker in its "
                             "metadata; write one with `uav-harvest model onnx POLICY.safetensors`)")
    if metadata.get("onnx_format_version") != ONNX_FORMAT_VERSION:
        raise UserInputError(f"{where}: ONNX policy format version {metadata.get('onnx_format_version')!r} is "
                             f"not supported (this version reads {ONNX_FORMAT_VERSION})")
    try:
        known = {field.name for field in fields(ObservationConfig)}
        stored = json.loads(metadata["observation"])
        unknown = sorted(set(stored) - known)
        if unknown:
            raise ValueError(f"observation settings {unknown} unknown to this version")
        observation = ObservationConfig(**stored)
        if observation.kind != metadata.get("kind", "maps"):
            raise ValueError(f"kind {metadata.get('kind')!r} but observation kind {observation.kind!r}")
        return_reserve = int(metadata["return_reserve"]) if "return_reserve" in metadata else None
        if return_reserve is not None and return_reserve < 0:
            raise ValueError(f"return_reserve {return_reserve} is negative")
        averaged_from = tuple(str(name) for name in json.loads(metadata.get("averaged_from", "[]")))
        common: dict[str, Any] = dict(map_name=metadata["map_name"], map_hash=metadata["map_hash"],
                                      observation=observation, return_reserve=return_reserve,
                                      averaged_from=averaged_from, weights_sha256=metadata.get("weights_sha256", ""))
        if observation.kind == "scalar":
            return OnnxPolicyInfo(global_shape=None, local_size=None, max_uavs=int(metadata["max_uavs"]),
                                  max_devices=int(metadata["max_devices"]), **common)
        shape: tuple[Any, ...] = tuple(int(value) for value in json.loads(metadata["global_shape"]))
        return OnnxPolicyInfo(global_shape=shape, local_size=int(metadata["local_size"]), **common)
    except (KeyError, TypeError, ValueError) as error:
        raise UserInputError(f"{where}: ONNX policy metadata is incomplete ({error})") from None


def read_onnx_policy(data: bytes, where: str, grid_map: GridMap | None = None) -> OnnxPolicy:
    """The ONNX policy in ``data`` (named ``where`` in messages); UserInputError if it is not one, is
    broken, or (with ``grid_map``) was trained on another map."""
    import onnx  # deferred: onnx

    try:
        model = onnx.load_model_from_string(bytes(data))
    except Exception as error:  # protobuf's DecodeError and onnx's own: the bytes are not a model
        raise UserInputError(f"{where}: not a readable ONNX model ({type(error).__name__})") from None
    metadata = {entry.key: entry.value for entry in model.metadata_props}
    del model
    info = _parse_info(metadata, where)
    if grid_map is not None and info.map_hash != grid_map.content_hash:
        raise UserInputError(f"{where}: trained on map '{info.map_name}' (content hash {info.map_hash[:12]}), not "
                             f"on map '{grid_map.name}' (content hash {grid_map.content_hash[:12]})")
    return OnnxPolicy(model=bytes(data), info=info, sha256=sha256_of(data))


def load_onnx_policy_file(path: str | Path, grid_map: GridMap | None = None) -> OnnxPolicy:
    """An ``.onnx`` policy file; UserInputError if it is missing, not ours, or for another map."""
    path = Path(path)
    if not path.is_file():
        raise UserInputError(f"{path}: no such ONNX policy file")
    return read_onnx_policy(path.read_bytes(), str(path), grid_map)


def check_onnx_matches_weights(policy: OnnxPolicy, onnx_path: Path, weights_path: Path) -> None:
    """Refuse an ONNX file that was not exported from the safetensors file beside it (stale)."""
    if not weights_path.is_file():
        return
    actual = file_sha256(weights_path)
    if policy.info.weights_sha256 != actual:
        raise UserInputError(
            f"{onnx_path}: was exported from other weights than {weights_path} (weights SHA-256 "
            f"{policy.info.weights_sha256[:12] or 'not recorded'}, the file's {actual[:12]}); write it again with "
            f"`uav-harvest model onnx {weights_path}`")


# --- writing (torch) ------------------------------------------------------------------------------------


def onnx_policy_bytes(policy_file: bytes) -> bytes:
    """The ONNX policy of the safetensors policy file ``policy_file`` (its bytes): the network exported in
    float32 with the file's metadata and SHA-256 (the learner calls this for every weight version)."""
    from safetensors import safe_open  # deferred: safetensors

    from uav_harvest.learning.checkpoint import load_policy  # deferred: torch

    with tempfile.TemporaryDirectory(prefix="uav_harvest_onnx_") as folder:
        path = Path(folder) / "policy.safetensors"
        path.write_bytes(policy_file)
        network, _ = load_policy(path)
        with safe_open(str(path), framework="pt") as handle:
            metadata = dict(handle.metadata() or {})
    return _with_metadata(network, metadata, sha256_of(policy_file))


def _with_metadata(network, weights_metadata: dict[str, str], weights_sha256: str) -> bytes:
    import onnx  # deferred: onnx


    if weights_metadata.get("format") != _WEIGHTS_FORMAT or weights_metadata.get("format_version") != \
            _WEIGHTS_FORMAT_VERSION:
        raise ValueError(f"not a policy file's metadata: {weights_metadata.get('format')!r}")
    model = onnx.load_model_from_string(export_onnx(network))
    metadata = {key: value for key, value in weights_metadata.items() if key not in ("format", "format_version")}
    metadata |= {"onnx_format": ONNX_POLICY_FORMAT, "onnx_format_version": ONNX_FORMAT_VERSION,
                 "weights_sha256": weights_sha256, "opset": str(ONNX_OPSET), "precision": "fp32"}
    del model.metadata_props[:]
    for key, value in sorted(metadata.items()):
        entry = model.metadata_props.add()
        entry.key, entry.value = key, str(value)
    model.producer_name = "uav_harvest"
    return model.SerializeToString()


def export_onnx_policy(policy_file: str | Path, out: str | Path | None = None) -> Path:
    """Write the ONNX policy of a ``.safetensors`` policy file (default: beside it, ``<stem>.onnx``)
    atomically; a shipping record ``<stem>.json`` beside a shipped file gets its ``onnx`` entry
    (file, SHA-256, size, the weights' SHA-256). Returns the ONNX file's path."""
    from uav_harvest.learning.checkpoint import load_policy  # deferred: torch (refuses what is not a policy)

    source = Path(policy_file)
    if source.suffix != ".safetensors":
        raise UserInputError(f"{source}: an ONNX policy is written from a .safetensors policy file")
    load_policy(source)  # one clear line for a file that is not ours
    target = Path(out) if out is not None else onnx_path_beside(source)
    if target.suffix != ".onnx":
        raise UserInputError(f"--out {target}: an ONNX policy file ends in .onnx")
    data = onnx_policy_bytes(source.read_bytes())
    atomic_write(target, data, parents=True)
    record = source.with_suffix(".json")
    if out is None and record.is_file():
        metadata = json.loads(record.read_text())
        if isinstance(metadata, dict) and Path(str(metadata.get("file", ""))).name == source.name:
            metadata["onnx"] = {"file": str(Path(str(metadata["file"])).with_suffix(".onnx")),
                                "sha256": sha256_of(data), "size_bytes": len(data),
                                "weights_sha256": file_sha256(source), "precision": "fp32"}
            atomic_write(record, json.dumps(metadata, indent=2, sort_keys=True) + "\n")
    return target


def onnx_cache_folder() -> Path:
    """Where :func:`onnx_policy_for_nodes` keeps the exports it makes (``$XDG_CACHE_HOME/uav_harvest/onnx``)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "uav_harvest" / "onnx"


def onnx_policy_for_nodes(source: str | Path, policy, grid_map: GridMap) -> Path:
    """The ONNX policy file policy nodes fly for a policy a user named (``uav-harvest mission --policy``):
    an ``.onnx`` as it is, the ``.onnx`` exported from a ``.safetensors`` beside it where its weights hash
    matches, else an export of ``policy``'s network (a :class:`~uav_harvest.policy.dqn.DqnPolicy`: a policy
    file, checkpoint or run folder, loaded with torch by the caller) into :func:`onnx_cache_folder`, named
    by its content, so the same weights are exported once. The nodes themselves never export."""
    path = Path(source)
    if path.suffix == ".onnx":
        return path.resolve()
    if path.suffix == ".safetensors":
        beside = onnx_path_beside(path)
        if beside.is_file():
            found = load_onnx_policy_file(beside, grid_map)
            if found.info.weights_sha256 == file_sha256(path):
                return beside.resolve()
    from uav_harvest.learning.checkpoint import save_policy  # deferred: torch

    with tempfile.TemporaryDirectory(prefix="uav_harvest_onnx_") as folder:
        weights = Path(folder) / "policy.safetensors"
        save_policy(weights, policy.network, grid_map, policy.builder.config, policy.return_reserve)
        data = weights.read_bytes()
    target = onnx_cache_folder() / f"{path.stem or 'policy'}-{sha256_of(data)[:16]}.onnx"
    if not target.is_file():
        atomic_write(target, onnx_policy_bytes(data), parents=True)
    return target
