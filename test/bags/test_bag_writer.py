"""The rosbag2 bag directory: independent readers accept it, metadata.yaml is rosbag2 Jazzy's, flushes are durable."""
from __future__ import annotations

import numpy as np
import pytest
import yaml
from support.ros import msgs

from uav_harvest.bags.mcap_scan import scan_mcap
from uav_harvest.bags.mcap_writer import McapBagWriter, Rosbag2BagWriter
from uav_harvest.bags.schema import type_hash
from uav_harvest.ros import topics


def world_state(step: int):
    state = msgs.WorldState(mission_id="m-7", step=step, done=False)
    state.uavs = [msgs.UavState(id=0, cell_x=step, cell_y=2, flight_time_left=50 - step, status=0, healthy=True)]
    state.devices = [msgs.DeviceState(id=0, cell_x=4, cell_y=4, data_initial=10.0, data_remaining=10.0 - step / 8)]
    return state


def write_bag(path, steps: int = 12, **kwargs) -> Rosbag2BagWriter:
    writer = Rosbag2BagWriter(path, custom_data={"mission_id": "m-7", "map_hash": "abc"}, **kwargs)
    for step in range(steps):
        writer.write("/world_state", world_state(step), 1_000 + step, topics.WORLD_STATE.qos_spec.rosbag2_yaml())
        request = msgs.ActionRequest(mission_id="m-7", step=step, uav_id=0, action=step % 6, policy_kind="greedy")
        writer.write("/uav0/action_request", request, 1_000 + step, topics.ACTION_REQUEST.qos_spec.rosbag2_yaml())
    return writer


def test_rosbags_reads_the_directory_and_mcap_ros2_the_file(tmp_path):
    from mcap_ros2.reader import read_ros2_messages
    from rosbags.highlevel import AnyReader

    bag = tmp_path / "m-7"
    write_bag(bag).close()
    with AnyReader([bag]) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == {
            "/world_state": "uav_harvest_msgs/msg/WorldState",
            "/uav0/action_request": "uav_harvest_msgs/msg/ActionRequest",
        }
        qos = {c.topic: c.ext.offered_qos_profiles[0] for c in reader.connections}
        states = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages() if c.topic == "/world_state"]
    assert qos["/world_state"].depth == topics.WORLD_STATE.qos_spec.depth
    assert (
        qos["/world_state"].durability.name == "TRANSIENT_LOCAL" and qos["/world_state"].reliability.name == "RELIABLE"
    )
    assert [s.step for s in states] == list(range(12))
    assert [s.devices[0].data_remaining for s in states] == [10.0 - k / 8 for k in range(12)]
    [file] = bag.glob("*.mcap")
    assert file.name == "m-7_0.mcap"
    decoded = [m.ros_msg for m in read_ros2_messages(str(file)) if m.channel.topic == "/uav0/action_request"]
    assert [m.action for m in decoded] == [k % 6 for k in range(12)]


def test_metadata_yaml_is_rosbag2_jazzy_version_9(tmp_path):
    bag = tmp_path / "m-7"
    write_bag(bag).close()
    information = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    # Every key rosbag2 (Jazzy) decodes for version 9.
    assert information["version"] == 9 and information["storage_identifier"] == "mcap"
    assert information["ros_distro"] == "jazzy"
    assert information["relative_file_paths"] == ["m-7_0.mcap"]
    assert information["message_count"] == 24
    assert information["starting_time"] == {"nanoseconds_since_epoch": 1_000}
    assert information["duration"] == {"nanoseconds": 11}
    assert information["compression_format"] == "" and information["compression_mode"] == ""
    assert information["files"] == [
        {
            "path": "m-7_0.mcap",
            "starting_time": {"nanoseconds_since_epoch": 1_000},
            "duration": {"nanoseconds": 11},
            "message_count": 24,
        }
    ]
    assert information["custom_data"] == {"mission_id": "m-7", "map_hash": "abc"}
    by_name = {t["topic_metadata"]["name"]: t for t in information["topics_with_message_count"]}
    world = by_name["/world_state"]
    assert world["message_count"] == 12
    metadata = world["topic_metadata"]
    assert metadata["type"] == "uav_harvest_msgs/msg/WorldState" and metadata["serialization_format"] == "cdr"
    assert metadata["type_description_hash"] == type_hash("uav_harvest_msgs/msg/WorldState")
    assert metadata["type_description_hash"].startswith("RIHS01_")
    [profile] = metadata["offered_qos_profiles"]  # version 9: a list of profiles, enum values as names
    assert profile["history"] == "keep_last" and profile["depth"] == 100
    assert profile["reliability"] == "reliable" and profile["durability"] == "transient_local"
    assert profile["deadline"] == {"sec": 9223372036, "nsec": 854775807}


def test_flush_puts_everything_so_far_on_disk_and_metadata_yaml_follows(tmp_path):
    from mcap.reader import NonSeekingReader

    bag = tmp_path / "m-7"
    writer = write_bag(bag, steps=5)
    assert writer.flush()
    writer.write("/world_state", world_state(99), 5_000)  # written, not flushed
    [file] = bag.glob("*.mcap")
    with open(file, "rb") as stream:
        on_disk = []
        try:
            for _, channel, message in NonSeekingReader(stream).iter_messages(log_time_order=False):
                on_disk.append((channel.topic, message.log_time))
        except Exception:  # the file ends without a footer: expected while the bag is open
            pass
    assert len(on_disk) == 10 and (("/world_state", 5_000) not in on_disk)
    information = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert information["message_count"] == 10 and writer.unflushed == 1
    writer.close()
    information = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert information["message_count"] == 11


def test_full_chunks_are_written_without_a_flush_and_bags_are_never_overwritten(tmp_path):
    bag = tmp_path / "m-7"
    writer = write_bag(bag, steps=40, chunk_size=1024)
    [file] = bag.glob("*.mcap")
    partial = scan_mcap(file)
    assert not partial.complete and partial.chunks >= 3
    assert len(partial.messages) == writer.stats.flushed and writer.unflushed < 80
    writer.close()
    assert scan_mcap(file).complete
    with pytest.raises(FileExistsError):
        Rosbag2BagWriter(bag)
    with pytest.raises(FileExistsError):
        McapBagWriter(file)


def test_schema_text_is_the_installed_full_definition(tmp_path):
    from uav_harvest.bags.schema import full_definition

    bag = tmp_path / "m-7"
    write_bag(bag, steps=1).close()
    [file] = bag.glob("*.mcap")
    schemas = {s.name: s.data.decode() for s in scan_mcap(file).schemas.values()}
    assert schemas["uav_harvest_msgs/msg/WorldState"] == full_definition("uav_harvest_msgs/msg/WorldState")
    assert "MSG: uav_harvest_msgs/UavState" in schemas["uav_harvest_msgs/msg/WorldState"]
    assert np.all([name.startswith("uav_harvest_msgs/msg/") for name in schemas])


def _key_paths(value, prefix=""):
    """Every key path of a nested YAML value (list items merged), e.g. 'files[].path'."""
    if isinstance(value, dict):
        paths = set()
        for key, item in value.items():
            paths |= {f"{prefix}{key}"} | _key_paths(item, f"{prefix}{key}.")
        return paths
    if isinstance(value, list):
        return set().union(*(_key_paths(item, prefix.rstrip(".") + "[].") for item in value)) if value else set()
    return set()


def test_metadata_yaml_has_every_key_of_an_independent_rosbag2_writer(tmp_path):
    """rosbags' own rosbag2 writer (version 9, MCAP storage) is a second implementation of the format
    ``ros2 bag info`` reads; our metadata.yaml must carry every key it writes (ros2 bag is not on PyPI)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    reference = tmp_path / "reference"
    store = get_typestore(Stores.ROS2_JAZZY)
    with Writer(reference, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        writer.write(
            connection, 1_000, store.serialize_cdr(store.types["std_msgs/msg/String"](data="hi"), "std_msgs/msg/String")
        )
    theirs = yaml.safe_load((reference / "metadata.yaml").read_text())
    ours_path = tmp_path / "m-7"
    write_bag(ours_path).close()
    ours = yaml.safe_load((ours_path / "metadata.yaml").read_text())
    # rosbags writes an empty offered_qos_profiles list; the profile keys are checked in the test above.
    missing = _key_paths(theirs) - _key_paths(ours)
    assert not missing, missing
    assert theirs["rosbag2_bagfile_information"]["version"] == ours["rosbag2_bagfile_information"]["version"] == 9
