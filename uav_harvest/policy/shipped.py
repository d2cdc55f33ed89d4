"""The policies the package ships: ``uav_harvest/policy/shipped/<map>.safetensors``, its float32 ONNX export
``<map>.onnx`` (what a torch-free policy node flies) and the ``<map>.json`` beside them (what it is, how it
was made, its evaluated numbers and the ONNX file's SHA-256).
"""
from __future__ import annotations

import json
from pathlib import Path

from uav_harvest.sim.maps import GridMap

#: Largest policy file the package ships (issue bar).
MAX_SHIPPED_BYTES = 10 * 1024 * 1024


def shipped_policies_folder() -> Path:
    return Path(__file__).resolve().parent / "shipped"


def shipped_policy_path(grid_map: GridMap) -> Path | None:
    """The policy shipped for a bundled map (``uav_harvest/policy/shipped/<map>.safetensors``), if there is one."""
    path = shipped_policies_folder() / f"{grid_map.name}.safetensors"
    return path if path.is_file() else None


def shipped_onnx_path(grid_map: GridMap) -> Path | None:
    """The ONNX export shipped beside a map's policy (``<map>.onnx``, float32), if there is one."""
    path = shipped_policies_folder() / f"{grid_map.name}.onnx"
    return path if path.is_file() else None


def shipped_policy_metadata(grid_map: GridMap) -> dict | None:
    """The ``<map>.json`` written beside a shipped policy by :func:`ship_policy`, if there is one."""

    path = shipped_policies_folder() / f"{grid_map.name}.json"
    return json.loads(path.read_text()) if path.is_file() else None
