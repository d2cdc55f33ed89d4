"""`ros2 run uav_harvest recorder`: Records every mission topic to MCAP.

One bag per mission, ``<path>/<mission_id>.mcap``, opened when the MissionDescription arrives and
closed shortly after the MissionMetrics (or when the next mission starts, or on shutdown). Messages
are recorded as the serialized CDR bytes DDS delivered (generic ``raw=True`` subscriptions: nothing
is deserialized), with ros2msg schemas, chunked and zstd-compressed by
:class:`uav_harvest.bags.mcap_writer.McapBagWriter`, so rosbag2, rosbags and Foxglove read them. A
metadata record ``uav_harvest`` holds what the mission was: map name and hash, the scenario and its
seed, the policy label and the package version.
"""
from __future__ import annotations

import json
import re
from collections.abc import Sequence
from pathlib import Path

from uav_harvest.nodes.runtime import run_node

DESCRIPTION = "Records every mission topic to MCAP."

METADATA_NAME = "uav_harvest"
#: Reader depth of every recorded topic: a recorder that lags behind loses nothing.
READER_DEPTH = 1000
#: Messages kept while no bag is open (e.g. latched topics that arrive before the description).
MAX_BUFFERED = 10_000
#: Seconds to keep a bag open after the mission's metrics, for messages still in flight.
CLOSE_DELAY_S = 1.0


def mission_metadata(description) -> dict[str, str]:
    """The ``uav_harvest`` metadata record of a MissionDescription (all values strings)."""
    import uav_harvest
    from uav_harvest.ros.convert import scenario_from_msg

    scenario = scenario_from_msg(description.scenario)
    started = description.started.sec * 1_000_000_000 + description.started.nanosec
    return {
        "mission_id": description.mission_id,
        "map_name": description.map_name,
        "map_hash": description.map_hash,
        "map_size": f"{description.width}x{description.height}",
        "cell_size": repr(float(description.cell_size)),
        "scenario": json.dumps(scenario.to_dict()),
        "scenario_seed": str(scenario.seed),
        "policy": description.policy,
        "policy_version": str(description.policy_version),
        "package_version": description.package_version,
        "recorder_package_version": uav_harvest.__version__,
        "started_ns": str(started),
    }


def make_node():
    from rclpy.node import Node

    from uav_harvest.bags.mcap_writer import McapBagWriter
    from uav_harvest.errors import UserInputError
    from uav_harvest.ros import topics
    from uav_harvest.ros.params import declare_node_parameters

    class Recorder(Node):
        def __init__(self) -> None:
            super().__init__("recorder")
            self.sim_ns = topics.sim_namespace_of(self.get_namespace())
            self.params = declare_node_parameters(self, "recorder")
            self.directory = Path(str(self.params["path"]))
            try:
                self.directory.mkdir(parents=True, exist_ok=True)
            except OSError as error:
                raise UserInputError(f"recorder: cannot create bag directory {self.directory}: "
                                     f"{error.strerror or error}") from None
            self.writer: McapBagWriter | None = None
            self.bag_path: Path | None = None
            self.mission_id = ""
            self.buffer: list[tuple[str, object, bytes, dict]] = []
            self.messages_written = 0
            self.close_timer = None
            self.finished: dict[str, None] = {}  # missions whose metrics arrived (ordered, bounded)
            self.recorded: dict[str, object] = {}
            for spec in topics.RECORDED:
                for uav in range(topics.PRESUBSCRIBED_UAVS) if spec.per_uav else [None]:
                    self._record(spec, spec.topic(uav, self.sim_ns))
            self.create_subscription(topics.MISSION.msg_type, topics.MISSION.topic(sim_namespace=self.sim_ns), self._on_mission,
                                     topics.MISSION.qos())
            self.create_subscription(topics.MISSION_METRICS.msg_type, topics.MISSION_METRICS.topic(sim_namespace=self.sim_ns), self._on_metrics,
                                     topics.MISSION_METRICS.qos())
            self.get_logger().info(f"recorder is up: bags go to {self.directory}/<mission_id>.mcap")

        def _record(self, spec, topic: str) -> None:
            if topic in self.recorded:
                return
            self.recorded[topic] = self.create_subscription(
                spec.msg_type, topic, lambda data, info, spec=spec, topic=topic: self._on_raw(spec, topic, data, info),
                spec.qos(depth=READER_DEPTH), raw=True)

        def _on_raw(self, spec, topic: str, data: bytes, info: dict) -> None:
            if self.writer is None:
                if len(self.buffer) < MAX_BUFFERED:
                    self.buffer.append((topic, spec, data, info))
                return
            self._write(topic, spec, data, info)

        def _write(self, topic: str, spec, data: bytes, info: dict) -> None:
            self.writer.add_topic(topic, spec.type_name, spec.qos_spec.rosbag2_yaml())
            received = int(info.get("received_timestamp") or self.get_clock().now().nanoseconds)
            self.writer.write_serialized(topic, data, log_time_ns=received,
                                         publish_time_ns=int(info.get("source_timestamp") or received))
            self.messages_written += 1

        def _on_mission(self, description) -> None:
            if description.mission_id == self.mission_id:
                return
            self._close()
            self.mission_id = description.mission_id
            # Map names are free text: keep the file name portable.
            self.bag_path = self.directory / f"{re.sub(r'[^A-Za-z0-9_.-]', '_', description.mission_id)}.mcap"
            try:
                self.writer = McapBagWriter(self.bag_path)
                self.writer.add_metadata(METADATA_NAME, mission_metadata(description))
            except (OSError, ValueError) as error:
                self.get_logger().error(f"cannot record mission {description.mission_id} to {self.bag_path}: {error}")
                self.writer = None
                return
            for spec in topics.RECORDED:
                if spec.per_uav:
                    for uav in range(description.scenario.num_uavs):
                        self._record(spec, spec.topic(uav, self.sim_ns))
            buffered, self.buffer = self.buffer, []
            for topic, spec, data, info in buffered:
                self._write(topic, spec, data, info)
            self.get_logger().info(f"recording mission {description.mission_id} to {self.bag_path}")
            self._close_soon_if_finished()

        def _on_metrics(self, metrics) -> None:
            # Latched metrics can overtake the description of their mission (a recorder that discovers
            # world_sim late gets both at once): remember them for the bag still to open.
            self.finished[metrics.mission_id] = None
            while len(self.finished) > 100:
                self.finished.pop(next(iter(self.finished)))
            self._close_soon_if_finished()

        def _close_soon_if_finished(self) -> None:
            if self.writer is not None and self.mission_id in self.finished and self.close_timer is None:
                self.close_timer = self.create_timer(CLOSE_DELAY_S, self._close)

        def _close(self) -> None:
            if self.close_timer is not None:
                self.destroy_timer(self.close_timer)
                self.close_timer = None
            if self.writer is not None:
                self.writer.close()
                self.get_logger().info(f"bag {self.bag_path} closed: {self.messages_written} messages")
            self.writer = None
            self.messages_written = 0

        def destroy_node(self) -> None:
            self._close()
            super().destroy_node()

    return Recorder()


def main(argv: Sequence[str] | None = None) -> int:
    # Raw (serialized) subscriptions are not supported by rclpy's experimental events executor.
    return run_node("recorder", DESCRIPTION, make_node, argv, events_executor=False)


if __name__ == "__main__":
    raise SystemExit(main())
