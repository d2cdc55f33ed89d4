"""The repository's launch files, loaded without ROS 2's `launch` and `launch_ros` (not on PyPI): minimal
stand-ins that only record what a file asks for (node executables, namespaces, parameters); the file's own
logic runs unchanged. :func:`launch_nodes` evaluates a file's nodes for given launch arguments."""
from __future__ import annotations

import importlib.util
import sys
import types
from pathlib import Path

LAUNCH_FOLDER = Path(__file__).resolve().parents[2] / "launch"


class Recorded:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class _Configuration:
    def __init__(self, name):
        self.name = name

    def perform(self, context):
        return context[self.name]


STAND_INS = {
    "launch": {"LaunchDescription": Recorded},
    "launch.actions": {"DeclareLaunchArgument": Recorded, "OpaqueFunction": Recorded,
                       "SetEnvironmentVariable": Recorded, "LogInfo": Recorded},
    "launch.substitutions": {"LaunchConfiguration": _Configuration},
    "launch_ros": {},
    "launch_ros.actions": {"Node": Recorded},
}


def load_launch_file(name: str, monkeypatch):
    """launch/<name> as a module, with the stand-ins in sys.modules for as long as ``monkeypatch`` lasts."""
    for module_name, attributes in STAND_INS.items():
        module = types.ModuleType(module_name)
        module.__dict__.update(attributes)
        monkeypatch.setitem(sys.modules, module_name, module)
    spec = importlib.util.spec_from_file_location(name.replace(".", "_"), LAUNCH_FOLDER / name)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def launch_nodes(module, **values) -> tuple[dict, list]:
    """(declared arguments and their defaults, the actions the file's OpaqueFunction returns for ``values``)."""
    description = module.generate_launch_description()
    declared = {action.args[0]: action.kwargs["default_value"]
                for action in description.args[0] if "default_value" in action.kwargs}
    context = {name: default for name, (default, _) in module.ARGUMENTS.items()} | values
    [opaque] = [action for action in description.args[0] if "function" in action.kwargs]
    return declared, opaque.kwargs["function"](context)


def node_parameters(node: Recorded) -> dict:
    """The node's own parameters: its parameter dicts merged (params files left out)."""
    return {k: v for p in node.kwargs["parameters"] if isinstance(p, dict) for k, v in p.items()}


def params_files(node: Recorded) -> list[str]:
    return [p for p in node.kwargs["parameters"] if isinstance(p, str)]
