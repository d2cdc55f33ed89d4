"""The shipped sample bag (bags/sample/) still reads, replays and re-simulates with today's code: equivalent
on any x86-64 CPU (bitwise identical only on one whose numpy takes the recording CPU's SIMD path).

If a message definition changes, these tests fail: regenerate the sample as bags/README.md says.
"""
from __future__ import annotations

import yaml
from support.bags import sample_bag
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

from uav_harvest.bags.metrics import metrics_report
from uav_harvest.bags.reader import check_current_schemas, read_mission_bag
from uav_harvest.bags.resim import RESIM_TYPES, TOLERANCE, resimulate
from uav_harvest.ros import topics

REGENERATE = "regenerate the sample bag (see bags/README.md)"


def test_the_sample_is_one_small_complete_rosbag2_bag():
    bag = sample_bag()
    size = sum(f.stat().st_size for f in bag.iterdir())
    assert size <= 2_000_000
    information = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert information["version"] == 9 and information["custom_data"]["policy"] == "greedy"
    recorded = {t["topic_metadata"]["name"] for t in information["topics_with_message_count"]}
    assert {spec.topic(0) for spec in topics.RECORDED} <= recorded | {"/uav0/action_request"}


def test_independent_readers_read_every_message_of_the_sample():
    from mcap_ros2.reader import read_ros2_messages
    from rosbags.highlevel import AnyReader

    bag = sample_bag()
    information = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    with AnyReader([bag]) as reader:
        count = sum(1 for c, _, raw in reader.messages() if reader.deserialize(raw, c.msgtype) is not None)
    assert count == information["message_count"]
    [file] = bag.glob("*.mcap")
    assert sum(1 for _ in read_ros2_messages(str(file))) == count


def test_the_sample_re_simulates_identically_with_the_current_code():
    bag = read_mission_bag(sample_bag(), types=RESIM_TYPES)
    check_current_schemas(bag)  # fails after a message change: REGENERATE
    result = resimulate(bag)
    assert result.equivalent, f"{result.first_divergence.describe()}: {REGENERATE}"
    assert result.identical or 0.0 < result.max_abs_deviation <= TOLERANCE.abs  # last-bit SIMD rounding only
    assert result.steps_checked == result.steps_recorded > 10
    assert metrics_report(bag)["matches"]
