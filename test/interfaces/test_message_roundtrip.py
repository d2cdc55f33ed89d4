"""Every message and service type of uav_harvest_msgs survives rclpy CDR serialization."""
from __future__ import annotations

import inspect
import zlib

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from support.ros import as_plain, msgs, random_message

import uav_harvest_msgs.srv as srvs  # noqa: E402

MESSAGE_TYPES = sorted(
    (cls for name, cls in inspect.getmembers(msgs, inspect.isclass) if hasattr(cls, "get_fields_and_field_types")),
    key=lambda cls: cls.__name__,
)
SERVICE_PARTS = [srvs.StartMission.Request, srvs.StartMission.Response]

EXPECTED = {"UavState", "DeviceState", "WorldState", "ActionRequest", "SafetyDecision", "SafetyDecisions",
            "Transition", "Scenario", "MissionDescription", "MissionMetrics", "PolicyWeights", "Observation",
            "DeviceReport"}


def test_the_interface_package_defines_the_mission_messages():
    assert EXPECTED <= {cls.__name__ for cls in MESSAGE_TYPES}


@pytest.mark.parametrize("cls", MESSAGE_TYPES + SERVICE_PARTS, ids=lambda cls: cls.__qualname__)
def test_round_trip_through_cdr(cls):
    rng = np.random.default_rng(zlib.crc32(cls.__qualname__.encode()))
    for _ in range(5):
        original = random_message(cls, rng)
        data = serialize_message(original)
        restored = deserialize_message(data, cls)
        assert as_plain(restored) == as_plain(original)
        # Byte equality is not expected: CDR alignment padding is not zeroed by the serializer.
        assert as_plain(deserialize_message(serialize_message(restored), cls)) == as_plain(original)


def test_numpy_payload_keeps_dtype_and_values():
    local = np.random.default_rng(0).random((6, 17, 17), dtype=np.float32)
    observation = msgs.Observation(local_shape=[6, 17, 17], local_map=local.ravel(), flight_time=42.0)
    restored = deserialize_message(serialize_message(observation), msgs.Observation)
    restored_map = np.asarray(restored.local_map, dtype=np.float32).reshape(restored.local_shape.tolist())
    assert np.array_equal(restored_map, local)


def test_action_and_reason_constants_are_named_in_the_messages():
    assert [msgs.ActionRequest.HOVER, msgs.ActionRequest.EAST, msgs.ActionRequest.NORTH, msgs.ActionRequest.WEST,
            msgs.ActionRequest.SOUTH, msgs.ActionRequest.LAND] == [0, 1, 2, 3, 4, 5]
    assert msgs.SafetyDecision.REASON_TIMEOUT == "timeout"
    assert [msgs.UavState.STATUS_FLYING, msgs.UavState.STATUS_LANDED, msgs.UavState.STATUS_CRASHED] == [0, 1, 2]


def test_message_action_numbers_match_the_core():
    from uav_harvest.sim.types import Action, UavStatus

    for action in Action:
        assert getattr(msgs.ActionRequest, action.name) == action.value
    for status in UavStatus:
        assert getattr(msgs.UavState, f"STATUS_{status.name}") == status.value
