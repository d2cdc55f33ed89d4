"""The mission a serialized message belongs to, read from its CDR bytes (the recorder's mission filter).

Every message of one mission starts ``std_msgs/Header header`` then ``string mission_id``
(uav_harvest_msgs: MissionDescription, WorldState, ActionRequest, SafetyDecisions, Transition,
MissionMetrics, Observation); the others (/clock, /tf, /map_grid, ...) carry none. In plain CDR (the
encapsulation ``CDR_LE`` / ``CDR_BE`` that the ROS 2 middlewares write for these final types) that
layout puts the mission id at a place the bytes themselves give: after the 4-byte encapsulation header,
``int32 sec, uint32 nanosec``, the ``frame_id`` string (``uint32`` length counting its NUL, then the
bytes), padding to 4 bytes (alignment counts from after the encapsulation header), then the
``mission_id`` string the same way. Reading it there costs two ``struct`` reads instead of turning a
whole message (a Transition holds two world states) into Python objects; any other encapsulation, or
bytes that do not parse, fall back to rclpy's deserialization.
"""
from __future__ import annotations

import struct

#: The leading fields (name, rosidl type) that make :func:`cdr_mission_id` exact for a message type.
MISSION_ID_LAYOUT = (("header", "std_msgs/Header"), ("mission_id", "string"))
_PLAIN_CDR = (b"\x00\x00", b"\x00\x01")  # CDR_BE, CDR_LE
_UINT32 = {"<": struct.Struct("<I"), ">": struct.Struct(">I")}


def has_mission_id(msg_type: type) -> bool:
    """Whether messages of ``msg_type`` (an rclpy message class) start ``header, string mission_id``."""
    fields = tuple(msg_type.get_fields_and_field_types().items())
    return fields[: len(MISSION_ID_LAYOUT)] == MISSION_ID_LAYOUT


def cdr_mission_id(data: bytes) -> str | None:
    """``mission_id`` of a plain-CDR message that starts ``header, string mission_id``; None if the bytes
    are not plain CDR or do not hold that layout."""
    if len(data) < 20 or data[:2] not in _PLAIN_CDR:
        return None
    uint32 = _UINT32["<" if data[1] else ">"]
    offset = 12  # encapsulation (4), header.stamp sec and nanosec (8)
    (length,) = uint32.unpack_from(data, offset)  # header.frame_id, NUL included
    offset += 4 + length
    offset += -(offset - 4) % 4
    if offset + 4 > len(data):
        return None
    (length,) = uint32.unpack_from(data, offset)
    start = offset + 4
    if start + length > len(data) or (length and data[start + length - 1] != 0):
        return None
    try:
        return data[start:start + max(length - 1, 0)].decode()
    except UnicodeDecodeError:
        return None


def mission_id_of(data: bytes, msg_type: type) -> str | None:
    """The ``mission_id`` of a serialized ``msg_type`` (one that :func:`has_mission_id`): read from the CDR
    bytes, else deserialized; None only for bytes rclpy cannot read either."""
    found = cdr_mission_id(data)
    if found is not None:
        return found
    from rclpy.serialization import deserialize_message  # deferred: rclpy

    try:
        return str(deserialize_message(data, msg_type).mission_id)
    except Exception:  # noqa: BLE001 - rclpy's error for bytes it cannot read varies
        return None
