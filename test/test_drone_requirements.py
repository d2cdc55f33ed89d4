"""requirements/drone.txt: what a companion computer installs beside ROS 2 (docs/real-drones.md). No torch,
matplotlib or tensorboard; every pin as in requirements/python.txt; everything a torch-free policy process
imports is pinned there or comes from ROS 2 and apt. (.ci/run resolves it for aarch64.)"""
from __future__ import annotations

import re
from pathlib import Path

from uav_harvest.bench.footprint import APT_PROVIDED, requirement_names

ROOT = Path(__file__).resolve().parents[1]


def pins(path: Path) -> dict[str, str]:
    found = {}
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, _, version = line.partition("==")
            found[re.sub(r"[-_.]+", "-", name).lower()] = version
    return found


def test_the_drone_requirements_hold_no_torch_and_pin_what_the_package_pins():
    drone, everything = pins(ROOT / "requirements" / "drone.txt"), pins(ROOT / "requirements" / "python.txt")
    assert not {"torch", "matplotlib", "tensorboard", "safetensors"} & set(drone)
    assert not set(APT_PROVIDED) & set(drone)  # apt's numpy and PyYAML on the drone
    assert all(version for version in drone.values()), drone  # every one pinned exactly
    for name, version in drone.items():
        assert everything.get(name, version) == version, (name, version, everything.get(name))
    assert {"onnx", "onnxruntime", "pymavlink"} <= set(requirement_names())
