"""A bag cut off anywhere, or damaged inside, keeps every complete, CRC-valid chunk; repair makes it whole for seeking
readers, beside the original unless asked to work in place."""
from __future__ import annotations

import shutil
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from support.ros import msgs

from uav_harvest.bags.layout import file_state, locate_bag
from uav_harvest.bags.mcap_scan import scan_mcap
from uav_harvest.bags.mcap_writer import McapBagWriter, Rosbag2BagWriter
from uav_harvest.bags.repair import repair_bag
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
    if not scan.messages and scan.lost_data:  # cut inside the first chunk: no bag without messages is written
        with pytest.raises(UserInputError, match="nothing to recover"):
            repair_bag(partial)
        assert not partial.with_name("m-3.repaired.mcap").exists()
        return
    report = repair_bag(partial)
    assert file_state(partial) == "truncated"  # the original is left as it was
    repaired = partial.with_name("m-3.repaired.mcap")
    assert report.output == str(repaired) and file_state(repaired) == "complete"
    assert read_steps_with_rosbags(repaired) == list(range(len(scan.messages)))
    # Data is lost when the cut falls inside a chunk; inside the message indexes after one, only an index is.
    assert report.lost_data == (cut not in {end for end, _ in boundaries} and len(scan.messages) == at_least)


def test_a_file_cut_inside_its_header_has_nothing_to_recover(flushed_bag, tmp_path):
    path, boundaries = flushed_bag
    partial = tmp_path / "m-3.mcap"
    partial.write_bytes(path.read_bytes()[:boundaries[0][0] - 3])
    with pytest.raises(UserInputError, match="nothing to recover"):
        repair_bag(partial)


def messages_by_chunk(path) -> list[list[int]]:
    """The steps of each chunk of a complete MCAP, as the mcap library reads them through the summary's chunk index."""
    from mcap.reader import make_reader
    from mcap.stream_reader import breakup_chunk

    with open(path, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        chunks = []
        for index in sorted(summary.chunk_indexes, key=lambda i: i.chunk_start_offset):
            stream.seek(index.chunk_start_offset + 9)
            from mcap.data_stream import ReadDataStream
            from mcap.records import Chunk

            chunk = Chunk.read(ReadDataStream(stream))
            chunks.append([decode_step(r.data) for r in breakup_chunk(chunk) if hasattr(r, "log_time")])
    return chunks


def decode_step(data: bytes) -> int:
    from rclpy.serialization import deserialize_message

    return deserialize_message(data, msgs.ActionRequest).step


def read_steps_with_mcap(path) -> list[int]:
    """Every message's step, read by the mcap library's seeking reader (summary and indexes) of the repaired file."""
    from mcap.reader import make_reader

    with open(path, "rb") as stream:
        return [decode_step(message.data) for _, _, message in make_reader(stream).iter_messages(log_time_order=True)]


def flip_inside(data: bytearray, start: int, end: int, count: int = 8) -> None:
    """Flip ``count`` bytes in the middle of the record from ``start`` to ``end`` (inside a chunk's compressed data)."""
    middle = start + (end - start) // 2
    for offset in range(middle, middle + count):
        data[offset] ^= 0xFF


@pytest.mark.parametrize("damaged_chunks", [(0,), (1,), (3,), (5,), (9,), (2, 7), (0, 4, 8)])
def test_every_crc_valid_chunk_survives_damage_to_others(flushed_bag, tmp_path, damaged_chunks):
    path, boundaries = flushed_bag
    chunks = messages_by_chunk(path)
    assert len(chunks) == MESSAGES // FLUSH_EVERY and sum(chunks, []) == list(range(MESSAGES))
    data = bytearray(path.read_bytes())
    for k in damaged_chunks:
        flip_inside(data, boundaries[k][0], boundaries[k + 1][0])
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    scan = scan_mcap(damaged)
    survivors = [step for k, steps in enumerate(chunks) if k not in damaged_chunks for step in steps]
    assert sorted(decode_step(m.data) for m in scan.messages) == survivors
    assert scan.state == "damaged" and scan.damaged_chunks == len(damaged_chunks) and scan.lost_data
    assert scan.lost_messages == FLUSH_EVERY * len(damaged_chunks) and scan.total_chunks == len(chunks)
    report = repair_bag(damaged)
    assert report.output == str(tmp_path / "damaged.repaired.mcap") and damaged.read_bytes() == bytes(data)
    assert report.messages == len(survivors) and report.messages_lost == FLUSH_EVERY * len(damaged_chunks)
    assert report.chunks_read == len(chunks) - len(damaged_chunks) and report.chunks_damaged == len(damaged_chunks)
    assert report.lost_data and not report.was_complete and report.chunks_total == len(chunks)
    original = path.read_bytes()  # each damaged chunk record (opcode, length, body) is dropped, its index is not
    assert report.dropped_bytes == sum(9 + struct.unpack_from("<Q", original, boundaries[k][0] + 1)[0]
                                       for k in damaged_chunks)
    # Two independent readers of the repaired file: the mcap library (through its summary) and rosbags.
    assert read_steps_with_mcap(tmp_path / "damaged.repaired.mcap") == survivors
    assert read_steps_with_rosbags(tmp_path / "damaged.repaired.mcap") == survivors


@pytest.mark.parametrize("where", ["opcode", "length", "length, truncated after"])
def test_a_damaged_record_header_is_skipped_to_the_next_valid_chunk(flushed_bag, tmp_path, where):
    path, boundaries = flushed_bag
    chunks = messages_by_chunk(path)
    data = bytearray(path.read_bytes())
    start = boundaries[4][0]
    if where == "opcode":
        data[start] ^= 0xFF
    else:
        data[start + 2] ^= 0x10  # the chunk's length field: it points 4 kB off
    if "truncated" in where:
        data = data[: boundaries[7][0] + 20]
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    scan = scan_mcap(damaged)
    last = 7 if "truncated" in where else len(chunks)
    survivors = [step for k, steps in enumerate(chunks[:last]) if k != 4 for step in steps]
    assert [decode_step(m.data) for m in scan.messages] == survivors
    assert scan.lost_data and scan.damaged and scan.damaged[0].offset == start
    assert scan.damaged[0].messages == FLUSH_EVERY  # the message index after the chunk lists what it held
    assert ("truncated" in scan.state) == ("truncated" in where)


def test_a_bag_with_every_chunk_damaged_is_refused_and_nothing_is_written(flushed_bag, tmp_path):
    path, boundaries = flushed_bag
    data = bytearray(path.read_bytes())
    for k in range(len(boundaries) - 1):
        flip_inside(data, boundaries[k][0], boundaries[k + 1][0])
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    with pytest.raises(UserInputError, match="nothing to recover.*10 damaged chunk.*nothing written"):
        repair_bag(damaged)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["damaged.mcap"] and damaged.read_bytes() == bytes(data)


def test_flipped_bytes_in_the_footer_lose_nothing(flushed_bag, tmp_path):
    path, _ = flushed_bag
    for offset in (-9, -12, -20, -28):  # the summary CRC, the summary offsets, the footer's opcode and length
        data = bytearray(path.read_bytes())
        data[offset - 8] ^= 0x5A
        damaged = tmp_path / f"footer{offset}.mcap"
        damaged.write_bytes(bytes(data))
        scan = scan_mcap(damaged)
        assert len(scan.messages) == MESSAGES and not scan.lost_data and not scan.intact, offset
        report = repair_bag(damaged)
        assert not report.lost_data and report.messages == MESSAGES
        assert read_steps_with_mcap(report.output) == list(range(MESSAGES))


def test_in_place_keeps_a_backup_and_refuses_to_overwrite_one(flushed_bag, tmp_path):
    path, boundaries = flushed_bag
    data = bytearray(path.read_bytes())
    flip_inside(data, boundaries[2][0], boundaries[3][0])
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    report = repair_bag(damaged, in_place=True)
    assert report.output == str(damaged) and report.backup == str(tmp_path / "damaged.mcap.orig")
    assert (tmp_path / "damaged.mcap.orig").read_bytes() == bytes(data)
    assert read_steps_with_mcap(damaged) == [s for s in range(MESSAGES) if s // FLUSH_EVERY != 2]
    with pytest.raises(UserInputError, match="a backup of an earlier --in-place repair"):
        repair_bag(damaged, in_place=True)
    with pytest.raises(UserInputError, match="already exists"):
        repair_bag(damaged, tmp_path / "damaged.mcap.orig")


def test_repairing_a_complete_bag_keeps_everything(flushed_bag, tmp_path):
    path, _ = flushed_bag
    copy = tmp_path / "copy.mcap"
    shutil.copy(path, copy)
    report = repair_bag(copy, in_place=True)
    assert report.was_complete and report.messages == MESSAGES and report.dropped_bytes == 0 and not report.lost_data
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
    report = repair_bag(bag, in_place=True)
    assert report.backup == str(tmp_path / "m-3.orig") and locate_bag(tmp_path / "m-3.orig", allow_incomplete=True)
    assert report.layout == "rosbag2" and report.messages == 12 and not report.lost_data
    assert report.topics == {"/uav1/action_request": 12}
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


def test_an_unparseable_metadata_yaml_is_one_line_and_repair_rebuilds_it(tmp_path):
    from support.bags import sample_bag

    bag = tmp_path / "bag"
    shutil.copytree(sample_bag(), bag)
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  version: [1, 2\n  storage_identifier: {\n")
    with pytest.raises(UserInputError) as refused:
        locate_bag(bag)
    message = str(refused.value)
    assert "\n" not in message and "invalid YAML at line 3" in message and "bag repair" in message
    report = repair_bag(bag)
    assert not report.lost_data and report.output == str(tmp_path / "bag.repaired")
    assert locate_bag(tmp_path / "bag.repaired").information["message_count"] == report.messages > 0
