"""package.xml declares what uav_harvest imports, each by a rosdep key that exists (docs/install.md's Jazzy route).

The map below is maintained by hand: a new third-party import fails this test until it names the rosdep key of
the module (or, where rosdistro has none, the pip requirement in requirements/ros-system.txt). The keys were
looked up in rosdistro's rosdep/base.yaml and rosdep/python.yaml and, for ROS packages, jazzy/distribution.yaml;
`rosdep install -s --os=ubuntu:noble --rosdistro jazzy` resolved every one of them.
"""
from __future__ import annotations

import ast
import re
import sys
import xml.etree.ElementTree as ElementTree
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

#: Top-level module -> its rosdep key (a ROS package's key is its name).
ROSDEP_KEYS: dict[str, str] = {
    "rclpy": "rclpy",
    "builtin_interfaces": "builtin_interfaces",
    "std_msgs": "std_msgs",
    "std_srvs": "std_srvs",
    "geometry_msgs": "geometry_msgs",
    "nav_msgs": "nav_msgs",
    "sensor_msgs": "sensor_msgs",
    "visualization_msgs": "visualization_msgs",
    "diagnostic_msgs": "diagnostic_msgs",
    "rosgraph_msgs": "rosgraph_msgs",
    "rcl_interfaces": "rcl_interfaces",
    "tf2_msgs": "tf2_msgs",
    "domain_coordinator": "domain_coordinator",
    "uav_harvest_msgs": "uav_harvest_msgs",
    "ament_index_python": "ament_index_python",
    "launch": "launch",
    "launch_ros": "launch_ros",
    "numpy": "python3-numpy",
    "torch": "python3-torch",
    "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib",
    "mpl_toolkits": "python3-matplotlib",  # mpl_toolkits.mplot3d ships with matplotlib
    "PIL": "python3-pil",
    "tqdm": "python3-tqdm",
    "gymnasium": "python3-gymnasium-pip",
    "onnxruntime": "python3-onnxruntime-pip",
    "rosbags": "python3-rosbags-pip",
    "tensorboard": "python3-tensorboard-pip",
    "pymavlink": "python3-pymavlink-pip",
    "websockets": "python3-websockets",
}

#: Top-level module -> its pip requirement, for the modules rosdistro has no key for.
PIP_ONLY: dict[str, str] = {
    "onnx": "onnx",
    "safetensors": "safetensors",
    "mcap": "mcap",
    "mcap_ros2": "mcap-ros2-support",
    "pettingzoo": "pettingzoo",
    "foxglove": "foxglove-sdk",
}

#: The `*-pip` keys rosdistro's rosdep/python.yaml has (a `-pip` key it lacks makes rosdep fail).
PIP_KEYS_IN_ROSDISTRO = {"python3-gymnasium-pip", "python3-onnxruntime-pip", "python3-rosbags-pip",
                         "python3-tensorboard-pip", "python3-pymavlink-pip"}

#: Declared for a command, not an import: `ros2 launch uav_harvest ...` (launch_ros's ros2launch).
DECLARED_FOR_COMMANDS = {"ros2launch"}

#: Message packages named in a type string ("rosgraph_msgs/msg/Clock") and imported by name at run time.
TYPE_STRING = re.compile(r"^([a-z][a-z0-9_]*)/(?:msg|srv)/[A-Z]\w*$")


def imported_modules(folders: list[Path]) -> dict[str, set[str]]:
    """Third-party top-level modules the Python files under the folders import, with the files that do."""
    found: dict[str, set[str]] = {}
    for folder in folders:
        for path in sorted(folder.rglob("*.py")):
            tree = ast.parse(path.read_text(), filename=str(path))
            for node in ast.walk(tree):
                names: list[str] = []
                if isinstance(node, ast.Import):
                    names = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                elif isinstance(node, ast.Constant) and isinstance(node.value, str):
                    match = TYPE_STRING.match(node.value)
                    names = [match.group(1)] if match else []
                for name in names:
                    top = name.split(".")[0]
                    if top not in sys.stdlib_module_names and top != "uav_harvest":
                        found.setdefault(top, set()).add(str(path.relative_to(REPO)))
    return found


def declared(kind: str) -> set[str]:
    root = ElementTree.parse(REPO / "package.xml").getroot()
    return {element.text.strip() for element in root.iter(kind) if element.text}


def requirement_names(path: Path) -> set[str]:
    names = set()
    for line in path.read_text().splitlines():
        line = line.split("#")[0].strip()
        if line:
            names.add(re.split(r"[=<>~!\[ ;]", line)[0].lower().replace("_", "-"))
    return names


def test_every_runtime_import_has_a_rosdep_key_or_a_pip_requirement():
    imports = imported_modules([REPO / "uav_harvest", REPO / "launch"])
    unmapped = {module: sorted(files)[:3] for module, files in imports.items()
                if module not in ROSDEP_KEYS and module not in PIP_ONLY}
    assert unmapped == {}, f"add these imports to ROSDEP_KEYS (and package.xml) or PIP_ONLY: {unmapped}"


def test_package_xml_declares_the_key_of_every_import():
    imports = imported_modules([REPO / "uav_harvest", REPO / "launch"])
    exec_depends = declared("exec_depend")
    missing = {ROSDEP_KEYS[module] for module in imports if module in ROSDEP_KEYS} - exec_depends
    assert missing == set(), f"package.xml lacks <exec_depend> for {sorted(missing)}"
    unused = exec_depends - {ROSDEP_KEYS[module] for module in imports if module in ROSDEP_KEYS} \
        - DECLARED_FOR_COMMANDS
    assert unused == set(), f"package.xml declares keys nothing imports: {sorted(unused)}"


def test_pip_keys_are_ones_rosdistro_has():
    keys = declared("exec_depend") | declared("test_depend") | declared("depend")
    unknown = {key for key in keys if key.endswith("-pip")} - PIP_KEYS_IN_ROSDISTRO
    assert unknown == set(), f"rosdep has no rule for {sorted(unknown)}"
    assert set(ROSDEP_KEYS.values()) & {key for key in keys if key.endswith("-pip")} <= PIP_KEYS_IN_ROSDISTRO


def test_modules_without_a_key_are_in_the_system_requirements():
    system = requirement_names(REPO / "requirements" / "ros-system.txt")
    missing = {requirement for requirement in PIP_ONLY.values() if requirement.lower() not in system}
    assert missing == set(), f"requirements/ros-system.txt lacks {sorted(missing)}"


def test_the_system_requirements_keep_apt_numpy_and_pin_the_rest():
    path = REPO / "requirements" / "ros-system.txt"
    names = requirement_names(path)
    assert "numpy" not in names and "pyyaml" not in names, "apt provides numpy and PyYAML on a Jazzy system"
    for line in path.read_text().splitlines():
        line = line.split("#")[0].strip()
        if line:
            assert "==" in line, f"{path.name}: {line!r} is not pinned"
    pinned = {line.split("==")[0].lower(): line.split("==")[1] for line in path.read_text().splitlines()
              if "==" in line and not line.startswith("#")}
    assert pinned["torch"] == "2.13.0"
    # The same versions as the make setup route, so both routes run what the tests ran.
    for line in (REPO / "requirements" / "python.txt").read_text().splitlines():
        if "==" in line and not line.startswith("#"):
            name, version = line.split("==")
            if name.lower() in pinned:
                assert pinned[name.lower()] == version.strip(), name
