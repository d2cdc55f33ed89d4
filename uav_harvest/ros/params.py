"""Node parameters on a node: declaration, run-time changes and a node's ``--help``.

A node calls :func:`declare_node_parameters`, which declares every parameter of its table
(:mod:`uav_harvest.ros.node_parameters`), refuses parameter names the node does not know (a typo in the
YAML or in ``-p``) with a message that lists the valid ones, checks types, choices and bounds, and returns
the values. Params files are read and checked in :mod:`uav_harvest.ros.params_file`.
"""
from __future__ import annotations

import sys
import textwrap
from collections.abc import Callable
from typing import TYPE_CHECKING

from uav_harvest.errors import UserInputError
from uav_harvest.ros.node_parameters import (
    NODE_PARAMETERS,
    ParamSpec,
    ParamValue,
    is_builtin,
    unknown_parameter_error,
)
from uav_harvest.ros.params_file import wildcard_only_names

if TYPE_CHECKING:
    from rclpy.node import Node


#: Bounds of an IntegerRange / FloatingPointRange without a limit on one side.
_INT64 = (-(2**63), 2**63 - 1)
_DOUBLE = (-sys.float_info.max, sys.float_info.max)


def parameter_descriptor(spec: ParamSpec):
    """The rcl_interfaces ParameterDescriptor of ``spec``: its type (static typing), its range, read-only
    unless ``spec.dynamic``, the constraints in words."""
    from rcl_interfaces.msg import (  # deferred: rcl_interfaces
        FloatingPointRange,
        IntegerRange,
        ParameterDescriptor,
        ParameterType,
    )

    kinds = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
             float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING}
    descriptor = ParameterDescriptor(name=spec.name, type=kinds[type(spec.default)], description=spec.description,
                                     read_only=not spec.dynamic, additional_constraints=spec.constraints())
    bounded = spec.minimum is not None or spec.maximum is not None
    if bounded and isinstance(spec.default, int) and not isinstance(spec.default, bool):
        low = _INT64[0] if spec.minimum is None else int(spec.minimum)
        high = _INT64[1] if spec.maximum is None else int(spec.maximum)
        descriptor.integer_range = [IntegerRange(from_value=low, to_value=high, step=0)]
    elif bounded and isinstance(spec.default, float):
        low = _DOUBLE[0] if spec.minimum is None else float(spec.minimum)
        high = _DOUBLE[1] if spec.maximum is None else float(spec.maximum)
        descriptor.floating_point_range = [FloatingPointRange(from_value=low, to_value=high, step=0.0)]
    return descriptor


def declare_node_parameters(node: Node, node_type: str,
                            on_change: Callable[[dict[str, ParamValue]], None] | None = None) -> dict[str, ParamValue]:
    """Declare the parameters of ``node_type`` on ``node`` and return their checked values.

    Each is statically typed with its range (:func:`parameter_descriptor`); a params-file or ``-p`` value
    of the wrong type or out of range is a UserInputError naming it (integers are accepted for doubles).
    At run time rclpy refuses a change of a read-only parameter (``Trying to set a read-only parameter``),
    of the wrong type or out of the descriptor's range; this node's check refuses a dynamic one that breaks
    a choice or an exclusive bound, with the reason. An accepted change updates the returned dict (so code
    that reads it at use time follows) and is passed to ``on_change`` ({name: value}) to take effect.
    """
    from rclpy.parameter import Parameter  # deferred: rclpy

    specs = NODE_PARAMETERS[node_type]
    by_name = {spec.name: spec for spec in specs}
    # rclpy keeps the params-file and -p values of this node here until they are declared; there is
    # no public accessor, and undeclared ones would otherwise be ignored silently.
    overrides = getattr(node, "_parameter_overrides", {})
    unknown = [name for name in overrides if not is_builtin(name) and name not in by_name]
    shared = wildcard_only_names(sys.argv, node.get_name())
    if ignored := sorted(name for name in unknown if name in shared):
        # A shared file's `/**` section addresses every node: what this one does not know is not for it.
        node.get_logger().info(f"ignored /** parameter{'s' if len(ignored) > 1 else ''} "
                               f"{', '.join(repr(name) for name in ignored)} (not one of {node_type}'s)")
        unknown = [name for name in unknown if name not in shared]
    if unknown:
        raise unknown_parameter_error(node_type, unknown)
    for name, override in list(overrides.items()):
        if name in by_name:
            # Our check first (one clear line); `-p rate_hz:=5` arrives as an integer for a double.
            value = by_name[name].coerce(override.value, node_type)
            if type(value) is not type(override.value):
                overrides[name] = Parameter(name, value=value)
    values: dict[str, ParamValue] = {}
    for spec in specs:
        value = node.declare_parameter(spec.name, spec.default, parameter_descriptor(spec)).value
        values[spec.name] = spec.coerce(value, node_type)
    changes = _RunTimeChanges(node, node_type, by_name, values, on_change)
    node.add_on_set_parameters_callback(changes.check)
    node.add_post_set_parameters_callback(changes.apply)
    return values


class _RunTimeChanges:
    """``ros2 param set`` on a node: refuse what cannot be honoured (with the reason), apply the rest."""

    def __init__(self, node: Node, node_type: str, specs: dict[str, ParamSpec], values: dict[str, ParamValue],
                 on_change: Callable[[dict[str, ParamValue]], None] | None) -> None:
        self.node, self.node_type, self.specs, self.values, self.on_change = node, node_type, specs, values, on_change

    def check(self, parameters):
        from rcl_interfaces.msg import SetParametersResult  # deferred: rcl_interfaces

        for parameter in parameters:
            spec = self.specs.get(parameter.name)
            if spec is None:
                continue  # use_sim_time & co: rclpy's own
            if not spec.dynamic:  # rclpy refuses read-only ones before this check; kept for clarity
                return SetParametersResult(successful=False, reason=f"parameter '{spec.name}' of {self.node_type} "
                                                                    "is read-only: taken at start; restart to change")
            try:
                spec.coerce(parameter.value, self.node_type)
            except UserInputError as error:
                return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def apply(self, parameters) -> None:
        changed = {p.name: self.specs[p.name].coerce(p.value, self.node_type)
                   for p in parameters if p.name in self.specs}
        if not changed:
            return
        self.values.update(changed)
        said = ", ".join(f"{name} set to {value!r}" for name, value in changed.items())
        self.node.get_logger().info(f"parameter {said}")
        if self.on_change is not None:
            self.on_change(changed)


def help_text(node: str, description: str) -> str:
    """``--help`` description of a node: what it does, then its parameters with defaults."""

    text = textwrap.fill(description, width=100)
    specs = NODE_PARAMETERS.get(node, ())
    if not specs:
        return text
    width = max(len(spec.name) for spec in specs)
    lines = [text, "", "parameters (--ros-args -p NAME:=VALUE, or --params-file FILE; at run time `ros2 param set`",
             "changes only the ones marked settable, the others are read-only):"]
    for spec in specs:
        default = (
            "''"
            if spec.default == ""
            else str(spec.default).lower()
            if isinstance(spec.default, bool)
            else str(spec.default)
        )
        bounds = [part for part in spec.constraints().split("; ")[:-1] if not part.startswith("one of")]
        extra = "".join(f", {part}" for part in bounds) + (", settable at run time" if spec.dynamic else "")
        head = f"  {spec.name:<{width}}  {spec.kind}, default {default}{extra}: "
        lines.append(
            textwrap.fill(spec.description, width=100, initial_indent=head, subsequent_indent=" " * (width + 4))
        )
    return "\n".join(lines)
