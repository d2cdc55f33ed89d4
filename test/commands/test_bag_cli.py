"""`uav-harvest bag info|repair` on the sample, on a truncated copy of it, and on things that are not bags."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from support.bags import sample_bag
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

CLI = [sys.executable, "-m", "uav_harvest.cli"]


def bag(*args):
    return subprocess.run([*CLI, "bag", *map(str, args)], capture_output=True, text=True, timeout=60)


@pytest.fixture()
def truncated(tmp_path):
    """The sample bag cut off at 60 % of its MCAP file (what a killed recorder leaves)."""
    copy = tmp_path / "killed"
    shutil.copytree(sample_bag(), copy)
    [file] = copy.glob("*.mcap")
    data = file.read_bytes()
    file.write_bytes(data[: int(len(data) * 0.6)])
    return copy


def test_info_json_describes_topics_counts_missions_and_metadata():
    result = bag("info", sample_bag(), "--json")
    assert result.returncode == 0, result.stderr
    info = json.loads(result.stdout)
    information = yaml.safe_load((sample_bag() / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["complete"] and info["layout"] == "rosbag2" and info["messages"] == information["message_count"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in information["topics_with_message_count"]}
    assert {topic: entry["count"] for topic, entry in info["topics"].items()} == counts
    assert info["topics"]["/transition"]["type"] == "uav_harvest_msgs/msg/Transition"
    [mission] = info["missions"]
    assert mission["map_name"] == "manhattan32" and mission["policy"] == "greedy" and mission["all_landed"]
    assert (
        info["metadata"]["mission_id"] == mission["mission_id"] and info["metadata"]["map_hash"] == mission["map_hash"]
    )
    for key in ("scenario", "scenario_seed", "fading_seed", "policy_version", "package_version"):
        assert key in info["metadata"]
    assert info["duration_s"] > 0


def test_info_on_a_truncated_bag_says_so_and_repair_recovers_it(truncated, tmp_path):
    result = bag("info", truncated, "--json")
    assert result.returncode == 0, result.stderr
    info = json.loads(result.stdout)
    assert not info["complete"] and 0 < info["messages"]
    human = bag("info", truncated)
    assert "TRUNCATED" in human.stdout and "bag repair" in human.stdout

    assert info["state"] == "truncated" and "TRUNCATED" in human.stdout and "DAMAGED" not in human.stdout

    out = tmp_path / "recovered"
    repaired = bag("repair", truncated, "-o", out, "--json")
    report = json.loads(repaired.stdout)
    # The cut falls in the summary (after the data section's end): no data is lost, exit code 0.
    assert not report["lost_data"] and repaired.returncode == 0, repaired.stderr
    assert report["messages"] == info["messages"] and not report["was_complete"] and report["layout"] == "rosbag2"
    after = json.loads(bag("info", out, "--json").stdout)
    assert after["complete"] and after["messages"] == info["messages"]

    before = {p.name: p.read_bytes() for p in truncated.iterdir()}
    beside = bag("repair", truncated)  # by default beside the bag, which stays as it was
    assert beside.returncode == 0 and f"wrote  {truncated}.repaired (the original is unchanged)" in beside.stdout
    assert {p.name: p.read_bytes() for p in truncated.iterdir()} == before
    assert "lost   0 damaged chunks, 0 messages" in beside.stdout and "no data" in beside.stdout

    in_place = bag("repair", truncated, "--in-place")
    assert in_place.returncode == 0 and f"the original kept as {truncated}.orig" in in_place.stdout
    assert {p.name: p.read_bytes() for p in (tmp_path / "killed.orig").iterdir()} == before
    from rosbags.highlevel import AnyReader

    with AnyReader([truncated]) as reader:
        assert sum(1 for _ in reader.messages()) == info["messages"]


def chunk_offsets(file: Path) -> list[tuple[int, int]]:
    """(start, length) of each chunk of a complete MCAP file, from its summary (the mcap library)."""
    from mcap.reader import make_reader

    with open(file, "rb") as stream:
        indexes = make_reader(stream).get_summary().chunk_indexes
    return sorted((index.chunk_start_offset, index.chunk_length) for index in indexes)


def test_a_bag_cut_inside_a_chunk_repairs_with_exit_code_3(tmp_path):
    copy = tmp_path / "cut"
    shutil.copytree(sample_bag(), copy)
    [file] = copy.glob("*.mcap")
    start, length = chunk_offsets(file)[2]
    file.write_bytes(file.read_bytes()[: start + length // 2])
    info = json.loads(bag("info", copy, "--json").stdout)
    assert info["state"] == "truncated" and info["files"][0]["chunks"] == 2
    result = bag("repair", copy)
    assert result.returncode == 3, result.stderr
    # The lost count comes from metadata.yaml (rewritten at every flush): the file itself ends early.
    lost = json.loads(bag("info", sample_bag(), "--json").stdout)["messages"] - info["messages"]
    assert "cut off inside a chunk" in result.stdout and f"lost   0 damaged chunks, {lost} messages" in result.stdout
    assert info["files"][0]["messages_lost"] == lost > 0
    assert json.loads(bag("info", tmp_path / "cut.repaired", "--json").stdout)["messages"] == info["messages"]


def test_a_damaged_chunk_is_called_damaged_and_repair_keeps_every_other_chunk(tmp_path):
    copy = tmp_path / "flipped"
    shutil.copytree(sample_bag(), copy)
    [file] = copy.glob("*.mcap")
    chunks = chunk_offsets(file)
    assert len(chunks) >= 3
    data = bytearray(file.read_bytes())
    start, length = chunks[1]
    data[start + length // 2] ^= 0xFF
    file.write_bytes(bytes(data))
    before = json.loads(bag("info", sample_bag(), "--json").stdout)

    info = json.loads(bag("info", copy, "--json").stdout)
    assert info["state"] == "damaged" and not info["complete"] and not info["files"][0]["truncated"]
    assert info["files"][0]["damaged_chunks"] == 1 and info["files"][0]["chunks"] == len(chunks) - 1
    human = bag("info", copy).stdout
    assert "DAMAGED (run `uav-harvest bag repair`)" in human and "TRUNCATED" not in human
    assert f"1 damaged chunk(s) of {len(chunks)}" in human

    result = bag("repair", copy)
    assert result.returncode == 3, result.stderr
    lost = before["messages"] - info["messages"]
    assert f"kept   {info['messages']} messages from {len(chunks) - 1} of {len(chunks)} chunks" in result.stdout
    assert f"lost   1 damaged chunks, {lost} messages, {length} bytes: data" in result.stdout
    assert file.read_bytes() == bytes(data)  # the original as it was
    repaired = json.loads(bag("info", tmp_path / "flipped.repaired", "--json").stdout)
    assert repaired["complete"] and repaired["messages"] == info["messages"]


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_info_describes_a_bag_rosbags_convert_wrote(tmp_path, storage):
    converted = tmp_path / storage
    result = subprocess.run([str(Path(sys.executable).parent / "rosbags-convert"), "--src", str(sample_bag()),
                             "--dst", str(converted), "--dst-storage", storage], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    shown = bag("info", converted, "--json")
    assert shown.returncode == 0, shown.stderr
    info, reference = json.loads(shown.stdout), json.loads(bag("info", sample_bag(), "--json").stdout)
    assert info["storage"] == storage and info["layout"] == "rosbag2" and info["complete"]
    assert info["messages"] == reference["messages"] and info["duration_s"] == reference["duration_s"]
    assert {t: (e["type"], e["count"]) for t, e in info["topics"].items()} == {
        t: (e["type"], e["count"]) for t, e in reference["topics"].items()}
    assert info["missions"] == reference["missions"] and info["metadata"] == {}  # rosbags-convert drops it
    human = bag("info", converted)
    assert human.returncode == 0 and "manhattan32, 2 UAVs, 4 devices" in human.stdout, human.stderr
    assert ("sqlite3" in human.stdout.splitlines()[0]) is (storage == "sqlite3")
    if storage == "sqlite3":
        refused = bag("repair", converted)
        assert refused.returncode == 2 and "repair handles MCAP bags" in refused.stderr


@pytest.mark.parametrize(
    "make, args, expected",
    [
        (lambda tmp: tmp / "nowhere", ["info"], "no such bag"),
        (lambda tmp: tmp, ["info"], "not a bag"),
        (lambda tmp: (tmp / "x.mcap").write_text("not mcap") and tmp / "x.mcap", ["info"], "not an MCAP file"),
        (lambda tmp: (tmp / "x.mcap").write_text("not mcap") and tmp / "x.mcap", ["repair"], "not an MCAP file"),
        (lambda tmp: sample_bag(), ["repair", "-o", "{sample}"], "already exists"),
    ],
)
def test_bad_input_is_one_line_and_exit_code_2(tmp_path, make, args, expected):
    target = make(tmp_path)
    args = [a.replace("{sample}", str(sample_bag())) for a in args]
    result = bag(args[0], target, *args[1:])
    assert result.returncode == 2, (result.stdout, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr and expected in lines[0], result.stderr
