"""A WorldState read from its CDR bytes (what the policy and safety_controller nodes do) is the message rclpy
deserializes: every field they use, and the same MissionBatch as convert.world_state_from_msg."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.ros import cdr, convert  # noqa: E402
from uav_harvest.sim.maps import load_map  # noqa: E402
from uav_harvest.sim.scenario import ScenarioSpec, sample_scenario  # noqa: E402
from uav_harvest.sim.world import World  # noqa: E402
from uav_harvest_msgs.msg import DeviceState, UavState, WorldState  # noqa: E402

REPO = Path(__file__).resolve().parents[2]


def random_state(rng: np.random.Generator) -> WorldState:
    """A WorldState with string lengths, counts and values that move every field's CDR alignment."""
    message = WorldState(mission_id="m" * int(rng.integers(0, 14)), step=int(rng.integers(0, 2**31)),
                         done=bool(rng.integers(0, 2)))
    message.header.frame_id = "f" * int(rng.integers(0, 9))
    message.header.stamp.sec, message.header.stamp.nanosec = int(rng.integers(-2**31, 2**31)), int(rng.integers(1e9))
    message.uavs = [UavState(id=uav, cell_x=int(rng.integers(-2**31, 2**31)), cell_y=int(rng.integers(0, 50)),
                             flight_time_left=int(rng.integers(-5, 2**31)), status=int(rng.integers(0, 3)),
                             healthy=bool(rng.integers(0, 2))) for uav in range(int(rng.integers(0, 9)))]
    message.devices = [DeviceState(id=device, cell_x=int(rng.integers(0, 50)), cell_y=int(rng.integers(0, 50)),
                                   data_initial=float(rng.random() * 10), data_remaining=float(rng.normal() * 1e-300))
                       for device in range(int(rng.integers(0, 12)))]
    for part in (*message.uavs, *message.devices):
        part.position.x, part.position.y, part.position.z = rng.random(3).tolist()
    return message


def assert_batches_identical(left, right) -> None:
    for name in left.__dataclass_fields__:
        a, b = getattr(left, name), getattr(right, name)
        assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), name


def test_every_field_read_from_the_bytes_is_the_deserialized_messages():
    rng = np.random.default_rng(5)
    for _ in range(300):
        data = serialize_message(random_state(rng))
        view, message = cdr.world_state_view(data), deserialize_message(data, WorldState)
        assert view == cdr.view_of_message(message)
        assert (view.stamp.sec, view.stamp.nanosec) == (message.header.stamp.sec, message.header.stamp.nanosec)
        assert (view.mission_id, view.step, view.done) == (message.mission_id, message.step, message.done)
        assert cdr.cdr_step(data) == message.step
        assert_batches_identical(view.batch(), convert.world_state_from_msg(message))
        assert view.healthy().tobytes() == convert.healthy_from_msg(message).tobytes()
        for uav in message.uavs:
            assert view.uav_status(uav.id) == uav.status
    assert view.uav_status(99) is None


def test_a_simulated_state_reads_back_exactly_and_bad_ids_are_refused_as_before():
    grid_map = load_map("manhattan32")
    world = World(grid_map)
    world.reset([sample_scenario(grid_map, ScenarioSpec(num_uavs=8, num_devices=10), 4)])
    for _ in range(5):
        world.step(np.random.default_rng(1).integers(0, 6, size=(1, 8)))
    message = convert.world_state_to_msg(world.state, 0, "manhattan32-4-0123abcd", grid_map.cell_size)
    assert_batches_identical(cdr.world_state_view(serialize_message(message)).batch(), world.state)
    message.uavs[0].id = 3
    with pytest.raises(ValueError, match="UAV ids must be 0..7 in order"):
        cdr.world_state_view(serialize_message(message)).batch()


def test_another_encoding_falls_back_to_the_deserializer():
    message = random_state(np.random.default_rng(2))
    data = bytearray(serialize_message(message))
    data[1] = 0x07  # an XCDR2 encapsulation: not read here
    assert cdr.world_state_view(bytes(data)) is None
    fallback = cdr.read_world_state(bytes(data), lambda _: message)
    assert fallback == cdr.view_of_message(message)


def test_the_stamp_is_read_from_the_header_the_clock_and_the_first_item():
    from geometry_msgs.msg import TransformStamped
    from rosgraph_msgs.msg import Clock
    from tf2_msgs.msg import TFMessage

    message = random_state(np.random.default_rng(3))
    expected = message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec
    assert cdr.stamp_ns(serialize_message(message), cdr.STAMP_HEADER) == expected
    clock = Clock()
    clock.clock.sec, clock.clock.nanosec = 12, 5
    assert cdr.stamp_ns(serialize_message(clock), cdr.STAMP_HEADER) == 12_000_000_005
    frame = TransformStamped()
    frame.header.stamp.sec = 7
    assert cdr.stamp_ns(serialize_message(TFMessage(transforms=[frame])), cdr.STAMP_FIRST_ITEM) == 7_000_000_000
    assert cdr.stamp_ns(serialize_message(TFMessage()), cdr.STAMP_FIRST_ITEM) is None  # no item, no stamp
    data = bytearray(serialize_message(message))
    data[1] = 0x07  # not plain CDR
    assert cdr.stamp_ns(bytes(data), cdr.STAMP_HEADER) is None
    assert cdr.stamp_ns(b"\x00\x01\x00\x00\x01", cdr.STAMP_HEADER) is None  # ends early


def test_big_endian_cdr_reads_the_same_as_little_endian():
    """rosbags' CDR serializer (a second implementation) writes the same messages big-endian; every reader of
    this module gives what it gives for rclpy's little-endian bytes."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    folder = REPO / "uav_harvest_msgs" / "msg"
    store.register({name: fields for stem in ("WorldState", "UavState", "DeviceState", "ActionRequest")
                    for name, fields in get_types_from_msg((folder / f"{stem}.msg").read_text(),
                                                           f"uav_harvest_msgs/msg/{stem}").items()})

    def big_endian(data: bytes, typename: str) -> bytes:
        big = bytes(store.serialize_cdr(store.deserialize_cdr(data, typename), typename, little_endian=False))
        assert big[:2] == b"\x00\x00" and big != data  # CDR_BE encapsulation
        return big

    rng = np.random.default_rng(11)
    for _ in range(60):
        little = serialize_message(random_state(rng))
        big = big_endian(little, "uav_harvest_msgs/msg/WorldState")
        assert cdr.world_state_view(big) == cdr.world_state_view(little)
        assert cdr.cdr_step(big) == cdr.cdr_step(little)
        assert cdr.cdr_mission_id(big) == cdr.cdr_mission_id(little)
        assert cdr.stamp_ns(big, cdr.STAMP_HEADER) == cdr.stamp_ns(little, cdr.STAMP_HEADER)
    request = msgs.ActionRequest(mission_id="m-12", step=41, uav_id=2, action=3, policy_kind="dqn")
    request.header.stamp.sec = 9
    little = serialize_message(request)
    big = big_endian(little, "uav_harvest_msgs/msg/ActionRequest")
    assert (cdr.cdr_step(big), cdr.cdr_mission_id(big), cdr.stamp_ns(big, cdr.STAMP_HEADER)) == (41, "m-12", 9 * 10**9)
