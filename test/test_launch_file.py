"""launch/mission.launch.py builds the graph `uav-harvest mission` starts.

ROS 2's `launch` and `launch_ros` are not on PyPI, so they cannot run here. The test loads the
launch file with minimal stand-ins for those two packages that only record what the file asks for
(node executables, namespaces, parameters); the file's own logic runs unchanged.
"""
from __future__ import annotations

import importlib.util
import sys
import types
from pathlib import Path

import pytest

LAUNCH_FILE = Path(__file__).resolve().parents[1] / "launch" / "mission.launch.py"


class _Recorded:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class _Configuration:
    def __init__(self, name):
        self.name = name

    def perform(self, context):
        return context[self.name]


@pytest.fixture()
def launch_module(monkeypatch):
    stand_ins = {
        "launch": {"LaunchDescription": _Recorded},
        "launch.actions": {"DeclareLaunchArgument": _Recorded, "OpaqueFunction": _Recorded,
                           "SetEnvironmentVariable": _Recorded},
        "launch.substitutions": {"LaunchConfiguration": _Configuration},
        "launch_ros": {},
        "launch_ros.actions": {"Node": _Recorded},
    }
    for name, attributes in stand_ins.items():
        module = types.ModuleType(name)
        module.__dict__.update(attributes)
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location("mission_launch", LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _nodes(module, **values):
    description = module.generate_launch_description()
    declared = {action.args[0]: action.kwargs["default_value"]
                for action in description.args[0] if "default_value" in action.kwargs}
    context = {name: default for name, (default, _) in module.ARGUMENTS.items()} | values
    [opaque] = [action for action in description.args[0] if "function" in action.kwargs]
    return declared, opaque.kwargs["function"](context)


def test_the_simulated_graph_has_world_sim_safety_and_one_policy_per_uav(launch_module):
    declared, nodes = _nodes(launch_module, uavs="3", record="true")
    assert {"map", "uavs", "policy", "telemetry"} <= set(declared)
    executables = [node.kwargs["executable"] for node in nodes]
    assert sorted(executables) == sorted(["safety_controller", "world_sim", "policy", "policy", "policy", "recorder"])
    policies = [node.kwargs for node in nodes if node.kwargs["executable"] == "policy"]
    assert [p["namespace"] for p in policies] == ["uav0", "uav1", "uav2"]
    assert [p["parameters"][-1]["uav_id"] for p in policies] == [0, 1, 2]
    assert all(Path(p["parameters"][0]).name == "manhattan32.yaml" for p in policies)


def test_fake_telemetry_swaps_world_sim_for_the_bridge_and_fake_vehicles(launch_module):
    from uav_harvest.ros.graph import GraphConfig

    _, nodes = _nodes(launch_module, uavs="2", devices="4", seed="5", record="false", telemetry="fake")
    executables = sorted(node.kwargs["executable"] for node in nodes)
    assert executables == sorted(["safety_controller", "telemetry_bridge", "fake_vehicle", "fake_vehicle",
                                  "policy", "policy"])
    config = GraphConfig(uavs=2, devices=4, seed=5, telemetry="fake")
    grid_map, scenario = config.flown_scenario()
    vehicles = [node.kwargs for node in nodes if node.kwargs["executable"] == "fake_vehicle"]
    assert [v["parameters"][-1] for v in vehicles] == [config.fake_vehicle_parameters(uav, grid_map, scenario)
                                                       for uav in range(2)]
    with pytest.raises(ValueError, match="telemetry"):
        _nodes(launch_module, telemetry="carrier-pigeon")


def _kinds(nodes) -> tuple[set[str], set[str], list[dict]]:
    policies = [node.kwargs["parameters"][-1] for node in nodes if node.kwargs["executable"] == "policy"]
    [safety] = [node.kwargs for node in nodes if node.kwargs["executable"] == "safety_controller"]
    return {p["kind"] for p in policies}, {p["checkpoint"] for p in policies}, safety["parameters"]


def test_policy_auto_flies_the_shipped_policy_with_its_return_and_else_greedy(launch_module, monkeypatch, tmp_path):
    import json

    from uav_harvest.policy import shipped

    monkeypatch.setattr(shipped, "shipped_policies_folder", lambda: tmp_path)
    _, nodes = _nodes(launch_module, uavs="2", record="false")
    kinds, _, safety = _kinds(nodes)
    assert kinds == {"greedy"} and not any("return_reserve" in p for p in safety if isinstance(p, dict))
    (tmp_path / "manhattan32.safetensors").write_bytes(b"weights")  # only its presence matters here
    (tmp_path / "manhattan32.json").write_text(json.dumps({"return_reserve": 1}))
    _, nodes = _nodes(launch_module, uavs="2", record="false")
    kinds, checkpoints, safety = _kinds(nodes)
    assert kinds == {"dqn"} and checkpoints == {""}  # '' = the shipped policy of the map
    assert {"return_reserve": 1} in safety
    _, nodes = _nodes(launch_module, uavs="2", record="false", policy="greedy")
    assert _kinds(nodes)[0] == {"greedy"}
    _, nodes = _nodes(launch_module, uavs="2", record="false", policy="/some/run/policy.safetensors")
    assert _kinds(nodes)[:2] == ({"dqn"}, {"/some/run/policy.safetensors"})
