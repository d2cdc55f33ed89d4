"""Helpers for tests that need the ROS 2 wheels: skip cleanly where they are absent, fill messages."""
from __future__ import annotations

import importlib
import re

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="ROS 2 Jazzy wheels not installed (run `make setup`)")
msgs = pytest.importorskip("uav_harvest_msgs.msg", reason="uav_harvest_msgs not built (run `make setup`)")

_INT_RANGES = {
    "octet": (0, 255), "uint8": (0, 255), "int8": (-128, 127), "char": (0, 255),
    "uint16": (0, 65535), "int16": (-32768, 32767), "uint32": (0, 2**32 - 1), "int32": (-2**31, 2**31 - 1),
    "uint64": (0, 2**62), "int64": (-2**62, 2**62),
}
_NUMPY = {"float": np.float32, "double": np.float64, "octet": np.uint8, "uint8": np.uint8, "int8": np.int8,
          "uint16": np.uint16, "int16": np.int16, "uint32": np.uint32, "int32": np.int32,
          "uint64": np.uint64, "int64": np.int64}


def message_class(type_string: str) -> type:
    package, name = type_string.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


def random_value(type_string: str, rng: np.random.Generator, depth: int = 0):
    """A random value for a field of rosidl type ``type_string`` (numpy arrays for numeric sequences)."""
    array = re.fullmatch(r"(.+)\[(\d+)\]", type_string)
    sequence = re.fullmatch(r"sequence<(.+?)(?:, \d+)?>", type_string)
    if array or sequence:
        element = (array or sequence).group(1)
        length = int(array.group(2)) if array else int(rng.integers(0, 4 if "/" in element else 50))
        if element in _NUMPY:
            if element in ("float", "double"):
                return rng.standard_normal(length).astype(_NUMPY[element])
            low, high = _INT_RANGES[element]
            return rng.integers(low, high, size=length, endpoint=True, dtype=np.int64).astype(_NUMPY[element])
        return [random_value(element, rng, depth + 1) for _ in range(length)]
    if type_string == "boolean":
        return bool(rng.integers(0, 2))
    if type_string in ("float", "double"):
        return float(np.float32(rng.standard_normal())) if type_string == "float" else float(rng.standard_normal())
    if type_string in _INT_RANGES:
        low, high = _INT_RANGES[type_string]
        return int(rng.integers(low, high, endpoint=True))
    if type_string.startswith("string"):
        return "".join(rng.choice(list("abcxyz_/ 0123"), size=int(rng.integers(0, 12))))
    return random_message(message_class(type_string), rng, depth + 1)


def random_message(cls: type, rng: np.random.Generator, depth: int = 0):
    message = cls()
    for field, type_string in cls.get_fields_and_field_types().items():
        setattr(message, field, random_value(type_string, rng, depth))
    return message


def as_plain(value):
    """Messages, arrays and sequences as nested lists/dicts so two messages compare with ==."""
    if hasattr(value, "get_fields_and_field_types"):
        return {f: as_plain(getattr(value, f)) for f in value.get_fields_and_field_types()}
    if isinstance(value, (list, tuple)) or hasattr(value, "tolist"):
        items = value.tolist() if hasattr(value, "tolist") else list(value)
        return [as_plain(v) for v in items]
    return value


class Peer:
    """An rclpy node in the test process, on a context of its own (talks to the processes under test)."""

    def __init__(self, name: str = "test_peer") -> None:
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, condition, timeout: float) -> bool:
        import time

        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():
                return True
            self.executor.spin_once(timeout_sec=0.05)
        return condition()

    def spin_for(self, seconds: float) -> None:
        self.spin_until(lambda: False, seconds)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)
