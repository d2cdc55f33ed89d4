"""A bag holds the whole graph: the mission topics, TF, /diagnostics and /rosout, and in a telemetry graph the
vehicles' telemetry, so a `--telemetry mavlink:emulated` bag plays in the same viewers (Foxglove with
config/foxglove-layout.json, RViz) as a simulated one. Real missions, real recorder, topics read back from the
MCAP files."""
from __future__ import annotations

from pathlib import Path

import pytest
from support.missions import fly, patient_config
from support.ros import msgs  # noqa: F401  (skips without the ROS wheels)

pytest.importorskip("pymavlink", reason="pymavlink not installed (run `make setup`)")
pytestmark = pytest.mark.ros

#: What every mission bag holds, simulated or flown through the telemetry bridge (two UAVs).
COMMON = {"/mission", "/world_state", "/uav0/action_request", "/uav1/action_request", "/safety_decisions",
          "/transition", "/mission_metrics", "/tf", "/tf_static", "/map_grid", "/map_markers", "/markers",
          "/diagnostics", "/rosout"}
#: The vehicles' telemetry around the bridge (mavlink_vehicle publishes no land detector topic of its own).
VEHICLE = {f"/uav{uav}/{name}" for uav in (0, 1) for name in ("pose", "battery", "setpoint")}


def log_time_span_s(bag: str) -> float:
    """Seconds between the first and the last message of the bag (its timeline)."""
    from mcap.reader import make_reader

    spans = []
    for path in sorted(Path(bag).glob("*.mcap")):
        with path.open("rb") as stream:
            statistics = make_reader(stream).get_summary().statistics
        spans += [statistics.message_start_time, statistics.message_end_time]
    return (max(spans) - min(spans)) / 1e9


def bag_topics(bag: str) -> dict[str, str]:
    """topic -> message type of every channel of the bag's MCAP file(s) that holds messages."""
    from mcap.reader import make_reader

    found: dict[str, str] = {}
    for path in sorted(Path(bag).glob("*.mcap")):
        with path.open("rb") as stream:
            summary = make_reader(stream).get_summary()
        schemas = summary.schemas
        for channel_id, channel in summary.channels.items():
            if summary.statistics.channel_message_counts.get(channel_id, 0) > 0:
                found[channel.topic] = schemas[channel.schema_id].name
    return found


def test_simulated_and_mavlink_bags_hold_the_whole_graph(tmp_path):
    simulated_bag = fly(tmp_path, "sim")["bag"]
    flown_bag = fly(tmp_path, "mavlink", "--telemetry", "mavlink:emulated")["bag"]
    simulated, flown = bag_topics(simulated_bag), bag_topics(flown_bag)
    # One timeline: every message within the mission's minutes (a vehicle's own time base, a log line's wall
    # clock in a simulated graph would stretch it to decades).
    assert log_time_span_s(simulated_bag) < 600 and log_time_span_s(flown_bag) < 600
    assert COMMON | {"/clock"} <= set(simulated), sorted(set(COMMON | {"/clock"}) - set(simulated))
    assert not VEHICLE & set(simulated)
    assert COMMON | VEHICLE <= set(flown), sorted((COMMON | VEHICLE) - set(flown))
    # The telemetry graph runs on the wall clock: no /clock (nothing there is on simulated time).
    assert "/clock" not in flown
    for topics in (simulated, flown):
        assert topics["/diagnostics"] == "diagnostic_msgs/msg/DiagnosticArray"
        assert topics["/rosout"] == "rcl_interfaces/msg/Log"
        assert topics["/tf"] == topics["/tf_static"] == "tf2_msgs/msg/TFMessage"
    assert flown["/uav0/pose"] == "geometry_msgs/msg/PoseStamped"
    assert flown["/uav1/battery"] == "sensor_msgs/msg/BatteryState"


def test_record_logs_false_leaves_diagnostics_and_rosout_out(tmp_path):
    config = patient_config(tmp_path, **{"/**/recorder": {"record_logs": False}})
    topics = bag_topics(fly(tmp_path, "nologs", config=config)["bag"])
    assert "/world_state" in topics and "/tf" in topics
    assert "/diagnostics" not in topics and "/rosout" not in topics
