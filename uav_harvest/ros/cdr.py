"""A WorldState read straight from its serialized (CDR) bytes, for the nodes that get one every step.

rclpy turns a received WorldState into Python objects field by field (a ``UavState``, a ``DeviceState``
and a ``Point`` for each UAV and device), once per subscriber: with a policy per UAV and the safety
controller that is the largest part of a composed step outside the nodes' callbacks. The policy and
safety_controller nodes subscribe to ``world_state`` raw (the same topic, type and QoS) and read the
few fields they use here, with :mod:`struct` on the bytes: plain CDR (XCDR1, what the ROS 2 middlewares
put on the wire), either byte order; :func:`world_state_view` returns None for another encoding, and
the caller then deserializes the message as rclpy would. The values are the message's, bit for bit:
integers and IEEE doubles copied, nothing computed.

The recorder's mission filter reads one field the same way: the ``mission_id`` that every message of
one mission carries right after its header (:func:`mission_id_of`), two strings in, where rclpy would
turn a whole message (a Transition holds two world states) into Python objects.

ROS-free on purpose (numpy and struct only): the caller passes rclpy's deserializer as the fallback.
"""
from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from uav_harvest.sim.state import MissionBatch

#: Encapsulation identifiers (first two bytes) of plain CDR, big- and little-endian.
_CDR_BE, _CDR_LE = b"\x00\x00", b"\x00\x01"
_ENCAPSULATION = 4  # bytes before the payload; CDR alignment counts from after them


@dataclass(frozen=True)
class Stamp:
    """``header.stamp`` of a WorldState read from bytes (what ``builtin_interfaces/Time`` holds)."""

    sec: int
    nanosec: int


#: The fields of one sequence element as (struct format, alignment) pairs, in order.
Layout = tuple[tuple[str, int], ...]
#: UavState: uint16 id, int32 cell_x, cell_y, Point position (3 float64), int32 flight_time_left, uint8 status,
#: bool healthy. The position is not read (convert.world_state_to_msg derives it from the cell).
_UAV: Layout = (("H", 2), ("ii", 4), ("24x", 8), ("i", 4), ("B?", 1))
#: DeviceState: uint16 id, int32 cell_x, cell_y, Point position, float64 data_initial, data_remaining.
_DEVICE: Layout = (("H", 2), ("ii", 4), ("24x", 8), ("dd", 8))


#: (byte order, layout, phase) -> its Struct, built on first use.
_STRUCTS: dict[tuple[str, Layout, int], struct.Struct] = {}


class _Reader:
    def __init__(self, data: bytes, order: str) -> None:
        self.data, self.order, self.offset = data, order, _ENCAPSULATION

    def read(self, layout: Layout) -> tuple:
        """The values of ``layout`` at the offset, with CDR's padding: one :class:`struct.Struct` per layout
        and phase of the offset (mod 8, the largest alignment), so an element costs one unpack."""
        phase = (self.offset - _ENCAPSULATION) % 8
        packed = _STRUCTS.get((self.order, layout, phase))
        if packed is None:
            fmt, at = self.order, phase
            for field, alignment in layout:
                pad = -at % alignment
                fmt += f"{pad}x{field}" if pad else field
                at += pad + struct.calcsize("<" + field)
            packed = _STRUCTS[(self.order, layout, phase)] = struct.Struct(fmt)
        values = packed.unpack_from(self.data, self.offset)
        self.offset += packed.size
        return values

    def string(self) -> str:
        """A CDR string: uint32 length counting the terminating NUL, the bytes, the NUL. ValueError if the
        bytes end early or the NUL is missing (UnicodeDecodeError is a ValueError too)."""
        (length,) = self.read(_U32)
        end = self.offset + length
        if length == 0 or end > len(self.data) or self.data[end - 1] != 0:
            raise ValueError(f"no CDR string of {length} bytes at offset {self.offset}")
        text = bytes(self.data[self.offset:end - 1]).decode()
        self.offset = end
        return text


_U32: Layout = (("I", 4),)


@dataclass(frozen=True)
class WorldStateView:
    """The fields of a serialized WorldState the step's nodes read, and :meth:`batch` as
    :func:`uav_harvest.ros.convert.world_state_from_msg` gives it."""

    stamp: Stamp
    mission_id: str
    step: int
    done: bool
    #: (id, cell_x, cell_y, flight_time_left, status, healthy) of every UAV, in message order
    uavs: tuple[tuple[int, int, int, int, int, bool], ...]
    #: (id, cell_x, cell_y, data_initial, data_remaining) of every device, in message order
    devices: tuple[tuple[int, int, int, float, float], ...]

    def uav_status(self, uav_id: int) -> int | None:
        """The status of the UAV with id ``uav_id`` (None if the state has none)."""
        return next((uav[4] for uav in self.uavs if uav[0] == uav_id), None)

    def batch(self) -> MissionBatch:
        """A one-mission batch (N = 1); ValueError unless the UAV and device ids are 0.. in order."""
        _check_ids([uav[0] for uav in self.uavs], "UAV")
        _check_ids([device[0] for device in self.devices], "device")
        num_uavs, num_devices = len(self.uavs), len(self.devices)
        uav_ints = np.array([uav[:5] for uav in self.uavs], dtype=np.int64).reshape(num_uavs, 5)
        return MissionBatch(
            uav_cell=uav_ints[:, 1:3].astype(np.int32).reshape(1, num_uavs, 2),
            flight_time_left=uav_ints[:, 3].astype(np.int32).reshape(1, num_uavs),
            uav_status=uav_ints[:, 4].astype(np.int8).reshape(1, num_uavs),
            uav_mask=np.ones((1, num_uavs), dtype=bool),
            device_cell=np.array([d[1:3] for d in self.devices], dtype=np.int32).reshape(1, num_devices, 2),
            device_data_initial=np.array([[d[3] for d in self.devices]], dtype=np.float64).reshape(1, num_devices),
            device_data_left=np.array([[d[4] for d in self.devices]], dtype=np.float64).reshape(1, num_devices),
            device_mask=np.ones((1, num_devices), dtype=bool),
            step=np.array([self.step], dtype=np.int32),
        )

    def healthy(self) -> np.ndarray:
        """UavState.healthy of every UAV, bool [1, I]."""
        return np.array([[uav[5] for uav in self.uavs]], dtype=bool).reshape(1, len(self.uavs))


def _check_ids(ids: list[int], what: str) -> None:
    if ids != list(range(len(ids))):
        raise ValueError(f"WorldState {what} ids must be 0..{len(ids) - 1} in order, got {ids}")


def _plain_cdr_reader(data: bytes) -> _Reader | None:
    """A reader after the encapsulation header of plain CDR (either byte order); None for another encoding."""
    encapsulation = bytes(data[:2])
    if encapsulation not in (_CDR_BE, _CDR_LE):
        return None
    return _Reader(data, "<" if encapsulation == _CDR_LE else ">")


def world_state_view(data: bytes) -> WorldStateView | None:
    """The WorldState serialized in ``data`` (CDR, as a raw subscription hands it over), or None if it
    is not plain CDR. ``struct.error`` (or ValueError) if the bytes end early."""
    reader = _plain_cdr_reader(data)
    if reader is None:
        return None
    sec, nanosec = reader.read((("iI", 4),))
    reader.string()  # header.frame_id
    mission_id = reader.string()
    step, count = reader.read((("II", 4),))
    uavs = [reader.read(_UAV) for _ in range(count)]
    (count,) = reader.read(_U32)
    devices = [reader.read(_DEVICE) for _ in range(count)]
    (done,) = reader.read((("?", 1),))
    return WorldStateView(Stamp(sec, nanosec), mission_id, step, done, tuple(uavs), tuple(devices))


def view_of_message(message: Any) -> WorldStateView:
    """The :class:`WorldStateView` of a deserialized WorldState message (the fallback's result)."""
    return WorldStateView(
        Stamp(int(message.header.stamp.sec), int(message.header.stamp.nanosec)), message.mission_id,
        int(message.step), bool(message.done),
        tuple((u.id, u.cell_x, u.cell_y, u.flight_time_left, u.status, bool(u.healthy)) for u in message.uavs),
        tuple((d.id, d.cell_x, d.cell_y, d.data_initial, d.data_remaining) for d in message.devices))


def read_world_state(data: bytes, deserialize: Callable[[bytes], Any]) -> WorldStateView:
    """:func:`world_state_view` of ``data``, or of ``deserialize(data)`` for an encoding it does not read."""
    view = world_state_view(data)
    return view if view is not None else view_of_message(deserialize(data))


#: Where a message's stamp is (:attr:`uav_harvest.ros.topics.TopicSpec.stamp`): its first field is a
#: ``std_msgs/Header`` or a ``builtin_interfaces/Time`` (rosgraph_msgs/Clock); or its first field is a
#: sequence whose items begin with a Header (MarkerArray, TFMessage: the first item's stamp).
STAMP_HEADER = "header"
STAMP_FIRST_ITEM = "first_item"


def stamp_ns(data: bytes, layout: str) -> int | None:
    """The stamp (ns) at the start of a plain-CDR message, per ``layout``; None if it has none there."""
    reader = _plain_cdr_reader(data)
    if reader is None or layout not in (STAMP_HEADER, STAMP_FIRST_ITEM):
        return None
    try:
        if layout == STAMP_FIRST_ITEM and reader.read(_U32) == (0,):
            return None
        sec, nanosec = reader.read((("iI", 4),))
    except struct.error:
        return None
    return sec * 1_000_000_000 + nanosec


#: The leading fields (name, rosidl type) of every message that belongs to one mission (uav_harvest_msgs:
#: MissionDescription, WorldState, ActionRequest, SafetyDecisions, Transition, MissionMetrics, Observation).
MISSION_ID_LAYOUT = (("header", "std_msgs/Header"), ("mission_id", "string"))


def has_mission_id(msg_type: type) -> bool:
    """Whether messages of ``msg_type`` (an rclpy message class) start ``header, string mission_id``."""
    fields = tuple(msg_type.get_fields_and_field_types().items())
    return fields[: len(MISSION_ID_LAYOUT)] == MISSION_ID_LAYOUT


def cdr_mission_id(data: bytes) -> str | None:
    """``mission_id`` of a plain-CDR message that starts ``header, string mission_id``: after the stamp
    (int32 sec, uint32 nanosec) and the frame_id string. None if the bytes are not plain CDR or do not
    hold that layout."""
    reader = _plain_cdr_reader(data)
    if reader is None:
        return None
    try:
        reader.read((("iI", 4),))  # header.stamp
        reader.string()  # header.frame_id
        return reader.string()
    except (struct.error, ValueError):
        return None


def cdr_step(data: bytes) -> int:
    """``step`` of a plain-CDR message that starts ``header, string mission_id, uint32 step`` (WorldState,
    ActionRequest, SafetyDecisions). ``struct.error`` or ValueError if the bytes do not hold that layout."""
    reader = _plain_cdr_reader(data)
    if reader is None:
        raise ValueError("not plain CDR")
    reader.read((("iI", 4),))  # header.stamp
    reader.string()  # header.frame_id
    reader.string()  # mission_id
    return reader.read(_U32)[0]


def mission_id_of(data: bytes, deserialize: Callable[[bytes], Any]) -> str | None:
    """The ``mission_id`` of a serialized message of a type that :func:`has_mission_id`: read from the CDR
    bytes, else from ``deserialize(data)`` (rclpy's); None only for bytes the deserializer cannot read either."""
    found = cdr_mission_id(data)
    if found is not None:
        return found
    try:
        return str(deserialize(data).mission_id)
    except Exception:  # noqa: BLE001 - rclpy's error for bytes it cannot read varies
        return None
