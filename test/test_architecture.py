"""The package's import rule, read from the source (an AST walk over every import, function-local ones too).

Layers, lowest first; a package may import only the packages below it (docs/architecture.md):

    errors, resources, files, network      leaf modules shared by everything
    sim                                    the world model
    planners, learning                     greedy & co / observations, networks, DDQN
    policy                                 one protocol with its adapters
    evaluation, training, report           Monte Carlo, the trainer and recipes, EVALUATION.md
    vehicle, envs                          telemetry conversion, PettingZoo
    ros                                    rclpy glue (topics, params, conversions, graph)
    bags                                   MCAP bags (reads and writes ROS messages, no rclpy)
    nodes                                  thin rclpy nodes
    bench, commands, cli                   benchmarks and the command line

Only ros/ and nodes/ import rclpy; bags/ and ros/ never import nodes/. A function-local import only
defers a heavy dependency (torch, rclpy, matplotlib, ...), and says so with ``# deferred: <what>``.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "uav_harvest"
LEAVES = {"errors", "resources", "files", "network", "progress", "help_text", "__init__"}
ROS_FREE = ("sim", "planners", "learning", "policy", "evaluation", "training", "report", "vehicle", "envs")
#: package -> the uav_harvest packages it may import (besides itself and the leaves).
ALLOWED: dict[str, set[str]] = {
    "sim": set(),
    "planners": {"sim"},
    "learning": {"sim"},
    "policy": {"sim", "planners", "learning"},
    "evaluation": {"sim", "planners", "learning", "policy"},
    "training": {"sim", "planners", "learning", "policy", "evaluation"},
    "report": {"sim", "planners", "learning", "policy", "evaluation", "training"},
    "vehicle": {"sim"},
    "envs": {"sim", "learning"},
    "ros": {*ROS_FREE},
    "bags": {*ROS_FREE, "ros"},
    "nodes": {*ROS_FREE, "ros", "bags"},
    "bench": {*ROS_FREE, "ros", "bags", "nodes"},
    "commands": {*ROS_FREE, "ros", "bags", "nodes", "bench"},
    "cli": {"commands"},
}
ROS_PACKAGES = {"rclpy", "launch", "launch_ros"}
#: Third-party packages worth deferring: each costs a noticeable share of a second (or a ROS context).
HEAVY = {"torch", "onnx", "onnxruntime", "matplotlib", "tensorboard", "rclpy", "rosbags", "mcap", "mcap_ros2",
         "safetensors", "pettingzoo", "gymnasium", "PIL", "launch", "launch_ros", "ament_index_python",
         "uav_harvest_msgs", "std_msgs", "geometry_msgs", "sensor_msgs", "visualization_msgs", "nav_msgs",
         "builtin_interfaces", "rosgraph_msgs", "diagnostic_msgs", "tf2_msgs", "rcl_interfaces", "std_srvs",
         "foxglove", "pymavlink"}
MAX_FUNCTION_LINES = 150


class Import:
    def __init__(self, node: ast.stmt, targets: list[str], local: bool, type_only: bool, line: str) -> None:
        self.node, self.targets, self.local, self.type_only, self.line = node, targets, local, type_only, line


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer_of(path: Path) -> str:
    relative = path.relative_to(PACKAGE).parts
    return relative[0].removesuffix(".py")


def imports_in(path: Path) -> list[Import]:
    source = path.read_text()
    tree = ast.parse(source)
    lines = source.splitlines()
    found: list[Import] = []

    def visit(node: ast.AST, local: bool, type_only: bool) -> None:
        for child in ast.iter_child_nodes(node):
            child_local = local or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef))
            child_type_only = type_only or (isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test))
            if isinstance(child, ast.Import):
                found.append(Import(child, [alias.name for alias in child.names], local, type_only,
                                    lines[child.lineno - 1]))
            elif isinstance(child, ast.ImportFrom) and child.level == 0 and child.module:
                targets = [child.module, *(f"{child.module}.{alias.name}" for alias in child.names)]
                found.append(Import(child, targets, local, type_only, lines[child.lineno - 1]))
            visit(child, child_local, child_type_only)

    visit(tree, False, False)
    return found


SOURCES = sorted(PACKAGE.rglob("*.py"))
MODULES = {module_name(path): path for path in SOURCES}


def test_every_package_imports_only_the_layers_below_it():
    wrong = []
    for path in SOURCES:
        layer = layer_of(path)
        if layer in LEAVES:
            allowed = LEAVES if layer != "__init__" else LEAVES
        else:
            allowed = ALLOWED[layer] | LEAVES | {layer}
        for found in imports_in(path):
            for target in found.targets:
                parts = target.split(".")
                if parts[0] != "uav_harvest" or len(parts) < 2 or f"uav_harvest.{parts[1]}" not in MODULES:
                    continue
                if parts[1] not in allowed:
                    wrong.append(f"{path.relative_to(PACKAGE.parent)}:{found.node.lineno} ({layer}) imports {target}")
    assert not wrong, "imports against the layer rule:\n" + "\n".join(sorted(set(wrong)))


@pytest.mark.parametrize("layer", [*ROS_FREE, "bags", "bench", "commands", *sorted(LEAVES - {"__init__"})])
def test_only_ros_and_nodes_import_rclpy(layer):
    paths = [path for path in SOURCES if layer_of(path) == layer]
    assert paths
    offending = [f"{path.relative_to(PACKAGE.parent)}:{found.node.lineno}: {found.line.strip()}"
                 for path in paths for found in imports_in(path)
                 if any(target.split(".")[0] in ROS_PACKAGES for target in found.targets)]
    assert not offending, "\n".join(offending)


def _module_graph() -> dict[str, set[str]]:
    """module -> the uav_harvest modules it imports, function-local and type-only (``if TYPE_CHECKING:``)
    imports included: a circle that only the type checker sees is still two modules that need each other."""
    graph: dict[str, set[str]] = {}
    for name, path in MODULES.items():
        edges = graph.setdefault(name, set())
        for found in imports_in(path):
            for target in found.targets:
                if target in MODULES and target != name:
                    edges.add(target)
    return graph


def test_no_import_cycles_even_through_function_local_imports():
    graph = _module_graph()
    # A package's __init__ re-exporting its modules is not a cycle with them: drop package -> own submodule.
    for name in graph:
        graph[name] = {target for target in graph[name] if not target.startswith(name + ".")}
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(name: str, stack: list[str]) -> None:
        state[name] = 1
        stack.append(name)
        for target in sorted(graph[name]):
            if state.get(target) == 1:
                cycles.append(stack[stack.index(target):] + [target])
            elif target not in state:
                visit(target, stack)
        stack.pop()
        state[name] = 2

    for name in sorted(graph):
        if name not in state:
            visit(name, [])
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(cycle) for cycle in cycles)


def _heavy_closure() -> dict[str, set[str]]:
    """module -> the heavy third-party packages importing it loads (through module-level imports)."""
    direct: dict[str, set[str]] = {}
    edges: dict[str, set[str]] = {}
    for name, path in MODULES.items():
        direct[name], edges[name] = set(), set()
        for found in imports_in(path):
            if found.local or found.type_only:
                continue
            for target in found.targets:
                if target.split(".")[0] in HEAVY:
                    direct[name].add(target.split(".")[0])
                parts = target.split(".")
                for end in range(2, len(parts) + 1):  # importing a.b.c imports a.b too
                    if ".".join(parts[:end]) in MODULES:
                        edges[name].add(".".join(parts[:end]))
    closure: dict[str, set[str]] = {}

    def heavy(name: str, seen: frozenset[str]) -> set[str]:
        if name in closure:
            return closure[name]
        found = set(direct[name])
        for target in edges[name] - seen:
            found |= heavy(target, seen | {name})
        closure[name] = found
        return found

    for name in MODULES:
        heavy(name, frozenset())
    return closure


def test_a_function_local_import_only_defers_something_heavy_and_says_so():
    closure = _heavy_closure()
    wrong = []
    for path in SOURCES:
        for found in imports_in(path):
            if not found.local or found.type_only:
                continue
            heavy = set()
            for target in found.targets:
                if target.split(".")[0] in HEAVY:
                    heavy.add(target.split(".")[0])
                parts = target.split(".")
                for end in range(2, len(parts) + 1):
                    heavy |= closure.get(".".join(parts[:end]), set())
            where = f"{path.relative_to(PACKAGE.parent)}:{found.node.lineno}: {found.line.strip()}"
            if not heavy:
                wrong.append(f"{where}  (defers nothing heavy: import it at the top)")
            elif "# deferred:" not in found.line:
                wrong.append(f"{where}  (defers {', '.join(sorted(heavy))}: say so with '# deferred: ...')")
    assert not wrong, "\n".join(wrong)


def test_no_function_is_longer_than_a_screenful_or_two():
    long = []
    for path in SOURCES:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > MAX_FUNCTION_LINES:
                    long.append(f"{path.relative_to(PACKAGE.parent)}:{node.lineno}: {node.name} has {length} lines")
    assert not long, "\n".join(long)


def test_the_rule_sees_real_imports():
    """The walk finds what it must (so the tests above cannot pass by seeing nothing)."""
    world = imports_in(PACKAGE / "sim" / "world.py")
    assert any("uav_harvest.sim.channel" in found.targets for found in world)
    runtime = imports_in(PACKAGE / "nodes" / "runtime.py")
    assert any(target.startswith("rclpy") for found in runtime for target in found.targets)
    assert set(ALLOWED) | LEAVES >= {layer_of(path) for path in SOURCES}
