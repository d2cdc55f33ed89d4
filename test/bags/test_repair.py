"""A bag cut off anywhere keeps every complete chunk; repair makes it whole for seeking readers."""
from __future__ import annotations

import shutil

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from ros_support import msgs

from uav_harvest.bags.layout import file_state, locate_bag
from uav_harvest.bags.mcap_writer import McapBagWriter, Rosbag2BagWriter
from uav_harvest.bags.repair import repair_bag, scan_mcap
from uav_harvest.errors import UserInputError
from uav_harvest.ros import topics

MESSAGES = 60
FLUSH_EVERY = 6


def request(step: int):
    return msgs.ActionRequest(mission_id="m-3", step=step, uav_id=step % 3, action=step % 6, policy_kind="greedy")


@pytest.fixture(scope="module")
def flushed_bag(tmp_path_factory):
    """A bare MCAP of 60 messages flushed every 6, and the file size after each flush (chunk ends)."""
    path = tmp_path_factory.mktemp("repair") / "m-3.mcap"
    writer = McapBagWriter(path)
    boundaries = [(path.stat().st_size, 0)]
    for step in range(MESSAGES):
        writer.write("/uav0/action_request", request(step), 1_000 + step, topics.ACTION_REQUEST.qos_spec.rosbag2_yaml())
        if (step + 1) % FLUSH_EVERY == 0:
            writer.flush()
            boundaries.append((path.stat().st_size, step + 1))
    writer.close()
    return path, boundaries


def read_steps_with_rosbags(path) -> list[int]:
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as reader:
        return [reader.deserialize(raw, c.msgtype).step for c, _, raw in reader.messages()]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(fraction=st.floats(min_value=0.0, max_value=1.0))
def test_a_bag_cut_anywhere_keeps_every_complete_chunk(flushed_bag, tmp_path_factory, fraction):
    path, boundaries = flushed_bag
    size = path.stat().st_size
    header_end = boundaries[0][0]
    cut = header_end + int(fraction * (boundaries[-1][0] - 1 - header_end))  # before the final chunk's end
    partial = tmp_path_factory.mktemp("cut") / "m-3.mcap"
    partial.write_bytes(path.read_bytes()[:cut])
    assert cut < size and file_state(partial) == "truncated"
    scan = scan_mcap(partial)
    # At least everything flushed before the cut, at most what was flushed by the next flush.
    at_least = max((count for end, count in boundaries if end <= cut), default=0)
    at_most = min(count for end, count in boundaries if end > cut)
    assert at_least <= len(scan.messages) <= at_most and not scan.complete
    repair_bag(partial)
    assert file_state(partial) == "complete"
    assert read_steps_with_rosbags(partial) == list(range(len(scan.messages)))


def test_a_file_cut_inside_its_header_has_nothing_to_recover(flushed_bag, tmp_path):
    path, boundaries = flushed_bag
    partial = tmp_path / "m-3.mcap"
    partial.write_bytes(path.read_bytes()[:boundaries[0][0] - 3])
    with pytest.raises(UserInputError, match="nothing to recover"):
        repair_bag(partial)


def test_a_damaged_chunk_ends_the_scan_there(flushed_bag, tmp_path):
    path, boundaries = flushed_bag
    data = bytearray(path.read_bytes())
    # Flip bytes in the middle of the fourth chunk's compressed data: its CRC no longer matches.
    start, end = boundaries[3][0], boundaries[4][0]
    for offset in range(start + (end - start) // 2, start + (end - start) // 2 + 8):
        data[offset] ^= 0xFF
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    scan = scan_mcap(damaged)
    assert len(scan.messages) == 3 * FLUSH_EVERY and "damaged" in scan.problem
    report = repair_bag(damaged, tmp_path / "repaired.mcap")
    assert report.messages == 3 * FLUSH_EVERY and not report.was_complete
    assert read_steps_with_rosbags(tmp_path / "repaired.mcap") == list(range(3 * FLUSH_EVERY))


def test_repairing_a_complete_bag_keeps_everything(flushed_bag, tmp_path):
    path, _ = flushed_bag
    copy = tmp_path / "copy.mcap"
    shutil.copy(path, copy)
    report = repair_bag(copy)
    assert report.was_complete and report.messages == MESSAGES and report.dropped_bytes == 0
    assert read_steps_with_rosbags(copy) == list(range(MESSAGES))
    original, repaired = scan_mcap(path), scan_mcap(copy)
    assert [m.data for m in repaired.messages] == [m.data for m in original.messages]
    assert [c.metadata for c in repaired.channels.values()] == [c.metadata for c in original.channels.values()]


def test_a_killed_rosbag2_bag_is_repaired_in_place_with_its_metadata(tmp_path):
    from rosbags.highlevel import AnyReader

    bag = tmp_path / "m-3"
    writer = Rosbag2BagWriter(bag, custom_data={"mission_id": "m-3", "scenario_seed": "9"})
    writer.add_metadata("uav_harvest", {"mission_id": "m-3", "scenario_seed": "9"})
    for step in range(20):
        writer.write("/uav1/action_request", request(step), 5_000 + step, topics.ACTION_REQUEST.qos_spec.rosbag2_yaml())
        if step == 11:
            writer.flush()
    writer.abandon()  # what SIGKILL leaves: 12 messages flushed, no summary
    with pytest.raises(UserInputError, match="truncated.*bag repair"):
        locate_bag(bag)
    report = repair_bag(bag)
    assert report.layout == "rosbag2" and report.messages == 12 and report.topics == {"/uav1/action_request": 12}
    with AnyReader([bag]) as reader:  # through metadata.yaml
        steps = [reader.deserialize(raw, c.msgtype).step for c, _, raw in reader.messages()]
    assert steps == list(range(12))
    [file] = bag.glob("*.mcap")
    assert scan_mcap(file).metadata["uav_harvest"] == {"mission_id": "m-3", "scenario_seed": "9"}
    import yaml

    information = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert information["message_count"] == 12 and information["custom_data"]["scenario_seed"] == "9"


def test_files_that_are_not_bags_are_refused(tmp_path):
    text = tmp_path / "notes.mcap"
    text.write_text("hello")
    with pytest.raises(UserInputError, match="not an MCAP file"):
        scan_mcap(text)
    with pytest.raises(UserInputError, match="not an MCAP file"):
        repair_bag(text)
    with pytest.raises(UserInputError, match="no such bag"):
        repair_bag(tmp_path / "missing")
