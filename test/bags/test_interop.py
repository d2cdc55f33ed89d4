"""Bags another tool wrote: the sample and an in-process bag converted with the `rosbags-convert` CLI (to MCAP,
to sqlite3, to file-compressed MCAP) read, re-simulate and measure as the originals do, without the project's
metadata record or custom_data; a sqlite3 bag without embedded definitions is checked by its recorded hashes."""
from __future__ import annotations

import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from support.bags import greedy_decider, sample_bag, simulated_bag, write_small_map
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.bags.info import bag_info
from uav_harvest.bags.metrics import metrics_report
from uav_harvest.bags.reader import read_mission_bag
from uav_harvest.bags.repair import repair_bag
from uav_harvest.bags.resim import RESIM_TYPES, resimulate
from uav_harvest.errors import UserInputError

ROSBAGS_CONVERT = Path(sys.executable).parent / "rosbags-convert"
CONVERSIONS = {
    "mcap": ["--dst-storage", "mcap"],
    "sqlite3": ["--dst-storage", "sqlite3"],
    "mcap-zstd-file": ["--dst-storage", "mcap", "--compress", "zstd", "--compress-mode", "file"],
}


def rosbags_convert(source: Path, destination: Path, how: str) -> Path:
    result = subprocess.run([str(ROSBAGS_CONVERT), "--src", str(source), "--dst", str(destination), *CONVERSIONS[how]],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return destination


@pytest.fixture(scope="module", params=sorted(CONVERSIONS))
def converted(request, tmp_path_factory) -> Path:
    return rosbags_convert(sample_bag(), tmp_path_factory.mktemp("converted") / "bag", request.param)


def test_the_converted_bag_lacks_our_metadata_and_spells_types_otherwise(converted):
    information = yaml.safe_load((converted / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert not information.get("custom_data")
    bag = read_mission_bag(converted, types={"uav_harvest_msgs/msg/MissionDescription"}, require_current_schemas=True)
    assert "uav_harvest" not in bag.metadata and not bag.custom_data
    assert "uav_harvest_msgs/Scenario scenario" in bag.schemas["uav_harvest_msgs/msg/MissionDescription"]
    assert bag.storage == information["storage_identifier"]
    # Without the record the mission's own description fills in what plots and tools ask for.
    assert bag.mission_metadata["policy"] == "greedy" and bag.mission_metadata["map_name"] == "manhattan32"


def test_the_converted_bag_resimulates_and_measures_as_the_original(converted):
    original = read_mission_bag(sample_bag(), types=RESIM_TYPES, require_current_schemas=True)
    bag = read_mission_bag(converted, types=RESIM_TYPES, require_current_schemas=True)
    result, reference = resimulate(bag), resimulate(original)
    assert result.equivalent and result.first_divergence is None
    assert result.steps_checked == reference.steps_checked == result.steps_recorded > 0
    assert result.identical is reference.identical
    report = metrics_report(bag)
    assert report["matches"] is True and report == metrics_report(original)


def test_bag_info_describes_the_converted_bag(converted):
    info, reference = bag_info(converted), bag_info(sample_bag())
    assert info["complete"] and info["layout"] == "rosbag2" and info["messages"] == reference["messages"]
    assert {t: (e["type"], e["count"]) for t, e in info["topics"].items()} == {
        t: (e["type"], e["count"]) for t, e in reference["topics"].items()}
    assert info["missions"] == reference["missions"] and info["metadata"] == {}
    assert (info["start_ns"], info["end_ns"]) == (reference["start_ns"], reference["end_ns"])
    assert all("durability" in entry["qos"] for entry in info["topics"].values())


def test_repair_refuses_a_bag_that_is_not_plain_mcap(tmp_path):
    bag = rosbags_convert(sample_bag(), tmp_path / "db", "sqlite3")
    with pytest.raises(UserInputError, match="repair handles MCAP bags; this one is sqlite3"):
        repair_bag(bag)


def test_an_in_process_bag_converted_to_sqlite3_resimulates(tmp_path):
    from uav_harvest.sim.scenario import ScenarioSpec, sample_scenario

    grid_map = write_small_map(tmp_path / "maps")
    scenario = sample_scenario(grid_map, ScenarioSpec(), 11)
    source = simulated_bag(tmp_path / "mission", grid_map, scenario, greedy_decider(grid_map))
    bag = read_mission_bag(rosbags_convert(source, tmp_path / "db", "sqlite3"), types=RESIM_TYPES,
                           require_current_schemas=True)
    result = resimulate(bag)
    assert result.identical and result.steps_checked == result.steps_recorded > 0
    assert metrics_report(bag)["matches"] is True


def without_definitions(bag: Path, hashes: bool) -> Path:
    """A sqlite3 bag as an older `ros2 bag` wrote it: no definitions (and without ``hashes`` no type hashes)."""
    [database] = bag.glob("*.db3")
    with sqlite3.connect(database) as connection:
        connection.execute("DELETE FROM message_definitions")
        if not hashes:
            connection.execute("UPDATE topics SET type_description_hash = ''")
    if not hashes:
        path = bag / "metadata.yaml"
        document = yaml.safe_load(path.read_text())
        for entry in document["rosbag2_bagfile_information"]["topics_with_message_count"]:
            entry["topic_metadata"]["type_description_hash"] = ""
        path.write_text(yaml.safe_dump(document))
    return bag


def test_a_sqlite3_bag_without_definitions_is_checked_by_its_hashes(tmp_path):
    bag = without_definitions(rosbags_convert(sample_bag(), tmp_path / "hashed", "sqlite3"), hashes=True)
    mission = read_mission_bag(bag, types=RESIM_TYPES, require_current_schemas=True)
    assert not mission.schemas and resimulate(mission).equivalent

    bare = without_definitions(rosbags_convert(sample_bag(), tmp_path / "bare", "sqlite3"), hashes=False)
    with pytest.raises(UserInputError, match="neither a definition nor a type hash of uav_harvest_msgs/msg/"):
        read_mission_bag(bare, types=RESIM_TYPES, require_current_schemas=True)
