"""Params files: reading and validating a ROS 2 params file against the node tables before any process starts.

Params files use the ROS 2 format; sections are node names with an optional namespace wildcard::

    /**/world_sim:
      ros__parameters:
        map: manhattan32

A ``/**`` section addresses every node, each ignoring the names it does not know. Numbers are read as
rcl reads them (YAML 1.2: :class:`RosParamsLoader`).
"""
from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from uav_harvest.errors import UserInputError
from uav_harvest.resources import share_path
from uav_harvest.ros.node_parameters import NODE_PARAMETERS, is_builtin, unknown_parameter_error

_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def section_node(key: str) -> str | None:
    """The node a params-file section addresses: ``/**/world_sim``, ``/uav0/policy`` or ``policy`` ->
    the node name; ``/**`` -> None (every node); anything malformed -> ``""``."""
    parts = key.removeprefix("/").split("/")
    if parts == ["**"]:
        return None
    namespace, node = parts[:-1], parts[-1]
    if not _NAME.match(node) or not all(part == "**" or _NAME.match(part) for part in namespace):
        return ""
    return node


def wildcard_only_names(argv: Sequence[str], node_name: str) -> set[str]:
    """The parameter names that the ``--params-file`` files of the ROS arguments in ``argv`` give only in a
    ``/**`` section, not in a section of ``node_name`` nor as ``-p``: rcl hands a node both merged, so this
    tells which unknown names were meant for other nodes (ignored) and which for this one (an error)."""
    wildcard: set[str] = set()
    own: set[str] = set()
    ros_args = [arg for arg in argv]
    for index, arg in enumerate(ros_args[:-1]):
        following = ros_args[index + 1]
        if arg in ("-p", "--param"):
            own.add(following.split(":=")[0].split(":")[-1])
        elif arg == "--params-file":
            try:
                document = yaml.safe_load(Path(following).read_text())
            except (OSError, UnicodeDecodeError, yaml.YAMLError):
                continue  # the node's start-up reports an unreadable file
            for key, body in (document.items() if isinstance(document, dict) else ()):
                parameters = body.get("ros__parameters") if isinstance(body, dict) else None
                if isinstance(parameters, dict):
                    target = section_node(str(key))
                    (wildcard if target is None else own if target == node_name else set()).update(
                        str(name) for name in parameters)
    return wildcard - own


class RosParamsLoader(yaml.SafeLoader):
    """PyYAML's safe loader reading numbers as ROS 2 does: rcl reads parameter files as YAML 1.2, where
    ``1.0e12`` and ``1e12`` are doubles; YAML 1.1 (PyYAML) wants a dot and a signed exponent (``1.0e+12``)
    and takes the others for strings."""


RosParamsLoader.add_implicit_resolver(  # copies SafeLoader's resolvers for this class, then adds one
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."))


def load_params_file(path: str | Path) -> dict[str, dict[str, Any]]:
    """Read and validate a params file: ``{section key: {parameter: value}}``.

    Every section must address a known node (or ``/**``: every node, each ignoring the names it does not
    know, as ROS 2 nodes do), and every parameter of a node's section must be one of that node's; every value
    must be valid for the nodes that have the parameter.
    """

    path = Path(path)
    if not path.is_file():
        raise UserInputError(f"params file not found: {path}")
    try:
        document = yaml.load(path.read_text(), Loader=RosParamsLoader)  # noqa: S506 (a safe loader)
    except (OSError, UnicodeDecodeError) as error:
        raise UserInputError(f"{path}: cannot read: {error}") from None
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f"row {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        raise UserInputError(f"{path}: {where}invalid YAML: {getattr(error, 'problem', None) or error}") from None
    if not isinstance(document, dict):
        raise UserInputError(f"{path}: expected node sections like '/**/world_sim: {{ros__parameters: ...}}'")
    sections: dict[str, dict[str, Any]] = {}
    for key, body in document.items():
        key = str(key)
        node = section_node(key)
        if node == "" or (node is not None and node not in NODE_PARAMETERS):
            raise UserInputError(
                f"{path}: section '{key}' names no node of uav_harvest; nodes: {', '.join(NODE_PARAMETERS)}"
            )
        if not (
            isinstance(body, dict) and set(body) == {"ros__parameters"} and isinstance(body["ros__parameters"], dict)
        ):
            raise UserInputError(f"{path}: section '{key}' must hold exactly one mapping 'ros__parameters'")
        parameters = body["ros__parameters"]
        targets = [node] if node is not None else [n for n in NODE_PARAMETERS]
        for target in targets:
            specs = {spec.name: spec for spec in NODE_PARAMETERS[target]}
            unknown = [name for name in parameters if not is_builtin(str(name)) and name not in specs]
            if unknown and node is not None:  # a `/**` section's: the nodes that do not know them ignore them
                raise unknown_parameter_error(target, [str(n) for n in unknown], f"{path}: section '{key}'")
            for name, value in parameters.items():
                if name in specs:
                    try:
                        specs[name].coerce(value, target)
                    except UserInputError as error:
                        raise UserInputError(f"{path}: section '{key}': {error}") from None
        sections[key] = dict(parameters)
    return sections


def node_parameters_from_file(path: str | Path, node: str) -> dict[str, Any]:
    """The values a params file gives ``node`` (sections in file order, later ones win, like rcl)."""
    values: dict[str, Any] = {}
    for key, parameters in load_params_file(path).items():
        if section_node(key) in (None, node):
            values.update(parameters)
    return values


def bundled_config_path(map_name: str) -> Path | None:
    """``config/<map_name>.yaml`` if the map is a bundled one; None for a user's own map (node defaults)."""
    try:
        return config_path(map_name)
    except UserInputError:
        return None


def config_path(map_name: str) -> Path:
    """The bundled params file ``config/<map_name>.yaml``."""

    path = share_path("config", f"{map_name}.yaml")
    if not path.is_file():
        available = sorted(p.stem for p in share_path("config").glob("*.yaml") if p.stem != "learning")
        raise UserInputError(f"no params file for map '{map_name}'; bundled: {', '.join(available) or '(none)'}")
    return path
